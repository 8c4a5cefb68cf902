"""Training: typed configs, the released losses and schedules, a resumable (DDP) trainer."""
from .checks import validate_config
from .config import ConfigError, DataConfig, StageConfig, TrainConfig, load_config
from .losses import default_loss_weights, multi_output_loss, reference_loss_weights
from .trainer import Trainer, run_training

__all__ = [
    "ConfigError",
    "DataConfig",
    "StageConfig",
    "TrainConfig",
    "load_config",
    "validate_config",
    "multi_output_loss",
    "default_loss_weights",
    "reference_loss_weights",
    "Trainer",
    "run_training",
]
