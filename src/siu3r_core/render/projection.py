"""EWA projection of 3D Gaussians into one pinhole camera (plain PyTorch, differentiable).

Conventions (shared by every backend):
- ``viewmat`` is world-to-camera, OpenCV axes (x right, y down, z forward);
- ``K`` is in pixels; a point at camera coordinates (x, y, z) lands at ``K @ (x/z, y/z, 1)`` in *continuous* pixel
  coordinates, where pixel (u, v) covers [u, u+1) x [v, v+1) and has its centre at (u + 0.5, v + 0.5) (gsplat);
- the 2D covariance is ``J W Sigma W^T J^T + eps2d * I`` with the perspective Jacobian J evaluated at the mean,
  whose x/z and y/z are clamped to 1.3x the field of view as in 3DGS / gsplat (keeps edge Gaussians bounded);
  a skew K[0, 1] moves the mean but is left out of J (as in gsplat);
- a Gaussian reaches a pixel only inside its 3-sigma ellipse (0.5 d^T Sigma'^-1 d <= 4.5); ``extents`` are the
  half sides of the axis-aligned box around that ellipse (3 sqrt(Sigma'_xx), 3 sqrt(Sigma'_yy)).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

# 0.5 * 3^2: the squared Mahalanobis half-distance of the 3-sigma ellipse
SIGMA_CUTOFF = 4.5
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4
# the pixel boxes are widened by this many pixels so float rounding never drops a pixel the ellipse test accepts
BOX_MARGIN = 1e-3


@dataclass
class Projected:
    """Per-Gaussian screen-space quantities for one camera (only the Gaussians that can touch the image).

    Attributes:
        index: [M] int64 indices into the input Gaussians.
        means2d: [M, 2] continuous pixel coordinates.
        conics: [M, 3] (a, b, c) of the inverse 2D covariance [[a, b], [b, c]].
        depths: [M] camera-space z.
        extents: [M, 2] half sides in pixels of the 3-sigma box (no gradient).
    """

    index: Tensor
    means2d: Tensor
    conics: Tensor
    depths: Tensor
    extents: Tensor


def covariance_factors(quats: Tensor, scales: Tensor) -> Tensor:
    """[N, 3, 3] M = R diag(s), so that the covariance is M M^T (quaternions wxyz, normalised here)."""
    from ..types import quat_to_rotmat

    return quat_to_rotmat(quats) * scales[:, None, :]


def covariances_from_quat_scale(quats: Tensor, scales: Tensor) -> Tensor:
    """[N, 3, 3] R diag(s)^2 R^T from wxyz quaternions [N, 4] and scales [N, 3]."""
    m = covariance_factors(quats, scales)
    return m @ m.transpose(-1, -2)


def project(
    means: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    *,
    covars: Tensor | None = None,
    factors: Tensor | None = None,
    eps2d: float = 0.3,
    near: float = 0.01,
    far: float = 1e10,
) -> Projected:
    """Project N world-space Gaussians into one camera and keep those that can touch the image.

    Args:
        means: [N, 3] world means.
        viewmat: [4, 4] world-to-camera.
        K: [3, 3] pixel intrinsics.
        width, height: image size in pixels.
        covars: [N, 3, 3] world covariances, or
        factors: [N, 3, 3] M with covariance M M^T (from ``covariance_factors``; cheaper to differentiate).
        eps2d: screen-space dilation added to the 2D covariance diagonal (pixels^2).
        near, far: depth culling planes (Gaussians with z <= near or z >= far are dropped).
    Returns:
        ``Projected`` for the kept Gaussians.
    """
    rot, trans = viewmat[:3, :3], viewmat[:3, 3]
    cam = means @ rot.T + trans
    x, y, z = cam.unbind(-1)
    with torch.no_grad():
        keep = (z > near) & (z < far)
    z = torch.where(keep, z, torch.ones_like(z))  # culled entries get a harmless depth (dropped below)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # Jacobian at a clamped position: Gaussians far outside the view would otherwise blow up
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    u_lim = ((cx / fx + 0.3 * tan_x).detach(), ((width - cx) / fx + 0.3 * tan_x).detach())
    v_lim = ((cy / fy + 0.3 * tan_y).detach(), ((height - cy) / fy + 0.3 * tan_y).detach())
    inv_z = 1.0 / z
    tx = torch.clamp(x * inv_z, -u_lim[0], u_lim[1])
    ty = torch.clamp(y * inv_z, -v_lim[0], v_lim[1])
    # J = [[fx/z, 0, j02], [0, fy/z, j12]]; written out per element (3x3 batched matmuls are slow on CPU)
    j00, j02 = fx * inv_z, -fx * tx * inv_z
    j11, j12 = fy * inv_z, -fy * ty * inv_z
    if factors is not None:
        a = torch.einsum("ij,njk->nik", rot, factors)  # camera-frame factor
        t0 = j00[:, None] * a[:, 0] + j02[:, None] * a[:, 2]  # rows of J A, [N, 3]
        t1 = j11[:, None] * a[:, 1] + j12[:, None] * a[:, 2]
        c00, c01, c11 = (t0 * t0).sum(-1), (t0 * t1).sum(-1), (t1 * t1).sum(-1)
    elif covars is not None:
        v = torch.einsum("ij,njk,lk->nil", rot, covars, rot)
        v0 = j00[:, None] * v[:, :, 0] + j02[:, None] * v[:, :, 2]  # V J^T, column 0
        v1 = j11[:, None] * v[:, :, 1] + j12[:, None] * v[:, :, 2]
        c00 = j00 * v0[:, 0] + j02 * v0[:, 2]
        c11 = j11 * v1[:, 1] + j12 * v1[:, 2]
        c01 = 0.5 * (j11 * v0[:, 1] + j12 * v0[:, 2] + j00 * v1[:, 0] + j02 * v1[:, 2])
    else:
        raise ValueError("project: give covars or factors")
    c00 = c00 + eps2d
    c11 = c11 + eps2d
    det = c00 * c11 - c01 * c01
    with torch.no_grad():
        ext = 3.0 * torch.sqrt(torch.stack([c00, c11], -1).clamp_min(0)) + BOX_MARGIN
    means2d = torch.stack([(fx * x + K[0, 1] * y) * inv_z + cx, fy * y * inv_z + cy], -1)
    with torch.no_grad():
        m2 = means2d.detach()
        on_screen = (
            keep
            & (det > 0)
            & (m2[:, 0] + ext[:, 0] > 0)
            & (m2[:, 0] - ext[:, 0] < width)
            & (m2[:, 1] + ext[:, 1] > 0)
            & (m2[:, 1] - ext[:, 1] < height)
            & torch.isfinite(m2).all(-1)
        )
        sel = torch.nonzero(on_screen).squeeze(1)
    # select before dividing so culled entries never produce inf / nan gradients
    det_s = det.index_select(0, sel)
    conics = torch.stack(
        [c11.index_select(0, sel) / det_s, -c01.index_select(0, sel) / det_s, c00.index_select(0, sel) / det_s], -1
    )
    return Projected(sel, means2d.index_select(0, sel), conics, z.index_select(0, sel), ext.index_select(0, sel))


def sort_by_depth(depths: Tensor) -> Tensor:
    """[M] int64 front-to-back order (stable, so equal depths keep input order)."""
    return torch.sort(depths.detach(), stable=True).indices
