"""Export a scene bundle: viewer-ready PLY, per-instance PLYs, point clouds, COLMAP or nerfstudio cameras,
labelled meshes (one of the scene, or one per instance)."""
from __future__ import annotations

from pathlib import Path

import typer

from siu3r.export import FORMATS  # the names alone: no torch for `--help`

from .common import JsonOption, OverwriteOption, QuietOption, Reporter, fail, handle_errors


@handle_errors
def export(
    scene_dir: Path = typer.Argument(..., help="Scene bundle directory (contains scene.json)."),
    fmt: str = typer.Option(..., "--format", "-f", help=f"One of: {', '.join(FORMATS)}."),
    out: Path = typer.Option(..., "--out", "-o", help="Output file (ply, ply-dc, points; mesh: .ply, .glb or .obj) or directory."),
    sh_degree: int = typer.Option(3, "--sh-degree", help="Highest SH degree written (ply, instances)."),
    color_by: str = typer.Option("rgb", "--color-by", help="points: rgb | semantic | instance."),
    no_labels: bool = typer.Option(False, "--no-labels", help="Leave out the int32 semantic_label / "
                                   "instance_label columns (ply, ply-dc, instances, points .ply), for readers "
                                   "that expect the plain INRIA layout."),
    views: int = typer.Option(None, "--views", help="mesh, instance-meshes: virtual cameras fused besides the "
                              "input ones (default 12)."),
    voxel_size: float = typer.Option(None, "--voxel-size", help="mesh, instance-meshes: TSDF voxel edge in scene "
                                     "units (default: the scene's longest side / 256)."),
    trunc: float = typer.Option(None, "--trunc", help="mesh, instance-meshes: TSDF truncation distance "
                                "(default: 4 voxels)."),
    min_component: float = typer.Option(None, "--min-component", help="mesh, instance-meshes: drop connected "
                                        "components with fewer than this fraction of the faces (default 0.01)."),
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    from siu3r import read_bundle
    from siu3r.export import check_export_output, export_scene

    rep = Reporter(json_out, quiet)
    if fmt not in FORMATS:
        fail(f"--format: unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    if not 0 <= sh_degree <= 4:
        fail(f"--sh-degree must be 0..4, got {sh_degree}")
    check_export_output(scene_dir, fmt, out, overwrite)  # before the bundle is read
    with rep.stage("reading bundle"):
        scene = read_bundle(scene_dir)
    with rep.stage(f"exporting {fmt}"):
        res = export_scene(scene, scene_dir, fmt, out, overwrite=overwrite, sh_degree=sh_degree, color_by=color_by,
                           labels=not no_labels, views=views, voxel_size=voxel_size, trunc=trunc,
                           min_component=min_component)
    rep.result(res.to_json(), f"wrote {fmt} to {res.out}")
