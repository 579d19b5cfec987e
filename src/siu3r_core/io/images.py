"""Every image codec of siu3r: PNG, JPEG, 16-bit depth PNG, RGB-packed id (panoptic) PNG.

Channel order: images are RGB (or RGBA) in memory everywhere in siu3r; OpenCV's BGR never leaves this module.
Decoders raise :class:`BadInputError` naming the file (plus an optional ``context``, e.g. the sample) on a
missing, empty or undecodable file. Writers go through :mod:`siu3r_core.io.atomic` (temp, then rename).

Formats:

- colour: ``read_image_raw`` keeps the file's depth and channels (uint8/uint16, grey, RGB, RGBA);
  ``read_rgb8`` / ``decode_rgb8`` always give uint8 RGB ``[H, W, 3]`` (grey expanded, alpha dropped, 16-bit
  reduced, EXIF orientation applied: OpenCV's ``IMREAD_COLOR``); ``encode_png`` / ``encode_jpeg`` write them;
- depth: uint16 PNG of millimetres, ``DEPTH_SCALE`` units per metre, 0 = invalid (``depth_to_uint16_mm``,
  ``read_depth_png``);
- ids: ``id = R + 256 G + 65536 B`` (``ids_to_rgb`` / ``rgb_to_ids``); panoptic ids are
  ``PANOPTIC_ID_DIVISOR * semantic + instance`` (``encode_panoptic`` / ``decode_panoptic`` / ``split_panoptic``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..classes import PANOPTIC_ID_DIVISOR
from ..errors import BadInputError
from ..framing import fit_image
from .atomic import write_bytes_atomic

DEPTH_SCALE = 1000.0
"""Depth PNG units per metre (millimetres), for bundles, the processed dataset and the authors' prediction layout."""
UINT16_MAX = 65535


# ----------------------------------------------------------------------------------------------------- encoders
def _swap_red_blue(img: np.ndarray) -> np.ndarray:
    """RGB[A] <-> BGR[A] (OpenCV's order); grey images pass through."""
    if img.ndim == 3 and img.shape[2] == 3:
        return img[:, :, ::-1]
    if img.ndim == 3 and img.shape[2] == 4:
        return img[:, :, [2, 1, 0, 3]]
    return img


def encode_png(image: np.ndarray) -> bytes:
    """Encode [H,W] (uint8/uint16) or [H,W,3|4] (RGB[A], uint8/uint16) as PNG bytes."""
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG needs uint8 or uint16, got {img.dtype}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(_swap_red_blue(img)))
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def encode_jpeg(rgb: np.ndarray, quality: int = 95) -> bytes:
    """Encode [H, W, 3] uint8 RGB as JPEG bytes (``quality`` 0..100)."""
    img = np.asarray(rgb)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"JPEG needs [H, W, 3] uint8 RGB, got {img.dtype} {img.shape}")
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(_swap_red_blue(img)), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def write_png(path: str | Path, image: np.ndarray) -> None:
    write_bytes_atomic(path, encode_png(image))


# ----------------------------------------------------------------------------------------------------- decoders
def _suffix(context: str) -> str:
    return f" ({context})" if context else ""


def not_a_file_reason(path: str | Path) -> str | None:
    """Why ``path`` is not a regular file to read an image from (a directory, a device, a broken link or a link
    loop, nothing at all), or None when it is one."""
    import errno
    import os
    import stat

    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "is a symbolic link loop, not an image file"
        if os.path.islink(path):
            return f"is a broken symbolic link (to {os.readlink(path)}), not an image file"
        return "no such image file" if exc.errno == errno.ENOENT else f"cannot be read ({exc.strerror})"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "is a directory, expected an image file"
    kind = (
        "a character device"
        if stat.S_ISCHR(mode)
        else "a block device"
        if stat.S_ISBLK(mode)
        else "a named pipe"
        if stat.S_ISFIFO(mode)
        else "a socket"
        if stat.S_ISSOCK(mode)
        else "not a regular file"
    )
    return f"is {kind}, not an image file"


