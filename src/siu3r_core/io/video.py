"""Animations: a stack of frames -> GIF (always) and MP4 (when the optional imageio-ffmpeg is installed)."""

from __future__ import annotations

import numpy as np

GIF_FRAME_MS = 80  # 12.5 frames per second
MP4_FPS = 12


def encode_animation(frames: np.ndarray) -> dict[str, bytes]:
    """Encode ``frames`` [T, H, W, 3] uint8 as {"gif": bytes} plus "mp4" when an MP4 encoder is available.

    The GIF loops forever; T == 0 gives {}.
    """
    import imageio.v3 as iio

    frames = np.asarray(frames)
    if len(frames) == 0:
        return {}
    files = {"gif": iio.imwrite("<bytes>", frames, extension=".gif", duration=GIF_FRAME_MS, loop=0)}
    try:
        import imageio_ffmpeg  # noqa: F401

        files["mp4"] = iio.imwrite("<bytes>", frames, extension=".mp4", fps=MP4_FPS)
    except Exception:  # noqa: BLE001 - MP4 is optional (no ffmpeg, or one that cannot encode)
        pass
    return files
