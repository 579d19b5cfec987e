"""Reading videos: streamed frame decoding with OpenCV, rotation metadata applied, RGB out.

Frames are never held all at once: :func:`iter_frames` yields one frame at a time (decoding only the ones asked
for at full size; the rest are ``grab``-bed), so memory does not grow with the video's length. Every problem is a
:class:`BadInputError` naming the file: not a video OpenCV can open, no decodable frame, a stream that stops
well before the length its container declares (a truncated file).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np

from ..errors import BadInputError

VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm")
TRUNCATED_FRACTION = 0.9
"""A stream that decodes fewer than this share of the frames its container declares is called truncated."""
TRUNCATED_MIN_MISSING = 3  # containers round their frame count; a few missing frames are not truncation


def is_video_path(path: str | Path) -> bool:
    """True for the video file suffixes siu3r reads (case-insensitive)."""
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


@dataclass(frozen=True)
class VideoInfo:
    """What the container says: frame size after rotation, frames per second, declared frame count."""

    path: str
    width: int
    height: int
    fps: float
    declared_frames: int  # 0 when the container does not say
    rotation: int  # degrees the player rotates the stored frames by (metadata), already applied to our frames

    def to_json(self) -> dict:
        return {
            "path": self.path,
            "width": self.width,
            "height": self.height,
            "fps": round(self.fps, 6),
            "declared_frames": self.declared_frames,
            "rotation_deg": self.rotation,
        }


@dataclass(frozen=True)
class Frame:
    """One decoded frame: its index in the stream, its timestamp (s) and its pixels ([H, W, 3] uint8 RGB, or
    [h, w] uint8 grey when decoded for analysis)."""

    index: int
    time_s: float
    pixels: np.ndarray


def _check_file(path: Path) -> None:
    if path.is_dir():
        raise BadInputError(path, "is a directory, expected a video file")
    if not path.is_file():
        raise BadInputError(path, "no such video file")
    if path.stat().st_size == 0:
        raise BadInputError(path, "empty file (0 bytes), not a video")


def open_video(path: str | Path) -> tuple[cv2.VideoCapture, VideoInfo]:
    """Open ``path`` with OpenCV (FFmpeg backend when present), rotation metadata applied to every frame."""
    path = Path(path)
    _check_file(path)
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise BadInputError(path, "not a readable video (corrupt, truncated or an unsupported codec)")
    # players rotate phone videos by their metadata; so do we (OpenCV's FFmpeg backend applies it when asked)
    cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)
    rotation = int(round(cap.get(cv2.CAP_PROP_ORIENTATION_META) or 0)) % 360
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    if rotation in (90, 270) and _first_frame_shape(path) == (w, h):
        w, h = h, w  # this OpenCV reports the stored size, not the shown one
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    if not np.isfinite(fps) or fps <= 0 or fps > 1000:
        fps = 0.0  # unknown: timestamps then come from the stream's own clock
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    return cap, VideoInfo(str(path), w, h, fps, max(n, 0), rotation)


def _first_frame_shape(path: Path) -> tuple[int, int] | None:
    """(height, width) of the first frame as decoded with the rotation applied (None: none decodes)."""
    cap = cv2.VideoCapture(str(path))
    try:
        cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)
        ok, bgr = cap.read()
        return bgr.shape[:2] if ok and bgr is not None else None
    finally:
        cap.release()


def _timestamp(cap: cv2.VideoCapture, index: int, fps: float) -> float:
    if fps > 0:
        return index / fps
    return float(cap.get(cv2.CAP_PROP_POS_MSEC) or 0.0) / 1000.0


def iter_frames(
    path: str | Path, wanted=None, analysis_side: int | None = None, stop_after: int | None = None
) -> Iterator[Frame]:
    """Stream the frames of a video in order.

    Args:
        path: the video file.
        wanted: None = every frame; else a container of frame indices to decode (the others are only grabbed,
            which skips colour conversion and resizing).
        analysis_side: None = full-size RGB frames; else grey frames whose longer side is at most this.
        stop_after: stop once this frame index has been passed (the second pass of keyframe selection).
    Yields:
        ``Frame`` per wanted frame. Raises ``BadInputError`` when no frame decodes or the stream is truncated.
    """
    cap, info = open_video(path)
    n = 0
    try:
        while True:
            if stop_after is not None and n > stop_after:
                return
            if not cap.grab():
                break
            if wanted is None or n in wanted:
                ok, bgr = cap.retrieve()
                if not ok or bgr is None:
                    break
                if analysis_side is not None:
                    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
                    scale = analysis_side / max(grey.shape)
                    if scale < 1.0:
                        grey = cv2.resize(
                            grey,
                            (max(1, round(grey.shape[1] * scale)), max(1, round(grey.shape[0] * scale))),
                            interpolation=cv2.INTER_AREA,
                        )
                    yield Frame(n, _timestamp(cap, n, info.fps), grey)
                else:
                    yield Frame(n, _timestamp(cap, n, info.fps), np.ascontiguousarray(bgr[:, :, ::-1]))
            n += 1
    finally:
        cap.release()
    if n == 0:
        raise BadInputError(path, "no frame could be decoded (corrupt, truncated or an unsupported codec)")
    check_complete(info, n)


def check_complete(info: VideoInfo, decoded: int) -> None:
    """Raise when the stream ended well before the frame count its container declares (a truncated file)."""
    if (
        info.declared_frames
        and decoded < TRUNCATED_FRACTION * info.declared_frames
        and info.declared_frames - decoded >= TRUNCATED_MIN_MISSING
    ):
        raise BadInputError(
            info.path,
            f"truncated or corrupt video: decoding stopped at frame {decoded} of the "
            f"{info.declared_frames} its container declares",
        )


def read_frames(path: str | Path, indices: Sequence[int]) -> list[Frame]:
    """Full-size RGB frames at ``indices`` (decoded in one streaming pass that stops after the last one)."""
    want = set(int(i) for i in indices)
    got = {f.index: f for f in iter_frames(path, wanted=want, stop_after=max(want))}
    missing = sorted(want - set(got))
    if missing:
        raise BadInputError(path, f"frame {missing[0]} could not be decoded on the second pass (corrupt video?)")
    return [got[int(i)] for i in indices]
