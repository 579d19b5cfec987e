"""The processed ScanNet layout (the authors' loader format), read and written.

Per split and scene (``<root>/<split>/<scene>/``):

- ``color/<id>.jpg``      RGB JPEG (256x256 for the paper's data; any size here);
- ``depth/<id>.png``      uint16, ``DEPTH_SCALE`` (1000) units per metre, 0 = invalid; the frame list is taken
                          from this folder;
- ``extrinsic/<id>.txt``  4x4 camera-to-world, OpenCV axes;
- ``intrinsic.txt``       3x3 or 4x4 K in pixel units of the stored images;
- ``panoptic/<id>.png``   RGB with id = R + 256 G + 65536 B, id = ``PANOPTIC_ID_DIVISOR`` (1000) * semantic
                          + instance;
- ``iou.pt``              float32 [N, N] overlap, indexed by frame id (our frame ids are 0..N-1);
- optional ``scene.json`` (synthetic scene description) and ``frames.json`` (frame id -> raw frame index).

Top level: ``val_pair.json``, ``{train,val}_refer_seg_data.json``, ``val_refer_pair.json``.
:class:`SceneDir` is the one reader of this layout (the dataset, evaluation's ground truth, the IoU pairs all use
it); pixels are decoded and encoded by :mod:`siu3r_core.io.images`, every write goes through
:mod:`siu3r_core.io.atomic`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import BadInputError
from ..io.atomic import atomic_path, write_bytes_atomic, write_text_atomic
from ..io.images import (
    DEPTH_SCALE,
    decode_panoptic,
    depth_to_uint16_mm,
    encode_jpeg,
    encode_panoptic,
    encode_png,
    read_depth_png,
    read_image_raw,
    read_rgb8,
)

COLOR_DIR, DEPTH_DIR, EXTR_DIR, PANO_DIR = "color", "depth", "extrinsic", "panoptic"
INTRINSIC_FILE, IOU_FILE, SCENE_FILE, FRAMES_FILE, DONE_FILE = (
    "intrinsic.txt",
    "iou.pt",
    "scene.json",
    "frames.json",
    ".complete",
)
VAL_PAIR_FILE = "val_pair.json"
VAL_REFER_PAIR_FILE = "val_refer_pair.json"


def refer_seg_file(split: str) -> str:
    return f"{split}_refer_seg_data.json"


# ----------------------------------------------------------------------------- per-file readers and writers
# Pixels go through siu3r_core.io.images (the one owner of the codecs); these add the layout's rules.
def read_color(path: str | Path) -> np.ndarray:
    """RGB uint8 [H,W,3]."""
    return read_rgb8(path)


def read_depth(path: str | Path) -> np.ndarray:
    """Depth PNG -> float32 metres [H,W] (0 = invalid)."""
    return read_depth_png(path).astype(np.float32) / DEPTH_SCALE


def read_panoptic(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Panoptic PNG -> (semantic [H,W], instance [H,W]) int64."""
    img = read_image_raw(path)
    if img.ndim != 3 or img.shape[2] < 3 or img.dtype != np.uint8:
        raise BadInputError(path, f"panoptic must be an 8-bit RGB PNG, got {img.dtype} {img.shape}")
    return decode_panoptic(img[..., :3])


def read_matrix(path: str | Path) -> np.ndarray:
    """Whitespace-separated matrix text file -> float64 array."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(path, "file not found")
    try:
        m = np.loadtxt(str(path), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise BadInputError(path, f"not a numeric matrix ({exc})") from exc
    return m


def write_color(path: str | Path, rgb: np.ndarray, quality: int = 95) -> None:
    write_bytes_atomic(path, encode_jpeg(rgb, quality))


def depth_to_png_units(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres (rounded; out of range or non-finite -> 0 = invalid)."""
    return depth_to_uint16_mm(depth_m, saturate=False)


def write_depth(path: str | Path, depth_m: np.ndarray) -> None:
    write_bytes_atomic(path, encode_png(depth_to_png_units(depth_m)))


