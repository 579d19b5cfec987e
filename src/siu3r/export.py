"""Exporters (``siu3r export``): a bundle to viewer PLYs, per-instance PLYs, point clouds, COLMAP, nerfstudio."""
from ._lazy import lazy_exports

_EXPORTS = {
    "export_scene": ("siu3r_core.export", "export_scene"),
    "EXPORTERS": ("siu3r_core.export", "EXPORTERS"),
    "check_export_output": ("siu3r_core.export", "check_export_output"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
