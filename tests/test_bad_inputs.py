"""A corpus of bad inputs and interruptions, as a new user would try them, across every command.

Each case: exit 2 (130 for SIGINT), exactly one line on stderr (``--quiet``: progress is off), no traceback,
no output and no temporary left behind, every input byte-for-byte untouched.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import run_cli, write_torchscript_trap

REPO = Path(__file__).resolve().parents[1]
ROOM = REPO / "examples" / "room3"


# ------------------------------------------------------------------------------------------------- workspace
@pytest.fixture(scope="module")
def base(tmp_path_factory, tiny_checkpoint, demo_bundle, synthetic_data):
    """Read-only source material, copied into each case's own workspace."""
    root = tmp_path_factory.mktemp("bad_inputs_base")
    (root / "img").mkdir()
    for n in ("view1.jpg", "view2.jpg"):
        shutil.copy(ROOM / n, root / "img" / n)
    shutil.copy(ROOM / "intrinsics.json", root / "img" / "intrinsics.json")
    shutil.copy(tiny_checkpoint, root / "tiny.safetensors")
    shutil.copytree(demo_bundle, root / "bundle")
    root.joinpath("data").symlink_to(synthetic_data, target_is_directory=True)

    write_torchscript_trap(root / "script.ckpt", root / "PWNED")  # its load would write PWNED
    return root


@pytest.fixture
def ws(base, tmp_path):
    """Per-case workspace: inputs/ (hashed before and after) and out/ (must stay empty)."""
    inputs = tmp_path / "inputs"
    shutil.copytree(base, inputs, symlinks=True, ignore=shutil.ignore_patterns("data"))
    inputs.joinpath("data").symlink_to(os.path.realpath(base / "data"), target_is_directory=True)
    (tmp_path / "out").mkdir()
    return tmp_path


def tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_symlink():
            h.update(f"L {p.relative_to(root)} {os.readlink(p)}".encode())
        elif p.is_file():
            h.update(f"F {p.relative_to(root)} {p.stat().st_mode:o}".encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
        elif p.is_dir():
            h.update(f"D {p.relative_to(root)}".encode())
    return h.hexdigest()


# ------------------------------------------------------------------------------------------------- the cases
def _truncate(src: Path, dst: Path, frac: float = 0.5) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * frac)])
    return dst


def _setup_bundle_with(ws: Path, name: str, mutate) -> Path:
    b = ws / "inputs" / name
    shutil.copytree(ws / "inputs" / "bundle", b)
    mutate(b)
    return b


def _thing_id(ws: Path) -> str:
    inst = json.loads((ws / "inputs" / "bundle" / "scene.json").read_text())["instances"]
    return str(next(i["id"] for i in inst if i["type"] == "thing"))


I = "inputs"
O = "out/result"


def infer(ws, *extra, imgs=("img/view1.jpg", "img/view2.jpg")):
    return [
        "infer",
        *[str(ws / I / p) for p in imgs],
        "-c",
        str(ws / I / "tiny.safetensors"),
        "--out",
        str(ws / O),
        *extra,
    ]


def _zero_byte(ws):
    (ws / I / "empty.jpg").write_bytes(b"")
    return infer(ws, imgs=("empty.jpg", "img/view2.jpg"))


def _garbage_image(ws):
    (ws / I / "garbage.jpg").write_bytes(b"not an image at all")
    return infer(ws, imgs=("garbage.jpg", "img/view2.jpg"))


def _truncated_jpeg(ws):
    _truncate(ws / I / "img/view1.jpg", ws / I / "half.jpg", 0.02)
    return infer(ws, imgs=("half.jpg", "img/view2.jpg"))


def _dir_as_image(ws):
    return infer(ws, imgs=("img", "img/view2.jpg"))


def _truncated_safetensors(ws):
    _truncate(ws / I / "tiny.safetensors", ws / I / "cut.safetensors")
    return _ckpt(ws, "cut.safetensors")


