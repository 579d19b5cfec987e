import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
# The authors'-code golden fixture ships with the repository (cut down from the full one by its cut_fixture.py,
# see its README). Tests reach it only through the `official_fixture` fixture below.
OFFICIAL_FIXTURE = REPO / "tests" / "fixtures" / "official_siu3r"


class OfficialFixture:
    """The shipped files of ``tests/fixtures/official_siu3r``. A missing file fails the test: the repository ships
    it, so its absence means a broken checkout, which must not pass as a skip."""

    def __init__(self, root: Path = OFFICIAL_FIXTURE):
        self.root = root

    def path(self, name: str) -> Path:
        path = self.root / name
        if not path.is_file():
            pytest.fail(f"{path} is missing, but the repository ships it (broken or partial checkout?)", pytrace=False)
        return path

    def npz(self, name: str):
        """``np.load`` of a golden file; ``g["std/" + key]`` is the std the tolerance of ``key`` is scaled by."""
        return np.load(self.path(name))

    def json(self, name: str) -> dict:
        return json.loads(self.path(name).read_text())

    def generator(self):
        """The fixture's weight generator ``make_state_dict.py``, imported from its file."""
        path = self.path("make_state_dict.py")
        spec = importlib.util.spec_from_file_location("siu3r_fixture_make_state_dict", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module


@pytest.fixture(scope="session")
def official_fixture() -> OfficialFixture:
    return OfficialFixture()


def run_cli(
    *args: str, cwd: Path | None = None, check: bool = False, timeout: int = 600, env: dict | None = None
) -> subprocess.CompletedProcess:
    """Run the real ``siu3r`` console script (the one installed next to this Python) in a subprocess."""
    exe = Path(sys.executable).with_name("siu3r")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "siu3r_cli"]
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    proc = subprocess.run(
        cmd + list(args),
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        env=full_env,
        stdin=subprocess.DEVNULL,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"siu3r {' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture(scope="session")
def demo_bundle(tmp_path_factory) -> Path:
    """A freshly written demo scene bundle (read-only for tests: copy before modifying)."""
    from scene_factory import primitive_scene
    from siu3r_core.io.bundle import write_bundle

    out = tmp_path_factory.mktemp("bundle") / "demo"
    write_bundle(primitive_scene(seed=1), out)
    return out


@pytest.fixture(scope="session")
def synthetic_data(tmp_path_factory) -> Path:
    """A small processed synthetic dataset (3 train + 1 val rooms, 64x64, 24 frames, referral sentences)."""
    from siu3r_core.data.synthetic.generate import SyntheticConfig, generate_dataset

    out = tmp_path_factory.mktemp("synthetic") / "data"
    generate_dataset(out, SyntheticConfig(num_scenes=4, seed=7, size=64, frames=24, val_scenes=1))
    return out


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A randomly initialised tiny model (64x64) in the native format, for plumbing tests."""
    import dataclasses

    from siu3r_core.checkpoints import save_native
    from siu3r_core.model.configs import tiny
    from siu3r_core.model.siu3r import SIU3R

    torch.manual_seed(0)
    model = SIU3R(dataclasses.replace(tiny(), image_size=(64, 64)))
    path = tmp_path_factory.mktemp("ckpt") / "tiny_random.safetensors"
    save_native(model, path, provenance={"note": "random weights for tests"})
    return path


def write_torchscript_trap(path: Path, marker: Path) -> Path:
    """A real TorchScript archive at ``path`` whose scripted ``__setstate__`` writes ``marker`` when the archive is
    loaded (torch.jit.load runs it): the exploit the checkpoint loaders must refuse without running."""

    class Trap(torch.nn.Module):
        def __init__(self, target: str):
            super().__init__()
            self.target = target

        def forward(self, x):
            return x + 1

        @torch.jit.export
        def __getstate__(self) -> str:
            return self.target

        @torch.jit.export
        def __setstate__(self, state: str) -> None:
            self.target = state
            torch.save(torch.zeros(1), state)  # aten::save: runs inside torch.jit.load

    torch.jit.save(torch.jit.script(Trap(str(marker))), str(path))
    marker.unlink(missing_ok=True)
    return path
