"""Run ``Predictor`` on one scene and write its bundle (shared by ``siu3r infer`` and batch runs)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from .drawing import overlay, semantic_colors
from .errors import BadInputError, ParameterError
from .intrinsics import IntrinsicsSpec, read_intrinsics_file, resolve_intrinsics
from .io.bundle import FORMAT_NAME, write_bundle
from .io.images import float_to_uint8, not_a_file_reason, probe_image
from .io.video import encode_animation
from .io.video_frames import is_video_path, open_video
from .predictor import Prediction, Predictor


def check_image_path(path: Path, kind: str = "image") -> None:
    """Cheap checks on an input file before the model is loaded (decoding errors come later, also exit 2)."""
    path = Path(path)
    reason = not_a_file_reason(path)
    if reason is not None:
        raise BadInputError(path, reason.replace("image file", f"{kind} file"))
    if path.stat().st_size == 0:
        raise BadInputError(
            path, f"empty file (0 bytes), not an {kind}" if kind == "image" else f"empty file (0 bytes), not a {kind}"
        )


def check_scene_inputs(
    paths: Sequence[str | Path],
    intrinsics: IntrinsicsSpec | None = None,
    texts: Sequence[str] = (),
    n_frames: int | None = None,
    frames_at: Sequence[float] | None = None,
) -> str:
    """Everything about one scene's inputs that needs no model, checked before it loads. Returns "video" (one
    video file) or "images" (two or more images).

    Several videos, or videos mixed with photos, are refused: which frames of which file make the scene would be
    a guess. Each input must be a non-empty regular file (a video must open), the sentences non-empty, the
    intrinsics plausible for each photo's size as its header gives it (a file is parsed in any case). Pixels are
    decoded later (a corrupt file is still exit 2, then)."""
    paths = [Path(p) for p in paths]
    videos = [p for p in paths if is_video_path(p)]
    if not paths:
        raise BadInputError(None, "no input: give two or more images or one video")
    if videos and len(paths) > 1:
        what = "several videos" if len(videos) == len(paths) else "a mix of videos and images"
        raise BadInputError(
            videos[0], f"{what} given: one scene is either one video or two or more images (make one scene per video)"
        )
    for t in texts:
        if not t.strip():
            raise ParameterError("text", f"{{text}} must be a non-empty sentence, got {t!r}")
    if videos:
        check_image_path(paths[0], "video")
        if frames_at is None and n_frames is not None and n_frames < 2:
            raise ParameterError("n_frames", f"{{n_frames}} must be at least 2 (got {n_frames}): SIU3R needs two views")
        if frames_at is not None and len(frames_at) < 2:
            raise ParameterError("frames_at", f"{{frames_at}} needs at least 2 times (got {len(frames_at)})")
        open_video(paths[0])[0].release()  # an unreadable file fails here, before the model loads
        if intrinsics is not None and intrinsics.file is not None:  # no frame size yet: parse the file only
            read_intrinsics_file(Path(intrinsics.file), len(frames_at) if frames_at is not None else n_frames or 2)
        return "video"
    if n_frames is not None or frames_at is not None:
        raise ParameterError(
            "frames_at" if frames_at is not None else "n_frames",
            f"{{{'frames_at' if frames_at is not None else 'n_frames'}}} applies to a video input, not to images",
            paths[0],
        )
    if len(paths) < 2:
        raise BadInputError(paths[0], "SIU3R needs at least 2 images of the scene (got 1), or one video")
    for p in paths:
        check_image_path(p)
    infos = [probe_image(p) for p in paths]
    if all(i is not None for i in infos):
        resolve_intrinsics(intrinsics or IntrinsicsSpec(), infos)
    elif intrinsics is not None and intrinsics.file is not None:  # still parse the file
        read_intrinsics_file(Path(intrinsics.file), len(paths))
    return "images"


def orbit_animation(pred: Prediction, class_table) -> dict[str, bytes]:
    """orbit.gif (always) and orbit.mp4 (when imageio-ffmpeg is installed) of the orbit: RGB | semantic overlay."""
    frames = []
    for vm in pred.orbit:
        sem = overlay(vm.rgb, semantic_colors(vm.semantic, class_table), mask=vm.semantic > 0)
        frames.append(np.concatenate([float_to_uint8(vm.rgb), sem], 1))
    if not frames:
        return {}
    return {f"orbit.{ext}": data for ext, data in encode_animation(np.stack(frames)).items()}


def run_scene(
    predictor: Predictor,
    images: Sequence[str | Path],
    out: str | Path,
    texts: Sequence[str] = (),
    intrinsics: IntrinsicsSpec | None = None,
    orbit: int = 0,
    overwrite: bool = False,
    n_frames: int | None = None,
    frames_at: Sequence[float] | None = None,
) -> tuple[Prediction, float]:
    """Predict one scene (two or more images, or one video: ``n_frames`` keyframes, default 2, or the frames at
    ``frames_at`` seconds) and write its bundle to ``out`` atomically. Returns the prediction and the write time."""
    if check_scene_inputs(images, intrinsics, texts, n_frames, frames_at) == "video":
        pred = predictor.predict_video(images[0], list(texts), n_frames or 2, frames_at, intrinsics, orbit_views=orbit)
    else:
        pred = predictor.predict(list(images), intrinsics, texts=list(texts), orbit_views=orbit)
    t = time.perf_counter()
    extra = orbit_animation(pred, predictor.class_table) if orbit else {}
    pred.scene.views.extend(pred.orbit)
    inputs = [*images, *([intrinsics.file] if intrinsics is not None and intrinsics.file else [])]
    write_bundle(pred.scene, Path(out), overwrite=overwrite, extra_files=extra, inputs=inputs)
    return pred, time.perf_counter() - t


def completed_bundle(out: str | Path, inputs: Sequence[str | Path]) -> bool:
    """True when ``out`` already holds a complete bundle made from ``inputs`` (what ``--resume`` skips).

    A bundle is complete once its directory exists under its name (``write_bundle`` renames it into place only
    when every file is written). One made from other inputs is an error, not a skip; anything that is not a
    bundle is left to the usual output checks (never replaced).
    """
    meta = Path(out) / "scene.json"
    if not meta.is_file():
        return False
    try:
        doc = json.loads(meta.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        return False
    prov = doc.get("provenance") or {}
    video = prov.get("video")
    recorded = [video.get("path")] if isinstance(video, dict) else list(prov.get("inputs") or [])
    if [_same_path(p) for p in recorded] != [_same_path(p) for p in inputs]:
        raise ParameterError(
            "resume",
            f"holds a bundle of other inputs ({', '.join(map(str, recorded))}); {{resume}} "
            "skips only a scene already made from the same inputs",
            out,
        )
    return True


def _same_path(p) -> str:
    return str(Path(str(p)).resolve())