def _ckpt(ws, name):
    return [
        "infer",
        str(ws / I / "img/view1.jpg"),
        str(ws / I / "img/view2.jpg"),
        "-c",
        str(ws / I / name),
        "--out",
        str(ws / O),
    ]


def _empty_ckpt(ws):
    (ws / I / "empty.ckpt").write_bytes(b"")
    return _ckpt(ws, "empty.ckpt")


def _text_ckpt(ws):
    (ws / I / "notes.ckpt").write_text("hello\n")
    return _ckpt(ws, "notes.ckpt")


def _malicious_pickle(ws):
    import pickle

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {ws / I / 'PWNED'}",))

    (ws / I / "evil.ckpt").write_bytes(pickle.dumps({"state_dict": Evil()}))
    return _ckpt(ws, "evil.ckpt")


def _bad_intrinsics(ws):
    (ws / I / "k.json").write_text("{oops")
    return infer(ws, "--intrinsics", str(ws / I / "k.json"))


def _binary_batch_file(ws):  # was exit 1: UnicodeDecodeError
    (ws / I / "batch.txt").write_bytes(b"\xff\xfe\x00bad")
    return ["infer", "--batch", str(ws / I / "batch.txt"), "--out", str(ws / O)]


def _pairs_not_a_list(ws):  # a JSON object is a malformed pairs file, and says so
    (ws / I / "pairs.json").write_text('{"scan": "scene0000_00"}')
    return [
        "eval",
        "--data",
        str(ws / I / "data"),
        "-c",
        str(ws / I / "tiny.safetensors"),
        "--pairs",
        str(ws / I / "pairs.json"),
        "--out",
        str(ws / O),
    ]


