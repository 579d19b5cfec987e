"""Exporters (``siu3r export``): a bundle to viewer PLYs, per-instance PLYs, point clouds, COLMAP, nerfstudio,
labelled meshes (``mesh``, ``instance_meshes``: trimesh objects)."""
from ._lazy import lazy_exports

_EXPORTS = {
    "export_scene": ("siu3r_core.export", "export_scene"),
    "EXPORTERS": ("siu3r_core.export", "EXPORTERS"),
    "check_export_output": ("siu3r_core.export", "check_export_output"),
    "mesh": ("siu3r_core.export", "mesh"),
    "instance_meshes": ("siu3r_core.export", "instance_meshes"),
    "FORMAT_OPTIONS": ("siu3r_core.export_options", "FORMAT_OPTIONS"),
    "format_options": ("siu3r_core.export_options", "format_options"),
    "PlyOptions": ("siu3r_core.export_options", "PlyOptions"),
    "PlyDcOptions": ("siu3r_core.export_options", "PlyDcOptions"),
    "InstancesOptions": ("siu3r_core.export_options", "InstancesOptions"),
    "PointsOptions": ("siu3r_core.export_options", "PointsOptions"),
    "ColmapOptions": ("siu3r_core.export_options", "ColmapOptions"),
    "NerfstudioOptions": ("siu3r_core.export_options", "NerfstudioOptions"),
    "MeshOptions": ("siu3r_core.export_options", "MeshOptions"),
    "InstanceMeshesOptions": ("siu3r_core.export_options", "InstanceMeshesOptions"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
