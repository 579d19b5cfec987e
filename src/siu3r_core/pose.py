"""Camera poses of the input views from the model's pixel-aligned Gaussian centres (PnP-RANSAC, OpenCV).

Each view's Gaussians are predicted per pixel, in the frame of view 0. Their centres and the pixel they came from
form 2D-3D correspondences, so the pose of view v in view 0's frame follows from PnP with view v's intrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class PoseEstimate:
    camera_to_world: np.ndarray  # [4, 4], OpenCV, in view 0's frame
    inliers: int
    correspondences: int
    reprojection_error_px: float  # median over inliers
    ok: bool
    note: str

    @property
    def summary(self) -> str:
        """One user-facing line that says which pose ``camera_to_world`` holds (what cameras.json stores)."""
        if self.ok:
            return self.note
        if self.inliers == 0:
            return f"pose estimation failed ({self.note}); identity pose used"
        return (
            f"pose estimation unreliable ({self.note}, under {MIN_INLIER_FRACTION:.0%}); the low-confidence "
            f"estimate is kept in cameras.json"
        )


MIN_INLIER_FRACTION = 0.2


def near_duplicate_views(images: np.ndarray, threshold: float = 0.01) -> list[tuple[int, int]]:
    """Pairs of views that are (almost) the same picture: PnP then invents a baseline between them.

    Args:
        images: [V, H, W, 3] or [V, 3, H, W] float in [0, 1] (the model inputs).
        threshold: mean absolute grey-level difference below which two views count as duplicates.
    Returns:
        (i, j) index pairs, i < j.
    """
    a = np.asarray(images, dtype=np.float32)
    if a.ndim == 4 and a.shape[1] == 3 and a.shape[-1] != 3:
        a = a.transpose(0, 2, 3, 1)
    grey = a.mean(-1)
    out = []
    for i in range(len(grey)):
        for j in range(i + 1, len(grey)):
            if grey[i].shape == grey[j].shape and float(np.abs(grey[i] - grey[j]).mean()) < threshold:
                out.append((i, j))
    return out


def pixel_grid(width: int, height: int) -> np.ndarray:
    """[H*W, 2] pixel centres (u + 0.5, v + 0.5), row-major: the order of the model's per-pixel outputs."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return np.stack([u.ravel(), v.ravel()], 1)


def estimate_pose(
    points: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    weights: np.ndarray | None = None,
    max_points: int = 4000,
    reproj_px: float = 2.0,
    seed: int = 0,
) -> PoseEstimate:
    """Pose of one view from its pixel-aligned 3D points.

    Args:
        points: [H*W, 3] predicted centres for the view's pixels (row-major), in the reference frame.
        K: [3, 3] pixel intrinsics of the view.
        weights: optional [H*W] confidence (e.g. opacity); the top points are preferred.
    """
    uv = pixel_grid(width, height)
    valid = np.isfinite(points).all(1)
    if weights is not None:
        valid &= weights > np.quantile(weights[valid], 0.25) if valid.any() else valid
    idx = np.nonzero(valid)[0]
    if len(idx) < 6:
        return PoseEstimate(np.eye(4), 0, len(idx), float("nan"), False, "too few valid points for PnP")
    rng = np.random.default_rng(seed)
    if len(idx) > max_points:
        idx = np.sort(rng.choice(idx, max_points, replace=False))
    obj = points[idx].astype(np.float64)
    img = uv[idx].astype(np.float64) - 0.5  # OpenCV's pixel centres are integers
    Kc = np.asarray(K, dtype=np.float64).copy()
    Kc[0, 2] -= 0.5
    Kc[1, 2] -= 0.5
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        obj, img, Kc, None, iterationsCount=1000, reprojectionError=reproj_px, confidence=0.999, flags=cv2.SOLVEPNP_EPNP
    )
    if not ok or inliers is None or len(inliers) < 6:
        return PoseEstimate(np.eye(4), 0, len(idx), float("nan"), False, "PnP-RANSAC found no consistent pose")
    inl = inliers.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], Kc, None, rvec, tvec)
    proj, _ = cv2.projectPoints(obj[inl], rvec, tvec, Kc, None)
    err = float(np.median(np.linalg.norm(proj.reshape(-1, 2) - img[inl], axis=1)))
    r, _ = cv2.Rodrigues(rvec)
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = r, tvec.ravel()
    c2w = np.linalg.inv(w2c)
    frac = len(inl) / len(idx)
    note = f"PnP-RANSAC: {len(inl)}/{len(idx)} inliers, median reprojection error {err:.2f} px"
    return PoseEstimate(c2w, len(inl), len(idx), err, frac >= MIN_INLIER_FRACTION, note)
