"""Exporters (``siu3r export``): a bundle to viewer PLYs, per-instance PLYs, point clouds, COLMAP, nerfstudio,
labelled meshes (``mesh``, ``instance_meshes``: trimesh objects)."""

from ._lazy import lazy_module

EXPORTS = {
    "siu3r_core.export_options": (
        "FORMATS",
        "FORMAT_OPTIONS",
        "format_options",
        "PlyOptions",
        "PlyDcOptions",
        "InstancesOptions",
        "PointsOptions",
        "ColmapOptions",
        "NerfstudioOptions",
        "MeshOptions",
        "InstanceMeshesOptions",
    ),
    "siu3r_core.export": ("export_scene", "EXPORTERS", "check_export_output", "mesh", "instance_meshes"),
}
lazy_module(__name__, EXPORTS, globals())