def _file_bytes(path: str | Path, context: str = "") -> np.ndarray:
    path = Path(path)
    reason = not_a_file_reason(path)
    if reason is not None:
        raise BadInputError(path, reason + _suffix(context))
    data = np.fromfile(str(path), dtype=np.uint8)
    if data.size == 0:  # cv2.imdecode asserts on an empty buffer
        raise BadInputError(path, "empty file (0 bytes), not an image" + _suffix(context))
    return data


def _decode(data: bytes | np.ndarray, flags: int, where, context: str) -> np.ndarray:
    buf = np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) else data
    img = cv2.imdecode(buf, flags) if buf.size else None
    if img is None:
        raise BadInputError(where, "not a readable image (corrupt or unsupported format)" + _suffix(context))
    return np.ascontiguousarray(_swap_red_blue(img))


def decode_image(data: bytes | np.ndarray, where: str | Path | None = None, context: str = "") -> np.ndarray:
    """Encoded image bytes -> pixels unchanged (bit depth and channel count kept; colour as RGB/RGBA)."""
    return _decode(data, cv2.IMREAD_UNCHANGED, where, context)


def decode_rgb8(data: bytes | np.ndarray, where: str | Path | None = None, context: str = "") -> np.ndarray:
    """Encoded image bytes -> [H, W, 3] uint8 RGB (grey expanded, alpha dropped, 16-bit reduced, EXIF applied)."""
    return _decode(data, cv2.IMREAD_COLOR, where, context)


def read_image_raw(path: str | Path, context: str = "") -> np.ndarray:
    """Decode any OpenCV-readable image file unchanged (depth kept; colour returned as RGB/RGBA)."""
    return decode_image(_file_bytes(path, context), path, context)


def read_rgb8(path: str | Path, context: str = "") -> np.ndarray:
    """Any colour or grey image file -> [H, W, 3] uint8 RGB (see :func:`decode_rgb8`)."""
    return decode_rgb8(_file_bytes(path, context), path, context)


def read_depth_png(path: str | Path, context: str = "", uint16_only: bool = True) -> np.ndarray:
    """Single-channel depth PNG -> [H, W] integer depth units (``/ DEPTH_SCALE`` = metres; 0 = invalid).

    ``uint16_only``: refuse 8-bit files (the processed dataset); the authors' evaluator accepts either.
    """
    img = read_image_raw(path, context)
    if img.ndim != 2 or (uint16_only and img.dtype != np.uint16):
        want = "single-channel uint16" if uint16_only else "single-channel"
        raise BadInputError(path, f"depth must be a {want} PNG, got {img.dtype} {img.shape}" + _suffix(context))
    return img


