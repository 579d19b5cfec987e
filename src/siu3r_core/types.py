"""Core data types: cameras and Gaussians (dataclasses of tensors).

Conventions used everywhere in siu3r:
- OpenCV camera axes (x right, y down, z forward);
- extrinsics are camera-to-world 4x4;
- intrinsics are *normalised*: row 0 divided by the image width, row 1 by the height (pixelSplat convention);
- predicted Gaussians live in the camera frame of input view 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Sequence

import numpy as np
import torch

from . import sh as sh_lib


def _as_float_tensor(x, shape_tail: tuple[int, ...], name: str) -> torch.Tensor:
    t = torch.as_tensor(x)
    if not torch.is_floating_point(t):
        t = t.to(torch.float32)
    if tuple(t.shape[-len(shape_tail) :]) != shape_tail:
        raise ValueError(f"{name} must have shape [..., {', '.join(map(str, shape_tail))}], got {tuple(t.shape)}")
    return t


@dataclass
class Cameras:
    """V pinhole cameras.

    Attributes:
        extrinsics: [V, 4, 4] camera-to-world, OpenCV axes.
        intrinsics: [V, 3, 3] normalised (fx/W, fy/H, cx/W, cy/H).
        widths: [V] int64 image widths in pixels.
        heights: [V] int64 image heights in pixels.
    """

    extrinsics: torch.Tensor
    intrinsics: torch.Tensor
    widths: torch.Tensor
    heights: torch.Tensor

    def __post_init__(self) -> None:
        self.extrinsics = _as_float_tensor(self.extrinsics, (4, 4), "extrinsics")
        self.intrinsics = _as_float_tensor(self.intrinsics, (3, 3), "intrinsics")
        if self.extrinsics.dim() == 2:
            self.extrinsics = self.extrinsics[None]
        if self.intrinsics.dim() == 2:
            self.intrinsics = self.intrinsics[None]
        v = self.extrinsics.shape[0]
        self.widths = torch.as_tensor(self.widths, dtype=torch.int64).reshape(-1).expand(v).clone()
        self.heights = torch.as_tensor(self.heights, dtype=torch.int64).reshape(-1).expand(v).clone()
        if self.intrinsics.shape[0] != v:
            raise ValueError(f"{v} extrinsics but {self.intrinsics.shape[0]} intrinsics")

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_pixel_intrinsics(
        cls,
        extrinsics: torch.Tensor,
        K: torch.Tensor,
        widths: Sequence[int] | torch.Tensor | int,
        heights: Sequence[int] | torch.Tensor | int,
    ) -> "Cameras":
        """Build from pixel-unit K [V,3,3] (or [3,3])."""
        K = _as_float_tensor(K, (3, 3), "K")
        if K.dim() == 2:
            K = K[None]
        extrinsics = _as_float_tensor(extrinsics, (4, 4), "extrinsics")
        if extrinsics.dim() == 2:
            extrinsics = extrinsics[None]
        v = extrinsics.shape[0]
        w = torch.as_tensor(widths, dtype=torch.int64).reshape(-1).expand(v)
        h = torch.as_tensor(heights, dtype=torch.int64).reshape(-1).expand(v)
        return cls(extrinsics, normalised_intrinsics(K.expand(v, 3, 3), w, h), w, h)

    def orbit(self, n: int, depth: float, radius_frac: float = 0.15) -> "Cameras":
        """``n`` novel cameras on a circle about the frame's origin (camera 0 of a predicted scene, whose frame is
        that camera's), all looking at the point ``depth`` straight ahead of it: the circle lies in the frame's
        x-y plane, of radius ``radius_frac * depth`` along x and half that along y. Intrinsics and image size are
        camera 0's. Returns [n] ``Cameras``."""
        target = np.array([0.0, 0.0, depth])
        poses = []
        for k in range(n):
            a = 2 * math.pi * k / n
            eye = np.array([math.cos(a), math.sin(a) * 0.5, 0.0]) * radius_frac * depth
            poses.append(look_at(eye, target))
        return Cameras(
            torch.tensor(np.stack(poses)).float(),
            self.intrinsics[:1].expand(n, 3, 3).clone(),
            self.widths[:1].expand(n).clone(),
            self.heights[:1].expand(n).clone(),
        )

    # ----------------------------------------------------------------- views
    def __len__(self) -> int:
        return self.extrinsics.shape[0]

    def __getitem__(self, idx) -> "Cameras":
        if isinstance(idx, int):
            idx = [idx]
        return Cameras(self.extrinsics[idx], self.intrinsics[idx], self.widths[idx], self.heights[idx])

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "Cameras":
        return Cameras(
            self.extrinsics.to(device=device, dtype=dtype),
            self.intrinsics.to(device=device, dtype=dtype),
            self.widths.clone(),
            self.heights.clone(),
        )

    @property
    def device(self) -> torch.device:
        return self.extrinsics.device

    def pixel_intrinsics(self) -> torch.Tensor:
        """[V, 3, 3] K in pixels (row 0 times W, row 1 times H)."""
        k = self.intrinsics.clone()
        k[:, 0] = k[:, 0] * self.widths[:, None].to(k)
        k[:, 1] = k[:, 1] * self.heights[:, None].to(k)
        return k

    def world_to_camera(self) -> torch.Tensor:
        """[V, 4, 4] world-to-camera (OpenCV), the inverse of the extrinsics."""
        return rigid_inverse(self.extrinsics)

    def centers(self) -> torch.Tensor:
        """[V, 3] camera centres in world coordinates."""
        return self.extrinsics[:, :3, 3]

    def relative_to(self, index: int = 0) -> "Cameras":
        """Express poses relative to camera ``index`` (its pose becomes the identity)."""
        ref = rigid_inverse(self.extrinsics[index : index + 1])
        return Cameras(ref @ self.extrinsics, self.intrinsics.clone(), self.widths, self.heights)

    # ----------------------------------------------------------------- image ops
    def resized(self, new_width: int, new_height: int) -> "Cameras":
        """Cameras for images resized to (new_width, new_height) from their current sizes.

        With normalised intrinsics a pure resize leaves K unchanged (pixel centres scale with the image:
        pixel-centre convention, u_new + 0.5 = s (u + 0.5)).
        """
        v = len(self)
        return Cameras(
            self.extrinsics.clone(),
            self.intrinsics.clone(),
            torch.full((v,), int(new_width), dtype=torch.int64),
            torch.full((v,), int(new_height), dtype=torch.int64),
        )

    def cropped(self, left: int, top: int, width: int, height: int) -> "Cameras":
        """Cameras for images cropped to the pixel window [left, left+width) x [top, top+height)."""
        k = self.pixel_intrinsics()
        k[:, 0, 2] -= left
        k[:, 1, 2] -= top
        return Cameras.from_pixel_intrinsics(self.extrinsics.clone(), k, width, height)

    # ----------------------------------------------------------------- JSON
    def to_json(self, names: Sequence[str] | None = None) -> dict:
        k = self.pixel_intrinsics()
        views = []
        for i in range(len(self)):
            views.append(
                {
                    "name": names[i] if names else f"view{i}",
                    "width": int(self.widths[i]),
                    "height": int(self.heights[i]),
                    "intrinsics_normalized": self.intrinsics[i].tolist(),
                    "K_pixels": k[i].tolist(),
                    "camera_to_world": self.extrinsics[i].tolist(),
                }
            )
        return {"convention": "opencv, camera_to_world, intrinsics normalised by width/height", "views": views}

    @classmethod
    def from_json(cls, data: dict) -> "Cameras":
        views = data["views"]
        return cls(
            torch.tensor([v["camera_to_world"] for v in views], dtype=torch.float32),
            torch.tensor([v["intrinsics_normalized"] for v in views], dtype=torch.float32),
            torch.tensor([v["width"] for v in views]),
            torch.tensor([v["height"] for v in views]),
        )


