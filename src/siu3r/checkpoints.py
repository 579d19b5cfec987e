"""Checkpoint files: load, check (before a long run), convert to the native safetensors format; model configs."""
from ._lazy import lazy_exports

_EXPORTS = {
    "load_model": ("siu3r_core.checkpoints", "load_model"),
    "check_checkpoint_file": ("siu3r_core.checkpoints", "check_checkpoint_file"),
    "convert_checkpoint": ("siu3r_core.checkpoints", "convert_checkpoint"),
    "get_config": ("siu3r_core.model.configs", "get_config"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
