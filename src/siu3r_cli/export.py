"""Export a scene bundle: viewer-ready PLY, per-instance PLYs, point clouds, COLMAP or nerfstudio cameras,
labelled meshes (one of the scene, or one per instance)."""

from __future__ import annotations

from pathlib import Path

import typer

from siu3r.options import FORMAT_OPTIONS, FORMATS, option_fields

from .common import JsonOption, OverwriteOption, QuietOption, Reporter, handle_errors
from .options import expand_options, given_fields_of


def _formats_taking(name: str) -> str:
    """The formats that take the option ``name`` (its help says which)."""
    return ", ".join(fmt for fmt, cls in FORMAT_OPTIONS.items() if any(f.name == name for f, _ in option_fields(cls)))


@handle_errors
@expand_options(where=_formats_taking)
def export(
    scene_dir: Path = typer.Argument(..., help="Scene bundle directory (contains scene.json)."),
    fmt: str = typer.Option(..., "--format", "-f", help=f"One of: {', '.join(FORMATS)}."),
    out: Path = typer.Option(
        ..., "--out", "-o", help="Output file (ply, ply-dc, points; mesh: .ply, .glb or .obj) or directory."
    ),
    options: dict = given_fields_of(*FORMAT_OPTIONS.values()),
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    from siu3r import read_bundle
    from siu3r.export import check_export_output, export_scene, format_options

    rep = Reporter(json_out, quiet)
    opts = format_options(fmt, **options)  # an option the format does not take: exit 2 naming both
    check_export_output(scene_dir, fmt, out, overwrite)  # before the bundle is read
    with rep.stage("reading bundle"):
        scene = read_bundle(scene_dir)
    with rep.stage(f"exporting {fmt}"):
        res = export_scene(scene, scene_dir, fmt, out, overwrite=overwrite, options=opts)
    rep.result(res.to_json(), f"wrote {fmt} to {res.out}")
