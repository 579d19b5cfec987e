"""Raw Gaussian-head channels -> activated Gaussian parameters, with the reference's exact activations.

Channel split of the raw vector (last axis): opacity 1, scales 3, rotation 4, SH 3 * (d+1)^2.

* opacity = sigmoid(raw);
* scale = min(scale_factor * softplus(raw), scale_max) (0.001 and 0.3 in the release);
* rotation: the raw 4-vector read as (x, y, z, w); kept *unnormalised* (as the reference returns it),
  normalised (eps 1e-8) only to build the covariance R S S^T R^T;
* SH: channel-major "(rgb, coeff)" -> [..., 3, (d+1)^2], multiplied per band by ``sh_mask``
  (1 for degree 0, 0.1 * 0.25^l for degree l), a non-persistent buffer.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


def quat_xyzw_to_matrix(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Rotation matrices [..., 3, 3] of (x, y, z, w) quaternions [...,4] (scaled by 2/(|q|^2+eps))."""
    i, j, k, r = q.unbind(-1)
    two_s = 2 / ((q * q).sum(-1) + eps)
    m = torch.stack(
        (
            1 - two_s * (j * j + k * k),
            two_s * (i * j - k * r),
            two_s * (i * k + j * r),
            two_s * (i * j + k * r),
            1 - two_s * (i * i + k * k),
            two_s * (j * k - i * r),
            two_s * (i * k - j * r),
            two_s * (j * k + i * r),
            1 - two_s * (i * i + j * j),
        ),
        -1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def build_covariance(scales: torch.Tensor, quats_xyzw: torch.Tensor) -> torch.Tensor:
    """R S S^T R^T [..., 3, 3] from scales [..., 3] and (normalised) xyzw quaternions [..., 4]."""
    rs = quat_xyzw_to_matrix(quats_xyzw) * scales[..., None, :]
    return rs @ rs.transpose(-1, -2)


@dataclass
class ActivatedGaussians:
    """Gaussian parameters in the reference layout.

    Attributes (``...`` = leading batch axes, e.g. [B, V, HW]):
        opacities: [...] sigmoid opacities.
        scales: [..., 3].
        rotations_xyzw: [..., 4] raw, unnormalised (x, y, z, w).
        harmonics: [..., 3, (d+1)^2] channel-major SH, already damped by ``sh_mask``.
        covariances: [..., 3, 3].
    """

    opacities: torch.Tensor
    scales: torch.Tensor
    rotations_xyzw: torch.Tensor
    harmonics: torch.Tensor
    covariances: torch.Tensor


class GaussianAdapter(nn.Module):
    """Activations of the raw Gaussian parameters (no learnable weights)."""

    def __init__(self, sh_degree: int = 4, scale_factor: float = 0.001, scale_max: float = 0.3):
        super().__init__()
        self.sh_degree = sh_degree
        self.scale_factor = scale_factor
        self.scale_max = scale_max
        mask = torch.ones((sh_degree + 1) ** 2, dtype=torch.float32)
        for degree in range(1, sh_degree + 1):
            mask[degree**2 : (degree + 1) ** 2] = 0.1 * 0.25**degree
        self.register_buffer("sh_mask", mask, persistent=False)

    @property
    def d_sh(self) -> int:
        return (self.sh_degree + 1) ** 2

    @property
    def raw_channels(self) -> int:
        return 8 + 3 * self.d_sh

    def forward(self, raw: torch.Tensor, eps: float = 1e-8) -> ActivatedGaussians:
        """raw [..., 8 + 3(d+1)^2] -> :class:`ActivatedGaussians`."""
        opacity, scales, rot, sh = raw.split((1, 3, 4, 3 * self.d_sh), dim=-1)
        scales = (self.scale_factor * F.softplus(scales)).clamp_max(self.scale_max)
        rot_n = rot / (rot.norm(dim=-1, keepdim=True) + eps)
        harmonics = sh.unflatten(-1, (3, self.d_sh)) * self.sh_mask.to(sh.dtype)
        return ActivatedGaussians(
            opacities=opacity.sigmoid().squeeze(-1),
            scales=scales,
            rotations_xyzw=rot,
            harmonics=harmonics,
            covariances=build_covariance(scales, rot_n),
        )
