"""Scene bundles on disk and safe outputs: read / write a bundle, its scene.json summary, atomic-write checks."""
from ._lazy import lazy_exports

_EXPORTS = {
    "read_bundle": ("siu3r_core.io.bundle", "read_bundle"),
    "write_bundle": ("siu3r_core.io.bundle", "write_bundle"),
    "scene_json": ("siu3r_core.io.bundle", "scene_json"),
    "ImageInfo": ("siu3r_core.io.images", "ImageInfo"),
    "check_output_free": ("siu3r_core.io.atomic", "check_output_free"),
    "check_output_writable": ("siu3r_core.io.atomic", "check_output_writable"),
    "check_output": ("siu3r_core.io.ownership", "check_output"),
    "check_not_input": ("siu3r_core.io.ownership", "check_not_input"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
