"""Architectures; importing this package registers them all."""
from . import acvnet  # noqa: F401
from . import fast_acvnet  # noqa: F401
from . import gwcnet  # noqa: F401
from . import psmnet  # noqa: F401
from . import plugins  # noqa: F401
