"""Datasets (``siu3r prepare``): raw ScanNet and ScanRefer to the processed layout, and synthetic rooms."""
from ._lazy import lazy_exports

_EXPORTS = {
    "prepare_scene": ("siu3r_core.data.prepare_scannet", "prepare_scene"),
    "discover_scenes": ("siu3r_core.data.prepare_scannet", "discover_scenes"),
    "find_label_table": ("siu3r_core.data.prepare_scannet", "find_label_table"),
    "write_val_pairs": ("siu3r_core.data.prepare_scannet", "write_val_pairs"),
    "read_label_table": ("siu3r_core.data.scannet_raw", "read_label_table"),
    "read_scanrefer": ("siu3r_core.data.scanrefer", "read_scanrefer"),
    "write_refer_files": ("siu3r_core.data.scanrefer", "write_refer_files"),
    "SyntheticConfig": ("siu3r_core.data.synthetic.generate", "SyntheticConfig"),
    "generate_dataset": ("siu3r_core.data.synthetic.generate", "generate_dataset"),
    "generate_raw_dataset": ("siu3r_core.data.synthetic.generate", "generate_raw_dataset"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
