"""Labelled triangle meshes of a Gaussian scene: render depth, colour and labels from the input cameras and from
virtual cameras around them, fuse the depths into a truncated signed distance field (TSDF), extract the surface by
marching cubes, drop small floating components, and give every vertex the colour and the majority label of the
rendered pixels that see it.

The TSDF is our own (numpy) on a narrow band of voxels around the rendered surfaces, extracted with
``skimage.measure.marching_cubes``; docs/MESH.md compares it with Open3D's and says why it was chosen.

All geometry is in the bundle's frame (OpenCV axes, metres or the model's units); writers convert (io.mesh_files).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from .errors import BadInputError, ParameterError
from .types import Cameras, Gaussians, look_at

VOXELS_PER_EXTENT = 256  # default voxel size: the scene's longest side (2nd-98th percentile box) over this
TRUNC_VOXELS = 4.0  # default truncation distance in voxels
VIRTUAL_VIEWS = 12  # virtual cameras beyond the input ones
SCENE_CAP_DEG = 25.0  # virtual cameras of the whole scene turn at most this far from the mean input direction
SEGMENT_CAP_DEG = 60.0  # ... of one thing: wider, it is rendered alone, nothing occludes it
MIN_SEGMENT_GAUSSIANS = 50  # a segment with fewer Gaussians has no surface to fuse
MIN_COMPONENT_FRACTION = 0.01  # connected components with fewer faces than this fraction of all are floaters
OFF_SURFACE_VOXELS = 1.5  # a vertex this many voxels from every rendered surface point is no seen surface
EDGE_DEPTH_FRACTION = 0.03
FLAT_RATIO = 0.3  # a Gaussian whose shortest axis is under this fraction of the middle one is a surface splat
MAX_PLANE_SLOPE_COS = 0.1  # a splat's plane depth is extrapolated at most as for a plane this far from grazing
MIN_ALPHA = 0.5  # rendered pixels below this opacity see no surface
MAX_RENDER_SIDE = 512  # virtual views are rendered at most this many pixels wide / high
BYTES_PER_VOXEL = 24  # dense grid arrays (tsdf, weight, masks) plus marching cubes' working copies
MEMORY_FRACTION = 0.6  # of the available memory the dense grid may take


@dataclass
class MeshOptions:
    """Options of :func:`fuse_mesh`.

    Attributes:
        views: virtual cameras rendered besides the input cameras.
        voxel_size: TSDF voxel edge in scene units; None = the scene's longest side / ``VOXELS_PER_EXTENT``.
        trunc: truncation distance; None = ``TRUNC_VOXELS`` voxels.
        min_component: connected components with fewer than this fraction of the faces are removed.
        max_memory_bytes: the dense grid may use at most this much; None = a share of the available memory.
    """

    views: int = VIRTUAL_VIEWS
    voxel_size: float | None = None
    trunc: float | None = None
    min_component: float = MIN_COMPONENT_FRACTION
    max_memory_bytes: int | None = None


@dataclass
class FusedMesh:
    """A labelled triangle mesh.

    Attributes:
        vertices: [V, 3] float64, bundle frame. faces: [F, 3] int64 (counter-clockwise seen from outside).
        colors: [V, 3] uint8. semantic, instance: [V] int32 (0 = unlabeled).
        voxel_size, trunc: the fusion's. views: cameras fused. notes: what was dropped and why.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    voxel_size: float
    trunc: float
    views: int
    removed_components: int = 0
    notes: list[str] = field(default_factory=list)

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` with vertex colours and ``vertex_attributes`` semantic_label / instance_label."""
        import trimesh

        rgba = np.concatenate([self.colors, np.full((len(self.colors), 1), 255, np.uint8)], 1)
        mesh = trimesh.Trimesh(self.vertices, self.faces, vertex_colors=rgba, process=False)
        mesh.vertex_attributes["semantic_label"] = self.semantic.astype(np.int32)
        mesh.vertex_attributes["instance_label"] = self.instance.astype(np.int32)
        return mesh


# ------------------------------------------------------------------------------------------------ extents, sizes
def robust_box(means: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2nd-98th percentile box of [N, 3] points (a few stray Gaussians do not stretch it)."""
    return np.percentile(means, 2, axis=0), np.percentile(means, 98, axis=0)


def default_voxel_size(means: np.ndarray) -> float:
    lo, hi = robust_box(means)
    return float(max((hi - lo).max(), 1e-6) / VOXELS_PER_EXTENT)


def available_memory_bytes() -> int:
    """MemAvailable of /proc/meminfo (or the physical memory where there is none), capped by a cgroup limit."""
    avail = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
    except OSError:
        pass
    if avail is None:
        avail = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = open(path).read().strip()
        except OSError:
            continue
        if text.isdigit():
            avail = min(avail, int(text))
    return int(avail)


def grid_shape(lo: np.ndarray, hi: np.ndarray, voxel: float) -> tuple[int, int, int]:
    return tuple(int(math.ceil((h - lo_) / voxel)) + 1 for lo_, h in zip(lo, hi))  # type: ignore[return-value]


def check_grid_memory(shape: tuple[int, int, int], voxel: float, max_bytes: int | None) -> None:
    """Refuse a grid that would not fit (a ``ParameterError`` naming ``voxel_size``), before allocating it."""
    need = int(np.prod(np.asarray(shape, dtype=np.float64))) * BYTES_PER_VOXEL
    limit = int(available_memory_bytes() * MEMORY_FRACTION) if max_bytes is None else int(max_bytes)
    if need > limit or np.prod(np.asarray(shape, dtype=np.float64)) >= 2**31:
        raise ParameterError(
            "voxel_size",
            f"{{voxel_size}} {voxel:.4g} needs a {shape[0]}x{shape[1]}x{shape[2]} "
            f"grid ({need / 2**30:.1f} GiB) but only {limit / 2**30:.1f} GiB may be "
            f"used; choose a larger voxel size",
        )


# ---------------------------------------------------------------------------------------------------- cameras
def _cap_directions(axis: np.ndarray, n: int, cap_deg: float) -> np.ndarray:
    """``n`` unit vectors spread evenly (Fibonacci spiral) over the spherical cap of half-angle ``cap_deg`` about
    ``axis``; [n, 3]."""
    axis = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    k = np.arange(n) + 0.5
    cos_t = 1 - (1 - math.cos(math.radians(cap_deg))) * k / n
    sin_t = np.sqrt(np.clip(1 - cos_t**2, 0, 1))
    phi = k * math.pi * (3 - math.sqrt(5))
    return cos_t[:, None] * axis + sin_t[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)


def covering_cameras(
    cameras: Cameras, target: np.ndarray, n: int, cap_deg: float, distance: float | None = None
) -> Cameras:
    """``n`` virtual cameras looking at ``target`` [3] from directions within ``cap_deg`` of the input cameras'
    mean viewing direction, at the input cameras' mean distance (or ``distance``), with camera 0's intrinsics
    (rendered at most ``MAX_RENDER_SIDE`` pixels) and the input cameras' mean image-down direction."""
    c2w = cameras.extrinsics.double().cpu().numpy()
    centres = c2w[:, :3, 3]
    to_target = target[None] - centres
    dist = float(np.linalg.norm(to_target, axis=1).mean()) if distance is None else float(distance)
    mean_dir = (to_target / np.maximum(np.linalg.norm(to_target, axis=1, keepdims=True), 1e-9)).mean(0)
    if np.linalg.norm(mean_dir) < 1e-6:
        mean_dir = c2w[0, :3, 2]
    down = c2w[:, :3, 1].mean(0)
    dirs = _cap_directions(mean_dir, n, cap_deg)
    poses = np.stack([look_at(target - d * max(dist, 1e-3), target, down) for d in dirs])
    w, h = int(cameras.widths[0]), int(cameras.heights[0])
    s = min(1.0, MAX_RENDER_SIDE / max(w, h))
    w2, h2 = max(8, int(round(w * s))), max(8, int(round(h * s)))
    k = cameras.intrinsics[0].double().cpu().numpy()
    return Cameras(torch.from_numpy(poses).float(), torch.from_numpy(k).float().expand(n, 3, 3).clone(), w2, h2)


def _resized_to(cameras: Cameras, w: int, h: int) -> Cameras:
    """The cameras at one image size (intrinsics are normalised, so only the sizes change)."""
    return Cameras(cameras.extrinsics, cameras.intrinsics, w, h)


# ------------------------------------------------------------------------------------------------- rendering
@dataclass
class _Views:
    """Rendered views of one camera set: c2w [C, 4, 4], pixel K [C, 3, 3], rgb [C, H, W, 3] float, depth / valid
    [C, H, W], semantic / instance [C, H, W] int32."""

    c2w: np.ndarray
    K: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray


def _render_views(gaussians: Gaussians, cameras: Cameras, depth_edge: float) -> _Views:
    """Colour, depth and labels of ``gaussians`` in ``cameras`` (one size). Pixels blended across a depth jump
    larger than ``depth_edge`` (their depth lies between two surfaces) and faint pixels are invalid. Depth is
    each flat splat's plane depth, blended (``_plane_depth_channels``)."""
    from .render.labelled import id_channels, render_labelled

    n = len(gaussians)
    sem = gaussians.semantic_label if gaussians.semantic_label is not None else torch.zeros(n, dtype=torch.int32)
    ins = gaussians.instance_label if gaussians.instance_label is not None else torch.zeros(n, dtype=torch.int32)
    labels = id_channels(sem.cpu(), ins.cpu(), MIN_ALPHA)
    flat = _flat_normals(gaussians)
    k_pix = cameras.pixel_intrinsics().double()
    parts = []
    for c in range(len(cameras)):  # the plane-depth channels are per camera
        extra = _plane_depth_channels(gaussians.means.double(), flat, cameras.extrinsics[c].double(), k_pix[c])
        parts.append(render_labelled(gaussians, cameras[c], labels, extra=extra.float()))
    alpha = torch.cat([p.alpha for p in parts]).numpy()
    h, w = alpha.shape[1:]
    plane = torch.cat([p.extra for p in parts]).double().numpy()  # [C, H, W, 3], alpha-weighted sums
    ys, xs = np.mgrid[0:h, 0:w]
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = ((plane[..., 0] + (xs + 0.5) * plane[..., 1] + (ys + 0.5) * plane[..., 2]) / alpha).astype(np.float32)
    valid = (alpha >= MIN_ALPHA) & np.isfinite(depth) & (depth > 0)
    depth = np.where(valid, depth, np.float32(0))
    # a pixel next to a depth jump larger than depth_edge (or 3 % of the depth) blends two surfaces: its depth
    # lies on neither. The test is the depth's bend, not its spread: a plane seen at a grazing angle is kept
    valid &= ~_edge_pixels(depth, valid, np.maximum(depth_edge, EDGE_DEPTH_FRACTION * depth))
    return _Views(
        cameras.extrinsics.double().cpu().numpy(),
        cameras.pixel_intrinsics().double().cpu().numpy(),
        torch.cat([p.rgb for p in parts]).numpy().astype(np.float32),
        depth,
        valid,
        torch.cat([p.semantic for p in parts]).numpy(),
        torch.cat([p.instance for p in parts]).numpy(),
    )


def _flat_normals(gaussians: Gaussians) -> torch.Tensor:
    """[N, 3] world normal of each flat Gaussian (its shortest axis, where that is under ``FLAT_RATIO`` of the
    middle one), zero for the others."""
    from .types import quat_to_rotmat

    scales = gaussians.scales.detach().double()
    rot = quat_to_rotmat(gaussians.quats.detach().double())  # [N, 3, 3], columns = axes
    order = torch.argsort(scales, dim=1)
    shortest = order[:, 0]
    normal = rot.gather(2, shortest[:, None, None].expand(-1, 3, 1))[..., 0]
    s_sorted = scales.gather(1, order)
    flat = s_sorted[:, 0] < FLAT_RATIO * s_sorted[:, 1]
    return normal * flat[:, None]


def _plane_depth_channels(means: torch.Tensor, normals: torch.Tensor, c2w: torch.Tensor, k: torch.Tensor):
    """[N, 3] per-Gaussian channels (z0 - a u0 - b v0, a, b) whose alpha-blend gives a pixel's depth on the
    Gaussians' own planes, z(u, v) = z0 + a (u - u0) + b (v - v0), linearised about the projected centre (u0, v0).

    The rasterizer's expected depth gives every pixel a splat covers the splat centre's depth; on a slanted
    surface blended front to back with opacity ~1, the nearer neighbours dominate and the depth comes out short
    by a good part of a pixel's depth step (about 1 % of the depth on a floor seen at a grazing angle). Flat
    Gaussians carry their plane; others (zero normal) keep their centre depth (a = b = 0)."""
    w2c = torch.linalg.inv(c2w)
    mc = means @ w2c[:3, :3].T + w2c[:3, 3]
    nc = normals @ w2c[:3, :3].T
    z0 = mc[:, 2].clamp_min(1e-6)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    u0, v0 = fx * mc[:, 0] / z0 + cx, fy * mc[:, 1] / z0 + cy
    r0 = mc / z0[:, None]  # the ray through the centre, unit camera z
    ndr = (nc * r0).sum(1)
    # grazing planes (|n . r| small against |r|) have unbounded slopes: clamp them to MAX_PLANE_SLOPE
    lim = MAX_PLANE_SLOPE_COS * r0.norm(dim=1)
    ndr = torch.where(ndr.abs() < lim, torch.where(ndr < 0, -lim, lim), ndr)
    has = normals.abs().sum(1) > 0
    a = torch.where(has, -z0 * nc[:, 0] / (fx * ndr), torch.zeros_like(z0))
    b = torch.where(has, -z0 * nc[:, 1] / (fy * ndr), torch.zeros_like(z0))
    return torch.stack([z0 - a * u0 - b * v0, a, b], 1)


def _depth_bend(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[C, H, W] largest |d(p - e) + d(p + e) - 2 d(p)| over the 8 neighbour pairs e of each pixel whose both
    neighbours are valid: zero on any plane however slanted (the depth is each splat's plane depth), the jump's
    size next to a depth discontinuity. Pixels at the image border take 0 along the directions they lack."""
    out = np.zeros_like(depth)
    d = np.pad(depth, ((0, 0), (1, 1), (1, 1)))
    v = np.pad(valid, ((0, 0), (1, 1), (1, 1)))
    h, w = depth.shape[1:]
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = d[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        b = d[:, 1 - dy : 1 - dy + h, 1 - dx : 1 - dx + w]
        ok = v[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] & v[:, 1 - dy : 1 - dy + h, 1 - dx : 1 - dx + w]
        out = np.maximum(out, np.where(ok, np.abs(a + b - 2 * depth), 0))
    return out


def _edge_pixels(depth: np.ndarray, valid: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """[C, H, W] bool: pixels whose depth bends by more than ``limit`` (``_depth_bend``), and pixels that step by
    more than ``limit`` to such a neighbour: a blended pixel halfway down a jump does not bend itself, but both its
    neighbours do and it is on neither's surface (a pixel on a bent neighbour's own surface is kept)."""
    bent = valid & (_depth_bend(depth, valid) > limit)
    out = bent.copy()
    d = np.pad(depth, ((0, 0), (1, 1), (1, 1)))
    b = np.pad(bent, ((0, 0), (1, 1), (1, 1)))
    h, w = depth.shape[1:]
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                nb = d[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
                out |= b[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] & (np.abs(nb - depth) > limit)
    return out & valid


def _columns(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[M, 3] points as three contiguous float32 columns (column-wise products are ~5x faster than an [M, 3]
    matrix product with an inner dimension of 3)."""
    return tuple(np.ascontiguousarray(points[:, i], dtype=np.float32) for i in range(3))  # type: ignore[return-value]


def _project(views: _Views, c: int, cols: tuple[np.ndarray, np.ndarray, np.ndarray]):
    """Camera depth z [M], flat pixel index [M] int64 and in-image mask [M] of world points (``_columns``) in view
    ``c``."""
    w2c = np.linalg.inv(views.c2w[c])
    h, w = views.depth.shape[1:]
    proj = (views.K[c] @ w2c[:3]).astype(np.float32)  # rows: fx x + cx z, fy y + cy z, z (camera coordinates)
    x, y, zc = cols
    uz, vz, z = (proj[j, 0] * x + proj[j, 1] * y + proj[j, 2] * zc + proj[j, 3] for j in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(uz / z)
        v = np.floor(vz / z)
    inside = (z > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    pix = np.where(inside, v * w + u, 0).astype(np.int64)
    return z, pix, inside


def _surface_points(views: _Views) -> np.ndarray:
    """World points [P, 3] of every valid pixel of every view."""
    pts = []
    h, w = views.depth.shape[1:]
    ys, xs = np.mgrid[0:h, 0:w]
    for c in range(len(views.depth)):
        m = views.valid[c]
        d = views.depth[c][m].astype(np.float64)
        k = views.K[c]
        cam = np.stack([(xs[m] + 0.5 - k[0, 2]) / k[0, 0] * d, (ys[m] + 0.5 - k[1, 2]) / k[1, 1] * d, d], 1)
        pts.append(cam @ views.c2w[c][:3, :3].T + views.c2w[c][:3, 3])
    return np.concatenate(pts) if pts else np.zeros((0, 3))


# ------------------------------------------------------------------------------------------------------ fusion
def _fuse(views_list: list[_Views], voxel: float, trunc: float, max_memory_bytes: int | None):
    """TSDF on the band of voxels within ``trunc`` of any rendered surface point. Returns (tsdf volume [X, Y, Z]
    float32 with +1 where unobserved, marching-cubes mask [X, Y, Z] bool, grid origin [3]) or None."""
    from scipy.ndimage import binary_dilation

    pts = np.concatenate([_surface_points(v) for v in views_list])
    if len(pts) == 0:
        return None
    surface = pts
    lo = pts.min(0) - trunc - voxel
    hi = pts.max(0) + trunc + voxel
    shape = grid_shape(lo, hi, voxel)
    check_grid_memory(shape, voxel, max_memory_bytes)
    # the band, block-wise (as voxel hashing does): blocks of b^3 voxels (b voxels >= trunc) that hold a surface
    # point, grown by one block, so every voxel within trunc of a surface is in it
    b = max(1, int(math.ceil(trunc / voxel)))
    bshape = tuple(-(-s // b) for s in shape)
    bijk = np.floor((pts - lo) / (voxel * b)).astype(np.int64)
    blocks = np.zeros(bshape, dtype=bool)
    blocks[bijk[:, 0], bijk[:, 1], bijk[:, 2]] = True
    del bijk
    blocks = binary_dilation(blocks, structure=np.ones((3, 3, 3), bool))
    bidx = np.stack(np.nonzero(blocks), 1)
    del blocks
    offs = np.stack(np.meshgrid(*[np.arange(b)] * 3, indexing="ij"), -1).reshape(-1, 3)
    vijk = (bidx[:, None, :] * b + offs[None]).reshape(-1, 3)
    vijk = vijk[(vijk < np.asarray(shape)).all(1)]
    idx = np.ravel_multi_index(vijk.T, shape)
    centres = _columns(vijk * voxel + lo)
    del vijk, bidx
    tsdf = np.zeros(len(idx), np.float32)  # one per band voxel
    weight = np.zeros(len(idx), np.float32)
    for views in views_list:
        flat_depth = views.depth.reshape(len(views.depth), -1)
        flat_valid = views.valid.reshape(len(views.depth), -1)
        for c in range(len(views.depth)):
            z, pix, inside = _project(views, c, centres)
            d = flat_depth[c][pix]
            ok = inside & flat_valid[c][pix]
            sdf = d - z  # positive in front of the surface (free space), negative behind it
            ok &= sdf > -trunc  # far behind a surface nothing is known
            sel = np.flatnonzero(ok)
            val = np.minimum(sdf[sel] / trunc, 1.0)
            w_old = weight[sel]
            tsdf[sel] = (tsdf[sel] * w_old + val) / (w_old + 1)
            weight[sel] = w_old + 1
    vol = np.ones(shape, np.float32)
    seen = np.zeros(shape, bool)
    vol.reshape(-1)[idx] = tsdf
    seen.reshape(-1)[idx] = weight > 0
    # a cube is extracted only where all 8 corners were observed (no surface against unknown space)
    cube = seen[:-1, :-1, :-1].copy()
    for dx, dy, dz in ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 1, 1)):
        cube &= seen[dx : shape[0] - 1 + dx, dy : shape[1] - 1 + dy, dz : shape[2] - 1 + dz]
    mask = np.zeros(shape, bool)
    mask[:-1, :-1, :-1] = cube
    return vol, mask, lo, surface


def _off_surface_faces(verts: np.ndarray, faces: np.ndarray, surface: np.ndarray, voxel: float) -> np.ndarray:
    """[F] bool: faces with a vertex farther than ``OFF_SURFACE_VOXELS`` voxels from every rendered surface point.
    Behind a silhouette, the truncated band of one view meets another view's free space: their zero crossing is
    no surface any view saw (a "tail" behind edges); this drops it."""
    from scipy.spatial import cKDTree

    if len(faces) == 0:
        return np.zeros(0, bool)
    step = max(1, len(surface) // 2_000_000)  # a dense enough subset bounds the tree's cost
    d, _ = cKDTree(surface[::step].astype(np.float32)).query(verts.astype(np.float32), workers=-1)
    far = d > OFF_SURFACE_VOXELS * voxel * math.sqrt(step)
    return far[faces].any(1)


def _extract(vol: np.ndarray, mask: np.ndarray, lo: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    from skimage.measure import marching_cubes

    if not mask.any() or vol[mask].min() > 0 or vol[mask].max() < 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    # "descent" orients the faces towards the positive side, free space (where the cameras are)
    verts, faces, _, _ = marching_cubes(
        vol, level=0.0, spacing=(voxel, voxel, voxel), mask=mask, gradient_direction="descent", allow_degenerate=False
    )
    return verts.astype(np.float64) + lo, faces.astype(np.int64)


def _drop_small_components(verts: np.ndarray, faces: np.ndarray, min_fraction: float):
    """Remove connected components with fewer than ``min_fraction`` of the faces; (verts, faces, removed)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(faces) == 0:
        return verts, faces, 0
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(len(verts), len(verts)))
    n, comp = connected_components(graph, directed=False)
    face_comp = comp[faces[:, 0]]
    counts = np.bincount(face_comp, minlength=n)
    keep_comp = counts >= max(1.0, min_fraction * len(faces))
    keep_faces = keep_comp[face_comp]
    removed = int(((counts > 0) & ~keep_comp).sum())
    faces = faces[keep_faces]
    used = np.zeros(len(verts), bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return verts[used], remap[faces], removed


def _vertex_attributes(verts: np.ndarray, views_list: list[_Views], trunc: float, gaussians: Gaussians):
    """Colour [V, 3] uint8 (mean of the pixels that see a vertex) and semantic / instance [V] int32 (majority of
    their labels). A vertex no view sees (inside a crease) takes its nearest Gaussian's."""
    nv = len(verts)
    col_sum = np.zeros((nv, 3))
    col_n = np.zeros(nv)
    sem_votes, ins_votes = [], []
    vcols = _columns(verts)
    for views in views_list:
        c_count = len(views.depth)
        flat_depth = views.depth.reshape(c_count, -1)
        flat_valid = views.valid.reshape(c_count, -1)
        for c in range(c_count):
            z, pix, inside = _project(views, c, vcols)
            ok = inside & flat_valid[c][pix]
            ok &= np.abs(flat_depth[c][pix] - z) < trunc  # the pixel shows this vertex, not an occluder
            vi = np.flatnonzero(ok)
            p = pix[vi]
            col_sum[vi] += views.rgb[c].reshape(-1, 3)[p]
            col_n[vi] += 1
            sem_votes.append(np.stack([vi, views.semantic[c].reshape(-1)[p]], 1))
            ins_votes.append(np.stack([vi, views.instance[c].reshape(-1)[p]], 1))
    seen = col_n > 0
    colors = np.zeros((nv, 3))
    colors[seen] = col_sum[seen] / col_n[seen, None]
    semantic = _majority(np.concatenate(sem_votes) if sem_votes else np.zeros((0, 2), np.int64), nv)
    instance = _majority(np.concatenate(ins_votes) if ins_votes else np.zeros((0, 2), np.int64), nv)
    if (~seen).any() and len(gaussians):
        from scipy.spatial import cKDTree

        g_means = gaussians.means.detach().cpu().numpy().astype(np.float64)
        _, near = cKDTree(g_means).query(verts[~seen])
        colors[~seen] = np.clip(gaussians.colors_dc.detach().cpu().numpy()[near], 0, 1)
        if gaussians.semantic_label is not None:
            semantic[~seen] = gaussians.semantic_label.cpu().numpy()[near]
        if gaussians.instance_label is not None:
            instance[~seen] = gaussians.instance_label.cpu().numpy()[near]
    return (
        np.clip(np.round(colors * 255), 0, 255).astype(np.uint8),
        semantic.astype(np.int32),
        instance.astype(np.int32),
    )


def _majority(votes: np.ndarray, n: int) -> np.ndarray:
    """Per vertex the most frequent label of [K, 2] (vertex, label) votes (ties: the smaller label); 0 if none."""
    out = np.zeros(n, np.int64)
    if len(votes) == 0:
        return out
    labels, lab_idx = np.unique(votes[:, 1], return_inverse=True)
    counts = np.bincount(votes[:, 0] * len(labels) + lab_idx, minlength=n * len(labels)).reshape(n, len(labels))
    has = counts.sum(1) > 0
    out[has] = labels[counts[has].argmax(1)]
    return out


# ------------------------------------------------------------------------------------------------------- entry
def _checked_options(options: MeshOptions) -> None:
    if options.views < 0 or options.views > 1000:
        raise ParameterError("views", f"{{views}} must be 0..1000, got {options.views}")
    if options.voxel_size is not None and not (math.isfinite(options.voxel_size) and options.voxel_size > 0):
        raise ParameterError("voxel_size", f"{{voxel_size}} must be a positive number, got {options.voxel_size}")
    if options.trunc is not None and not (math.isfinite(options.trunc) and options.trunc > 0):
        raise ParameterError("trunc", f"{{trunc}} must be a positive number, got {options.trunc}")
    if not 0 <= options.min_component < 1:
        raise ParameterError("min_component", f"{{min_component}} must be in [0, 1), got {options.min_component}")


def fuse_mesh(
    gaussians: Gaussians,
    cameras: Cameras,
    options: MeshOptions | None = None,
    *,
    cap_deg: float = SCENE_CAP_DEG,
    target: np.ndarray | None = None,
    distance: float | None = None,
    what: str = "the scene",
) -> FusedMesh:
    """Fuse ``gaussians`` (with their labels) seen from ``cameras`` plus ``options.views`` virtual cameras into a
    labelled mesh.

    Args:
        gaussians: the Gaussians to mesh (renderable ones; see ``Scene.kept_gaussians``).
        cameras: [C] input cameras; virtual ones look at ``target`` (default: the Gaussians' median) from within
            ``cap_deg`` of their mean direction, at ``distance`` (default: theirs).
        what: how errors name this set of Gaussians.
    """
    options = options or MeshOptions()
    _checked_options(options)
    if len(gaussians) == 0:
        raise BadInputError(None, f"{what} has no Gaussians: there is no surface to mesh")
    if len(cameras) == 0:
        raise BadInputError(None, f"{what} has no cameras to render from")
    means = gaussians.means.detach().cpu().numpy().astype(np.float64)
    voxel = float(options.voxel_size) if options.voxel_size is not None else default_voxel_size(means)
    trunc = float(options.trunc) if options.trunc is not None else TRUNC_VOXELS * voxel
    if trunc < voxel:
        raise ParameterError(
            ("trunc", "voxel_size"), f"{{trunc}} ({trunc:.4g}) must be at least one voxel ({{voxel_size}} {voxel:.4g})"
        )
    lo, hi = robust_box(means)
    pad = 2 * trunc
    check_grid_memory(grid_shape(lo - pad, hi + pad, voxel), voxel, options.max_memory_bytes)
    g = gaussians.detach().to("cpu")
    target = np.median(means, axis=0) if target is None else np.asarray(target, np.float64)
    w, h = int(cameras.widths[0]), int(cameras.heights[0])
    inputs = _resized_to(cameras, w, h)  # one image size per render call
    views_list = [_render_views(g, inputs, trunc)]
    if options.views:
        virtual = covering_cameras(cameras, target, options.views, cap_deg, distance)
        views_list.append(_render_views(g, virtual, trunc))
    fused = _fuse(views_list, voxel, trunc, options.max_memory_bytes)
    notes: list[str] = []
    if fused is None:
        raise BadInputError(None, f"{what}: no rendered view shows a surface (all pixels transparent)")
    vol, mask, lo, surface = fused
    verts, faces = _extract(vol, mask, lo, voxel)
    del fused, vol, mask
    off = _off_surface_faces(verts, faces, surface, voxel)
    if off.any():
        notes.append(f"dropped {int(off.sum())} face(s) no rendered view saw (behind silhouettes)")
        faces = faces[~off]
    del surface
    verts, faces, removed = _drop_small_components(verts, faces, options.min_component)
    if removed:
        notes.append(f"removed {removed} floating component(s) under {options.min_component:.1%} of the faces")
    if len(faces) == 0:
        raise BadInputError(None, f"{what}: the fused distance field has no surface at voxel size {voxel:.4g}")
    colors, semantic, instance = _vertex_attributes(verts, views_list, trunc, g)
    return FusedMesh(
        verts, faces, colors, semantic, instance, voxel, trunc, sum(len(v.depth) for v in views_list), removed, notes
    )


# ---------------------------------------------------------------------------------------------------- scenes
@dataclass
class Segment:
    """One mesh of ``instance-meshes``: a thing instance, or all instances of one stuff class."""

    key: str  # file stem: instance_003_chair | stuff_wall
    instance_ids: list[int]
    class_id: int
    class_name: str
    is_thing: bool


def scene_mesh(scene, options: MeshOptions | None = None) -> FusedMesh:
    """The whole scene's labelled mesh (the renderable Gaussians seen from the scene's cameras)."""
    g = scene.kept_gaussians
    return fuse_mesh(g, scene.cameras, options, what="the scene")


def scene_segments(scene) -> list[Segment]:
    """Thing instances one by one, stuff instances merged per class, in id order (unlabeled Gaussians: none)."""
    g = scene.kept_gaussians
    if g.instance_label is None:
        return []
    present = sorted(int(i) for i in np.unique(g.instance_label.cpu().numpy()) if i > 0)
    by_id = {i.id: i for i in scene.instances}
    sem = g.semantic_label.cpu().numpy() if g.semantic_label is not None else None
    ins = g.instance_label.cpu().numpy()
    things, stuff = [], {}
    for iid in present:
        info = by_id.get(iid)
        if info is not None:
            cid, name, thing = info.class_id, info.class_name, info.is_thing
        else:  # an id without a table entry: its Gaussians' majority class
            vals, counts = np.unique(sem[ins == iid], return_counts=True) if sem is not None else ([0], [1])
            cid = int(vals[int(np.argmax(counts))])
            known = 0 < cid <= scene.class_table.num_classes
            name = scene.class_table.by_id(cid).name if known else "unknown"
            thing = scene.class_table.by_id(cid).is_thing if known else True
        slug = "".join(ch if ch.isalnum() else "_" for ch in name.lower()).strip("_") or "unnamed"
        if thing:
            things.append(Segment(f"instance_{iid:03d}_{slug}", [iid], cid, name, True))
        elif cid in stuff:
            stuff[cid].instance_ids.append(iid)
        else:
            stuff[cid] = Segment(f"stuff_{slug}", [iid], cid, name, False)
    return [*sorted(stuff.values(), key=lambda s: s.instance_ids[0]), *things]


def segment_gaussians(scene, segment: Segment) -> Gaussians:
    g = scene.kept_gaussians
    sel = torch.from_numpy(np.isin(g.instance_label.cpu().numpy(), segment.instance_ids))
    return g.filter(sel)


def segment_mesh(
    scene, segment: Segment, options: MeshOptions | None = None, min_gaussians: int = MIN_SEGMENT_GAUSSIANS
) -> FusedMesh:
    """One segment's mesh, fused from its own Gaussians only (what other objects hid from the input views is
    there): the input cameras plus virtual ones around the segment, at a distance that frames it; the voxel size
    defaults to the whole scene's, so the parts line up with ``scene_mesh``."""
    options = options or MeshOptions()
    g = segment_gaussians(scene, segment)
    if len(g) < min_gaussians:
        raise BadInputError(
            None, f"segment {segment.key} has {len(g)} Gaussians, fewer than the {min_gaussians} a surface needs"
        )
    means = g.means.detach().cpu().numpy().astype(np.float64)
    lo, hi = robust_box(means)
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    k = scene.cameras.intrinsics[0].double()
    half_fov = math.atan(0.5 / float(max(k[0, 0], k[1, 1])))  # the narrower side
    distance = radius / math.tan(half_fov) * 1.1
    if options.voxel_size is None:
        whole = scene.kept_gaussians.means.detach().cpu().numpy().astype(np.float64)
        options = MeshOptions(
            options.views, default_voxel_size(whole), options.trunc, options.min_component, options.max_memory_bytes
        )
    # stuff (walls, floors) is a sheet seen from one side: virtual views stay on the inputs' side of it
    cap = SEGMENT_CAP_DEG if segment.is_thing else SCENE_CAP_DEG
    return fuse_mesh(
        g, scene.cameras, options, cap_deg=cap, target=(lo + hi) / 2, distance=distance, what=f"segment {segment.key}"
    )
