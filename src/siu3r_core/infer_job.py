"""Run ``Predictor`` on one scene and write its bundle (shared by ``siu3r infer`` and batch runs)."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import BadInputError, ParameterError
from .intrinsics import IntrinsicsSpec, read_intrinsics_file, resolve_intrinsics
from .io.bundle import write_bundle
from .io.images import float_to_uint8, not_a_file_reason, probe_image
from .io.video import encode_animation
from .predictor import Prediction, Predictor
from .scene import overlay, semantic_colors


def check_image_path(path: Path) -> None:
    """Cheap checks on an input image before the model is loaded (decoding errors come later, also exit 2)."""
    path = Path(path)
    reason = not_a_file_reason(path)
    if reason is not None:
        raise BadInputError(path, reason)
    if path.stat().st_size == 0:
        raise BadInputError(path, "empty file (0 bytes), not an image")


def check_scene_inputs(images: Sequence[str | Path], intrinsics: IntrinsicsSpec | None = None,
                       texts: Sequence[str] = ()) -> None:
    """Everything about one scene's inputs that needs no model, checked before it loads: each image a non-empty
    regular file, the sentences non-empty, the intrinsics (file parsed, values plausible for each photo's size as
    its header gives it). Pixels are decoded later (a corrupt file is still exit 2, then)."""
    for p in images:
        check_image_path(Path(p))
    for t in texts:
        if not t.strip():
            raise ParameterError("text", f"{{text}} must be a non-empty sentence, got {t!r}")
    if len(images) < 2:
        return
    infos = [probe_image(p) for p in images]
    if all(i is not None for i in infos):
        resolve_intrinsics(intrinsics or IntrinsicsSpec(), infos)
    elif intrinsics is not None and intrinsics.file is not None:  # still parse the file
        read_intrinsics_file(Path(intrinsics.file), len(images))


def orbit_animation(pred: Prediction, class_table) -> dict[str, bytes]:
    """orbit.gif (always) and orbit.mp4 (when imageio-ffmpeg is installed) of the orbit: RGB | semantic overlay."""
    frames = []
    for vm in pred.orbit:
        sem = overlay(vm.rgb, semantic_colors(vm.semantic, class_table), mask=vm.semantic > 0)
        frames.append(np.concatenate([float_to_uint8(vm.rgb), sem], 1))
    if not frames:
        return {}
    return {f"orbit.{ext}": data for ext, data in encode_animation(np.stack(frames)).items()}


def run_scene(predictor: Predictor, images: Sequence[str | Path], out: str | Path, texts: Sequence[str] = (),
              intrinsics: IntrinsicsSpec | None = None, orbit: int = 0, overwrite: bool = False
              ) -> tuple[Prediction, float]:
    """Predict one scene and write its bundle to ``out`` atomically. Returns the prediction and the write time."""
    pred = predictor.predict(list(images), list(texts), intrinsics, orbit_views=orbit)
    t = time.perf_counter()
    extra = orbit_animation(pred, predictor.classes) if orbit else {}
    pred.scene.views.extend(pred.orbit)
    inputs = [*images, *([intrinsics.file] if intrinsics is not None and intrinsics.file else [])]
    write_bundle(pred.scene, Path(out), overwrite=overwrite, extra_files=extra, inputs=inputs)
    return pred, time.perf_counter() - t
