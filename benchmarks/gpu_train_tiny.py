"""Train a candidate ``tiny`` model on one GPU for a given number of minutes and score it against the bundled one.

Steps, each through the real CLI (``python -m siu3r_cli``):
1. data: the bundled model's synthetic set (MODEL_CARD.md: 240 rooms, 24 held out, 128^2, 30 frames, seed 1000),
   generated under OUT/data unless ``--data`` points at a carried copy;
2. calibration: a few steps of the ``tiny-gpu`` recipe, timed by the loop (median step time after warm-up);
3. training: ``tiny-gpu`` with ``steps`` = the minutes divided by the calibrated step time (10 % margin for
   checkpoints and validation), so the warm-up + cosine schedule spans exactly the time given;
4. evaluation: ``siu3r eval`` of the candidate and of the bundled model on the held-out split (same run, same data);
5. OUT/candidate.safetensors, OUT/eval_candidate.json, OUT/eval_bundled.json and OUT/summary.json (which model is
   better on each headline metric). Shipping a better model stays a human decision (MODEL_CARD.md).

``--dry-run``: CPU, 2 rooms at 64^2 (one held out), batch 2, 2 calibration steps, 3 training steps, 1 evaluation
pair per model.

Usage: python benchmarks/gpu_train_tiny.py MINUTES OUT [--dry-run] [--data DIR] [--device cuda]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# the model card's headline metrics (eval --json keys; "a.b" is nested) and whether higher is better
HEADLINE = {
    "absrel": False,
    "rmse": False,
    "psnr": True,
    "ssim": True,
    "context_miou": True,
    "context_map.map": True,
    "context_pq": True,
    "target_miou": True,
    "target_map.map": True,
    "target_pq": True,
    "context_text_miou": True,
}


def cli(*args: str, log, capture_json: bool = False) -> dict | None:
    cmd = [sys.executable, "-m", "siu3r_cli", *args]
    log(f"$ siu3r {' '.join(args)}")
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ})
    log(proc.stderr.strip()[-4000:])
    log(f"  exit {proc.returncode} after {time.perf_counter() - t:.1f} s")
    if proc.returncode != 0:
        raise SystemExit(
            f"error: `siu3r {args[0]}` failed with exit {proc.returncode}: "
            f"{(proc.stderr.strip().splitlines() or [''])[-1]}"
        )
    return json.loads(proc.stdout) if capture_json else None


def median_step_s(run: Path, skip: int) -> float:
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    times = [r["step_s"] for r in recs if "step_s" in r]
    return statistics.median(times[skip:] or times)


def headline(ev: dict) -> dict:
    """{metric: value or None} of the HEADLINE metrics in a ``siu3r eval --json`` result."""
    out = {}
    for key in HEADLINE:
        v = ev
        for part in key.split("."):
            v = v.get(part) if isinstance(v, dict) else None
        out[key] = float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None
    return out


def compare(cand: dict, base: dict) -> dict:
    """Per headline metric: both values and whether the candidate is better (None when either is missing)."""
    res = {}
    for k, higher in HEADLINE.items():
        a, b = cand.get(k), base.get(k)
        better = None if a is None or b is None else (a > b if higher else a < b)
        res[k] = {"candidate": a, "bundled": b, "better": better}
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("minutes", type=float)
    ap.add_argument("out", type=Path)
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--data", type=Path, default=None, help="a carried copy of the synthetic set")
    ap.add_argument("--device", default=None, help="default: cuda, cpu with --dry-run")
    args = ap.parse_args(argv)
    if args.minutes <= 0:
        print("error: MINUTES must be > 0", file=sys.stderr)
        return 2
    dry = args.dry_run
    device = args.device or ("cpu" if dry else "cuda")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    log_fh = open(out / "gpu_train_tiny.log", "a")

    def log(msg: str) -> None:
        if msg:
            print(msg, file=sys.stderr)
            log_fh.write(msg + "\n")
            log_fh.flush()

    t0 = time.perf_counter()
    size = 64 if dry else 128
    small = (
        [
            "--set",
            "image_size=64",
            "--set",
            "batch_size=2",
            "--set",
            "mask_points=1024",
            "--set",
            "num_extra_targets=1",
            "--set",
            "num_workers=0",
            "--set",
            "val_every=0",
            "--set",
            "log_every=1",
        ]
        if dry
        else []
    )
    data = args.data
    if data is None:
        data = out / "data"
        if not (data / "train").is_dir():
            gen = (
                ["--scenes", "2", "--val-scenes", "1", "--size", "64", "--frames", "24", "--seed", "1000"]
                if dry
                else [
                    "--scenes",
                    "240",
                    "--val-scenes",
                    "24",
                    "--size",
                    "128",
                    "--frames",
                    "30",
                    "--seed",
                    "1000",
                    "--workers",
                    str(max(1, (os.cpu_count() or 2) - 2)),
                ]
            )
            cli("prepare", "synthetic", "--out", str(data), *gen, "--quiet", log=log)
    summary: dict = {
        "minutes": args.minutes,
        "dry_run": dry,
        "device": device,
        "data": str(data),
        "recipe": "tiny-gpu",
        "image_size": size,
    }

    calib = out / "calibration"
    n_cal = 2 if dry else 12
    cli(
        "train",
        "--config",
        "tiny-gpu",
        "--data",
        str(data),
        "--out",
        str(calib),
        "--overwrite",
        "--steps",
        str(n_cal),
        "--device",
        device,
        "--quiet",
        "--set",
        "checkpoint_every=1000000",
        "--set",
        "log_every=1",
        "--set",
        "val_every=0",
        *small,
        log=log,
    )
    step_s = median_step_s(calib, skip=1 if dry else 4)
    steps = 3 if dry else max(50, int(args.minutes * 60 / (step_s * 1.1)))
    warmup = min(100, max(1, steps // 20))
    summary.update({"calibration_step_s": round(step_s, 4), "steps": steps, "warmup_steps": warmup})
    log(f"calibrated {step_s:.3f} s/step -> {steps} steps for {args.minutes} min")

    run = out / "run"
    t = time.perf_counter()
    res = cli(
        "train",
        "--config",
        "tiny-gpu",
        "--data",
        str(data),
        "--out",
        str(run),
        "--overwrite",
        "--steps",
        str(steps),
        "--set",
        f"warmup_steps={warmup}",
        "--device",
        device,
        "--quiet",
        "--json",
        *small,
        log=log,
        capture_json=True,
    )
    summary.update(
        {
            "train_s": round(time.perf_counter() - t, 1),
            "skipped_steps": res.get("skipped_steps"),
            "last": res.get("last"),
        }
    )
    cand = out / "candidate.safetensors"
    tmp = cand.with_suffix(".tmp")
    tmp.write_bytes((run / "model.safetensors").read_bytes())
    os.replace(tmp, cand)

    limit = ["--limit", "1"] if dry else []
    evals = {}
    for name, ckpt in (("candidate", ["--checkpoint", str(cand)]), ("bundled", [])):  # no --checkpoint: bundled
        ev = cli(
            "eval",
            "--data",
            str(data),
            *ckpt,
            "--out",
            str(out / f"eval_{name}"),
            "--device",
            device,
            "--quiet",
            "--json",
            *limit,
            log=log,
            capture_json=True,
        )
        (out / f"eval_{name}.json").write_text(json.dumps(ev, indent=1))
        evals[name] = headline(ev)
    cmp = compare(evals["candidate"], evals["bundled"])
    summary.update(
        {
            "comparison": cmp,
            "candidate_better_on": sum(bool(v["better"]) for v in cmp.values()),
            "metrics_compared": sum(v["better"] is not None for v in cmp.values()),
            "wall_s": round(time.perf_counter() - t0, 1),
            "candidate": str(cand),
        }
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    log(
        f"candidate better on {summary['candidate_better_on']} of {summary['metrics_compared']} headline metrics; "
        f"wrote {out / 'summary.json'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
