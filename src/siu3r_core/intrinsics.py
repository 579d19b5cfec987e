"""Where the input views' intrinsics come from: flags, a field of view, a file, EXIF, or the reference default.

Everything here is in **original-image pixels** (before the model's resize + centre crop), pixel-centre
convention (top-left pixel centre at (0.5, 0.5)).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import BadInputError, ParameterError
from .infer_options import IntrinsicsSpec, _ref
from .io.images import DEFAULT_NORMALIZED_FOCAL, ImageInfo


def _per_view(values: Sequence[float] | None, n: int, name: str) -> list[float] | None:
    if values is None or len(values) == 0:
        return None
    if len(values) == 1:
        return [float(values[0])] * n
    if len(values) != n:
        raise ParameterError(name, f"{_ref(name)} was given {len(values)} times for {n} images (give 1 or {n})")
    return [float(v) for v in values]


# COLMAP camera models siu3r reads: parameter count, the indices of fx, fy, cx, cy, and the distortion
# parameters it cannot apply (SIU3R assumes pinhole images; distortion is reported, never silently dropped)
COLMAP_MODELS: dict[str, tuple[int, tuple[int, int, int, int], tuple[int, ...]]] = {
    "SIMPLE_PINHOLE": (3, (0, 0, 1, 2), ()),
    "PINHOLE": (4, (0, 1, 2, 3), ()),
    "SIMPLE_RADIAL": (4, (0, 0, 1, 2), (3,)),
    "RADIAL": (5, (0, 0, 1, 2), (3, 4)),
    "OPENCV": (8, (0, 1, 2, 3), (4, 5, 6, 7)),
    "FULL_OPENCV": (12, (0, 1, 2, 3), tuple(range(4, 12))),
}
# models whose projection is not a pinhole at all: a pinhole K from them would be wrong everywhere
COLMAP_FISHEYE = (
    "SIMPLE_RADIAL_FISHEYE",
    "RADIAL_FISHEYE",
    "OPENCV_FISHEYE",
    "THIN_PRISM_FISHEYE",
    "FOV",
    "RAD_TAN_THIN_PRISM_FISHEYE",
)
ASPECT_TOLERANCE = 0.01  # a camera of another size is rescaled when its aspect ratio matches within 1%


@dataclass
class FileCamera:
    """One camera of an intrinsics file: pixel K, the image size it is for (when the file says), notes to report."""

    K: np.ndarray
    size: tuple[int, int] | None = None
    label: str = ""
    warnings: list[str] = field(default_factory=list)


def _colmap_camera(path: Path, n: int, line: str) -> FileCamera:
    p = line.split()
    where = f"line {n}"
    if len(p) < 4:
        raise BadInputError(
            path, f"{where}: a COLMAP camera line is CAMERA_ID MODEL WIDTH HEIGHT PARAMS..., got {line.strip()!r}"
        )
    cam_id, model = p[0], p[1].upper()
    if model in COLMAP_FISHEYE:
        raise BadInputError(
            path,
            f"{where}: camera {cam_id} is a {model} (fisheye) camera; siu3r needs pinhole "
            "images: undistort them first (e.g. colmap image_undistorter)",
        )
    if model not in COLMAP_MODELS:
        raise BadInputError(
            path, f"{where}: unknown COLMAP camera model {p[1]!r} (siu3r reads {', '.join(COLMAP_MODELS)})"
        )
    count, (ifx, ify, icx, icy), dist = COLMAP_MODELS[model]
    try:
        width, height = int(p[2]), int(p[3])
        vals = [float(x) for x in p[4:]]
    except ValueError:
        raise BadInputError(
            path, f"{where}: WIDTH and HEIGHT must be integers and the parameters numbers, got {line.strip()!r}"
        ) from None
    if len(vals) != count:
        raise BadInputError(path, f"{where}: a {model} camera has {count} parameters, this line gives {len(vals)}")
    if width <= 0 or height <= 0:
        raise BadInputError(path, f"{where}: camera size {width}x{height} must be positive")
    cam = FileCamera(
        np.array([[vals[ifx], 0, vals[icx]], [0, vals[ify], vals[icy]], [0, 0, 1]], dtype=np.float64),
        (width, height),
        f"camera {cam_id} ({model})",
    )
    coeffs = [vals[i] for i in dist]
    if any(c != 0.0 for c in coeffs):
        cam.warnings.append(
            f"{path}: camera {cam_id} ({model}) has lens distortion ({', '.join(f'{c:g}' for c in coeffs)}) "
            "that siu3r does not model; it is ignored, so geometry is only approximate: undistort "
            "the photos first (e.g. colmap image_undistorter) for accurate results"
        )
    return cam


def _json_camera(path: Path, item: object, where: str) -> FileCamera:
    if not isinstance(item, dict):
        raise BadInputError(
            path, f"{where}: expected an object with fx, fy, cx, cy (or K_pixels), got {type(item).__name__}"
        )
    if isinstance(item.get("original"), dict):  # a bundle's cameras.json: the camera of the photo, not the crop
        item = item["original"]
    size = None
    if "width" in item and "height" in item:
        try:
            size = (int(item["width"]), int(item["height"]))
        except (TypeError, ValueError):
            raise BadInputError(path, f"{where}: width and height must be integers") from None
    if "K_pixels" in item:
        try:
            k = np.array(item["K_pixels"], dtype=np.float64)
        except (TypeError, ValueError):
            k = np.zeros(0)
        if k.shape != (3, 3):
            raise BadInputError(path, f"{where}: K_pixels must be a 3x3 matrix of numbers")
        return FileCamera(k, size, where)
    try:
        fx = float(item["fx"])
        fy = float(item.get("fy", fx))
        k = np.array([[fx, 0, float(item["cx"])], [0, fy, float(item["cy"])], [0, 0, 1]])
    except KeyError as exc:
        raise BadInputError(path, f"{where}: missing {exc.args[0]} (give fx, fy, cx, cy, or K_pixels)") from None
    except (TypeError, ValueError) as exc:
        raise BadInputError(path, f"{where}: fx, fy, cx, cy must be numbers ({exc})") from None
    return FileCamera(k, size, where)


def read_intrinsics_file(path: Path, n: int) -> list[FileCamera]:
    """cameras.json (ours), a JSON with fx/fy/cx/cy (one dict or a list), or COLMAP cameras.txt."""
    from .io.images import not_a_file_reason

    reason = not_a_file_reason(path)
    if reason is not None:
        raise BadInputError(
            path,
            "no such intrinsics file"
            if reason == "no such image file"
            else reason.replace("an image file", "an intrinsics file"),
        )
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise BadInputError(
            path, f"not a UTF-8 text file (byte {exc.start}); expected cameras.json or COLMAP cameras.txt"
        ) from None
    except OSError as exc:
        raise BadInputError(path, f"cannot be read ({exc.strerror or exc})") from None
    cams: list[FileCamera] = []
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise BadInputError(path, f"invalid JSON ({exc})") from None
        if isinstance(data, dict) and "views" in data:
            if not isinstance(data["views"], list):
                raise BadInputError(path, f'"views" must be a list of cameras, got {type(data["views"]).__name__}')
            cams = [_json_camera(path, v, f"views[{i}]") for i, v in enumerate(data["views"])]
        else:
            items = data if isinstance(data, list) else [data]
            cams = [
                _json_camera(path, it, f"camera {i}" if isinstance(data, list) else "camera")
                for i, it in enumerate(items)
            ]
    else:
        for num, line in enumerate(text.splitlines(), 1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            cams.append(_colmap_camera(path, num, line))
    if not cams:
        raise BadInputError(path, "no camera found")
    if len(cams) == 1:
        cams = cams * n
    if len(cams) != n:
        raise BadInputError(path, f"{len(cams)} cameras for {n} images")
    return cams


def _fit_to_image(path: Path, cam: FileCamera, w: int, h: int, notes: list[str]) -> np.ndarray:
    """The camera's K for a ``w`` x ``h`` image: as is for its own size; scaled for the same aspect ratio at
    another resolution (a resized photo); refused otherwise (a crop or another camera: no K would be right)."""
    if cam.size is None or cam.size == (w, h):
        return cam.K
    cw, ch = cam.size
    if abs((cw / ch) / (w / h) - 1.0) > ASPECT_TOLERANCE:
        raise BadInputError(
            path,
            f"{cam.label or 'camera'} is for {cw}x{ch} images but the photo is {w}x{h} "
            "(another aspect ratio: cropped, or another camera); give intrinsics for this size",
        )
    sx, sy = w / cw, h / ch
    k = cam.K.copy()
    k[0, :] *= sx
    k[1, :] *= sy
    notes.append(f"{path}: {cam.label or 'camera'} is for {cw}x{ch} images; scaled by {sx:.4g} to this {w}x{h} photo")
    return k


def resolve_intrinsics(
    spec: IntrinsicsSpec, image_infos: Sequence[ImageInfo], warnings: list[str] | None = None
) -> tuple[list[np.ndarray], list[str]]:
    """Pixel K per view for the original images, and a note per view saying where it came from. What the user
    should know (a camera rescaled to the photo's size, lens distortion that is ignored) is appended to
    ``warnings`` when given."""
    n = len(image_infos)
    sizes = [(int(i.width), int(i.height)) for i in image_infos]
    said: list[str] = []
    if spec.file is not None:
        cams = read_intrinsics_file(Path(spec.file), n)
        ks = [_fit_to_image(Path(spec.file), c, w, h, said) for c, (w, h) in zip(cams, sizes)]
        for cam in {id(c): c for c in cams}.values():  # a camera shared by every view: said once
            said += cam.warnings
        notes = [f"intrinsics from {spec.file}"] * n
    else:
        fx, fy = _per_view(spec.fx, n, "fx"), _per_view(spec.fy, n, "fy")
        cx, cy = _per_view(spec.cx, n, "cx"), _per_view(spec.cy, n, "cy")
        ks, notes = [], []
        for v, (w, h) in enumerate(sizes):
            if fx is not None or fy is not None:
                f_x = fx[v] if fx is not None else fy[v]
                f_y = fy[v] if fy is not None else f_x
                note = "intrinsics from --fx/--fy"
            elif spec.fov_deg is not None:
                if not 1.0 < spec.fov_deg < 179.0:
                    raise ParameterError(
                        "fov_deg", f"{{fov_deg}} must be between 1 and 179 degrees, got {spec.fov_deg}"
                    )
                f_x = f_y = 0.5 * w / math.tan(math.radians(spec.fov_deg) / 2)
                note = f"intrinsics from --fov {spec.fov_deg:g}"
            elif image_infos[v].focal_35mm:
                f_x = f_y = float(image_infos[v].focal_35mm) * max(w, h) / 36.0
                note = f"intrinsics from EXIF ({image_infos[v].focal_35mm:g} mm 35mm-equivalent)"
            else:
                f_x = f_y = DEFAULT_NORMALIZED_FOCAL * min(w, h)
                note = "intrinsics: default field of view (no --fx/--fov/EXIF given)"
            c_x = cx[v] if cx is not None else w / 2.0
            c_y = cy[v] if cy is not None else h / 2.0
            ks.append(np.array([[f_x, 0, c_x], [0, f_y, c_y], [0, 0, 1]], dtype=np.float64))
            notes.append(note)
    check_intrinsics(ks, image_infos, notes)
    if warnings is not None:
        warnings.extend(dict.fromkeys(said))
    return ks, notes


def check_intrinsics(
    ks: Sequence[np.ndarray], image_infos: Sequence[ImageInfo], sources: Sequence[str] | None = None
) -> None:
    """Refuse a K (pixel units of the image ``image_infos[v]`` describes: path, width, height) that no camera has:
    non-positive or non-finite focal, an absurd field of view or aspect, a principal point far off the image.
    ``sources`` (one note per view, as ``resolve_intrinsics`` gives) say in the message where K came from."""
    sizes = [(int(i.width), int(i.height)) for i in image_infos]
    for v, (k, (w, h)) in enumerate(zip(ks, sizes)):
        f_x, f_y, c_x, c_y = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
        src, params = "", ()
        if sources:
            src = f" ({sources[v]})"
            if sources[v].startswith("intrinsics: default"):  # say so: the user gave nothing that could be wrong
                src = (
                    f" (from the default field of view, fx = {DEFAULT_NORMALIZED_FOCAL:.3g} x the shorter side, "
                    "as no focal length was given: pass the real {fx} or {fov_deg})"
                )
                params = ("fx", "fov_deg")

        path = image_infos[v].path
        if not (np.isfinite(k).all() and f_x > 0 and f_y > 0):
            raise _refusal(path, f"focal length must be positive and finite (fx={f_x}, fy={f_y})", src, params)
        hfov = 2 * math.degrees(math.atan(w / (2 * f_x)))
        if not 5.0 <= hfov <= 170.0 or not 0.2 < f_x / f_y < 5.0:
            raise _refusal(
                path,
                f"absurd intrinsics: fx={f_x:g}, fy={f_y:g} give a {hfov:.1f} degree field of view for a {w}x{h} image",
                src,
                params,
            )
        if not (-0.5 * w <= c_x <= 1.5 * w and -0.5 * h <= c_y <= 1.5 * h):
            raise _refusal(path, f"principal point ({c_x:g}, {c_y:g}) is far outside the {w}x{h} image", src, params)


def _refusal(path: str, reason: str, source: str, params: tuple[str, ...]) -> BadInputError:
    """The error for a bad K: its reason plus where K came from (naming the parameters that would set it)."""
    return ParameterError(params, reason + source, path) if params else BadInputError(path, reason + source)


def as_intrinsics_list(K, n: int) -> list[np.ndarray]:
    """[3, 3] (shared) or [n, 3, 3] pixel intrinsics (array, tensor or nested lists) -> n float64 [3, 3]."""
    try:
        k = np.asarray(K.detach().cpu() if hasattr(K, "detach") else K, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise BadInputError(None, f"K: not a numeric array ({exc})") from None
    if k.shape == (3, 3):
        k = np.broadcast_to(k, (n, 3, 3))
    if k.shape != (n, 3, 3):
        raise BadInputError(
            None, f"K must be [3, 3] or [{n}, 3, 3] pixel intrinsics for {n} images (got shape {list(k.shape)})"
        )
    return [np.array(m) for m in k]
