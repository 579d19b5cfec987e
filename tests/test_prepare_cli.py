"""`siu3r prepare` end to end in a subprocess (falls back to `python -m siu3r_cli.prepare` until it is wired)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from siu3r_core.data import layout

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}


def _entry() -> list[str]:
    exe = shutil.which("siu3r") or str(Path(sys.executable).parent / "siu3r")
    if Path(exe).exists():
        r = subprocess.run([exe, "prepare", "--help"], capture_output=True, text=True, env=ENV)
        if r.returncode == 0:
            return [exe, "prepare"]
    return [sys.executable, "-m", "siu3r_cli.prepare"]


PREPARE = _entry()


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*PREPARE, *args], capture_output=True, text=True, env=ENV, timeout=300)


@pytest.mark.slow
def test_synthetic_then_raw_scannet_roundtrip(tmp_path):
    r = run(
        "synthetic",
        "--out",
        str(tmp_path / "syn"),
        "--scenes",
        "2",
        "--size",
        "48",
        "--frames",
        "24",
        "--seed",
        "4",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["train_scenes"] == 1 and res["val_scenes"] == 1
    assert (tmp_path / "syn" / "val_pair.json").is_file()
    assert len(layout.SceneDir(tmp_path / "syn" / "train" / "synth0000_00").frame_ids()) == 24

    r = run(
        "synthetic",
        "--out",
        str(tmp_path / "raw"),
        "--scenes",
        "2",
        "--size",
        "48",
        "--frames",
        "24",
        "--seed",
        "4",
        "--raw",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "raw" / "scans" / "synth0000_00" / "synth0000_00.sens").is_file()

    out = tmp_path / "prep"
    for split in ("train", "val"):
        r = run(
            "scannet",
            str(tmp_path / "raw"),
            "--out",
            str(out),
            "--split",
            split,
            "--frame-skip",
            "1",
            "--size",
            "48",
            "--json",
        )
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["scenes"][0]["frames_written"] == 24
    # the split lists route the scenes; the processed panoptic maps equal the direct synthetic output
    s_direct = layout.SceneDir(tmp_path / "syn" / "val" / "synth0001_00")
    s_prep = layout.SceneDir(out / "val" / "synth0001_00")
    assert (s_direct.panoptic(7)[1] == s_prep.panoptic(7)[1]).all()
    assert layout.read_json(out / "val_pair.json")

    # resumable: a second run skips the finished scene
    r = run(
        "scannet",
        str(tmp_path / "raw"),
        "--out",
        str(out),
        "--split",
        "train",
        "--frame-skip",
        "1",
        "--size",
        "48",
        "--json",
    )
    assert r.returncode == 0 and json.loads(r.stdout)["scenes"][0]["skipped_existing"] is True

    r = run("scanrefer", str(tmp_path / "raw" / "ScanRefer_synthetic.json"), "--data", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["val"]["objects"] > 0
    assert (out / "train_refer_seg_data.json").is_file() and (out / "val_refer_pair.json").is_file()


@pytest.mark.slow
def test_bad_input_gives_one_line_and_exit_code_2(tmp_path):
    r = run("scannet", str(tmp_path / "missing"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "missing" in lines[0] and "Traceback" not in r.stderr
    (tmp_path / "raw" / "scans" / "scene0000_00").mkdir(parents=True)
    r = run("scannet", str(tmp_path / "raw"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "scannetv2-labels.combined.tsv" in r.stderr
    r = run("scannet", str(tmp_path / "raw"), "--out", str(tmp_path / "raw" / "o"))  # never inside the input
    assert r.returncode == 2 and "inside the input" in r.stderr and not (tmp_path / "raw" / "o").exists()
    r = run("scanrefer", str(tmp_path / "nope.json"), "--data", str(tmp_path))
    assert r.returncode == 2 and "nope.json" in r.stderr
    # the options are checked (declared once in siu3r.options.ScannetPrepareOptions) before anything is read
    for flag, value, message in (
        ("--split", "test", "error: --split must be train or val (got 'test')"),
        ("--frame-skip", "0", "error: --frame-skip must be at least 1 (got 0)"),
        ("--workers", "0", "error: --workers must be at least 1 (got 0)"),
    ):
        r = run("scannet", str(tmp_path / "raw"), "--out", str(tmp_path / "o2"), flag, value)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and lines == [message], r.stderr
        assert not (tmp_path / "o2").exists()
