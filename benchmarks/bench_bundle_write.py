"""Time ``write_bundle`` of a prediction on two large photos, views written one after another vs in parallel.

Two ``--megapixels`` photos are made by upscaling the first example scene (4:3), predicted once with the bundled
model (``--output-size original``: every map is written at the photo's size, which is what makes large photos slow
to write), then the bundle is written ``--runs`` times each way, alternating, in this process. The outputs of
both ways are compared byte for byte.

Usage: OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_bundle_write.py [--megapixels 12] [--runs 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import peak_rss_mb, setup_threads  # noqa: E402


def _same_tree(a: Path, b: Path) -> bool:
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "scene.json")
    return files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name != "scene.json") and all(
        filecmp.cmp(a / f, b / f, shallow=False) for f in files
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--megapixels", type=float, default=12.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    setup_threads(args.threads)
    import cv2
    import torch

    torch.set_num_threads(args.threads)
    from siu3r_core.io import bundle
    from siu3r_core.predictor import Predictor

    ex = Path(__file__).resolve().parents[1] / "examples"
    src = sorted(next(d for d in sorted(ex.iterdir()) if len(list(d.glob("*.jpg"))) >= 2).glob("*.jpg"))[:2]
    w = int(round((args.megapixels * 1e6 * 4 / 3) ** 0.5))
    h = int(round(w * 3 / 4))
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        photos = []
        for i, p in enumerate(src):
            big = cv2.resize(cv2.imread(str(p)), (w, h), interpolation=cv2.INTER_CUBIC)
            photos.append(tmp / f"view{i}.jpg")
            cv2.imwrite(str(photos[-1]), big, [cv2.IMWRITE_JPEG_QUALITY, 92])
        pred = Predictor(output_size="original").predict(photos)
        scene = pred.scene
        times: dict[str, list[float]] = {"serial": [], "parallel": []}
        default = bundle.MAX_WRITE_THREADS
        for r in range(args.runs):
            for name, threads in (("serial", 1), ("parallel", default)):
                bundle.MAX_WRITE_THREADS = threads
                t = time.perf_counter()
                bundle.write_bundle(scene, tmp / f"{name}{r}", overwrite=True)
                times[name].append(time.perf_counter() - t)
        bundle.MAX_WRITE_THREADS = default
        same = _same_tree(tmp / "serial0", tmp / "parallel0")
    med = {k: statistics.median(v) for k, v in times.items()}
    print(
        json.dumps(
            {
                "photo_size": [w, h],
                "views_written": len(scene.views),
                "threads": args.threads,
                "write_threads": max(1, min(len(scene.views), default, os.cpu_count() or 1)),
                "runs": args.runs,
                "times_s": {k: [round(x, 3) for x in v] for k, v in times.items()},
                "median_s": {k: round(v, 3) for k, v in med.items()},
                "min_s": {k: round(min(v), 3) for k, v in times.items()},
                "parallel_over_serial": {
                    "median": round(med["parallel"] / med["serial"], 3),
                    "min": round(min(times["parallel"]) / min(times["serial"]), 3),
                },
                "identical_files": same,
                "peak_rss_mb": round(peak_rss_mb(), 1),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
