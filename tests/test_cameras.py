"""Cameras: intrinsics normalisation, crop/resize, COLMAP and nerfstudio round trips and axis conventions."""

import json

import numpy as np
import pytest
import torch

from siu3r_core.io.colmap import read_colmap_text, write_colmap_text
from siu3r_core.io.nerfstudio import read_transforms_json, write_transforms_json
from siu3r_core.types import Cameras, look_at, normalised_intrinsics, quat_to_rotmat, rigid_inverse


def random_cameras(v=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    ext = torch.eye(4).repeat(v, 1, 1)
    ext[:, :3, :3] = quat_to_rotmat(torch.randn(v, 4, generator=g))
    ext[:, :3, 3] = torch.randn(v, 3, generator=g)
    k = torch.tensor([[300.0, 0, 160.5], [0, 310.0, 120.25], [0, 0, 1]])
    return Cameras.from_pixel_intrinsics(ext, k, 320, 240)


def test_normalised_intrinsics():
    c = random_cameras()
    assert c.intrinsics[0, 0, 0].item() == pytest.approx(300 / 320)
    assert c.intrinsics[0, 1, 1].item() == pytest.approx(310 / 240)
    assert c.intrinsics[0, 0, 2].item() == pytest.approx(160.5 / 320)
    assert c.intrinsics[0, 1, 2].item() == pytest.approx(120.25 / 240)
    torch.testing.assert_close(
        c.pixel_intrinsics()[1], torch.tensor([[300.0, 0, 160.5], [0, 310.0, 120.25], [0, 0, 1]])
    )


def test_one_normalisation_for_one_or_many_matrices():
    k = torch.tensor([[300.0, 0, 160.5], [0, 310.0, 120.25], [0, 0, 1]])
    one = normalised_intrinsics(k, 320, 240)
    many = normalised_intrinsics(torch.stack([k, 2 * k]), torch.tensor([320, 640]), torch.tensor([240, 480]))
    torch.testing.assert_close(
        one, torch.tensor([[300 / 320, 0, 160.5 / 320], [0, 310 / 240, 120.25 / 240], [0, 0, 1]])
    )
    torch.testing.assert_close(many[1, :2], one[:2])  # twice K at twice the size: the same normalised rows
    torch.testing.assert_close(many[1, 2], 2 * one[2])
    assert torch.equal(k, torch.tensor([[300.0, 0, 160.5], [0, 310.0, 120.25], [0, 0, 1]]))  # input untouched
    torch.testing.assert_close(random_cameras().intrinsics[0], one)


def test_look_at_points_the_optical_axis_at_the_target():
    eye, target = np.array([1.0, -0.5, 0.2]), np.array([0.3, 0.1, 3.0])
    c2w = look_at(eye, target)
    r = c2w[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(c2w[:3, 3], eye)
    np.testing.assert_allclose(r[:, 2], (target - eye) / np.linalg.norm(target - eye))
    assert r[:, 1] @ np.array([0.0, 1.0, 0.0]) > 0.9  # image-down stays along +y (OpenCV)
    straight_down = look_at(np.zeros(3), np.array([0.0, 5.0, 0.0]))  # along ``down`` itself: still a rotation
    np.testing.assert_allclose(straight_down[:3, :3].T @ straight_down[:3, :3], np.eye(3), atol=1e-12)


def test_orbit_cameras_circle_view_0_and_look_at_the_depth_point():
    ref = random_cameras()
    orbit = ref.orbit(8, depth=2.0, radius_frac=0.25)
    assert len(orbit) == 8 and int(orbit.widths[0]) == 320 and int(orbit.heights[0]) == 240
    torch.testing.assert_close(orbit.intrinsics, ref.intrinsics[:1].expand(8, 3, 3))
    centres = orbit.centers().double().numpy()
    np.testing.assert_allclose(centres[:, 2], 0.0, atol=1e-7)
    np.testing.assert_allclose(np.abs(centres[:, 0]).max(), 0.5, rtol=1e-6)  # radius_frac * depth along x
    np.testing.assert_allclose(np.abs(centres[:, 1]).max(), 0.25, rtol=1e-6)  # half that along y
    target = np.array([0.0, 0.0, 2.0])
    for c2w in orbit.extrinsics.double().numpy():  # every optical axis passes through the target
        ray = target - c2w[:3, 3]
        np.testing.assert_allclose(c2w[:3, 2], ray / np.linalg.norm(ray), atol=1e-6)


def test_world_to_camera_is_inverse():
    c = random_cameras()
    torch.testing.assert_close(c.world_to_camera() @ c.extrinsics, torch.eye(4).expand(3, 4, 4), atol=1e-5, rtol=0)


def project(cam: Cameras, i, x):
    p = cam.world_to_camera()[i, :3, :3] @ x + cam.world_to_camera()[i, :3, 3]
    uv = cam.pixel_intrinsics()[i] @ (p / p[2])
    return uv[:2]


def test_crop_and_resize_keep_projection_exact():
    c = random_cameras(1)
    x = c.extrinsics[0, :3, :3] @ torch.tensor([0.1, -0.2, 2.0]) + c.extrinsics[0, :3, 3]
    uv = project(c, 0, x)
    cropped = c.cropped(left=40, top=10, width=240, height=200)
    torch.testing.assert_close(project(cropped, 0, x), uv - torch.tensor([40.0, 10.0]), atol=1e-4, rtol=0)
    assert int(cropped.widths[0]) == 240 and int(cropped.heights[0]) == 200
    resized = c.resized(160, 120)  # half size: pixel-centre convention, u' = u / 2 for continuous coordinates
    torch.testing.assert_close(project(resized, 0, x), uv / 2, atol=1e-4, rtol=0)


def test_relative_to_first():
    c = random_cameras()
    r = c.relative_to(0)
    torch.testing.assert_close(r.extrinsics[0], torch.eye(4), atol=1e-5, rtol=0)
    # relative pose between views is preserved
    torch.testing.assert_close(
        rigid_inverse(r.extrinsics[1]) @ r.extrinsics[2],
        rigid_inverse(c.extrinsics[1]) @ c.extrinsics[2],
        atol=1e-4,
        rtol=0,
    )


def test_colmap_round_trip_and_w2c(tmp_path):
    c = random_cameras()
    names = ["a.png", "b.png", "c.png"]
    write_colmap_text(tmp_path, c, names, points=np.zeros((2, 3)), colors=np.ones((2, 3)))
    back, bnames = read_colmap_text(tmp_path)
    assert bnames == names
    torch.testing.assert_close(back.extrinsics, c.extrinsics, atol=1e-5, rtol=0)
    torch.testing.assert_close(back.pixel_intrinsics(), c.pixel_intrinsics(), atol=1e-4, rtol=0)
    # images.txt stores world-to-camera: its translation is -R^T t of the camera-to-world pose
    line = [ln for ln in (tmp_path / "images.txt").read_text().splitlines() if ln and not ln.startswith("#")][0]
    t = torch.tensor([float(x) for x in line.split()[5:8]])
    torch.testing.assert_close(t, c.world_to_camera()[0, :3, 3], atol=1e-5, rtol=0)
    cam_line = [ln for ln in (tmp_path / "cameras.txt").read_text().splitlines() if not ln.startswith("#")][0]
    assert cam_line.split()[:4] == ["1", "PINHOLE", "320", "240"]
    assert (tmp_path / "points3D.txt").read_text().count("\n") == 4


def test_nerfstudio_round_trip_and_opengl_axes(tmp_path):
    c = random_cameras()
    write_transforms_json(tmp_path / "transforms.json", c, ["images/a.png", "images/b.png", "images/c.png"])
    data = json.loads((tmp_path / "transforms.json").read_text())
    m = torch.tensor(data["frames"][0]["transform_matrix"])
    # OpenGL camera looks down -z: its z axis is minus the OpenCV forward axis; y is flipped too
    torch.testing.assert_close(m[:3, 2], -c.extrinsics[0, :3, 2], atol=1e-6, rtol=0)
    torch.testing.assert_close(m[:3, 1], -c.extrinsics[0, :3, 1], atol=1e-6, rtol=0)
    torch.testing.assert_close(m[:3, 0], c.extrinsics[0, :3, 0], atol=1e-6, rtol=0)
    torch.testing.assert_close(m[:3, 3], c.extrinsics[0, :3, 3], atol=1e-6, rtol=0)
    assert data["frames"][0]["fl_x"] == pytest.approx(300.0)
    back, _ = read_transforms_json(tmp_path / "transforms.json")
    torch.testing.assert_close(back.extrinsics, c.extrinsics, atol=1e-5, rtol=0)
    torch.testing.assert_close(back.intrinsics, c.intrinsics, atol=1e-6, rtol=0)
