"""Edit an understood scene bundle: remove, recolor, move, extract or duplicate instances (selected by --id,
--class or --text). The input bundle is never modified; without --out the result goes to a new sibling
directory whose name is printed."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path
from typing import Optional

import typer

from siu3r.options import (
    DuplicateOptions,
    ExtractOptions,
    MoveOptions,
    RecolorOptions,
    RemoveOptions,
    SelectionOptions,
)

from .common import DeviceOption, JsonOption, OverwriteOption, QuietOption, Reporter, handle_errors, resolve_device
from .options import expand_options, fields_of

app = typer.Typer(help=__doc__, no_args_is_help=True)

SceneArg = typer.Argument(Path("."), help="Scene bundle (default: the current directory).")
OutOpt = typer.Option(None, "--out", "-o", help="Output bundle (default: a new sibling directory).")


def _run(
    op: str,
    scene_dir: Path,
    selection: SelectionOptions,
    options,
    out: Optional[Path],
    overwrite: bool,
    json_out: bool,
    quiet: bool,
    device: str = "cpu",
) -> None:
    """One edit through the core (``siu3r.edit.run``), then its notes and summary."""
    from siu3r import edit

    rep = Reporter(json_out, quiet)
    refilling = isinstance(options, RemoveOptions) and options.refill
    with rep.stage("refilling") if refilling else nullcontext():
        res = edit.run(
            op,
            scene_dir,
            selection,
            options,
            out=out,
            overwrite=overwrite,
            device=resolve_device(device) if refilling else "cpu",
        )
    for h in res.holes:
        rep.info(f"hole in {h['view']}: {h['hole_pixels']} px ({100 * h['hole_fraction']:.1f}%)")
    for n in res.notes:
        rep.info(f"note: {n}")
    rep.result(
        res.to_json(op),
        f"{op}: instances {res.selected}; {res.gaussians_before} -> {res.gaussians_after} Gaussians; wrote {res.out}",
    )


@app.command("remove")
@handle_errors
@expand_options
def remove_cmd(
    scene_dir: Path = SceneArg,
    selection: SelectionOptions = fields_of(SelectionOptions),
    out: Optional[Path] = OutOpt,
    options: RemoveOptions = fields_of(RemoveOptions),
    device: str = DeviceOption,
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    """Drop the selected Gaussians."""
    _run("remove", scene_dir, selection, options, out, overwrite, json_out, quiet, device)


@app.command("recolor")
@handle_errors
@expand_options
def recolor_cmd(
    scene_dir: Path = SceneArg,
    selection: SelectionOptions = fields_of(SelectionOptions),
    out: Optional[Path] = OutOpt,
    options: RecolorOptions = fields_of(RecolorOptions),
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    """Change the colour of the selection."""
    _run("recolor", scene_dir, selection, options, out, overwrite, json_out, quiet)


@app.command("move")
@handle_errors
@expand_options
def move_cmd(
    scene_dir: Path = SceneArg,
    selection: SelectionOptions = fields_of(SelectionOptions),
    out: Optional[Path] = OutOpt,
    options: MoveOptions = fields_of(MoveOptions),
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    """Rigidly move the selection (SH rotated exactly)."""
    _run("move", scene_dir, selection, options, out, overwrite, json_out, quiet)


@app.command("extract")
@handle_errors
@expand_options
def extract_cmd(
    scene_dir: Path = SceneArg,
    selection: SelectionOptions = fields_of(SelectionOptions),
    out: Optional[Path] = OutOpt,
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    """Write only the selection as its own bundle (an object cut-out)."""
    _run("extract", scene_dir, selection, ExtractOptions(), out, overwrite, json_out, quiet)


@app.command("duplicate")
@handle_errors
@expand_options
def duplicate_cmd(
    scene_dir: Path = SceneArg,
    selection: SelectionOptions = fields_of(SelectionOptions),
    out: Optional[Path] = OutOpt,
    options: DuplicateOptions = fields_of(DuplicateOptions),
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    """Copy the selection with a new instance id, translated."""
    _run("duplicate", scene_dir, selection, options, out, overwrite, json_out, quiet)
