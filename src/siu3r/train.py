"""Training (``siu3r train``): recipes and config, and the training loop."""
from ._lazy import lazy_exports

_EXPORTS = {
    "RECIPES": ("siu3r_core.train.config", "RECIPES"),
    "TrainConfig": ("siu3r_core.train.config", "TrainConfig"),
    "load_train_config": ("siu3r_core.train.config", "load_train_config"),
    "train": ("siu3r_core.train.loop", "train"),
    "resume": ("siu3r_core.train.loop", "resume"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
