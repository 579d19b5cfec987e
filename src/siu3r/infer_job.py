"""One scene in, one bundle out: what ``siu3r infer`` runs for each scene (see ``siu3r.Predictor`` for arrays);
keyframes of a video; a scene list sharded over torchrun ranks."""

from ._lazy import lazy_module

EXPORTS = {
    "siu3r_core.infer_job": (
        "run_scene",
        "check_image_path",
        "check_scene_inputs",
        "completed_bundle",
        "orbit_animation",
    ),
    "siu3r_core.batch": ("run_batch", "SceneJob", "SceneResult", "SceneFailure", "BatchReport", "BatchHooks"),
    "siu3r_core.keyframes": ("select_keyframes", "frames_at_times"),
    "siu3r_core.io.video_frames": ("is_video_path",),
    "siu3r_core.distributed": (
        "env_info",
        "init_distributed",
        "rank_device",
        "shard",
        "all_gather_objects",
        "shutdown",
    ),
    "siu3r_core.io.video": ("encode_animation",),
}
lazy_module(__name__, EXPORTS, globals())
