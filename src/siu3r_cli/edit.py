"""Edit an understood scene bundle: remove, recolor, move, extract or duplicate instances (selected by --id,
--class or --text). The input bundle is never modified; without --out the result goes to a new sibling
directory whose name is printed."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import (
    DeviceOption,
    JsonOption,
    OverwriteOption,
    QuietOption,
    Reporter,
    fail,
    handle_errors,
    resolve_device,
)

app = typer.Typer(help=__doc__, no_args_is_help=True)

SceneArg = typer.Argument(Path("."), help="Scene bundle (default: the current directory).")
IdOpt = typer.Option(None, "--id", help="Instance id (repeatable).")
ClassOpt = typer.Option(None, "--class", help="Every instance of this class.")
TextOpt = typer.Option(None, "--text", help="The instance a sentence refers to.")
OutOpt = typer.Option(None, "--out", "-o", help="Output bundle (default: a new sibling directory).")


def _load(scene_dir: Path, ids, class_name, text):
    from siu3r import read_bundle, select

    scene = read_bundle(scene_dir)
    sel = select(scene, scene_dir, list(ids or []), class_name, text)
    return scene, sel


def _report(rep: Reporter, res, op: str) -> None:
    for n in res.notes:
        rep.info(f"note: {n}")
    rep.result(res.to_json(op), f"{op}: instances {res.selected}; {res.gaussians_before} -> {res.gaussians_after} Gaussians; "
                     f"wrote {res.out}")


def _out(scene_dir: Path, out: Optional[Path], op: str, overwrite: bool) -> Path:
    """The output bundle, checked before any work: never the input bundle (nor a path holding it or inside it);
    an existing path only with --overwrite and only if it is a previous bundle."""
    from siu3r import edit
    from siu3r.io import check_output

    target = edit.default_out(scene_dir, op) if out is None else out
    check_output(target, overwrite, "bundle", inputs=[scene_dir])
    return target


@app.command("remove")
@handle_errors
def remove_cmd(scene_dir: Path = SceneArg, ids: Optional[List[int]] = IdOpt, class_name: Optional[str] = ClassOpt,
               text: Optional[str] = TextOpt, out: Optional[Path] = OutOpt,
               refill: bool = typer.Option(False, "--refill", help="Inpaint the holes in the input views and "
                                           "re-run inference on them (the paper's appendix recipe)."),
               checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Model file or name for "
                                                         "--refill (default: the one that made the bundle)."),
               inpaint: str = typer.Option("telea", "--inpaint", help="--refill method: telea | ns (OpenCV)."),
               device: str = DeviceOption,
               overwrite: bool = OverwriteOption, json_out: bool = JsonOption, quiet: bool = QuietOption) -> None:
    """Drop the selected Gaussians."""
    from siu3r import edit

    rep = Reporter(json_out, quiet)
    target = _out(scene_dir, out, "remove", overwrite)
    scene, sel = _load(scene_dir, ids, class_name, text)
    if not refill:
        res = edit.finish(scene, edit.remove(scene.gaussians, sel), "remove", {}, sel, target, overwrite)
        _report(rep, res, "remove")
        return
    with rep.stage("refilling"):
        res = edit.refill(scene, sel, scene_dir, target, checkpoint=checkpoint,
                          device=resolve_device(device), method=inpaint, overwrite=overwrite)
    for h in res.holes:
        rep.info(f"hole in {h['view']}: {h['hole_pixels']} px ({100 * h['hole_fraction']:.1f}%)")
    _report(rep, res, "remove")


@app.command("recolor")
@handle_errors
def recolor_cmd(scene_dir: Path = SceneArg, ids: Optional[List[int]] = IdOpt, class_name: Optional[str] = ClassOpt,
                text: Optional[str] = TextOpt, out: Optional[Path] = OutOpt,
                color: Optional[str] = typer.Option(None, "--color", help="New colour #RRGGBB (shading kept)."),
                hue_shift: Optional[float] = typer.Option(None, "--hue-shift", help="Rotate the hue by DEG."),
                overwrite: bool = OverwriteOption, json_out: bool = JsonOption, quiet: bool = QuietOption) -> None:
    """Change the colour of the selection."""
    from siu3r import edit

    rep = Reporter(json_out, quiet)
    if (color is None) == (hue_shift is None):
        fail("recolor needs exactly one of --color or --hue-shift")
    if color is not None:
        edit.parse_hex_color(color)
    target = _out(scene_dir, out, "recolor", overwrite)
    scene, sel = _load(scene_dir, ids, class_name, text)
    g = edit.recolor(scene.gaussians, sel, color, hue_shift)
    res = edit.finish(scene, g, "recolor", {"color": color, "hue_shift": hue_shift}, sel,
                      target, overwrite)
    _report(rep, res, "recolor")


@app.command("move")
@handle_errors
def move_cmd(scene_dir: Path = SceneArg, ids: Optional[List[int]] = IdOpt, class_name: Optional[str] = ClassOpt,
             text: Optional[str] = TextOpt, out: Optional[Path] = OutOpt,
             translate: tuple[float, float, float] = typer.Option((0.0, 0.0, 0.0), "--translate",
                                                                  help="X Y Z in scene units."),
             rotate_deg: tuple[float, float, float] = typer.Option((0.0, 0.0, 0.0), "--rotate-deg",
                                                                   help="RX RY RZ degrees (x first)."),
             around: str = typer.Option("centroid", "--around", help="centroid | origin"),
             snap_to_floor: bool = typer.Option(False, "--snap-to-floor", help="Rest it on the floor plane."),
             overwrite: bool = OverwriteOption, json_out: bool = JsonOption, quiet: bool = QuietOption) -> None:
    """Rigidly move the selection (SH rotated exactly)."""
    from siu3r import edit

    rep = Reporter(json_out, quiet)
    target = _out(scene_dir, out, "move", overwrite)
    scene, sel = _load(scene_dir, ids, class_name, text)
    g, notes = edit.move(scene, sel, translate, rotate_deg, around, snap_to_floor)
    params = {"translate": list(translate), "rotate_deg": list(rotate_deg), "around": around,
              "snap_to_floor": snap_to_floor}
    res = edit.finish(scene, g, "move", params, sel, target, overwrite, notes)
    _report(rep, res, "move")


@app.command("extract")
@handle_errors
def extract_cmd(scene_dir: Path = SceneArg, ids: Optional[List[int]] = IdOpt, class_name: Optional[str] = ClassOpt,
                text: Optional[str] = TextOpt, out: Optional[Path] = OutOpt,
                overwrite: bool = OverwriteOption, json_out: bool = JsonOption, quiet: bool = QuietOption) -> None:
    """Write only the selection as its own bundle (an object cut-out)."""
    from siu3r import edit

    rep = Reporter(json_out, quiet)
    target = _out(scene_dir, out, "extract", overwrite)
    scene, sel = _load(scene_dir, ids, class_name, text)
    res = edit.finish(scene, edit.extract(scene.gaussians, sel), "extract", {}, sel,
                      target, overwrite)
    _report(rep, res, "extract")


@app.command("duplicate")
@handle_errors
def duplicate_cmd(scene_dir: Path = SceneArg, ids: Optional[List[int]] = IdOpt,
                  class_name: Optional[str] = ClassOpt, text: Optional[str] = TextOpt, out: Optional[Path] = OutOpt,
                  translate: tuple[float, float, float] = typer.Option(..., "--translate", help="X Y Z offset."),
                  overwrite: bool = OverwriteOption, json_out: bool = JsonOption, quiet: bool = QuietOption) -> None:
    """Copy the selection with a new instance id, translated."""
    from siu3r import edit

    rep = Reporter(json_out, quiet)
    target = _out(scene_dir, out, "duplicate", overwrite)
    scene, sel = _load(scene_dir, ids, class_name, text)
    g, mapping = edit.duplicate(scene.gaussians, sel, translate)
    res = edit.finish(scene, g, "duplicate", {"translate": list(translate), "new_ids": mapping}, sel,
                      target, overwrite,
                      [f"copy of {k} is instance {v}" for k, v in mapping.items()])
    _report(rep, res, "duplicate")
