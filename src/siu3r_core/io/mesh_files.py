"""Labelled triangle meshes to PLY, GLB and OBJ (layouts: docs/FORMAT.md, "Meshes"). Every write is atomic.

- PLY (binary): vertex x y z (float32, bundle frame), red green blue (uchar), semantic_label instance_label
  (int32); face vertex_indices.
- GLB: glTF 2.0 (+Y up: the bundle's OpenCV axes turned 180 degrees about x), COLOR_0, and the labels as the
  application-specific vertex attributes _SEMANTIC and _INSTANCE (float32, whole numbers).
- OBJ: ``v x y z r g b`` (colours in [0, 1], bundle frame) and one group per instance (``g instance_<id>_<class>``,
  a face takes the label most of its vertices carry); a comment line per group gives its semantic and instance ids.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from ..classes import ClassTable
from ..errors import BadInputError
from .atomic import atomic_path
from .ownership import mark_glb

MESH_PLY_COMMENT = "siu3r labelled mesh"  # "comment siu3r ...": how a later --overwrite knows the file is ours
OBJ_HEADER = "# siu3r labelled mesh"

MESH_SUFFIXES = (".ply", ".glb", ".obj")
OPENCV_TO_GLTF = np.array([1.0, -1.0, -1.0])  # 180 degrees about x: (x, y, z) -> (x, -y, -z), +Y up


def write_mesh_ply(
    path: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    semantic: np.ndarray,
    instance: np.ndarray,
) -> None:
    """vertices [V, 3], faces [F, 3], colors [V, 3] uint8, semantic / instance [V] int."""
    v = np.zeros(
        len(vertices),
        dtype=[
            ("x", "f4"),
            ("y", "f4"),
            ("z", "f4"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
            ("semantic_label", "i4"),
            ("instance_label", "i4"),
        ],
    )
    v["x"], v["y"], v["z"] = np.asarray(vertices, np.float32).T
    v["red"], v["green"], v["blue"] = np.asarray(colors, np.uint8).T
    v["semantic_label"], v["instance_label"] = semantic, instance
    f = np.empty(len(faces), dtype=[("vertex_indices", "i4", (3,))])
    f["vertex_indices"] = np.asarray(faces, np.int32)
    with atomic_path(path) as tmp:
        PlyData(
            [PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")],
            byte_order="<",
            comments=[MESH_PLY_COMMENT],
        ).write(str(tmp))


def gltf_mesh_bytes(
    vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, semantic: np.ndarray, instance: np.ndarray
) -> bytes:
    """A GLB of the mesh in glTF axes with COLOR_0, _SEMANTIC and _INSTANCE."""
    import trimesh

    rgba = np.concatenate([np.asarray(colors, np.uint8), np.full((len(colors), 1), 255, np.uint8)], 1)
    mesh = trimesh.Trimesh(
        np.asarray(vertices, np.float64) * OPENCV_TO_GLTF,
        np.asarray(faces, np.int64),
        vertex_colors=rgba,
        process=False,
    )
    # trimesh writes vertex_attributes as glTF attributes under these names; float32 is what every reader takes
    mesh.vertex_attributes["_SEMANTIC"] = np.asarray(semantic, np.float32)
    mesh.vertex_attributes["_INSTANCE"] = np.asarray(instance, np.float32)
    return trimesh.Scene(mesh).export(file_type="glb", include_normals=False, tree_postprocessor=mark_glb)


def write_mesh_glb(path: str | Path, vertices, faces, colors, semantic, instance) -> None:
    data = gltf_mesh_bytes(vertices, faces, colors, semantic, instance)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def face_labels(faces: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """[F] the label most vertices of each face carry (all three differ: the first vertex's)."""
    a, b, c = (labels[faces[:, k]] for k in range(3))
    return np.where(b == c, b, a)


def _group_name(iid: int, sid: int, class_table: ClassTable | None) -> str:
    if iid <= 0:
        return "unlabeled"
    name = class_table.by_id(sid).name if class_table is not None and 0 < sid <= class_table.num_classes else "unknown"
    return f"instance_{iid:03d}_{name.replace(' ', '_')}"


def write_mesh_obj(
    path: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    semantic: np.ndarray,
    instance: np.ndarray,
    class_table: ClassTable | None = None,
) -> None:
    buf = io.StringIO()
    buf.write(f"{OBJ_HEADER}: v x y z r g b (OpenCV axes of the bundle), one group per instance\n")
    vals = np.concatenate([np.asarray(vertices, np.float64), np.asarray(colors, np.float64) / 255.0], 1)
    np.savetxt(buf, vals, fmt="v %.6f %.6f %.6f %.4f %.4f %.4f")
    f_ins = face_labels(faces, np.asarray(instance))
    f_sem = face_labels(faces, np.asarray(semantic))
    order = np.argsort(f_ins, kind="stable")
    ids, starts = np.unique(f_ins[order], return_index=True)
    bounds = list(starts) + [len(order)]
    for k, iid in enumerate(ids):
        sel = order[bounds[k] : bounds[k + 1]]
        sems, counts = np.unique(f_sem[sel], return_counts=True)
        sid = int(sems[np.argmax(counts)])
        buf.write(f"# group semantic_label {sid} instance_label {int(iid)}\n")
        buf.write(f"g {_group_name(int(iid), sid, class_table)}\n")
        np.savetxt(buf, faces[sel] + 1, fmt="f %d %d %d")
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


def write_mesh(
    path: str | Path, vertices, faces, colors, semantic, instance, class_table: ClassTable | None = None
) -> None:
    """Write by ``path``'s suffix (.ply, .glb or .obj)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        write_mesh_ply(path, vertices, faces, colors, semantic, instance)
    elif suffix == ".glb":
        write_mesh_glb(path, vertices, faces, colors, semantic, instance)
    elif suffix == ".obj":
        write_mesh_obj(path, vertices, faces, colors, semantic, instance, class_table)
    else:
        raise BadInputError(path, f"a mesh is written as {', '.join(MESH_SUFFIXES)}; choose one of those extensions")
