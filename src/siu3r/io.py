"""Scene bundles on disk and safe outputs: read / write a bundle, its scene.json summary, atomic-write checks."""

from ._lazy import lazy_module

EXPORTS = {
    "siu3r_core.io.bundle": ("read_bundle", "write_bundle", "scene_json"),
    "siu3r_core.io.images": ("ImageInfo",),
    "siu3r_core.io.atomic": ("check_output_free", "check_output_writable"),
    "siu3r_core.io.ownership": ("check_output", "check_not_input"),
}
lazy_module(__name__, EXPORTS, globals())
