"""pose: PnP on pixel-aligned points recovers a known relative pose (< 1 degree, < 1% translation); the pose
summary says which pose is stored; near-duplicate views are found and warned about."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import run_cli
from siu3r_core.pose import estimate_pose, pixel_grid
from siu3r_core.types import quat_to_rotmat

ROOM = Path(__file__).resolve().parents[1] / "examples" / "room3"


def synthetic_view(c2w, K, w=96, h=80, noise=0.0, seed=0):
    """Pixel-aligned points of a wavy surface seen by a camera with pose c2w (points in the world frame)."""
    rng = np.random.default_rng(seed)
    uv = pixel_grid(w, h)
    depth = 2.0 + 0.3 * np.sin(uv[:, 0] / 9.0) + 0.2 * np.cos(uv[:, 1] / 7.0)
    rays = np.concatenate([uv, np.ones((len(uv), 1))], 1) @ np.linalg.inv(K).T
    cam = rays * depth[:, None]
    world = cam @ c2w[:3, :3].T + c2w[:3, 3]
    return world + rng.normal(scale=noise, size=world.shape)


@pytest.mark.parametrize("noise", [0.0, 0.002])
def test_pnp_recovers_relative_pose(noise):
    K = np.array([[80.0, 0, 48.0], [0, 82.0, 40.0], [0, 0, 1]])
    c2w = np.eye(4)
    c2w[:3, :3] = quat_to_rotmat(torch.tensor([0.97, 0.05, -0.2, 0.08], dtype=torch.float64)).numpy()
    c2w[:3, 3] = [0.4, -0.1, 0.25]
    pts = synthetic_view(c2w, K, noise=noise)
    # 10% gross outliers, as a network's flying pixels would be
    rng = np.random.default_rng(1)
    bad = rng.choice(len(pts), len(pts) // 10, replace=False)
    pts[bad] += rng.normal(scale=0.5, size=(len(bad), 3))
    est = estimate_pose(pts, K, 96, 80)
    assert est.ok
    r_err = np.degrees(np.arccos(np.clip((np.trace(est.camera_to_world[:3, :3].T @ c2w[:3, :3]) - 1) / 2, -1, 1)))
    t_err = np.linalg.norm(est.camera_to_world[:3, 3] - c2w[:3, 3]) / np.linalg.norm(c2w[:3, 3])
    assert r_err < 1.0 and t_err < 0.01, (r_err, t_err)


def test_pnp_reports_failure_on_garbage():
    K = np.array([[80.0, 0, 48.0], [0, 82.0, 40.0], [0, 0, 1]])
    pts = np.full((96 * 80, 3), np.nan)
    est = estimate_pose(pts, K, 96, 80)
    assert not est.ok and "too few" in est.note


# ------------------------------------------------------------------------------------------ pose notes
def test_pose_summary_says_which_pose_is_stored():
    from siu3r_core.pose import PoseEstimate

    low = PoseEstimate(np.eye(4), 40, 4000, 1.2, False, "PnP")
    assert "identity" not in low.summary and "kept in cameras.json" in low.summary
    failed = PoseEstimate(np.eye(4), 0, 3, float("nan"), False, "too few valid points for PnP")
    assert "identity pose used" in failed.summary


def test_near_duplicate_views():
    from siu3r_core.pose import near_duplicate_views

    rng = np.random.default_rng(0)
    a = rng.random((3, 16, 16))
    imgs = np.stack([a, a + 0.001, rng.random((3, 16, 16))])
    assert near_duplicate_views(imgs) == [(0, 1)]


@pytest.mark.slow
def test_same_image_twice_warns(tiny_checkpoint, tmp_path):
    r = run_cli(
        "infer",
        str(ROOM / "view1.jpg"),
        str(ROOM / "view1.jpg"),
        "-c",
        str(tiny_checkpoint),
        "--out",
        str(tmp_path / "s"),
        "--json",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    assert "near-duplicate" in r.stderr and r.stderr.startswith("warning: ")
    s = json.loads(r.stdout)["scenes"][0]
    assert any("near-duplicate" in w for w in s["warnings"])