def write_panoptic(path: str | Path, semantic: np.ndarray, instance: np.ndarray) -> None:
    write_bytes_atomic(path, encode_png(encode_panoptic(semantic, instance)))


def write_matrix(path: str | Path, m: np.ndarray) -> None:
    write_text_atomic(path, "\n".join(" ".join(f"{v:.9g}" for v in row) for row in np.asarray(m)) + "\n")


def write_json(path: str | Path, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=1) + "\n")


def read_json(path: str | Path) -> Any:
    path = Path(path)
    if not path.is_file():
        raise BadInputError(path, "file not found")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BadInputError(path, f"invalid JSON ({exc})") from exc


def read_val_pairs(path: str | Path) -> list[dict]:
    """``val_pair.json``: a list of {scan, context_ids, target_ids} (target_ids may be absent: [])."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, list):
            raise BadInputError(path, f"pairs file must be a JSON list of pairs (got a JSON {type(data).__name__})")
        return [
            {
                "scan": str(e["scan"]),
                "context_ids": [int(i) for i in e["context_ids"]],
                "target_ids": [int(i) for i in e.get("target_ids", [])],
            }
            for e in data
        ]
    except FileNotFoundError:
        raise BadInputError(path, "pairs file does not exist") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise BadInputError(path, f"malformed pairs file ({exc})") from None


def read_text_referrals(data: str | Path, split: str, limit: int | None = None) -> list[dict]:
    """The split's referral pairs (``<split>_refer_pair.json``) with their sentences (``<split>_refer_seg_data.json``):
    a list of {scene, context_ids, object, text}; [] when the dataset has no referral files. A pair's sentence is
    its object's first one, or the pair's own ``"text"`` where it has one (a sentence that depends on the pair's
    context views, e.g. "the chair on the left"); pairs without either are skipped; ``limit`` caps the pairs read."""
    data = Path(data)
    pairs_p, seg_p = data / f"{split}_refer_pair.json", data / refer_seg_file(split)
    if not pairs_p.is_file() or not seg_p.is_file():
        return []
    try:
        pairs = json.loads(pairs_p.read_text())
        objects = json.loads(seg_p.read_text())
        out = []
        for p in pairs[: limit if limit else None]:
            scene = p["scene_name"]
            obj = str(p["context_objects"][0] if isinstance(p["context_objects"], list) else p["context_objects"])
            own = p.get("text")
            if own is not None and not (isinstance(own, str) and own.strip()):
                raise TypeError(f"a pair's text must be a non-empty string (got {own!r})")
            info = objects.get(scene, {}).get("objects", {}).get(obj)
            if own is None and (not info or not info.get("text")):
                continue
            out.append(
                {
                    "scene": scene,
                    "context_ids": [int(x) for x in p["context_views_id"]],
                    "object": int(obj),
                    "text": own.strip() if own is not None else info["text"][0],
                }
            )
    except (ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
        raise BadInputError(pairs_p, f"malformed referral files ({type(exc).__name__}: {exc})") from None
    return out


def save_iou(path: str | Path, iou: np.ndarray | torch.Tensor) -> None:
    with atomic_path(path) as tmp:
        torch.save(torch.as_tensor(np.asarray(iou, dtype=np.float32)), tmp)


def load_iou(path: str | Path) -> torch.Tensor:
    path = Path(path)
    if not path.is_file():
        raise BadInputError(path, "file not found")
    try:
        t = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a corrupt file to the user
        raise BadInputError(path, f"cannot load IoU matrix ({exc})") from exc
    if not isinstance(t, torch.Tensor) or t.dim() != 2 or t.shape[0] != t.shape[1]:
        raise BadInputError(path, "IoU file must hold a square 2-D tensor")
    return t.float()


# ----------------------------------------------------------------------------- scene access
class SceneDir:
    """One processed scene folder (``<root>/<split>/<scene>``)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.name = self.path.name

    def color_path(self, fid: int) -> Path:
        return self.path / COLOR_DIR / f"{fid}.jpg"

    def depth_path(self, fid: int) -> Path:
        return self.path / DEPTH_DIR / f"{fid}.png"

    def extrinsic_path(self, fid: int) -> Path:
        return self.path / EXTR_DIR / f"{fid}.txt"

    def panoptic_path(self, fid: int) -> Path:
        return self.path / PANO_DIR / f"{fid}.png"

    def frame_ids(self) -> list[int]:
        """Sorted frame ids, taken from ``depth/`` as the authors' loader does."""
        d = self.path / DEPTH_DIR
        if not d.is_dir():
            raise BadInputError(d, "missing depth folder (not a processed scene)")
        ids = []
        for p in d.iterdir():
            if p.suffix == ".png" and p.stem.isdigit():
                ids.append(int(p.stem))
        return sorted(ids)

    def intrinsics(self) -> np.ndarray:
        """[3,3] pixel-unit K (from a 3x3 or ScanNet-style 4x4 file)."""
        p = self.path / INTRINSIC_FILE
        m = read_matrix(p)
        if m.shape not in ((3, 3), (4, 4)):
            raise BadInputError(p, f"intrinsics must be 3x3 or 4x4, got {m.shape}")
        k = np.eye(3)
        k[0, 0], k[0, 2], k[1, 1], k[1, 2] = m[0, 0], m[0, 2], m[1, 1], m[1, 2]
        return k

    def extrinsic(self, fid: int) -> np.ndarray:
        p = self.extrinsic_path(fid)
        m = read_matrix(p)
        if m.shape != (4, 4):
            raise BadInputError(p, f"extrinsic must be 4x4, got {m.shape}")
        if not np.isfinite(m).all():
            raise BadInputError(p, "extrinsic has non-finite entries")
        return m

    def color(self, fid: int) -> np.ndarray:
        return read_color(self.color_path(fid))

    def depth(self, fid: int) -> np.ndarray:
        return read_depth(self.depth_path(fid))

    def panoptic(self, fid: int) -> tuple[np.ndarray, np.ndarray]:
        return read_panoptic(self.panoptic_path(fid))

    def iou(self) -> torch.Tensor:
        return load_iou(self.path / IOU_FILE)

    def is_complete(self) -> bool:
        """True when a writer of ours finished this scene (resumability marker), or for foreign data with iou.pt."""
        return (self.path / DONE_FILE).is_file()

    def mark_complete(self, summary: dict) -> None:
        write_json(self.path / DONE_FILE, summary)


