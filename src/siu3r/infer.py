"""One scene in, one bundle out: what ``siu3r infer`` runs for each scene (see ``siu3r.Predictor`` for arrays);
keyframes of a video; a scene list sharded over torchrun ranks."""
from ._lazy import lazy_exports

_EXPORTS = {
    "run_scene": ("siu3r_core.infer_job", "run_scene"),
    "run_batch": ("siu3r_core.batch", "run_batch"),
    "SceneJob": ("siu3r_core.batch", "SceneJob"),
    "SceneResult": ("siu3r_core.batch", "SceneResult"),
    "SceneFailure": ("siu3r_core.batch", "SceneFailure"),
    "BatchReport": ("siu3r_core.batch", "BatchReport"),
    "BatchHooks": ("siu3r_core.batch", "BatchHooks"),
    "check_image_path": ("siu3r_core.infer_job", "check_image_path"),
    "check_scene_inputs": ("siu3r_core.infer_job", "check_scene_inputs"),
    "completed_bundle": ("siu3r_core.infer_job", "completed_bundle"),
    "select_keyframes": ("siu3r_core.keyframes", "select_keyframes"),
    "frames_at_times": ("siu3r_core.keyframes", "frames_at_times"),
    "is_video_path": ("siu3r_core.io.video_frames", "is_video_path"),
    # one scene list over torchrun ranks (the same helpers as train and eval)
    "env_info": ("siu3r_core.distributed", "env_info"),
    "init_distributed": ("siu3r_core.distributed", "init_distributed"),
    "rank_device": ("siu3r_core.distributed", "rank_device"),
    "shard": ("siu3r_core.distributed", "shard"),
    "all_gather_objects": ("siu3r_core.distributed", "all_gather_objects"),
    "shutdown": ("siu3r_core.distributed", "shutdown"),
    "orbit_animation": ("siu3r_core.infer_job", "orbit_animation"),
    "encode_animation": ("siu3r_core.io.video", "encode_animation"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
