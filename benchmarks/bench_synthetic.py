"""Time the synthetic generator: one N-frame room at a given size, single-threaded.

    OMP_NUM_THREADS=1 python benchmarks/bench_synthetic.py --size 256 --frames 30 --scenes 3

Reports per scene: layout generation, rendering, writing (JPEG/PNG + IoU matrix) and total seconds.
Target (issue 5): a 30-frame 256x256 scene in under 10 s on one core.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from siu3r_core.data.synthetic.generate import scene_name, scene_seed, write_processed_scene
    from siu3r_core.data.synthetic.room import generate_room

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.scenes):
            t0 = time.perf_counter()
            scene = generate_room(scene_seed(args.seed, i), scene_name(i), args.frames)
            t1 = time.perf_counter()
            res = write_processed_scene(Path(tmp) / scene_name(i), scene, args.size)
            t2 = time.perf_counter()
            s = res["summary"]
            rows.append(
                {
                    "scene": s["scene"],
                    "room": s["room_type"],
                    "objects": s["objects"],
                    "parts": sum(len(o.parts) for o in scene.objects),
                    "layout_s": round(t1 - t0, 3),
                    "render_s": s["render_s"],
                    "write_iou_s": round(s["total_s"] - s["render_s"], 3),
                    "total_s": round(t2 - t0, 3),
                }
            )
    for r in rows:
        print(json.dumps(r))
    tot = np.array([r["total_s"] for r in rows])
    print(
        json.dumps(
            {
                "size": args.size,
                "frames": args.frames,
                "scenes": args.scenes,
                "mean_total_s": round(float(tot.mean()), 3),
                "max_total_s": round(float(tot.max()), 3),
            }
        )
    )


if __name__ == "__main__":
    main()
