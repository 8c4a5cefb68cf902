"""acvstereo: Attention Concatenation Volume stereo matching."""
from .hugepages import request_torch_hugepages

request_torch_hugepages()  # must precede torch's first allocation (acvstereo.hugepages)

from .checkpoint import CheckpointError, detect_architecture, load_checkpoint, save_checkpoint
from .registry import create_model, list_models

__version__ = "0.1.0"

__all__ = [
    "create_model",
    "list_models",
    "load_checkpoint",
    "save_checkpoint",
    "detect_architecture",
    "CheckpointError",
]

from .predict import Prediction, StereoMatcher  # noqa: E402

__all__ += ["StereoMatcher", "Prediction"]