def normalised_intrinsics(K: torch.Tensor, widths: torch.Tensor | int, heights: torch.Tensor | int) -> torch.Tensor:
    """Pixel K [V, 3, 3] (or [3, 3]) -> normalised K: row 0 divided by the image width, row 1 by the height
    (``widths`` / ``heights``: [V] or one int). A new tensor of K's dtype."""
    K = torch.as_tensor(K)
    shape = (-1, 1) if K.dim() == 3 else ()  # one size per matrix, or one for a single matrix
    w = torch.as_tensor(widths).reshape(shape).to(K.dtype)
    h = torch.as_tensor(heights).reshape(shape).to(K.dtype)
    norm = K.clone()
    norm[..., 0, :] = norm[..., 0, :] / w
    norm[..., 1, :] = norm[..., 1, :] / h
    return norm


def look_at(eye: np.ndarray, target: np.ndarray, down: np.ndarray = np.array([0.0, 1.0, 0.0])) -> np.ndarray:
    """[4, 4] camera-to-world (OpenCV) at ``eye`` [3] looking at ``target`` [3], image-down as close to ``down`` as
    can be (looking along ``down``, any perpendicular)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(down, z)
    if np.linalg.norm(x) < 1e-6:  # looking along ``down``: any perpendicular will do
        x = np.cross(np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 0.0, 1.0]), z)
    x = x / np.linalg.norm(x)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = x, np.cross(z, x), z, eye
    return c2w


def rigid_inverse(t: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid 4x4 transforms [..., 4, 4] (exact for rotation + translation)."""
    r = t[..., :3, :3]
    out = torch.zeros_like(t)
    rt = r.transpose(-1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -(rt @ t[..., :3, 3:4]).squeeze(-1)
    out[..., 3, 3] = 1
    return out


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """Quaternions wxyz [..., 4] (normalised here) to rotation matrices [..., 3, 3]."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(q.shape[:-1] + (3, 3))


def rotmat_to_quat(r: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [..., 3, 3] to unit quaternions wxyz [..., 4] with w >= 0."""
    m = r.to(torch.float64)
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cand = torch.stack(
        [
            1 + trace,
            1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ],
        -1,
    )
    best = cand.argmax(-1)
    qs = []
    # four numerically stable branches (Shepperd's method), then pick per element
    s0 = torch.sqrt(cand[..., 0].clamp_min(1e-12)) * 2
    qs.append(
        torch.stack(
            [
                s0 / 4,
                (m[..., 2, 1] - m[..., 1, 2]) / s0,
                (m[..., 0, 2] - m[..., 2, 0]) / s0,
                (m[..., 1, 0] - m[..., 0, 1]) / s0,
            ],
            -1,
        )
    )
    s1 = torch.sqrt(cand[..., 1].clamp_min(1e-12)) * 2
    qs.append(
        torch.stack(
            [
                (m[..., 2, 1] - m[..., 1, 2]) / s1,
                s1 / 4,
                (m[..., 0, 1] + m[..., 1, 0]) / s1,
                (m[..., 0, 2] + m[..., 2, 0]) / s1,
            ],
            -1,
        )
    )
    s2 = torch.sqrt(cand[..., 2].clamp_min(1e-12)) * 2
    qs.append(
        torch.stack(
            [
                (m[..., 0, 2] - m[..., 2, 0]) / s2,
                (m[..., 0, 1] + m[..., 1, 0]) / s2,
                s2 / 4,
                (m[..., 1, 2] + m[..., 2, 1]) / s2,
            ],
            -1,
        )
    )
    s3 = torch.sqrt(cand[..., 3].clamp_min(1e-12)) * 2
    qs.append(
        torch.stack(
            [
                (m[..., 1, 0] - m[..., 0, 1]) / s3,
                (m[..., 0, 2] + m[..., 2, 0]) / s3,
                (m[..., 1, 2] + m[..., 2, 1]) / s3,
                s3 / 4,
            ],
            -1,
        )
    )
    q = torch.stack(qs, -2).gather(-2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    q = q * torch.where(q[..., :1] < 0, -1.0, 1.0)
    return (q / q.norm(dim=-1, keepdim=True)).to(r.dtype)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of wxyz quaternions [..., 4]."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


@dataclass
class Gaussians:
    """N 3D Gaussians (activated parameters).

    Attributes:
        means: [N, 3] centres.
        quats: [N, 4] rotations, wxyz (normalised on use).
        scales: [N, 3] standard deviations along the rotated axes (activated, > 0).
        opacities: [N] in (0, 1) (activated).
        sh: [N, (d+1)^2, 3] SH coefficients, d in 0..4; colour = SH + 0.5.
        semantic_label: optional [N] int32, class id (1-based, 0 = none).
        instance_label: optional [N] int32, instance id (0 = none).
        source_view: optional [N] int64, input view each Gaussian was predicted from.
        source_pixel: optional [N] int64, pixel index y * W + x in that view.
    """

    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    sh: torch.Tensor
    semantic_label: torch.Tensor | None = None
    instance_label: torch.Tensor | None = None
    source_view: torch.Tensor | None = None
    source_pixel: torch.Tensor | None = None

    _OPTIONAL = ("semantic_label", "instance_label", "source_view", "source_pixel")

    def __post_init__(self) -> None:
        n = self.means.shape[0]
        checks = {
            "means": (self.means, (n, 3)),
            "quats": (self.quats, (n, 4)),
            "scales": (self.scales, (n, 3)),
            "opacities": (self.opacities, (n,)),
        }
        for name, (t, shape) in checks.items():
            if tuple(t.shape) != shape:
                raise ValueError(f"Gaussians.{name} must have shape {list(shape)}, got {list(t.shape)}")
        if self.sh.dim() != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3:
            raise ValueError(f"Gaussians.sh must have shape [N, K, 3], got {list(self.sh.shape)}")
        sh_lib.sh_degree_from_coeffs(self.sh.shape[1])
        for name in self._OPTIONAL:
            t = getattr(self, name)
            if t is not None and tuple(t.shape) != (n,):
                raise ValueError(f"Gaussians.{name} must have shape [{n}], got {list(t.shape)}")

    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def sh_degree(self) -> int:
        return sh_lib.sh_degree_from_coeffs(self.sh.shape[1])

    @property
    def device(self) -> torch.device:
        return self.means.device

    @property
    def colors_dc(self) -> torch.Tensor:
        """[N, 3] view-independent colour from the DC band (clamped at 0)."""
        return sh_lib.sh0_to_rgb(self.sh[:, 0]).clamp_min(0.0)

    def rotation_matrices(self) -> torch.Tensor:
        return quat_to_rotmat(self.quats)

    def covariances(self) -> torch.Tensor:
        """[N, 3, 3] R S S^T R^T."""
        r = self.rotation_matrices()
        rs = r * self.scales[:, None, :]
        return rs @ rs.transpose(-1, -2)

    def _map(self, fn) -> "Gaussians":
        return Gaussians(
            **{f.name: (None if getattr(self, f.name) is None else fn(getattr(self, f.name))) for f in fields(self)}
        )

    def to(self, device: torch.device | str) -> "Gaussians":
        return self._map(lambda t: t.to(device))

    def detach(self) -> "Gaussians":
        return self._map(lambda t: t.detach())

    def filter(self, mask_or_index: torch.Tensor) -> "Gaussians":
        """Subset by a bool mask [N] or an index tensor."""
        return self._map(lambda t: t[mask_or_index])

    def with_sh_degree(self, degree: int) -> "Gaussians":
        """Truncate (or zero-pad) the SH bands to ``degree``."""
        k = sh_lib.num_sh_coeffs(degree)
        if k <= self.sh.shape[1]:
            sh = self.sh[:, :k].clone()
        else:
            sh = torch.cat([self.sh, self.sh.new_zeros(len(self), k - self.sh.shape[1], 3)], 1)
        return replace(self, sh=sh)

    @staticmethod
    def concat(items: Sequence["Gaussians"]) -> "Gaussians":
        """Concatenate; SH degrees are padded to the largest; a label present in only some is filled with 0 / -1."""
        if not items:
            raise ValueError("nothing to concatenate")
        degree = max(g.sh_degree for g in items)
        items = [g.with_sh_degree(degree) for g in items]
        out = {}
        for f in fields(Gaussians):
            vals = [getattr(g, f.name) for g in items]
            if all(v is None for v in vals):
                out[f.name] = None
                continue
            fill = 0 if f.name in ("semantic_label", "instance_label") else -1
            dtype = torch.int32 if f.name in ("semantic_label", "instance_label") else torch.int64
            out[f.name] = torch.cat(
                [
                    v if v is not None else torch.full((len(g),), fill, dtype=dtype, device=g.device)
                    for v, g in zip(vals, items)
                ]
            )
        return Gaussians(**out)

    def transformed(self, rotation: torch.Tensor, translation: torch.Tensor, rotate_sh: bool = True) -> "Gaussians":
        """Apply x -> R x + t to every Gaussian.

        Means and orientations move rigidly; SH bands above 0 are rotated exactly (``rotate_sh=True``).
        With ``rotate_sh=False`` and a degree above 0 this refuses (raises ValueError), since keeping the
        bands unrotated would silently change the view-dependent colour.
        """
        rotation = torch.as_tensor(rotation, dtype=self.means.dtype, device=self.device)
        translation = torch.as_tensor(translation, dtype=self.means.dtype, device=self.device)
        if (
            not torch.allclose(
                rotation @ rotation.T, torch.eye(3, dtype=rotation.dtype, device=rotation.device), atol=1e-4
            )
            or torch.det(rotation) < 0
        ):
            raise ValueError("rotation must be a proper rotation matrix (orthonormal, det +1)")
        is_identity = torch.allclose(rotation, torch.eye(3, dtype=rotation.dtype, device=rotation.device))
        if self.sh_degree > 0 and not is_identity:
            if not rotate_sh:
                raise ValueError(
                    f"SH degree {self.sh_degree} colours depend on direction; rotating without rotating the SH "
                    "would change them (truncate to degree 0 first or allow SH rotation)"
                )
            sh = sh_lib.rotate_sh(self.sh, rotation)
        else:
            sh = self.sh.clone()
        q_r = rotmat_to_quat(rotation)[None].expand(len(self), 4)
        quats = quat_multiply(q_r, self.quats)
        return replace(self, means=self.means @ rotation.T + translation, quats=quats, sh=sh)
