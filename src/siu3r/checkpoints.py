"""Checkpoint files: load, check (before a long run), convert to the native safetensors format; model configs."""

from ._lazy import lazy_module

EXPORTS = {
    "siu3r_core.checkpoints": ("load_model", "check_checkpoint_file", "convert_checkpoint"),
    "siu3r_core.model.configs": ("get_config",),
}
lazy_module(__name__, EXPORTS, globals())
