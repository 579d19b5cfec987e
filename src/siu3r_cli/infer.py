"""Photos -> an understood 3D Gaussian scene bundle (labelled PLY, masks, depth, cameras, instances).

Needs at least 2 images of the same scene, or one video (its keyframes are chosen for sharpness, overlap and
parallax; --frames-at picks them by time). Under torchrun, a --batch list is shared among the ranks. Intrinsics
are in original-image pixels (--fx/--fy/--cx/--cy, one value for all images or one per image), or --fov, or a
file; else EXIF focal length; else a default field of view.
"""
from __future__ import annotations

import time
from datetime import datetime
from pathlib import Path
from typing import List, Optional

import typer

from .batch import SceneJob, parse_batch_file, parse_times
from .common import (
    DeviceOption,
    JsonOption,
    OverwriteOption,
    QuietOption,
    Reporter,
    error_message,
    fail,
    handle_errors,
    outputs_complete,
    quiet_precision_warning,
    report_precision,
    resolve_device,
)
from .view import check_viewer_installed, serve


def _default_out(first_image: Path) -> Path:
    return Path("siu3r_out") / f"{first_image.stem}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"


@handle_errors
def infer(
    images: Optional[List[Path]] = typer.Argument(None, help="Two or more images of one scene, or one video "
                                                  "(mp4, mov, avi, mkv, webm)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output bundle directory "
                                       "(default: a new siu3r_out/<image>-<time> directory)."),
    text: Optional[List[str]] = typer.Option(None, "--text", "-t", help="Referring sentence (repeatable)."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", "-c", help="Model file or name "
                                              "(`siu3r models`; default $SIU3R_CHECKPOINT, else the bundled tiny)."),
    config: Optional[str] = typer.Option(None, "--config", help="Model config for checkpoints without one: "
                                         "large | tiny."),
    fx: Optional[List[float]] = typer.Option(None, "--fx", help="Focal length x in original pixels."),
    fy: Optional[List[float]] = typer.Option(None, "--fy", help="Focal length y in original pixels."),
    cx: Optional[List[float]] = typer.Option(None, "--cx", help="Principal point x in original pixels."),
    cy: Optional[List[float]] = typer.Option(None, "--cy", help="Principal point y in original pixels."),
    fov: Optional[float] = typer.Option(None, "--fov", help="Horizontal field of view in degrees."),
    intrinsics_file: Optional[Path] = typer.Option(None, "--intrinsics", help="cameras.json, a JSON with "
                                                   "fx/fy/cx/cy, or COLMAP cameras.txt."),
    no_aggregation: bool = typer.Option(False, "--no-aggregation", help="2D-only decoding (no multi-view mask "
                                        "aggregation), as the authors' inference.py."),
    class_threshold: float = typer.Option(0.5, "--class-threshold", help="tau_c: minimum query class score."),
    pixel_threshold: float = typer.Option(0.3, "--pixel-threshold", help="tau: minimum aggregated mask value."),
    render_orbit: int = typer.Option(0, "--render-orbit", help="Render N novel views on an orbit (PNG + GIF/MP4)."),
    output_size: str = typer.Option("original", "--output-size", help="Per-view maps (depth, semantic, instance, "
                                    "panoptic, text) at each photo's own size and framing (original; pixels the "
                                    "model did not see are 0 = unknown) or at the model's resolution (model)."),
    crop: str = typer.Option("center", "--crop", help="Fit photos to the model's square input by a centre crop "
                             "(center; warns when it drops over 10%) or by letterboxing the whole photo (pad)."),
    precision: str = typer.Option("auto", "--precision", help="auto | exact | fast. fast = decoder + DPT heads "
                                  "in bf16: 0.66x of exact's forward time on CPUs with AVX512-BF16/AMX, 3.9x "
                                  "slower where bf16 is emulated (AVX2-only CPUs); the network's labels stay "
                                  "exact's, the lifted labels move with the bf16 geometry (82-91% kept by the "
                                  "bundled tiny model on the examples). auto = fast only for the large model "
                                  "where bf16 is native (those CPUs, CUDA from sm_80), else exact."),
    fast: bool = typer.Option(False, "--fast", help="Same as --precision fast."),
    batch: Optional[Path] = typer.Option(None, "--batch", help="File with one scene per line: images, optional "
                                         "--text and --out. One model load; failures do not stop the rest."),
    frames: Optional[int] = typer.Option(None, "--frames", help="Video: how many keyframes to choose (default 2)."),
    frames_at: Optional[str] = typer.Option(None, "--frames-at", help="Video: take the frames at these times "
                                            "instead, in seconds (e.g. 1.5,4.0)."),
    resume: bool = typer.Option(False, "--resume", help="--batch: skip scenes whose bundle is already complete."),
    view: bool = typer.Option(False, "--view", help="When done, serve the result in the browser viewer "
                              "(siu3r view; needs the \\[viewer] extra) until Ctrl-C."),
    device: str = DeviceOption,
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    # imported here, not at the top: `siu3r --help` must not pay for torch
    from siu3r import IntrinsicsSpec, LiftingConfig, Predictor, Siu3rError
    from siu3r.download import resolve_checkpoint
    from siu3r.infer import (
        check_scene_inputs,
        completed_bundle,
        env_info,
        init_distributed,
        rank_device,
        run_scene,
        shard,
    )
    from siu3r.io import check_output, check_output_writable

    dinfo = env_info()  # under torchrun: only rank 0 reports
    rep = Reporter(json_out, quiet or not dinfo.is_main)
    texts = list(text or [])
    times = parse_times(frames_at, "--frames-at") if frames_at is not None else None
    if batch is None and not images:
        fail("give two or more images, or one video (or --batch FILE); see 'siu3r infer --help'")
    if dinfo.enabled and batch is None:
        fail("under torchrun, give a --batch list of scenes to share among the ranks")
    if batch is not None and images:
        fail("give either images or --batch, not both")
    if resume and batch is None:
        fail("--resume applies to a --batch list")
    if not 0.0 < class_threshold < 1.0 or not 0.0 < pixel_threshold < 1.0:
        fail("--class-threshold and --pixel-threshold must be between 0 and 1")
    if render_orbit < 0 or render_orbit > 360:
        fail("--render-orbit must be between 0 and 360")
    if view:
        if batch is not None:
            fail("--view shows one scene; run 'siu3r view DIR' on a batch result instead")
        check_viewer_installed()
    if output_size not in ("original", "model"):
        fail(f"--output-size must be original or model (got {output_size!r})")
    if crop not in ("center", "pad"):
        fail(f"--crop must be center or pad (got {crop!r})")
    if precision not in ("auto", "exact", "fast"):
        fail(f"--precision must be auto, exact or fast (got {precision!r})")
    if fast:
        if precision not in ("auto", "fast"):
            fail(f"--fast is --precision fast; it contradicts --precision {precision}")
        precision = "fast"
    spec = IntrinsicsSpec(fx, fy, cx, cy, fov, intrinsics_file)
    if batch is not None:
        jobs = parse_batch_file(batch, texts, out or Path("siu3r_out") / batch.stem, frames, times)
    else:
        jobs = [SceneJob(list(images), out or _default_out(images[0]), texts, frames, times)]
    protected = [intrinsics_file, batch, checkpoint if checkpoint is not None and checkpoint.exists() else None]

    def check_job(job: SceneJob) -> None:  # inputs and output, before the model loads
        check_scene_inputs(job.images, spec, job.texts, job.frames, job.frames_at)
        check_output(job.out, overwrite, "bundle", inputs=[*job.images, *protected])
        check_output_writable(job.out)

    dinfo = init_distributed(resolve_device(device))
    dev = rank_device(resolve_device(device), dinfo)
    order = {id(job): i for i, job in enumerate(jobs)}  # the batch file's order, to merge the ranks' reports
    jobs = [jobs[i] for i in shard(jobs, dinfo)]
    results, failures, statuses = [], [], []

    def record_failure(job: SceneJob, exc: Exception) -> None:
        bad_input = isinstance(exc, Siu3rError) and exc.exit_code == 2
        msg = error_message(exc, "infer") if isinstance(exc, Siu3rError) else \
            f"internal error: {type(exc).__name__}: {exc}"
        failures.append({"out": str(job.out), "images": [str(p) for p in job.images], "error": msg,
                         "bad_input": bad_input, "_i": order[id(job)]})
        statuses.append({"out": str(job.out), "status": "failed", "error": msg, "_i": order[id(job)]})
        rep.warn(f"scene {job.out} failed: {msg}")

    if batch is None:
        check_job(jobs[0])
    else:  # a bad scene is reported and skipped, a complete one skipped with --resume; the others still run
        ready = []
        for job in jobs:
            try:
                if resume and completed_bundle(job.out, job.images):
                    statuses.append({"out": str(job.out), "status": "skipped (complete)", "_i": order[id(job)]})
                    continue
                check_job(job)
                ready.append(job)
            except Siu3rError as exc:
                record_failure(job, exc)
        jobs = ready
    lifting = LiftingConfig(class_threshold=class_threshold, pixel_threshold=pixel_threshold,
                            aggregation=not no_aggregation)
    if not jobs:  # every scene of the batch failed its checks: no model load
        _finish(rep, results, failures, statuses, dinfo, batch, json_out, view)
        return
    with rep.stage("loading model"):
        predictor = quiet_precision_warning(lambda: Predictor(resolve_checkpoint(checkpoint), dev, config, lifting,
                                                              crop=crop, output_size=output_size,
                                                              precision=precision))
    report_precision(rep, predictor.precision)
    if predictor.report.missing:
        rep.warn(f"checkpoint: {predictor.report.summary()}")
    if texts and not predictor.text_module_trained:
        rep.info("note: this checkpoint has no trained text module; --text matches class names instead")

    for job in rep.progress(jobs, total=len(jobs), description="scenes"):
        t0 = time.perf_counter()
        try:
            if batch is not None:  # again: an earlier scene of the batch may have written there meanwhile
                check_output(job.out, overwrite, "bundle", inputs=[*job.images, *protected])
            with rep.stage(f"inferring {job.out}"):
                pred, write_s = run_scene(predictor, job.images, job.out, job.texts, spec, render_orbit, overwrite,
                                          job.frames, job.frames_at)
        except (KeyboardInterrupt, MemoryError):
            raise
        except Exception as exc:  # noqa: BLE001 - batch: one scene's failure (even internal) never stops the rest
            if batch is None:
                raise
            record_failure(job, exc)
            continue
        statuses.append({"out": str(job.out), "status": "ok", "_i": order[id(job)]})
        timings = {"model_load": round(predictor.load_seconds, 3),
                   **{k: round(v, 3) for k, v in pred.timings.items()}, "write": round(write_s, 3),
                   "total": round(time.perf_counter() - t0, 3)}
        s = pred.scene
        results.append({
            "out": str(job.out), "images": [str(p) for p in job.images], "gaussians": s.num_gaussians,
            "gaussians_predicted": s.num_predicted,
            "instances": [i.to_json() for i in s.instances],
            "text_queries": [q.to_json() for q in s.text_queries],
            "segmentation": s.provenance["segmentation"], "pose_estimation": s.provenance["pose_estimation"],
            "intrinsics_source": s.provenance["intrinsics_source"], "notes": s.notes,
            "warnings": s.provenance.get("warnings", []), "timings_s": timings,
            "output_frame": s.output_frame, "crop": s.provenance["crop"], "precision": s.provenance["precision"],
            "_i": order[id(job)], **({"video": s.provenance["video"]} if "video" in s.provenance else {}),
        })
        for w in s.provenance.get("warnings", []):
            rep.warn(f"{job.out}: {w}" if batch is not None else w)
        if not json_out and not quiet:
            rep.table(f"{job.out}: {len(s.instances)} instances",
                      ["id", "class", "score", "gaussians"],
                      [[i.id, i.class_name, f"{i.score:.2f}", i.num_gaussians] for i in s.instances])
            for q in s.text_queries:
                rep.info(f'text "{q.text}" -> no match ({q.method})' if q.instance_id == 0 else
                         f'text "{q.text}" -> instance {q.instance_id} (score {q.score:.2f}, {q.method})')
            rep.info(f"gaussians: {s.num_gaussians} kept in scene.ply of {s.num_predicted} predicted (one per "
                     "pixel; the others are transparent or invalid)")
            for n in s.notes:
                rep.info(f"note: {n}")
            if len(set(s.provenance["intrinsics_source"])) == 1:
                rep.info(s.provenance["intrinsics_source"][0])
            rep.info("timing: " + ", ".join(f"{k} {v:.2f}s" for k, v in timings.items()))
    _finish(rep, results, failures, statuses, dinfo, batch, json_out, view)


def _finish(rep: Reporter, results: list, failures: list, statuses: list, dinfo, batch: Optional[Path],
            json_out: bool, view: bool) -> None:
    from siu3r.infer import all_gather_objects, shutdown

    # every rank's share, back in the list's order (one process: its own)
    results, failures, statuses = (_merged(part) for part in
                                   zip(*all_gather_objects((results, failures, statuses), dinfo)))
    skipped = sum(st["status"].startswith("skipped") for st in statuses)
    shutdown(dinfo)
    summary = {"scenes": results, "failed": failures, "ok": len(results), "errors": len(failures),
               "skipped": skipped, "status": statuses, "processes": dinfo.world_size}
    if batch is not None and not json_out:
        rep.table("batch summary", ["out", "status"],
                  [[st["out"], st["status"] + (f": {st['error']}" if "error" in st else "")] for st in statuses])
    human = "\n".join(f"wrote {r['out']}" for r in results)
    if dinfo.is_main:
        rep.result(summary, human)
    if failures:  # 2 only when every scene failed on bad input; any other failure is 1 (every rank agrees)
        raise typer.Exit(2 if not results and all(f["bad_input"] for f in failures) else 1)
    if view and results:
        outputs_complete()  # the bundle is written: a SIGTERM while serving removes nothing
        serve(Path(results[0]["out"]), "127.0.0.1", 8080, True, rep, json_ready=False)


def _merged(parts) -> list[dict]:
    """The ranks' lists of one kind as one, in the batch file's order (the rank bookkeeping key dropped)."""
    rows = sorted((row for part in parts for row in part), key=lambda row: row["_i"])
    return [{k: v for k, v in row.items() if k != "_i"} for row in rows]