CASES = {
    # ---------------------------------------------------------------- infer
    "infer-zero-byte-image": _zero_byte,
    "infer-garbage-image": _garbage_image,
    "infer-truncated-jpeg": _truncated_jpeg,
    "infer-directory-as-image": _dir_as_image,
    "infer-missing-image": lambda ws: infer(ws, imgs=("nope.jpg", "img/view2.jpg")),
    "infer-one-image": lambda ws: infer(ws, imgs=("img/view1.jpg",)),
    "infer-truncated-safetensors": _truncated_safetensors,
    "infer-empty-checkpoint": _empty_ckpt,
    "infer-text-checkpoint": _text_ckpt,
    "infer-directory-as-checkpoint": lambda ws: _ckpt(ws, "img"),
    "infer-missing-checkpoint": lambda ws: _ckpt(ws, "nope.ckpt"),
    "infer-torchscript-checkpoint": lambda ws: _ckpt(ws, "script.ckpt"),
    "infer-malicious-pickle": _malicious_pickle,
    "infer-nan-fx": lambda ws: infer(ws, "--fx", "nan"),
    "infer-inf-fov": lambda ws: infer(ws, "--fov", "inf"),
    "infer-fx-with-fov": lambda ws: infer(ws, "--fx", "200", "--fov", "60"),
    "infer-intrinsics-with-fx": lambda ws: infer(
        ws, "--intrinsics", str(ws / I / "img/intrinsics.json"), "--fx", "200"
    ),
    "infer-negative-fx": lambda ws: infer(ws, "--fx", "-5"),
    "infer-fx-count-mismatch": lambda ws: infer(ws, "--fx", "200", "--fx", "210", "--fx", "220"),
    "infer-bad-threshold": lambda ws: infer(ws, "--class-threshold", "1.5"),
    "infer-nan-threshold": lambda ws: infer(ws, "--pixel-threshold", "nan"),
    "infer-out-under-a-file": lambda ws: [*infer(ws)[:-2], "--out", str(ws / I / "img/view1.jpg" / "sub")],
    "infer-out-exists": lambda ws: [*infer(ws)[:-2], "--out", str(ws / I / "bundle")],
    "infer-bad-device": lambda ws: infer(ws, "--device", "tpu"),
    "infer-missing-batch-file": lambda ws: ["infer", "--batch", str(ws / I / "nope.txt"), "--out", str(ws / O)],
    "infer-bad-intrinsics-json": lambda ws: _bad_intrinsics(ws),
    "infer-binary-batch-file": _binary_batch_file,
    # ---------------------------------------------------------------- convert
    "convert-truncated-safetensors": lambda ws: [
        "convert",
        str(_truncate(ws / I / "tiny.safetensors", ws / I / "cut.safetensors")),
        str(ws / O) + ".safetensors",
    ],
    "convert-torchscript": lambda ws: ["convert", str(ws / I / "script.ckpt"), str(ws / O) + ".safetensors"],
    "convert-directory": lambda ws: ["convert", str(ws / I / "img"), str(ws / O) + ".safetensors"],
    "convert-wrong-suffix": lambda ws: ["convert", str(ws / I / "tiny.safetensors"), str(ws / O) + ".pt"],
    "convert-dst-exists": lambda ws: ["convert", str(ws / I / "tiny.safetensors"), str(ws / I / "tiny.safetensors")],
    # ---------------------------------------------------------------- info / export
    "info-truncated-scene-ply": lambda ws: [
        "info",
        str(_setup_bundle_with(ws, "b2", lambda b: _truncate(b / "scene.ply", b / "scene.ply", 0.6))),
    ],
    "info-missing-scene-json": lambda ws: [
        "info",
        str(_setup_bundle_with(ws, "b2", lambda b: (b / "scene.json").unlink())),
    ],
    "info-bad-json": lambda ws: [
        "info",
        str(_setup_bundle_with(ws, "b2", lambda b: (b / "scene.json").write_text("{not json"))),
    ],
    "info-not-a-directory": lambda ws: ["info", str(ws / I / "img/view1.jpg")],
    "export-truncated-scene-ply": lambda ws: [
        "export",
        str(_setup_bundle_with(ws, "b2", lambda b: _truncate(b / "scene.ply", b / "scene.ply", 0.6))),
        "--format",
        "ply",
        "--out",
        str(ws / O) + ".ply",
    ],
    "export-unknown-format": lambda ws: [
        "export",
        str(ws / I / "bundle"),
        "--format",
        "obj",
        "--out",
        str(ws / O) + ".obj",
    ],
    "export-missing-bundle": lambda ws: [
        "export",
        str(ws / I / "nope"),
        "--format",
        "ply",
        "--out",
        str(ws / O) + ".ply",
    ],
    "export-bad-cameras": lambda ws: [
        "export",
        str(_setup_bundle_with(ws, "b2", lambda b: (b / "cameras.json").write_text("[]"))),
        "--format",
        "colmap",
        "--out",
        str(ws / O),
    ],
    # ---------------------------------------------------------------- edit
    "edit-move-nan": lambda ws: [
        "edit",
        "move",
        str(ws / I / "bundle"),
        "--id",
        _thing_id(ws),
        "--translate",
        "nan",
        "0",
        "0",
        "--out",
        str(ws / O),
    ],
    "edit-move-inf-rotation": lambda ws: [
        "edit",
        "move",
        str(ws / I / "bundle"),
        "--id",
        _thing_id(ws),
        "--rotate-deg",
        "0",
        "inf",
        "0",
        "--out",
        str(ws / O),
    ],
    "edit-hue-nan": lambda ws: [
        "edit",
        "recolor",
        str(ws / I / "bundle"),
        "--id",
        _thing_id(ws),
        "--hue-shift",
        "nan",
        "--out",
        str(ws / O),
    ],
    "edit-out-is-input": lambda ws: [
        "edit",
        "remove",
        str(ws / I / "bundle"),
        "--id",
        _thing_id(ws),
        "--out",
        str(ws / I / "bundle"),
        "--overwrite",
    ],
    "edit-unknown-id": lambda ws: ["edit", "remove", str(ws / I / "bundle"), "--id", "999", "--out", str(ws / O)],
    "edit-unknown-class": lambda ws: [
        "edit",
        "remove",
        str(ws / I / "bundle"),
        "--class",
        "spaceship",
        "--out",
        str(ws / O),
    ],
    "edit-text-no-match": lambda ws: [
        "edit",
        "remove",
        str(ws / I / "bundle"),
        "--text",
        "the wardrobe",
        "--out",
        str(ws / O),
    ],
    "edit-bad-color": lambda ws: [
        "edit",
        "recolor",
        str(ws / I / "bundle"),
        "--id",
        _thing_id(ws),
        "--color",
        "blue",
        "--out",
        str(ws / O),
    ],
    "edit-refill-torchscript": lambda ws: [
        "edit",
        "remove",
        str(ws / I / "bundle"),
        "--id",
        _thing_id(ws),
        "--refill",
        "--checkpoint",
        str(ws / I / "script.ckpt"),
        "--out",
        str(ws / O),
    ],
    # ---------------------------------------------------------------- eval
    "eval-missing-data": lambda ws: [
        "eval",
        "--data",
        str(ws / I / "nope"),
        "-c",
        str(ws / I / "tiny.safetensors"),
        "--out",
        str(ws / O),
    ],
    "eval-bad-protocol": lambda ws: [
        "eval",
        "--data",
        str(ws / I / "data"),
        "--protocol",
        "mine",
        "--out",
        str(ws / O),
    ],
    "eval-negative-limit": lambda ws: ["eval", "--data", str(ws / I / "data"), "--limit", "-1", "--out", str(ws / O)],
    "eval-pairs-not-a-list": _pairs_not_a_list,
    "eval-torchscript": lambda ws: [
        "eval",
        "--data",
        str(ws / I / "data"),
        "-c",
        str(ws / I / "script.ckpt"),
        "--out",
        str(ws / O),
    ],
    # ---------------------------------------------------------------- train
    "train-no-config": lambda ws: ["train", "--data", str(ws / I / "data"), "--out", str(ws / O)],
    "train-init-torchscript": lambda ws: [
        "train",
        "--config",
        "tiny",
        "--data",
        str(ws / I / "data"),
        "--init",
        str(ws / I / "script.ckpt"),
        "--out",
        str(ws / O),
        "--steps",
        "1",
    ],
    "train-init-truncated": lambda ws: [
        "train",
        "--config",
        "tiny",
        "--data",
        str(ws / I / "data"),
        "--init",
        str(_truncate(ws / I / "tiny.safetensors", ws / I / "cut.safetensors")),
        "--out",
        str(ws / O),
        "--steps",
        "1",
    ],
    "train-init-directory": lambda ws: [
        "train",
        "--config",
        "tiny",
        "--data",
        str(ws / I / "data"),
        "--init",
        str(ws / I / "img"),
        "--out",
        str(ws / O),
        "--steps",
        "1",
    ],
    "train-resume-nothing": lambda ws: ["train", "--resume", str(ws / I / "img")],
    # ---------------------------------------------------------------- prepare
    "prepare-scannet-missing": lambda ws: ["prepare", "scannet", str(ws / I / "nope"), "--out", str(ws / O)],
    "prepare-scanrefer-missing": lambda ws: [
        "prepare",
        "scanrefer",
        str(ws / I / "nope.json"),
        "--data",
        str(ws / I / "data"),
    ],
    "prepare-synthetic-out-under-file": lambda ws: [
        "prepare",
        "synthetic",
        "--out",
        str(ws / I / "img/view1.jpg" / "d"),
        "--scenes",
        "1",
        "--size",
        "16",
        "--frames",
        "12",
    ],
}


