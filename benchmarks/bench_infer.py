"""End-to-end ``infer`` time by stage for ``tiny`` and ``large`` on CPU (2 views), and the cost of Multi-View Mask
Aggregation relative to the forward pass (the baseline measured in the same process).

The models carry random weights (timings do not depend on their values): ``tiny`` at the bundled model's
resolution unless --tiny-checkpoint is given, ``large`` at 256x256 (skip with --no-large). Inputs are two 256x256
synthetic room images (the shipped examples when present).

Usage: OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_infer.py [--threads 2] [--runs 3] [--no-large] [--json]

``--whole-process`` instead times ``siu3r infer`` of the bundled model on the first example scene as a new
process, as a user runs it (import, model load, forward, aggregation, bundle written), median of ``--runs``:
this source with its numba kernels cached on disk (warm), the same with an empty numba cache every run (cold:
the compile the disk cache saves), and, with ``--baseline-src DIR`` (another checkout's ``src``), that code
with a warm cache; the variants alternate run by run.

``--render-orbit N`` times the novel-view renders of an ``infer``: ``Predictor.render_orbit`` (colour, depth and
labels of N orbit views) of the bundled model on the first example scene, and one ``siu3r eval`` pair
(``evaluate.predict_pair`` on a generated synthetic room), counting the rasterizer calls and the views they
render. Each variant runs in its own worker process (this ``src`` and, with ``--baseline-src DIR``, that one),
alternating for ``--runs`` rounds; ratios are this code over the baseline, from the same run.

``--first-call`` runs ``--runs`` fresh processes that import torch, build ``Predictor()`` and make its first
``predict`` on the example scene, and prints the medians of each step and of that call's stages: where a new
process's time goes before and after the model's own work.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import peak_rss_mb, setup_threads, timed  # noqa: E402


def _images() -> list[Path]:
    """The first shipped example scene (examples/<scene>/*.jpg)."""
    ex = Path(__file__).resolve().parents[1] / "examples"
    for d in sorted(p for p in ex.iterdir() if p.is_dir()):
        imgs = sorted(d.glob("*.jpg"))
        if len(imgs) >= 2:
            return imgs[:2]
    raise SystemExit("no example scene with two .jpg images under examples/")


def bench(config: str, ckpt: Path | None, images: list[Path], runs: int, tmp: Path) -> dict:
    import torch

    from siu3r_core.checkpoints import save_native
    from siu3r_core.lifting import LiftingConfig
    from siu3r_core.model.configs import get_config
    from siu3r_core.model.siu3r import SIU3R
    from siu3r_core.predictor import Predictor

    if ckpt is None:
        torch.manual_seed(0)
        model = SIU3R(get_config(config))
        ckpt = tmp / f"{config}.safetensors"
        save_native(model, ckpt)
        del model
    out = {}
    for agg in (True, False):
        pred = Predictor(ckpt, "cpu", lifting=LiftingConfig(aggregation=agg, class_threshold=0.05))
        res = {}

        def run():
            res["p"] = pred.predict(images, texts=["the chair"])

        tmin, tmed, _ = timed(run, runs)
        t = res["p"].timings
        key = "agg" if agg else "2d"
        out[key] = {
            "total_min_s": round(tmin, 3),
            "total_median_s": round(tmed, 3),
            **{f"{k}_s": round(v, 3) for k, v in t.items()},
            "load_s": round(pred.load_seconds, 3),
            "kept_queries": int(len(res["p"].lift_result.kept_queries)),
        }
    return out


def whole_process(runs: int, threads: int, baseline_src: Path | None) -> dict:
    """Wall time of ``siu3r infer`` processes (see the module docstring)."""
    import os
    import shutil
    import statistics
    import subprocess
    import time

    images = _images()
    intr = images[0].parent / "intrinsics.json"
    here = Path(__file__).resolve().parents[1] / "src"
    exe = shutil.which("siu3r") or str(Path(sys.executable).with_name("siu3r"))
    variants = {"warm": (here, None), "cold_numba_cache": (here, "fresh")}
    if baseline_src is not None:
        variants = {"baseline_warm": (baseline_src, None), **variants}
    times: dict[str, list[float]] = {k: [] for k in variants}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for i in range(runs + 1):  # the first round warms the caches and is not counted
            for name, (src, cache) in variants.items():
                env = {
                    **os.environ,
                    "PYTHONPATH": str(src),
                    "OMP_WAIT_POLICY": "PASSIVE",
                    "OMP_NUM_THREADS": str(threads),
                    "NUMBA_NUM_THREADS": str(threads),
                }
                if cache == "fresh":
                    env["NUMBA_CACHE_DIR"] = str(tmp / f"numba-{name}-{i}")
                cmd = [exe, "infer", *map(str, images)] + (["--intrinsics", str(intr)] if intr.exists() else [])
                cmd += ["-o", str(tmp / f"out-{name}-{i}"), "--quiet"]
                t = time.perf_counter()
                subprocess.run(cmd, env=env, check=True, capture_output=True)
                if i:
                    times[name].append(time.perf_counter() - t)
    return {
        "command": "siu3r infer " + " ".join(str(p) for p in images) + " --intrinsics ... -o ... --quiet",
        "runs": runs,
        "threads": threads,
        "median_s": {k: round(statistics.median(v), 3) for k, v in times.items()},
        "min_s": {k: round(min(v), 3) for k, v in times.items()},
        "times_s": {k: [round(x, 3) for x in v] for k, v in times.items()},
        "load_average": os.getloadavg(),
    }


def orbit_worker(n: int, runs: int, data: Path) -> dict:
    """Inside one variant's process: min/median seconds of an N-view orbit render and of one eval pair, with the
    rasterizer calls / views each makes."""
    import importlib
    import statistics

    from siu3r_core.predictor import Predictor

    ras = importlib.import_module("siu3r_core.render.rasterize")
    real, count = ras.rasterize, {"calls": 0, "views": 0}

    def counting(*args, **kwargs):
        count["calls"] += 1
        count["views"] += int(args[5].shape[0])
        return real(*args, **kwargs)

    ras.rasterize = counting
    images = _images()
    pred = Predictor()
    p = pred.predict(images)

    def counted(fn) -> tuple[list[float], dict]:
        fn()  # warm-up
        ts = []
        for _ in range(runs):
            count.update(calls=0, views=0)
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return ts, dict(count)

    orbit_t, orbit_c = counted(lambda: pred.render_orbit(p.scene, p.lift_result, n))
    from siu3r_core.evaluate import predict_pair

    pairs = json.loads((data / "val_pair.json").read_text())
    pair = pairs[0]
    eval_t, eval_c = counted(
        lambda: predict_pair(pred, data / "val" / pair["scan"], pair["context_ids"], pair["target_ids"])
    )
    return {
        "orbit_s": orbit_t,
        "orbit_rasterizer": orbit_c,
        "eval_pair_s": eval_t,
        "eval_pair_rasterizer": eval_c,
        "kept_queries": int(len(p.lift_result.kept_queries)),
        "eval_views": {"context": len(pair["context_ids"]), "target": len(pair["target_ids"])},
        "median_orbit_s": statistics.median(orbit_t),
    }


def render_orbit_compare(n: int, runs: int, threads: int, baseline_src: Path | None) -> dict:
    """Run ``orbit_worker`` in this source's and the baseline's processes, alternating (see the module docstring)."""
    import os
    import statistics
    import subprocess

    here = Path(__file__).resolve().parents[1] / "src"
    variants = {"this": here} if baseline_src is None else {"baseline": baseline_src, "this": here}
    results: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as d:
        data = Path(d) / "data"
        env = {**os.environ, "PYTHONPATH": str(here), "OMP_WAIT_POLICY": "PASSIVE"}
        subprocess.run(
            [
                sys.executable,
                "-c",
                "import sys; from pathlib import Path; "
                "from siu3r_core.data.synthetic.generate import SyntheticConfig, generate_dataset; "
                "generate_dataset(Path(sys.argv[1]), SyntheticConfig(num_scenes=2, seed=5, size=256, "
                "frames=24, val_scenes=1))",
                str(data),
            ],
            env=env,
            check=True,
            capture_output=True,
        )
        for _ in range(runs):
            for name, src in variants.items():
                env = {
                    **os.environ,
                    "PYTHONPATH": str(src),
                    "OMP_WAIT_POLICY": "PASSIVE",
                    "OMP_NUM_THREADS": str(threads),
                    "NUMBA_NUM_THREADS": str(threads),
                }
                cmd = [sys.executable, __file__, "--_orbit-worker", str(n), "--_data", str(data), "--runs", "2"]
                r = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
                got = json.loads(r.stdout.strip().splitlines()[-1])
                acc = results.setdefault(name, {"orbit_s": [], "eval_pair_s": []})
                acc["orbit_s"] += got["orbit_s"]
                acc["eval_pair_s"] += got["eval_pair_s"]
                for key in ("orbit_rasterizer", "eval_pair_rasterizer", "kept_queries", "eval_views"):
                    acc[key] = got[key]
    out = {"orbit_views": n, "threads": threads, "rounds": runs, "load_average": os.getloadavg()}
    for name, acc in results.items():
        out[name] = {
            "orbit_min_s": round(min(acc["orbit_s"]), 3),
            "orbit_median_s": round(statistics.median(acc["orbit_s"]), 3),
            "eval_pair_min_s": round(min(acc["eval_pair_s"]), 3),
            "eval_pair_median_s": round(statistics.median(acc["eval_pair_s"]), 3),
            "orbit_rasterizer": acc["orbit_rasterizer"],
            "eval_pair_rasterizer": acc["eval_pair_rasterizer"],
            "kept_queries": acc["kept_queries"],
            "eval_views": acc["eval_views"],
        }
    if "baseline" in out:
        b, t = out["baseline"], out["this"]
        out["ratio_this_over_baseline"] = {
            "orbit_median": round(t["orbit_median_s"] / b["orbit_median_s"], 3),
            "orbit_min": round(t["orbit_min_s"] / b["orbit_min_s"], 3),
            "eval_pair_median": round(t["eval_pair_median_s"] / b["eval_pair_median_s"], 3),
            "eval_pair_min": round(t["eval_pair_min_s"] / b["eval_pair_min_s"], 3),
        }
    return out


def first_call_worker() -> dict:
    """In a fresh process: seconds to import torch, build ``Predictor()`` (bundled model) and run its first
    ``predict`` on the example scene, with that call's own stage timings."""
    t0 = time.perf_counter()
    import torch

    t1 = time.perf_counter()
    from siu3r_core.predictor import Predictor

    t2 = time.perf_counter()
    pred = Predictor()
    t3 = time.perf_counter()
    p = pred.predict(_images())
    t4 = time.perf_counter()
    del torch
    return {
        "import_torch_s": t1 - t0,
        "import_core_s": t2 - t1,
        "predictor_s": t3 - t2,
        "predict_s": t4 - t3,
        **{f"{k}_s": v for k, v in p.timings.items()},
    }


def first_call(runs: int, threads: int) -> dict:
    """``first_call_worker`` in ``runs`` fresh processes: where a new process's time goes (medians)."""
    import os
    import statistics
    import subprocess

    env = {
        **os.environ,
        "OMP_WAIT_POLICY": "PASSIVE",
        "OMP_NUM_THREADS": str(threads),
        "NUMBA_NUM_THREADS": str(threads),
    }
    rows = []
    for _ in range(runs + 1):  # the first one fills the caches
        r = subprocess.run(
            [sys.executable, __file__, "--_first-call-worker"], env=env, check=True, capture_output=True, text=True
        )
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
    rows = rows[1:]
    return {
        "runs": runs,
        "threads": threads,
        "load_average": os.getloadavg(),
        "median_s": {k: round(statistics.median(r[k] for r in rows), 3) for k in rows[0]},
        "min_s": {k: round(min(r[k] for r in rows), 3) for k in rows[0]},
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--whole-process", action="store_true", help="time `siu3r infer` processes end to end")
    ap.add_argument(
        "--baseline-src",
        type=Path,
        default=None,
        help="with --whole-process or --render-orbit: another checkout's src/ to compare against",
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--no-large", action="store_true")
    ap.add_argument("--tiny-checkpoint", type=Path, default=None)
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--render-orbit",
        type=int,
        default=0,
        metavar="N",
        help="time an N-view orbit render and one eval pair (with --baseline-src: against that code)",
    )
    ap.add_argument(
        "--first-call",
        action="store_true",
        help="fresh processes: import torch, Predictor(), first predict, stage by stage",
    )
    ap.add_argument("--_first-call-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_orbit-worker", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--_data", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    setup_threads(args.threads)
    if args._first_call_worker:
        print(json.dumps(first_call_worker()))
        return
    if args.first_call:
        print(json.dumps(first_call(args.runs, args.threads), indent=1))
        return
    if args._orbit_worker:
        import torch

        torch.set_num_threads(args.threads)
        print(json.dumps(orbit_worker(args._orbit_worker, args.runs, args._data)))
        return
    if args.render_orbit:
        print(json.dumps(render_orbit_compare(args.render_orbit, args.runs, args.threads, args.baseline_src), indent=1))
        return
    if args.whole_process:
        print(json.dumps(whole_process(args.runs, args.threads, args.baseline_src), indent=1))
        return
    import torch

    torch.set_num_threads(args.threads)
    from siu3r_core.predictor import BUNDLED_MODEL

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        images = _images()
        tiny_ckpt = args.tiny_checkpoint or (BUNDLED_MODEL if BUNDLED_MODEL.is_file() else None)
        res = {"tiny": bench("tiny", tiny_ckpt, images, args.runs, tmp)}
        if not args.no_large:
            res["large"] = bench("large", None, images, max(1, args.runs - 1), tmp)
    tiny = res["tiny"]["agg"]
    summary = {
        "tiny_total_s": tiny["total_median_s"],
        "tiny_forward_s": tiny["forward_s"],
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "threads": args.threads,
    }
    if "large" in res:
        large = res["large"]["agg"]
        agg_cost = large["lifting_s"] - res["large"]["2d"]["lifting_s"]
        summary.update(
            {
                "large_total_s": large["total_median_s"],
                "forward_s": large["forward_s"],
                "aggregation_s": round(large["lifting_s"], 3),
                "aggregation_extra_over_2d_s": round(agg_cost, 3),
                "post_forward_over_forward": round(
                    (large["total_median_s"] - large["forward_s"]) / large["forward_s"], 3
                ),
            }
        )
    else:
        summary.update({"forward_s": tiny["forward_s"], "aggregation_s": tiny["lifting_s"]})
    if args.json:
        print(json.dumps({**summary, "detail": res}, indent=1))
    else:
        for k, v in summary.items():
            print(f"{k:32s} {v}")
        for name, r in res.items():
            for mode, d in r.items():
                print(name, mode, " ".join(f"{k}={v}" for k, v in d.items()))


if __name__ == "__main__":
    main()