# ------------------------------------------------------------------------------------------ pixel conversions
def float_to_uint8(rgb: np.ndarray) -> np.ndarray:
    """[0, 1] float image -> uint8, rounded (the authors' layout truncates instead: see prediction_dirs)."""
    return np.clip(np.round(np.asarray(rgb, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


def depth_to_uint16_mm(depth_m: np.ndarray, saturate: bool = True) -> np.ndarray:
    """Metres -> rounded uint16 millimetres; 0 = invalid (non-finite or <= 0).

    ``saturate``: depth beyond 65.535 m becomes 65535 (bundles); False makes it 0 = invalid (the processed
    dataset, where a clipped value would be a wrong measurement).
    """
    d = np.asarray(depth_m, dtype=np.float64)
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    mm = np.round(d * DEPTH_SCALE)
    if saturate:
        mm = np.minimum(mm, UINT16_MAX)
    else:
        mm[mm > UINT16_MAX] = 0
    return mm.astype(np.uint16)


def ids_to_rgb(ids: np.ndarray) -> np.ndarray:
    """[H, W] non-negative int ids -> [H, W, 3] uint8 RGB with id = R + 256 G + 65536 B (modulo 2**24)."""
    ids = np.asarray(ids, dtype=np.int64)
    return np.stack([ids % 256, (ids // 256) % 256, (ids // 65536) % 256], -1).astype(np.uint8)


def rgb_to_ids(rgb: np.ndarray) -> np.ndarray:
    """[H, W, 3] RGB -> [H, W] int64 ids = R + 256 G + 65536 B."""
    rgb = np.asarray(rgb, dtype=np.int64)
    return rgb[..., 0] + 256 * rgb[..., 1] + 65536 * rgb[..., 2]


def split_panoptic(ids):
    """Panoptic ids -> (semantic, instance) = (ids // PANOPTIC_ID_DIVISOR, ids % PANOPTIC_ID_DIVISOR).

    Works on numpy arrays and torch tensors alike (same type out).
    """
    return ids // PANOPTIC_ID_DIVISOR, ids % PANOPTIC_ID_DIVISOR


def encode_panoptic(semantic: np.ndarray, instance: np.ndarray) -> np.ndarray:
    """id = PANOPTIC_ID_DIVISOR * semantic + instance as an RGB uint8 image (see :func:`ids_to_rgb`)."""
    instance = np.asarray(instance, dtype=np.int64)
    if instance.size and (instance.max() >= PANOPTIC_ID_DIVISOR or instance.min() < 0):
        raise ValueError(f"instance ids must lie in 0..{PANOPTIC_ID_DIVISOR - 1} for the panoptic encoding")
    return ids_to_rgb(np.asarray(semantic, dtype=np.int64) * PANOPTIC_ID_DIVISOR + instance)


def decode_panoptic(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RGB panoptic image -> (semantic [H,W] int64, instance [H,W] int64)."""
    return split_panoptic(rgb_to_ids(rgb))


# ---------------------------------------------------------------------------------------------------- model inputs
DEFAULT_NORMALIZED_FOCAL = 318.0 / 256.0
"""The authors' demo default: fx = fy = 318 px for the 256x256 crop, i.e. a horizontal field of view of ~43.8 deg."""


@dataclass
class ImageInfo:
    """What is known of one input image before the model sees it (``load_rgb``, ``probe_image``; the predictor
    makes one for in-memory arrays and video frames): the size after the EXIF orientation, and EXIF focal data."""

    path: str  # the file, or a label for an array ("image 0") or a video frame
    width: int = 0
    height: int = 0
    dtype: str | None = None  # the decoded pixel type (uint8, uint16, float32; "array"); None from a header probe
    exif_orientation: int | None = None
    focal_35mm: float | None = None  # EXIF 35mm-equivalent focal length
    focal_mm: float | None = None  # EXIF focal length
    warning: str | None = None  # what the user should hear (an animated file: only its first frame is used)


def _bomb_message(pillow_message: str, max_pixels: int | None) -> str:
    """One line for an image whose header claims more pixels than Pillow will decode (its wording varies)."""
    m = re.search(r"(\d[\d,_]*) pixels", pillow_message)
    claimed = f"{int(re.sub(r'[,_]', '', m.group(1))):,} pixels" if m else "more pixels than allowed"
    limit = f" (the limit is {2 * max_pixels:,})" if max_pixels else ""
    return f"the image claims {claimed}{limit}: refused as a possible decompression bomb"


def load_rgb(path: str | Path) -> tuple[np.ndarray, ImageInfo]:
    """Read an image for the model: EXIF orientation applied, any bit depth / channel count -> float32 RGB [H,W,3].

    Returns the image in [0, 1] and its ``ImageInfo`` (original size, pixel type, EXIF focal data when present).
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    reason = not_a_file_reason(path)
    if reason is not None:
        raise BadInputError(path, reason)
    info = ImageInfo(str(path))
    orientation = 1  # EXIF is read with Pillow; pixels are decoded by OpenCV (16-bit and more formats)
    try:
        with Image.open(path) as pil:
            exif = pil.getexif()
            orientation = int(exif.get(0x0112, 1)) if exif else 1
            info.focal_35mm, info.focal_mm = _exif_focal(exif)
            frames = int(getattr(pil, "n_frames", 1) or 1)
            if frames > 1:  # OpenCV decodes the first frame / page only: say so
                info.warning = f"{pil.format or 'this'} file holds {frames} frames; only frame 0 (the first) is used"
    except Image.DecompressionBombError as exc:
        raise BadInputError(path, _bomb_message(str(exc), Image.MAX_IMAGE_PIXELS)) from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        pass
    img = read_image_raw(path)
    info.dtype = str(img.dtype)
    if img.dtype == np.uint16:
        arr = img.astype(np.float32) / 65535.0
    elif img.dtype == np.uint8:
        arr = img.astype(np.float32) / 255.0
    elif img.dtype.kind == "f":
        arr = check_float_pixels(img.astype(np.float32), path)
    else:
        raise BadInputError(path, f"unsupported pixel type {img.dtype}")
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    elif arr.shape[2] == 4:  # composite RGBA on white, like most viewers show it
        a = arr[:, :, 3:4]
        arr = arr[:, :, :3] * a + (1.0 - a)
    elif arr.shape[2] == 2:  # gray + alpha
        a = arr[:, :, 1:2]
        arr = np.repeat(arr[:, :, :1] * a + (1.0 - a), 3, axis=2)
    elif arr.shape[2] != 3:
        raise BadInputError(path, f"unsupported channel count {arr.shape[2]}")
    arr = _apply_orientation(arr, orientation)
    info.exif_orientation = orientation
    info.height, info.width = arr.shape[:2]
    if min(arr.shape[:2]) < 16:
        raise BadInputError(path, f"image too small ({arr.shape[1]}x{arr.shape[0]})")
    return np.ascontiguousarray(arr), info


def probe_image(path: str | Path) -> ImageInfo | None:
    """The header facts ``load_rgb`` reports (path, width and height after the EXIF orientation, EXIF focal), read
    without decoding the pixels; None when Pillow does not know the format (OpenCV may still decode it)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as pil:
            w, h = pil.size
            exif = pil.getexif()
            orientation = int(exif.get(0x0112, 1)) if exif else 1
            info = ImageInfo(str(path), 0, 0, None, orientation, *_exif_focal(exif))
    except Image.DecompressionBombError as exc:
        raise BadInputError(path, _bomb_message(str(exc), Image.MAX_IMAGE_PIXELS)) from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        return None
    if orientation in (5, 6, 7, 8):  # a quarter turn swaps the sides
        w, h = h, w
    info.width, info.height = w, h
    return info


def check_float_pixels(arr: np.ndarray, where: str | Path | None) -> np.ndarray:
    """A float image must be finite colours in [0, 1]: NaN/Inf pixels or values outside it (an HDR or linear
    image) are refused with the reason, never clipped silently."""
    finite = np.isfinite(arr)
    if not finite.all():
        bad = int((~finite).any(axis=-1).sum()) if arr.ndim == 3 else int((~finite).sum())
        raise BadInputError(
            where, f"{bad} of {arr.shape[0] * arr.shape[1]} pixels are NaN or infinite; colours must be finite"
        )
    lo, hi = float(arr.min()), float(arr.max())
    if lo < -FLOAT_TOLERANCE or hi > 1.0 + FLOAT_TOLERANCE:
        raise BadInputError(
            where,
            f"float pixels range {lo:g}..{hi:g}, outside 0..1 (an HDR or linear image?); "
            "tone-map it to 0..1 or save it as 8/16-bit first",
        )
    return np.clip(arr, 0.0, 1.0)  # only rounding noise is clipped


FLOAT_TOLERANCE = 1e-3  # float pixels this far outside 0..1 are rounding noise, not an HDR image


def as_image_list(images) -> list[np.ndarray]:
    """In-memory images -> a list of float32 [H, W, 3] RGB in [0, 1] (what ``load_rgb`` gives for a file).

    Accepts a [V, H, W, 3] or [V, H, W] array / tensor, or a sequence of [H, W, 3] / [H, W] ones (sizes may
    differ); uint8 (/255), uint16 (/65535), bool, or float already in [0, 1].
    """
    if hasattr(images, "detach") or isinstance(images, np.ndarray):
        nd, shape = len(images.shape), tuple(images.shape)
        # [V, H, W, 3] or a [V, H, W] grey stack; a lone [H, W, 3] is one image (refused later: V >= 2)
        items = list(images) if nd == 4 or (nd == 3 and shape[2] != 3) else [images]
    else:
        items = list(images)
    out = []
    for i, a in enumerate(items):
        a = np.asarray(a.detach().cpu() if hasattr(a, "detach") else a)
        if a.ndim == 2:
            a = np.repeat(a[:, :, None], 3, axis=2)
        if a.ndim != 3 or a.shape[2] != 3:
            raise BadInputError(
                None, f"images[{i}]: expected [H, W, 3] RGB (or [H, W] grey), got shape {list(a.shape)}"
            )
        if a.dtype == np.uint8:
            f = a.astype(np.float32) / 255.0
        elif a.dtype == np.uint16:
            f = a.astype(np.float32) / 65535.0
        elif a.dtype == np.bool_:
            f = a.astype(np.float32)
        elif a.dtype.kind == "f":
            f = a.astype(np.float32)
            if not np.isfinite(f).all() or f.min() < 0.0 or f.max() > 1.0:
                raise BadInputError(
                    None,
                    f"images[{i}]: float images must be finite and in [0, 1] (got {np.nanmin(f):g}..{np.nanmax(f):g})",
                )
        else:
            raise BadInputError(None, f"images[{i}]: unsupported pixel type {a.dtype} (uint8, uint16 or float)")
        if min(f.shape[:2]) < 16:
            raise BadInputError(None, f"images[{i}]: image too small ({f.shape[1]}x{f.shape[0]})")
        out.append(np.ascontiguousarray(f))
    return out


def _apply_orientation(arr: np.ndarray, orientation: int) -> np.ndarray:
    ops = {
        2: lambda a: a[:, ::-1],
        3: lambda a: a[::-1, ::-1],
        4: lambda a: a[::-1],
        5: lambda a: np.transpose(a, (1, 0, 2)),
        6: lambda a: np.rot90(a, -1),
        7: lambda a: np.transpose(a, (1, 0, 2))[::-1, ::-1],
        8: lambda a: np.rot90(a, 1),
    }
    return ops[orientation](arr) if orientation in ops else arr


def _exif_focal(exif) -> tuple[float | None, float | None]:
    """(35mm-equivalent focal, focal) in mm from EXIF, each None when absent."""
    f35_mm = f_mm = None
    if not exif:
        return f35_mm, f_mm
    try:
        sub = exif.get_ifd(0x8769)  # Exif IFD holds the focal-length tags
    except Exception:  # noqa: BLE001 - malformed EXIF is simply ignored
        sub = {}
    f35 = sub.get(0xA405) or exif.get(0xA405)
    f = sub.get(0x920A) or exif.get(0x920A)
    if f35:
        f35_mm = float(f35)
    if f:
        try:
            f_mm = float(f)
        except (TypeError, ValueError):
            pass
    return f35_mm, f_mm


def resize_center_crop(image: np.ndarray, K: np.ndarray, size: int | tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Resize so the image covers ``size`` (shorter side first), centre-crop, and carry pixel K through exactly.

    Args:
        image: [H, W, 3] float32.
        K: [3, 3] pixel intrinsics of ``image`` (pixel-centre convention: top-left pixel centre at (0.5, 0.5)).
        size: output side (square) or (width, height).
    Returns:
        ([h, w, 3] image, [3, 3] pixel K of the output).
    """
    out, frame = fit_image(image, K, size, "center")
    return out, frame.K_model


def colorize_depth(depth_m: np.ndarray, value_range: tuple[float, float] | None = None) -> np.ndarray:
    """[H, W] depth (0 = none) -> [H, W, 3] uint8 RGB for viewing: turbo colours, near = red, far = blue.

    The colour range is ``value_range`` or the view's 2nd-98th percentile of valid depth, so a few stray values
    do not wash the image out; pixels without depth are black. The metric values stay in ``_depth.png`` /
    ``_depth.npy``.
    """
    d = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    out = np.zeros(d.shape + (3,), np.uint8)
    if not valid.any():
        return out
    d = np.where(valid, d, 0.0).astype(np.float32)
    lo, hi = value_range if value_range is not None else depth_vis_range(d)
    scale = 255.0 / max(float(hi) - float(lo), 1e-9)
    gray = np.clip(255.0 - (d - np.float32(lo)) * np.float32(scale), 0, 255).astype(np.uint8)
    bgr = cv2.applyColorMap(gray, cv2.COLORMAP_TURBO)
    return np.where(valid[..., None], bgr[..., ::-1], out)


def depth_vis_range(depth_m: np.ndarray) -> tuple[float, float]:
    """(2nd, 98th) percentile of the valid depth values (0, 1 if none)."""
    d = np.asarray(depth_m, dtype=np.float32)
    v = d[np.isfinite(d) & (d > 0)]
    if not len(v):
        return 0.0, 1.0
    lo, hi = np.percentile(v, [2, 98])
    return float(lo), float(hi)
