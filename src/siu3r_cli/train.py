"""Train SIU3R: the paper's losses and schedule, exact resume, and multi-GPU / multi-node DDP via torchrun.

Examples:
  siu3r train --config tiny --data data/synthetic --out runs/tiny
  siu3r train --resume runs/tiny
  torchrun --nproc_per_node 8 -m siu3r_cli train --config large --data data/scannet --out runs/large \\
      --init MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth --init coco_seg.ckpt
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from siu3r.train import RECIPES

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


@handle_errors
def train(
    config: Optional[str] = typer.Option(None, "--config", help=f"Recipe ({', '.join(RECIPES)}) or a JSON file."),
    data: Optional[Path] = typer.Option(None, "--data", help="Processed dataset (ScanNet layout or synthetic)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Run directory (checkpoints, metrics, previews)."),
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue this run directory exactly."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Override the number of optimisation steps."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Per-process batch size."),
    init: Optional[List[Path]] = typer.Option(
        None,
        "--init",
        help="Initialise from DUSt3R/MASt3R, the COCO "
        "segmentation checkpoint, the authors' release or ours, a file or a "
        "name (mast3r-init, coco-seg-init; repeatable).",
    ),
    settings: Optional[List[str]] = typer.Option(None, "--set", help="Override a config key: KEY=JSON_VALUE."),
    device: str = DeviceOption,
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    from siu3r import train as jobs

    rep = Reporter(json_out, quiet)
    if resume is None and (config is None or data is None or out is None):
        fail("give --config, --data and --out (or --resume RUN_DIR)")
    overrides = jobs.config_overrides(settings or [], steps, batch_size, init or [])
    log = _EventLog(rep, not quiet)
    try:
        if resume is not None:
            res = jobs.resume(
                resume, overrides, data_dir=data, overwrite=overwrite, device=resolve_device(device), log=log
            )
        else:
            res = jobs.train(
                jobs.load_train_config(config, overrides),
                data,
                out,
                overwrite=overwrite,
                device=resolve_device(device),
                log=log,
            )
    finally:
        log.stop()
    if res.is_main:  # under torchrun, rank 0 reports the run
        rep.result(res.to_json(), f"trained {res.steps_done} steps; model: {res.run_dir / 'model.safetensors'}")


class _EventLog:
    """The training loop's events as progress: a live bar on a terminal (from the first step), lines in logs."""

    def __init__(self, rep: Reporter, show: bool):
        self.rep, self.show, self.bar = rep, show, None

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()

    def _progress(self, d: dict, terms: str) -> None:
        if self.bar is None and self.rep.is_tty:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total}"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[terms]}"),
                transient=False,
            )
            self.task = self.bar.add_task("training", total=d["total_steps"], terms="")
            self.bar.start()
        if self.bar is not None:
            self.bar.update(self.task, completed=d["step"], terms=terms)
        else:
            self.rep.info(f"step {d['step']}/{d['total_steps']} {terms}")

    def __call__(self, d: dict) -> None:
        if not self.show:
            return
        rep, ev = self.rep, d.get("event")
        if ev == "log":
            terms = " ".join(
                f"{k}={d[k]:.4g}"
                for k in ("total", "photometric", "mask", "continuity", "text", "pointmap", "lpips")
                if k in d
            )
            self._progress(d, f"{terms} ({d['step_s']:.2f}s/step, {d['samples_per_s']:.2f} samples/s)")
        elif ev == "validation":
            rep.info(
                f"validation at step {d['step']}: PSNR {d['val_psnr']:.2f}, AbsRel {d['val_absrel']:.3f}, "
                f"pixel accuracy {d['val_pixel_acc']:.3f}"
            )
        elif ev == "checkpoint":
            rep.info(f"checkpoint {d['path']}")
        elif ev == "resume":
            rep.info(f"resumed from {d['checkpoint']} (step {d['step']})")
        elif ev == "skip":
            rep.warn(f"step {d['step']} skipped ({d['skip_reason']}; {d['consecutive_skips']} in a row)")
        elif ev == "warning":
            rep.warn(d["message"])
        elif ev == "init":
            rep.info(f"initialised from {d['path']}: {d['report']}")