class FrameWriter:
    """Writes one scene's frames in the processed layout."""

    def __init__(self, path: str | Path):
        self.scene = SceneDir(path)
        for sub in (COLOR_DIR, DEPTH_DIR, EXTR_DIR, PANO_DIR):
            (self.scene.path / sub).mkdir(parents=True, exist_ok=True)

    def write_intrinsics(self, k: np.ndarray) -> None:
        write_matrix(self.scene.path / INTRINSIC_FILE, np.asarray(k, dtype=np.float64)[:3, :3])

    def write_frame(
        self,
        fid: int,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        c2w: np.ndarray,
        semantic: np.ndarray,
        instance: np.ndarray,
    ) -> None:
        """rgb [H,W,3] uint8, depth [H,W] metres, c2w [4,4], semantic/instance [H,W] ints."""
        write_color(self.scene.color_path(fid), rgb)
        write_panoptic(self.scene.panoptic_path(fid), semantic, instance)
        write_matrix(self.scene.extrinsic_path(fid), c2w)
        # depth last: the frame list comes from depth/, so a frame only "exists" once it is complete
        write_depth(self.scene.depth_path(fid), depth_m)


def list_scenes(root: str | Path, split: str) -> list[str]:
    """Sorted scene names under ``<root>/<split>``."""
    d = Path(root) / split
    if not d.is_dir():
        raise BadInputError(d, "split folder not found")
    return sorted(p.name for p in d.iterdir() if p.is_dir() and not p.name.startswith("."))
