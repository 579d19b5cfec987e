"""Summarise a scene bundle: Gaussians, cameras, instances, text queries, provenance."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import JsonOption, QuietOption, Reporter, handle_errors


@handle_errors
def info(
    scene_dir: Path = typer.Argument(Path("."), help="Scene bundle directory (default: the current directory)."),
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    from siu3r.io import read_bundle, scene_json

    rep = Reporter(json_out, quiet)
    scene = read_bundle(scene_dir, load_views=False)
    data = scene_json(scene)
    data["bundle"] = str(scene_dir)
    data["cameras"] = len(scene.cameras)
    rows = [
        [
            i.id,
            i.class_name,
            "thing" if i.is_thing else "stuff",
            f"{i.score:.2f}",
            i.num_gaussians,
            " ".join(f"{c:.2f}" for c in i.centroid),
        ]
        for i in scene.instances
    ]
    rep.table(
        f"{scene_dir}: {scene.num_gaussians} Gaussians, {len(scene.cameras)} cameras",
        ["id", "class", "type", "score", "gaussians", "centroid"],
        rows,
    )
    rep.result(
        data,
        f"{scene_dir}: {scene.num_gaussians} Gaussians (SH degree {scene.gaussians.sh_degree}), "
        f"{len(scene.cameras)} cameras, {len(scene.instances)} instances",
    )
