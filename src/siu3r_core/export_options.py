"""The options of each export format, declared once (``siu3r export`` builds its flags from them; the exporters in
``export.py`` take them). A format takes only its own options: any other is refused (``format_options``).

Light on purpose (no numpy, no torch): ``siu3r export --help`` reads it.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import ParameterError
from .options import Literal, check_choices, option, options_from

ColorBy = Literal["rgb", "semantic", "instance"]


@dataclass(frozen=True)
class _Labels:
    labels: bool = option(
        True,
        "Leave out the int32 semantic_label / instance_label columns, for readers that expect the plain INRIA layout.",
        negate="no-labels",
    )


@dataclass(frozen=True)
class _ShDegree:
    sh_degree: int = option(3, "Highest SH degree written.")

    def __post_init__(self) -> None:
        if not 0 <= self.sh_degree <= 4:
            raise ParameterError("sh_degree", f"{{sh_degree}} must be 0..4, got {self.sh_degree}")


@dataclass(frozen=True)
class PlyOptions(_Labels, _ShDegree):
    """``ply``: the Gaussians as the INRIA 3DGS PLY viewers read, with label columns."""


@dataclass(frozen=True)
class PlyDcOptions(_Labels):
    """``ply-dc``: the PLY with the DC colour only (SH degree 0)."""


@dataclass(frozen=True)
class InstancesOptions(_Labels, _ShDegree):
    """``instances``: one PLY per instance and per stuff class, and index.json."""


@dataclass(frozen=True)
class PointsOptions(_Labels):
    """``points``: a coloured point cloud (.ply or .glb) of the Gaussians' centres."""

    color_by: ColorBy = option("rgb")  # the help is the choices
    min_opacity: float = option(0.1, "Only Gaussians at least this opaque become points.", cli=False)

    def __post_init__(self) -> None:
        check_choices(self)


@dataclass(frozen=True)
class ColmapOptions:
    """``colmap``: cameras, images and confident points as a COLMAP text model (sparse/0)."""


@dataclass(frozen=True)
class NerfstudioOptions:
    """``nerfstudio``: transforms.json (OpenGL axes) and points3D.ply."""


@dataclass(frozen=True)
class MeshOptions:
    """``mesh``: a labelled triangle mesh (.ply, .glb or .obj) fused from rendered depth (TSDF)."""

    views: int | None = option(None, "Virtual cameras fused besides the input ones (default 12).")
    voxel_size: float | None = option(None, "TSDF voxel edge in scene units (default: the scene's longest side / 256).")
    trunc: float | None = option(None, "TSDF truncation distance (default: 4 voxels).")
    min_component: float | None = option(
        None, "Drop connected components with fewer than this fraction of the faces (default 0.01)."
    )


@dataclass(frozen=True)
class InstanceMeshesOptions(MeshOptions):
    """``instance-meshes``: one mesh per thing instance and per stuff class, each fused from its own Gaussians."""


FORMAT_OPTIONS: dict[str, type] = {
    "ply": PlyOptions,
    "ply-dc": PlyDcOptions,
    "instances": InstancesOptions,
    "points": PointsOptions,
    "colmap": ColmapOptions,
    "nerfstudio": NerfstudioOptions,
    "mesh": MeshOptions,
    "instance-meshes": InstanceMeshesOptions,
}
"""Every export format (in the order listed to users) -> its options."""

FORMATS = tuple(FORMAT_OPTIONS)


def format_options(fmt: str, **given):
    """The options of format ``fmt`` from the ``given`` ones (the rest default); an option ``fmt`` does not take,
    or an unknown format, is a ``ParameterError``."""
    if fmt not in FORMAT_OPTIONS:
        raise ParameterError("fmt", f"{{fmt}}: unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    return options_from(FORMAT_OPTIONS[fmt], given, fmt, "fmt")
