"""nerfstudio ``transforms.json`` export/import.

nerfstudio stores camera-to-world matrices in OpenGL/Blender axes (x right, y up, z back). From OpenCV:
negate the camera's y and z axes, ``c2w_gl[:3, 1:3] = -c2w_cv[:3, 1:3]``. Intrinsics are written per frame
(``fl_x fl_y cx cy w h``), so views of different sizes are fine; a key is repeated at the top level only when every
frame has the same value (nerfstudio's dataparser lets a top-level value override every frame's).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import torch

from ..errors import BadInputError
from ..types import Cameras
from .atomic import write_text_atomic

_FLIP = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))


def opencv_to_opengl(c2w: torch.Tensor) -> torch.Tensor:
    """[..., 4, 4] camera-to-world OpenCV -> OpenGL axes (its own inverse)."""
    return c2w.to(torch.float64) @ _FLIP


def transforms_json(cameras: Cameras, image_paths: Sequence[str], ply_file_path: str | None = None) -> dict:
    k = cameras.pixel_intrinsics().double()
    gl = opencv_to_opengl(cameras.extrinsics)
    frames = []
    for i in range(len(cameras)):
        frames.append(
            {
                "file_path": image_paths[i],
                "transform_matrix": gl[i].tolist(),
                "fl_x": float(k[i, 0, 0]),
                "fl_y": float(k[i, 1, 1]),
                "cx": float(k[i, 0, 2]),
                "cy": float(k[i, 1, 2]),
                "w": int(cameras.widths[i]),
                "h": int(cameras.heights[i]),
            }
        )
    data: dict = {"camera_model": "OPENCV", "frames": frames}
    # nerfstudio decides per key: a top-level value is applied to every frame and the frames' own are never read,
    # so a key is repeated at the top level only when every frame has the same value
    for key in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
        if frames and all(f[key] == frames[0][key] for f in frames):
            data[key] = frames[0][key]
    if ply_file_path:
        data["ply_file_path"] = ply_file_path
    return data


def write_transforms_json(
    path: str | Path, cameras: Cameras, image_paths: Sequence[str], ply_file_path: str | None = None
) -> Path:
    path = Path(path)
    write_text_atomic(path, json.dumps(transforms_json(cameras, image_paths, ply_file_path), indent=1))
    return path


def read_transforms_json(path: str | Path) -> tuple[Cameras, list[str]]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        frames = data["frames"]
        ext, ks, ws, hs, names = [], [], [], [], []
        for f in frames:
            get = lambda key: f.get(key, data.get(key))  # noqa: E731, B023 - used within this iteration
            ext.append(opencv_to_opengl(torch.tensor(f["transform_matrix"], dtype=torch.float64)))
            ks.append(
                torch.tensor([[get("fl_x"), 0, get("cx")], [0, get("fl_y"), get("cy")], [0, 0, 1]], dtype=torch.float64)
            )
            ws.append(int(get("w")))
            hs.append(int(get("h")))
            names.append(f["file_path"])
    except FileNotFoundError:
        raise BadInputError(path, "no such file") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise BadInputError(path, f"malformed transforms.json ({exc})") from None
    return Cameras.from_pixel_intrinsics(torch.stack(ext).float(), torch.stack(ks).float(), ws, hs), names