def assert_clean_failure(proc, ws: Path, before: str, code: int = 2, message: str | None = None) -> str:
    """Exit ``code``, one stderr line (holding ``message`` if given), inputs unchanged, nothing written under out/,
    no temporaries or interrupted-replace copies left; returns the line."""
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    if message is not None:
        assert message in lines[0], lines[0]
    assert tree_hash(ws / I) == before, "an input was modified"
    assert not any((ws / "out").iterdir()), f"output left behind: {list((ws / 'out').iterdir())}"
    leftovers = [p for p in ws.rglob("*") if p.name.endswith((".tmp", ".replaced")) or p.name == ".siu3r-partial"]
    assert not leftovers, leftovers
    assert not (ws / I / "PWNED").exists() and not (ws.parent / "PWNED").exists()
    return lines[0]


def test_corpus_is_large_and_covers_every_command():
    cmds = {name.split("-")[0] for name in CASES}
    assert cmds >= {"infer", "convert", "export", "info", "edit", "eval", "train", "prepare"}
    assert len(CASES) >= 40


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input(name, ws):
    args = CASES[name](ws)  # may create extra bad files under inputs/ first
    before_inputs = tree_hash(ws / I)
    proc = run_cli(*args, "--quiet", cwd=ws, timeout=300)
    assert_clean_failure(proc, ws, before_inputs)


