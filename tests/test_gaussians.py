"""Gaussians: filtering, concatenation, rigid transforms with exact SH rotation."""

import pytest
import torch

from siu3r_core import sh as sh_lib
from siu3r_core.types import Gaussians, quat_to_rotmat, rotmat_to_quat


def gaussians(n=20, degree=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return Gaussians(
        torch.randn(n, 3, generator=g, dtype=torch.float64),
        torch.randn(n, 4, generator=g, dtype=torch.float64),
        torch.rand(n, 3, generator=g, dtype=torch.float64) + 0.1,
        torch.rand(n, generator=g, dtype=torch.float64),
        torch.randn(n, (degree + 1) ** 2, 3, generator=g, dtype=torch.float64),
        instance_label=torch.arange(n, dtype=torch.int32),
    )


def test_quaternion_matrix_round_trip():
    q = torch.nn.functional.normalize(torch.randn(100, 4, dtype=torch.float64), dim=1)
    q = q * torch.sign(q[:, :1])
    torch.testing.assert_close(rotmat_to_quat(quat_to_rotmat(q)), q, atol=1e-9, rtol=0)


@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_sh_rotation_is_exact(degree):
    rot = quat_to_rotmat(torch.tensor([0.7, 0.2, -0.5, 0.3], dtype=torch.float64))
    coeffs = torch.randn(4, (degree + 1) ** 2, 3, dtype=torch.float64)
    rotated = sh_lib.rotate_sh(coeffs, rot)
    dirs = torch.nn.functional.normalize(torch.randn(50, 3, dtype=torch.float64), dim=1)
    # the rotated object seen along d looks like the original seen along R^T d
    for i in range(4):
        a = sh_lib.eval_sh(rotated[i].expand(50, -1, -1), dirs)
        b = sh_lib.eval_sh(coeffs[i].expand(50, -1, -1), dirs @ rot)
        torch.testing.assert_close(a, b, atol=1e-10, rtol=0)


def test_transform_moves_means_covariances_and_colours():
    g = gaussians()
    rot = quat_to_rotmat(torch.tensor([0.3, -0.4, 0.8, 0.1], dtype=torch.float64))
    t = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    moved = g.transformed(rot, t)
    torch.testing.assert_close(moved.means, g.means @ rot.T + t)
    torch.testing.assert_close(moved.covariances(), rot @ g.covariances() @ rot.T)
    d = torch.nn.functional.normalize(torch.randn(len(g), 3, dtype=torch.float64), dim=1)
    torch.testing.assert_close(sh_lib.eval_sh(moved.sh, d), sh_lib.eval_sh(g.sh, d @ rot), atol=1e-9, rtol=0)


def test_transform_refuses_when_sh_cannot_rotate():
    g = gaussians(degree=1)
    rot = quat_to_rotmat(torch.tensor([0.3, -0.4, 0.8, 0.1], dtype=torch.float64))
    with pytest.raises(ValueError, match="SH"):
        g.transformed(rot, torch.zeros(3), rotate_sh=False)
    g.with_sh_degree(0).transformed(rot, torch.zeros(3), rotate_sh=False)  # degree 0 is fine
    with pytest.raises(ValueError, match="rotation"):
        g.transformed(torch.eye(3) * 2, torch.zeros(3))


def test_filter_concat_degree():
    g = gaussians(n=10, degree=1)
    h = gaussians(n=5, degree=3, seed=1)
    h.instance_label = None
    both = Gaussians.concat([g.filter(g.instance_label < 4), h])
    assert len(both) == 9 and both.sh_degree == 3
    assert both.instance_label.tolist() == [0, 1, 2, 3, 0, 0, 0, 0, 0]
    torch.testing.assert_close(both.sh[:4, :4], g.sh[:4])
    assert torch.all(both.sh[:4, 4:] == 0)
    assert g.with_sh_degree(0).sh.shape == (10, 1, 3)
    with pytest.raises(ValueError):
        Gaussians(torch.zeros(3, 3), torch.zeros(3, 4), torch.zeros(3, 3), torch.zeros(2), torch.zeros(3, 1, 3))
