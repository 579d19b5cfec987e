"""Real spherical harmonics in the 3DGS / gsplat convention (degrees 0..4) and their rotation.

Colour of a Gaussian seen along unit direction d (from the camera centre to the mean, world frame):
``rgb = clamp(sum_k sh[k] * Y_k(d) + 0.5, min=0)``. Coefficients are ordered band by band,
k = l*l + (m + l); ``sh`` has shape [N, (d+1)^2, 3].
"""

from __future__ import annotations

import math

import torch

SH_C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)
_C4 = (
    2.5033429417967046,
    -1.7701307697799304,
    0.9461746957575601,
    -0.6690465435572892,
    0.10578554691520431,
    -0.6690465435572892,
    0.47308734787878004,
    -1.7701307697799304,
    0.6258357354491761,
)

MAX_SH_DEGREE = 4


def num_sh_coeffs(degree: int) -> int:
    return (degree + 1) ** 2


def sh_degree_from_coeffs(k: int) -> int:
    """Degree d such that (d+1)^2 == k; raises ValueError otherwise."""
    d = int(round(math.sqrt(k))) - 1
    if d < 0 or (d + 1) ** 2 != k or d > MAX_SH_DEGREE:
        raise ValueError(f"{k} SH coefficients per channel is not (d+1)^2 for a degree 0..{MAX_SH_DEGREE}")
    return d


def rgb_to_sh0(rgb: torch.Tensor) -> torch.Tensor:
    """DC coefficient that renders as ``rgb`` (any shape)."""
    return (rgb - 0.5) / SH_C0


def sh0_to_rgb(sh0: torch.Tensor) -> torch.Tensor:
    return sh0 * SH_C0 + 0.5


def eval_sh_basis(degree: int, dirs: torch.Tensor) -> torch.Tensor:
    """Basis values Y_k(d) for unit directions.

    Args:
        degree: 0..4.
        dirs: [..., 3] unit vectors.
    Returns:
        [..., (degree+1)^2].
    """
    if not 0 <= degree <= MAX_SH_DEGREE:
        raise ValueError(f"SH degree must be in 0..{MAX_SH_DEGREE}, got {degree}")
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        out += [-_C1 * y, _C1 * z, -_C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [
            _C2[0] * xy,
            _C2[1] * yz,
            _C2[2] * (2.0 * zz - xx - yy),
            _C2[3] * xz,
            _C2[4] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            _C3[0] * y * (3 * xx - yy),
            _C3[1] * xy * z,
            _C3[2] * y * (4 * zz - xx - yy),
            _C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            _C3[4] * x * (4 * zz - xx - yy),
            _C3[5] * z * (xx - yy),
            _C3[6] * x * (xx - 3 * yy),
        ]
    if degree >= 4:
        out += [
            _C4[0] * xy * (xx - yy),
            _C4[1] * yz * (3 * xx - yy),
            _C4[2] * xy * (7 * zz - 1),
            _C4[3] * yz * (7 * zz - 3),
            _C4[4] * (zz * (35 * zz - 30) + 3),
            _C4[5] * xz * (7 * zz - 3),
            _C4[6] * (xx - yy) * (7 * zz - 1),
            _C4[7] * xz * (xx - 3 * yy),
            _C4[8] * (xx * (xx - 3 * yy) - yy * (3 * xx - yy)),
        ]
    return torch.stack(out, dim=-1)


def eval_sh(sh: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """Colour from SH coefficients: ``clamp(sum_k sh_k Y_k(d) + 0.5, min=0)``.

    Args:
        sh: [..., K, 3] with K = (d+1)^2.
        dirs: [..., 3] unit view directions.
    Returns:
        [..., 3].
    """
    degree = sh_degree_from_coeffs(sh.shape[-2])
    basis = eval_sh_basis(degree, dirs)  # [..., K]
    return torch.clamp((basis.unsqueeze(-1) * sh).sum(-2) + 0.5, min=0.0)


def _fibonacci_sphere(n: int) -> torch.Tensor:
    i = torch.arange(n, dtype=torch.float64) + 0.5
    phi = torch.acos(1 - 2 * i / n)
    theta = math.pi * (1 + 5**0.5) * i
    return torch.stack([torch.cos(theta) * torch.sin(phi), torch.sin(theta) * torch.sin(phi), torch.cos(phi)], -1)


def sh_rotation_matrix(degree: int, rotation: torch.Tensor) -> torch.Tensor:
    """Block-diagonal matrix M with ``sh_rotated = M @ sh`` for a rigid rotation R of the object.

    The rotated field satisfies f'(d) = f(R^T d). Each band spans a rotation-invariant space, so the
    band block is solved exactly by least squares on sample directions.

    Args:
        degree: 0..4.
        rotation: [3, 3] rotation matrix.
    Returns:
        [(degree+1)^2, (degree+1)^2] float64.
    """
    rot = rotation.detach().to(torch.float64).cpu()
    dirs = _fibonacci_sphere(64)
    y_d = eval_sh_basis(degree, dirs)  # [n, K]
    y_rd = eval_sh_basis(degree, dirs @ rot)  # rows are R^T d
    k = num_sh_coeffs(degree)
    m = torch.zeros(k, k, dtype=torch.float64)
    for band in range(degree + 1):
        sl = slice(band * band, (band + 1) ** 2)
        m[sl, sl] = torch.linalg.lstsq(y_d[:, sl], y_rd[:, sl]).solution
    return m


def rotate_sh(sh: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """Rotate SH coefficients [N, K, 3] by a rotation matrix [3, 3] (object rotated by R)."""
    degree = sh_degree_from_coeffs(sh.shape[-2])
    if degree == 0:
        return sh.clone()
    m = sh_rotation_matrix(degree, rotation).to(sh.dtype).to(sh.device)
    return torch.einsum("ij,njc->nic", m, sh)
