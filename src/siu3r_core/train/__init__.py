"""Training: config, schedule, checkpoints with exact resume, single-process and DDP (torchrun) loops."""

from .config import TrainConfig, load_train_config

__all__ = ["TrainConfig", "load_train_config"]
