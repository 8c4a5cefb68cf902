"""The optional parts of acvstereo and the extras that install them (``pip install 'acvstereo[EXTRA]'``).

The core (``import acvstereo``, ``StereoMatcher``, ``acvstereo predict`` / ``evaluate`` / ``demo``)
needs none of them. A feature that does calls :func:`require` before any work, so that a missing
module is a one-line error naming the extra (status 2 on the command line), not a traceback halfway.
"""
from __future__ import annotations

import importlib.util

from .errors import AcvStereoError

__all__ = ["EXTRAS", "MissingExtraError", "require"]

# Extra -> the top-level modules of its packages (pyproject.toml's [project.optional-dependencies]).
EXTRAS: dict[str, tuple[str, ...]] = {
    "train": ("tensorboard",),
    "export": ("onnx", "onnxruntime", "onnxscript"),
    "web": ("gradio",),
}


class MissingExtraError(AcvStereoError, ImportError):
    """A feature's optional dependency is not installed; the message names the extra to install."""


def require(extra: str, feature: str, modules: tuple[str, ...] | None = None) -> None:
    """Raise :class:`MissingExtraError` unless ``modules`` (default: all of ``extra``'s) are installed.

    ``feature`` starts the message, e.g. ``"acvstereo export"``. Nothing is imported.
    """
    missing = [name for name in modules or EXTRAS[extra] if importlib.util.find_spec(name) is None]
    if missing:
        verb = "is" if len(missing) == 1 else "are"
        raise MissingExtraError(f"{feature} needs the {extra} extra ({', '.join(missing)} {verb} not installed): "
                                f"pip install 'acvstereo[{extra}]'")
