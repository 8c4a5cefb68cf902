"""The library's user-facing error types."""
from __future__ import annotations

__all__ = ["AcvStereoError", "InputError"]


class AcvStereoError(Exception):
    """Base class of errors whose message is meant for the user as it is (one line)."""


class InputError(AcvStereoError, ValueError):
    """An image, disparity, file or option given by the user cannot be used."""
