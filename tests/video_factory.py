"""Small real videos for tests: a synthetic room walk-through written as MP4 (OpenCV's mp4v), and bad videos."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def walkthrough(seed: int = 3, frames: int = 16, size: int = 128):
    """(rgb frames [T] of [size, size, 3] uint8, the RoomScene) of a synthetic room's camera path."""
    from siu3r_core.data.synthetic.generate import render_scene
    from siu3r_core.data.synthetic.room import generate_room

    scene = generate_room(seed, f"video{seed}", frames)
    return [r.rgb for r in render_scene(scene, size)], scene


def write_video(path: Path, frames, fps: float = 8.0, fourcc: str = "mp4v") -> Path:
    """Write RGB uint8 frames with OpenCV's VideoWriter; returns ``path``."""
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert vw.isOpened(), f"OpenCV cannot write {fourcc} here"
    for f in frames:
        vw.write(np.ascontiguousarray(f[:, :, ::-1]))
    vw.release()
    return path


def static_frames(frame: np.ndarray, n: int = 12, seed: int = 0):
    """A camera on a tripod: the same view with sensor noise."""
    rng = np.random.default_rng(seed)
    return [
        np.clip(frame.astype(np.int16) + rng.integers(-2, 3, frame.shape), 0, 255).astype(np.uint8) for _ in range(n)
    ]


def blurred(frames, sigma: float = 6.0):
    return [cv2.GaussianBlur(f, (0, 0), sigma) for f in frames]
