"""The numba kernels are cached on disk across processes, also when the package directory is read-only."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from siu3r_core.render.numba_backend import resolve_cache_dir


def test_cache_dir_order(tmp_path):
    pkg = str(tmp_path / "pkg")
    user = tmp_path / "xdg"
    every = lambda p: True  # noqa: E731
    assert resolve_cache_dir(pkg, {"NUMBA_CACHE_DIR": str(tmp_path / "own")}, every) == str(tmp_path / "own")
    assert resolve_cache_dir(pkg, {}, every) == pkg  # numba's default, next to the module
    not_pkg = lambda p: p != pkg  # noqa: E731  (read-only site-packages)
    assert resolve_cache_dir(pkg, {"XDG_CACHE_HOME": str(user)}, not_pkg) == str(user / "siu3r" / "numba")
    home = os.path.join(os.path.expanduser("~"), ".cache", "siu3r", "numba")
    assert resolve_cache_dir(pkg, {}, not_pkg) == home
    assert resolve_cache_dir(pkg, {}, lambda p: False) is None
    assert resolve_cache_dir(pkg, {"NUMBA_CACHE_DIR": "/x"}, lambda p: False) is None


_CHILD = r"""
import json, os, sys
pkg = os.path.dirname(os.path.abspath(sys.argv[1]))
real_access = os.access
# the installed package directory is read-only (root can write anywhere, so pretend)
os.access = lambda p, mode, *a, **k: False if os.path.abspath(p).startswith(pkg) else real_access(p, mode, *a, **k)
import torch
from siu3r_core.render import numba_backend as nb
from siu3r_core.render import rasterize
os.access = real_access
g = torch.Generator().manual_seed(0)
n = 200
means = torch.randn(n, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, 3.0])
quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
scales = torch.rand(n, 3, generator=g) * 0.05 + 0.01
K = torch.tensor([[[40.0, 0, 16], [0, 40.0, 16], [0, 0, 1]]])
with torch.no_grad():
    out = rasterize(means, quats, scales, torch.full((n,), 0.8), torch.rand(n, 3, generator=g), torch.eye(4)[None],
                    K, 32, 32, backend="numba")
stats = nb._forward_kernel.stats
print(json.dumps({"cache_dir": nb.CACHE_DIR, "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values()), "alpha": float(out.alpha.mean())}))
"""


@pytest.mark.slow
def test_kernels_load_from_user_cache_in_a_new_process(tmp_path):
    import siu3r_core.render.numba_backend as nb

    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "xdg"), "OMP_WAIT_POLICY": "PASSIVE"}
    env.pop("NUMBA_CACHE_DIR", None)
    runs = []
    for _ in range(2):
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, nb.__file__], env=env, capture_output=True, text=True, timeout=600
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    want = str(tmp_path / "xdg" / "siu3r" / "numba")
    assert runs[0]["cache_dir"] == want and runs[1]["cache_dir"] == want
    assert any(Path(want).rglob("*.nbi")), "no numba index file written to the user cache"
    assert runs[0]["misses"] >= 1 and runs[0]["hits"] == 0  # compiled in the first process
    assert runs[1]["hits"] >= 1 and runs[1]["misses"] == 0  # loaded, not compiled, in the second
    assert runs[0]["alpha"] == runs[1]["alpha"] > 0
