"""Atomic writes leave nothing behind, even after kill -9, and never lose the user's previous output."""

import os
import signal
import subprocess
import sys
import time

from siu3r_core.io.atomic import atomic_directory, atomic_path

_WRITER = """
import sys, time
from siu3r_core.io.atomic import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_bytes(b"half")
    print(tmp, flush=True)
    time.sleep(60)
"""


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _write_in_new_process(target, text: str) -> None:
    code = "import sys; from siu3r_core.io.atomic import write_text_atomic; write_text_atomic(sys.argv[1], sys.argv[2])"
    subprocess.run([sys.executable, "-c", code, str(target), text], check=True)


def test_temporary_file_of_a_killed_writer_is_removed_by_the_next_run(tmp_path):
    target = tmp_path / "scene.json"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(target)], stdout=subprocess.PIPE, text=True)
    tmp = proc.stdout.readline().strip()
    assert os.path.exists(tmp)
    # a live writer's temporary is not touched by another run writing the same target
    _write_in_new_process(target, "{}")
    assert os.path.exists(tmp)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert os.path.exists(tmp)
    _write_in_new_process(target, '{"a": 1}')
    assert not os.path.exists(tmp)
    assert target.read_text() == '{"a": 1}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.json"]


def test_only_our_abandoned_temporaries_are_removed(tmp_path):
    target = tmp_path / "model.safetensors"
    from siu3r_core.io import atomic

    dead = _dead_pid()
    ours = tmp_path / f".model.safetensors.siu3r-{dead}-{atomic._HOST_TAG}-abcd1234.tmp"
    other_host = tmp_path / f".model.safetensors.siu3r-{dead}-000000-abcd1234.tmp"
    live = tmp_path / f".model.safetensors.siu3r-{os.getppid()}-{atomic._HOST_TAG}-abcd1234.tmp"
    lookalike = tmp_path / ".model.safetensors.abcd1234.tmp"  # not our naming: a user's file
    other_target = tmp_path / f".other.bin.siu3r-{dead}-{atomic._HOST_TAG}-abcd1234.tmp"  # ours, another file
    for p in (ours, other_host, live, lookalike, other_target):
        p.write_bytes(b"x")
    old = time.time() - 2 * 24 * 3600
    os.utime(other_host, (old, old))  # another host's, but over a day old
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"new")
    assert not ours.exists() and not other_host.exists() and not other_target.exists()
    assert live.exists() and lookalike.exists()
    assert target.read_bytes() == b"new"


def test_directory_replaced_at_the_wrong_moment_is_recovered(tmp_path):
    target = tmp_path / "bundle"
    target.mkdir()
    (target / "scene.json").write_text("old")
    # a run killed after moving the old bundle aside and before renaming the new one into place
    os.replace(target, tmp_path / ".bundle.replaced")
    try:
        with atomic_directory(target, overwrite=False):
            raise AssertionError("the old bundle is back, so this write must be refused")
    except Exception as exc:  # BadInputError: already exists
        assert "already exists" in str(exc)
    assert (target / "scene.json").read_text() == "old"
    assert not (tmp_path / ".bundle.replaced").exists()


def test_a_failed_swap_puts_the_old_directory_back(tmp_path, monkeypatch):
    from siu3r_core.io import atomic

    target = tmp_path / "bundle"
    target.mkdir()
    (target / "scene.json").write_text("old")
    real = os.replace
    calls = []

    def flaky(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:  # the rename of the new directory into place
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", flaky)
    try:
        with atomic_directory(target, overwrite=True) as tmp:
            (tmp / "scene.json").write_text("new")
    except KeyboardInterrupt:
        pass
    monkeypatch.setattr(atomic.os, "replace", real)
    assert (target / "scene.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]
