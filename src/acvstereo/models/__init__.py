"""Architectures; importing this package registers them all."""
from . import acvnet  # noqa: F401
