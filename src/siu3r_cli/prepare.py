"""``siu3r prepare``: raw ScanNet / ScanRefer / synthetic rooms -> the processed dataset layout.

Parsing, progress and summaries only; the work is in ``siu3r.data``.
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import List, Optional

import typer

from siu3r import BadInputError
from siu3r_cli.common import JsonOption, QuietOption, Reporter, handle_errors

app = typer.Typer(help="Build the processed dataset layout: from raw ScanNet (+ ScanRefer) or synthetic rooms.",
                  no_args_is_help=True, add_completion=False)


def _prepare_one(args: tuple) -> dict:
    from siu3r.data import prepare_scene

    raw_scene, out_scene, table, size, frame_skip = args
    try:
        return prepare_scene(raw_scene, out_scene, table, size=size, frame_skip=frame_skip).to_json()
    except BadInputError as exc:  # carried back with the result (picklable: BadInputError.__reduce__), raised in
        return {"error": exc}     # the parent so that the first bad scene stops the run with its own message


def _raise_errors(summary: dict) -> dict:
    if "error" in summary:
        raise summary["error"]
    return summary


@app.command("scannet")
@handle_errors
def scannet(
    raw_dir: Path = typer.Argument(..., help="ScanNet release folder (with scans/ and the label table) or a scans/ folder."),
    out: Path = typer.Option(..., "--out", help="Processed dataset folder (scenes go to OUT/<split>/)."),
    split: str = typer.Option("train", "--split", help="train | val (val also (re)writes val_pair.json)."),
    scenes: Optional[List[str]] = typer.Option(None, "--scenes", help="Scene names (repeat); default: the split list or all."),
    frame_skip: int = typer.Option(10, "--frame-skip", min=1, help="Keep every K-th raw frame."),
    size: int = typer.Option(256, "--size", min=16, help="Output crop size in pixels (the paper: 256)."),
    labels: Optional[Path] = typer.Option(None, "--labels", help="scannetv2-labels.combined.tsv (default: found in RAW_DIR)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Scenes converted in parallel."),
    pairs_per_scene: int = typer.Option(6, "--pairs-per-scene", min=1, help="Validation pairs sampled per val scene."),
    seed: int = typer.Option(0, "--seed", help="Seed of the validation pair sampling."),
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    """Convert raw ScanNet scenes (.sens or exported frames + 2-D label zips) into the processed layout."""
    from siu3r.data import discover_scenes, find_label_table, read_label_table, write_val_pairs
    from siu3r.io import check_not_input, check_output_writable

    rep = Reporter(json_out, quiet)
    check_not_input(out, [raw_dir, labels], may_hold_inputs=True)  # scenes are added to OUT, never to the raw data
    check_output_writable(out)
    if split not in ("train", "val"):
        raise BadInputError(None, f"--split must be train or val, got {split!r}")
    if not raw_dir.exists():
        raise BadInputError(raw_dir, "raw ScanNet folder not found")
    scans, names = discover_scenes(raw_dir, split, scenes)
    table = read_label_table(find_label_table(raw_dir, labels))
    jobs = [(scans / n, out / split / n, table, size, frame_skip) for n in names]
    summaries = []
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            for s in rep.progress(ex.map(_prepare_one, jobs), total=len(jobs), description="scenes"):
                summaries.append(_raise_errors(s))
    else:
        for j in rep.progress(jobs, total=len(jobs), description="scenes"):
            summaries.append(_raise_errors(_prepare_one(j)))
    for s in summaries:
        for w in s.get("warnings", []):
            rep.warn(w)
    pairs = write_val_pairs(out, "val", pairs_per_scene, seed) if split == "val" else None
    rep.table("prepared scenes", ["scene", "frames", "bad poses", "bad frames", "seconds", "status"],
              [[s["scene"], s["frames_written"], s["frames_skipped_pose"], s["frames_skipped_other"], s["seconds"],
                "skipped (done)" if s["skipped_existing"] else "ok"] for s in summaries])
    result = {"out": str(out), "split": split, "scenes": summaries,
              "val_pairs": None if pairs is None else len(pairs)}
    rep.result(result, f"prepared {len(summaries)} scene(s) into {out / split}"
               + (f"; {len(pairs)} validation pairs" if pairs is not None else ""))


@app.command("scanrefer")
@handle_errors
def scanrefer(
    scanrefer_json: List[Path] = typer.Argument(..., help="ScanRefer JSON file(s) (e.g. the train and val files)."),
    data: Path = typer.Option(..., "--data", help="Processed dataset folder (from `prepare scannet`)."),
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    """Build train/val_refer_seg_data.json and val_refer_pair.json from ScanRefer descriptions."""
    from siu3r.data import read_scanrefer, write_refer_files

    rep = Reporter(json_out, quiet)
    if not data.is_dir():
        raise BadInputError(data, "processed dataset folder not found")
    with rep.stage("reading ScanRefer"):
        texts = read_scanrefer(scanrefer_json)
    with rep.stage("matching objects to panoptic instances"):
        counts = write_refer_files(data, texts)
    rep.result({"data": str(data), **counts},
               f"refer files written: train {counts['train']['objects']} objects, val {counts['val']['objects']} "
               f"objects, {counts['val_refer_pairs']} val refer pairs")


@app.command("synthetic")
@handle_errors
def synthetic(
    out: Path = typer.Option(..., "--out", help="Output folder."),
    scenes: int = typer.Option(..., "--scenes", min=1, help="Number of rooms."),
    seed: int = typer.Option(0, "--seed", help="Dataset seed (scene i uses seed (S, i))."),
    size: int = typer.Option(256, "--size", min=16, help="Image size in pixels (square)."),
    frames: int = typer.Option(30, "--frames", min=12, help="Frames per room."),
    val_scenes: Optional[int] = typer.Option(None, "--val-scenes", min=0, help="Rooms put in val/ (default N//5, at least 1)."),
    raw: bool = typer.Option(False, "--raw", help="Write the raw ScanNet release layout instead (.sens, label zips, tsv)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Rooms rendered in parallel."),
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    """Procedural furnished rooms with exact depth, semantic and instance labels and referral sentences."""
    from siu3r.data import SyntheticConfig, generate_dataset, generate_raw_dataset
    from siu3r.io import check_output_writable

    rep = Reporter(json_out, quiet)
    check_output_writable(out)  # before any room is rendered
    cfg = SyntheticConfig(num_scenes=scenes, seed=seed, size=size, frames=frames, val_scenes=val_scenes)
    done = []

    def progress(s: dict) -> None:
        done.append(s)
        rep.info(f"scene {len(done)}/{scenes}: {s.get('scene')}"
                 + (" (already done)" if s.get("skipped_existing") else ""))

    if raw:
        result = generate_raw_dataset(out, cfg, progress=progress)
        rep.result({"out": str(out), "raw": True, **result},
                   f"wrote {scenes} raw ScanNet-style scene(s) to {out}")
        return
    result = generate_dataset(out, cfg, workers=workers, progress=progress)
    rep.table("synthetic scenes", ["scene", "room", "objects", "seconds"],
              [[s.get("scene"), s.get("room_type", "-"), s.get("objects", "-"), s.get("total_s", "-")]
               for s in result["scenes"]])
    rep.result({"out": str(out), "raw": False, **result},
               f"wrote {result['train_scenes']} train + {result['val_scenes']} val scene(s), "
               f"{result['val_pairs']} validation pairs, to {out}")


if __name__ == "__main__":  # pragma: no cover - `python -m siu3r_cli.prepare` until `siu3r prepare` is wired
    app()