# ------------------------------------------------------------------------------------------------- interruptions
def _start(args, cwd):
    exe = Path(sys.executable).with_name("siu3r")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [str(exe), *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        stdin=subprocess.DEVNULL,
    )


def _wait_for_temp(ws: Path, timeout: float = 240) -> bool:
    t0 = time.time()
    while time.time() - t0 < timeout:
        if list((ws / "out").glob(".*.tmp")):
            return True
        time.sleep(0.02)
    return False


@pytest.mark.slow
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupt_during_bundle_write_leaves_nothing(sig, code, ws):
    """Interrupted while the bundle is being written (its temporary directory exists): exit code, one line, no
    output and no temporary left."""
    before = tree_hash(ws / I)
    proc = _start([*infer(ws), "--render-orbit", "24", "--quiet"], ws)
    try:
        assert _wait_for_temp(ws), "the bundle temporary never appeared"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    result = subprocess.CompletedProcess(proc.args, proc.returncode, "", err)
    assert_clean_failure(result, ws, before, code)


@pytest.mark.slow
def test_stale_temporary_of_a_killed_run_is_cleaned_and_nothing_else(ws):
    """After kill -9 the temporary stays; the next write to the same target removes it, but never a look-alike
    directory without our marker, nor a live writer's."""
    from siu3r_core.io.atomic import TMP_MARKER, clean_stale_temporaries

    target = ws / "out" / "scene"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = ws / "out" / ".scene.abcd1234.tmp"
    stale.mkdir()
    (stale / "scene.ply").write_bytes(b"x" * 100)
    (stale / TMP_MARKER).write_text(json.dumps({"pid": dead.pid, "host": os.uname().nodename, "created": time.time()}))
    live = ws / "out" / ".scene.live5678.tmp"
    live.mkdir()
    (live / TMP_MARKER).write_text(
        json.dumps({"pid": os.getppid(), "host": os.uname().nodename, "created": time.time()})
    )
    foreign = ws / "out" / ".scene.zzzz9999.tmp"  # same name pattern, not ours
    foreign.mkdir()
    (foreign / "keep.txt").write_text("user data")
    other = ws / "out" / ".other.abcd1234.tmp"  # ours, but of another target
    other.mkdir()
    (other / TMP_MARKER).write_text((stale / TMP_MARKER).read_text())
    assert clean_stale_temporaries(target) == [stale]
    assert not stale.exists() and live.is_dir() and foreign.is_dir() and other.is_dir()
    assert (foreign / "keep.txt").read_text() == "user data"


@pytest.mark.slow
def test_stale_temporary_removed_by_the_next_cli_run(ws):
    from siu3r_core.io.atomic import TMP_MARKER

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = ws / "out" / ".edited.q1w2e3r4.tmp"
    stale.mkdir()
    (stale / TMP_MARKER).write_text(json.dumps({"pid": dead.pid, "host": os.uname().nodename, "created": time.time()}))
    r = run_cli(
        "edit", "remove", str(ws / I / "bundle"), "--id", _thing_id(ws), "--out", str(ws / "out" / "edited"), "--quiet"
    )
    assert r.returncode == 0, r.stderr
    assert not stale.exists() and (ws / "out" / "edited" / "scene.json").is_file()
    assert not list((ws / "out" / "edited").rglob(TMP_MARKER))
