"""Checkpoints are data: a TorchScript archive (code) is refused before torch.load sees it, in every entry point."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest
import torch

from conftest import run_cli, write_torchscript_trap


@pytest.fixture
def trap(tmp_path):
    marker = tmp_path / "PWNED"
    return write_torchscript_trap(tmp_path / "model.ckpt", marker), marker


def test_archive_really_runs_code_when_loaded_by_torch(trap):
    """The fixture is a real exploit: plain torch.jit.load creates the marker (so the tests below can fail)."""
    path, marker = trap
    with pytest.raises(Exception):  # noqa: B017 - how it fails does not matter; the marker is the check
        torch.jit.load(str(path))
    assert marker.exists()


def test_read_checkpoint_refuses_torchscript_without_running_it(trap):
    from siu3r_core.checkpoints import read_checkpoint
    from siu3r_core.errors import CheckpointError

    path, marker = trap
    with pytest.raises(CheckpointError, match="TorchScript"):
        read_checkpoint(path)
    assert not marker.exists()


def test_safe_torch_load_refuses_torchscript_zip_with_code_dir_only(tmp_path):
    """A zip with a code/ folder but no constants.pkl is refused too (decided by the zip's members)."""
    from siu3r_core.checkpoints import safe_torch_load
    from siu3r_core.errors import CheckpointError

    plain = tmp_path / "plain.pt"
    torch.save({"a": torch.zeros(2)}, plain)
    crafted = tmp_path / "crafted.pt"
    with zipfile.ZipFile(plain) as src, zipfile.ZipFile(crafted, "w", zipfile.ZIP_STORED) as dst:
        for n in src.namelist():
            dst.writestr(n, src.read(n))
        dst.writestr("plain/code/__torch__.py", "def f(): pass\n")
    assert safe_torch_load(plain)["a"].shape == (2,)  # a plain torch.save file still loads
    with pytest.raises(CheckpointError, match="TorchScript"):
        safe_torch_load(crafted)


def test_unpickler_allowlist_is_fixed():
    """torch names resolve only from the fixed list; anything else is an inert placeholder (no getattr(torch, x))."""
    import io

    from siu3r_core.checkpoints.safe_unpickle import Placeholder, RestrictedUnpickler

    up = RestrictedUnpickler(io.BytesIO(b""))
    assert up.find_class("torch", "float16") is torch.float16
    assert up.find_class("torch", "bfloat16") is torch.bfloat16
    for name in ("load", "jit", "hub", "save", "distributed", "ops"):
        obj = up.find_class("torch", name)
        assert isinstance(obj, type) and issubclass(obj, Placeholder), name
    src = Path(__file__).resolve().parents[1] / "src/siu3r_core/checkpoints/safe_unpickle.py"
    assert "getattr(torch, name" not in src.read_text()


ENTRY_POINTS = {
    "infer": lambda ck, tmp: [
        "infer",
        "examples/room3/view1.jpg",
        "examples/room3/view2.jpg",
        "--checkpoint",
        str(ck),
        "--out",
        str(tmp / "out"),
    ],
    "convert": lambda ck, tmp: ["convert", str(ck), str(tmp / "out.safetensors")],
    "eval": lambda ck, tmp: ["eval", "--data", str(tmp / "data"), "--checkpoint", str(ck), "--out", str(tmp / "ev")],
    "train": lambda ck, tmp: [
        "train",
        "--config",
        "tiny",
        "--data",
        str(tmp / "data"),
        "--init",
        str(ck),
        "--out",
        str(tmp / "run"),
        "--steps",
        "1",
    ],
}


@pytest.mark.parametrize("entry", sorted(ENTRY_POINTS))
@pytest.mark.slow
def test_cli_entry_points_refuse_torchscript(entry, trap, tmp_path, synthetic_data):
    path, marker = trap
    repo = Path(__file__).resolve().parents[1]
    (tmp_path / "data").symlink_to(synthetic_data, target_is_directory=True)
    proc = run_cli(*ENTRY_POINTS[entry](path, tmp_path), "--quiet", cwd=repo)
    assert proc.returncode == 2, proc.stderr
    assert "TorchScript" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not marker.exists()
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.safetensors").exists()


@pytest.mark.slow
def test_edit_refill_refuses_torchscript(trap, tmp_path, demo_bundle):
    path, marker = trap
    inst = json.loads((demo_bundle / "scene.json").read_text())["instances"]
    thing = next(i for i in inst if i["type"] == "thing")
    proc = run_cli(
        "edit",
        "remove",
        str(demo_bundle),
        "--id",
        str(thing["id"]),
        "--refill",
        "--checkpoint",
        str(path),
        "--out",
        str(tmp_path / "edited"),
        "--quiet",
    )
    assert proc.returncode == 2, proc.stderr
    assert "TorchScript" in proc.stderr and "Traceback" not in proc.stderr
    assert not marker.exists()
    assert not (tmp_path / "edited").exists()
