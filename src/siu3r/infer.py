"""One scene in, one bundle out: what ``siu3r infer`` runs for each scene (see ``siu3r.Predictor`` for arrays)."""
from ._lazy import lazy_exports

_EXPORTS = {
    "run_scene": ("siu3r_core.infer_job", "run_scene"),
    "check_image_path": ("siu3r_core.infer_job", "check_image_path"),
    "check_scene_inputs": ("siu3r_core.infer_job", "check_scene_inputs"),
    "orbit_animation": ("siu3r_core.infer_job", "orbit_animation"),
    "encode_animation": ("siu3r_core.io.video", "encode_animation"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
