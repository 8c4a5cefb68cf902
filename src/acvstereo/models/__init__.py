"""Architectures; importing this package registers them all."""
