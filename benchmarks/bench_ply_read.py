"""Reading a Gaussian PLY: the memory-mapped read + copy (read_ply) against plyfile's per-vertex binary read.

Both run in this process on the same file, alternating; prints min/median seconds, their ratio and whether the
data are identical. Usage: python benchmarks/bench_ply_read.py [--gaussians 131072] [--sh-degree 3] [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from _util import setup_threads


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gaussians", type=int, default=131072, help="2 views of 256x256 predict 131072")
    ap.add_argument("--sh-degree", type=int, default=3)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    setup_threads(2)
    import numpy as np
    import torch
    from plyfile import PlyData

    from siu3r_core.io import ply
    from siu3r_core.types import Gaussians

    n, k = args.gaussians, (args.sh_degree + 1) ** 2
    gen = torch.Generator().manual_seed(0)
    g = Gaussians(
        torch.randn(n, 3, generator=gen),
        torch.nn.functional.normalize(torch.randn(n, 4, generator=gen)),
        torch.rand(n, 3, generator=gen) * 0.05 + 1e-3,
        torch.rand(n, generator=gen) * 0.9 + 0.05,
        torch.randn(n, k, 3, generator=gen) * 0.3,
        semantic_label=torch.randint(0, 20, (n,), generator=gen),
        instance_label=torch.randint(0, 50, (n,), generator=gen),
    )

    def per_vertex(path):  # what read_ply did before: plyfile's non-mapped read
        data = PlyData.read(str(path), mmap=False)
        return data, data["vertex"].data

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "scene.ply"
        ply.write_ply(path, g, min_opacity=None)
        mapped = ply._read_vertices
        times: dict[str, list[float]] = {"per_vertex": [], "mapped": []}
        out = {}
        for _ in range(args.runs):
            for name, reader in (("per_vertex", per_vertex), ("mapped", mapped)):
                ply._read_vertices = reader
                t = time.perf_counter()
                out[name], _ = ply.read_ply(path)
                times[name].append(time.perf_counter() - t)
        ply._read_vertices = mapped
        size_mb = path.stat().st_size / 1e6
    a, b = out["per_vertex"], out["mapped"]
    same = all(
        torch.equal(getattr(a, f), getattr(b, f))
        for f in ("means", "quats", "scales", "opacities", "sh", "semantic_label", "instance_label")
    )
    med = {k: statistics.median(v) for k, v in times.items()}
    print(
        json.dumps(
            {
                "gaussians": n,
                "sh_degree": args.sh_degree,
                "file_mb": round(size_mb, 1),
                "runs": args.runs,
                "median_s": {k: round(v, 4) for k, v in med.items()},
                "min_s": {k: round(min(v), 4) for k, v in times.items()},
                "mapped_over_per_vertex": {
                    "median": round(med["mapped"] / med["per_vertex"], 4),
                    "min": round(min(times["mapped"]) / min(times["per_vertex"]), 4),
                },
                "identical": bool(same),
                "numpy": np.__version__,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
