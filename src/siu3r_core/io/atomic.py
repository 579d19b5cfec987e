"""Atomic file and directory writes: a reader never sees a half-written output."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import socket
import tempfile
import time
from pathlib import Path
from typing import Iterable, Iterator

from ..errors import BadInputError, ParameterError
from .ownership import OutputKind, backup_path, check_output, recover_interrupted_replace


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _umask()


# A directory being built by atomic_directory holds this file (our pid, host and start time), so a later run can tell
# its own abandoned temporaries (after kill -9) from anything else next to the target.
TMP_MARKER = ".siu3r-partial"
STALE_AFTER_S = 24 * 3600


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


# A temporary file's name carries its writer (pid and a short hash of the host), so a later run can tell an
# abandoned one (after kill -9) from a live writer's or from anything else next to the target.
_HOST_TAG = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:6]


# any target's temporary file, as atomic_path names it: .NAME.siu3r-PID-HOST-XXXXXXXX.tmp
_FILE_TMP = re.compile(r"^\..+\.siu3r-(\d+)-([0-9a-f]{6})-[A-Za-z0-9_]{8}\.tmp$")
_SWEPT: set[str] = set()  # directories already swept by this process (its own temporaries are all live)


def clean_stale_temporary_files(directory: str | Path) -> list[Path]:
    """Remove abandoned temporaries of :func:`atomic_path` in ``directory`` (``.NAME.siu3r-PID-HOST-XXXXXXXX.tmp``
    whose writer is gone on this host, or older than a day). Nothing else is touched. Each directory is swept once
    per process, so writing many files into one directory stays linear. Returns the removed paths."""
    directory = Path(directory)
    key = os.path.abspath(directory)
    if key in _SWEPT:
        return []
    _SWEPT.add(key)
    removed = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for entry in entries:
        m = _FILE_TMP.match(entry.name)
        if m is None or entry.is_symlink() or not entry.is_file():
            continue
        pid, host = int(m.group(1)), m.group(2)
        try:
            age = time.time() - entry.stat().st_mtime
        except OSError:
            continue
        abandoned = host == _HOST_TAG and pid != os.getpid() and not _pid_alive(pid)
        if abandoned or age > STALE_AFTER_S:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``target``; on success rename it over ``target``.

    On any exception the temporary file is removed and ``target`` is untouched; temporaries of ``target`` that an
    earlier, killed run left behind are removed first.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temporary_files(target.parent)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.name}.siu3r-{os.getpid()}-{_HOST_TAG}-", suffix=".tmp", dir=target.parent
    )
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 files; give the result the permissions a plain open() would have
        os.chmod(tmp_path, 0o666 & ~_UMASK)
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes_atomic(target: str | Path, data: bytes) -> None:
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())


def write_text_atomic(target: str | Path, text: str) -> None:
    write_bytes_atomic(target, text.encode("utf-8"))


def check_output_free(path: str | Path, overwrite: bool) -> None:
    """Refuse to replace an existing output unless ``overwrite`` (a ``ParameterError`` naming ``overwrite``)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise ParameterError("overwrite", "already exists (pass {overwrite} to replace it)", path)


def check_output_writable(path: str | Path) -> None:
    """Refuse an output whose directory cannot be created or written, before any long computation."""
    path = Path(path)
    if path.exists() and not path.is_dir() and path.suffix == "":
        raise BadInputError(path, "exists and is not a directory")
    parent = path.parent
    while not parent.exists():  # the nearest existing ancestor is where the new directories would be made
        if parent.parent == parent:
            break
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise BadInputError(path, f"cannot create it: {parent} is not a directory")
    try:  # a real probe: permission bits say nothing for root or on a read-only file system
        fd, probe = tempfile.mkstemp(prefix=".siu3r-write-probe.", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        import errno

        if exc.errno in (errno.ENOENT, errno.EACCES, errno.EPERM, errno.EROFS) and _virtual_fs(parent):
            raise BadInputError(
                path,
                f"cannot write there: {parent} is a virtual file system of the kernel "
                f"({_virtual_fs(parent)}), not storage; choose another output",
            ) from None
        if exc.errno == errno.ENOENT:  # the directory exists but refuses new entries: say so, not "no such file"
            raise BadInputError(path, f"cannot write there: {parent} does not accept new files") from None
        raise BadInputError(path, f"cannot write there ({parent}: {exc.strerror or exc})") from None


def _virtual_fs(directory: Path) -> str | None:
    """The type of a kernel file system (proc, sysfs, ...) that ``directory`` is on, if it is one."""
    virtual = {"proc", "sysfs", "devtmpfs", "cgroup", "cgroup2", "debugfs", "securityfs", "devpts", "configfs"}
    try:
        d = os.path.realpath(directory)
        best, fstype = "", None
        with open("/proc/self/mounts", encoding="utf-8") as fh:
            for line in fh:
                parts = line.split()
                if len(parts) >= 3:
                    mnt = parts[1].replace("\\040", " ")
                    if (d == mnt or d.startswith(mnt.rstrip("/") + "/")) and len(mnt) > len(best):
                        best, fstype = mnt, parts[2]
    except OSError:
        return None
    return fstype if fstype in virtual else None


def clean_stale_temporaries(target: str | Path) -> list[Path]:
    """Remove abandoned temporaries of ``target`` (``.NAME.<random>.tmp`` directories holding our marker) whose
    writer is gone (same host, pid not running) or that are older than a day. Nothing else is touched.

    Returns the removed paths.
    """
    target = Path(target)
    pattern = re.compile(r"^\." + re.escape(target.name) + r"\.[A-Za-z0-9_]{8}\.tmp$")
    removed = []
    try:
        entries = list(target.parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        if not pattern.match(entry.name) or entry.is_symlink() or not entry.is_dir():
            continue
        marker = entry / TMP_MARKER
        try:
            info = json.loads(marker.read_text())
            pid, host, created = int(info["pid"]), str(info["host"]), float(info["created"])
        except (OSError, ValueError, KeyError, TypeError):
            continue  # no marker of ours: not ours to delete
        abandoned = host == socket.gethostname() and pid != os.getpid() and not _pid_alive(pid)
        if abandoned or time.time() - created > STALE_AFTER_S:
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM (whose handlers raise) until the block is done, so two renames that must happen together
    are never split by an interruption; the signal is delivered right after."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def replace_directory(new: Path, target: Path) -> None:
    """Move the complete directory ``new`` to ``target``, replacing what is there. The old ``target`` waits under
    ``.NAME.replaced`` until the new one is in place and is put back if the second rename fails; a kill -9 between
    the renames is repaired by the next write (:func:`~.ownership.recover_interrupted_replace`)."""
    new, target = Path(new), Path(target)
    if not target.exists():
        os.replace(new, target)
        return
    backup = backup_path(target)
    if os.path.lexists(backup):  # our own stale copy (recover_interrupted_replace refused anything else)
        if backup.is_dir() and not backup.is_symlink():
            shutil.rmtree(backup)
        else:
            backup.unlink()
    with _signals_deferred():
        os.replace(target, backup)
        try:
            os.replace(new, target)
        except BaseException:
            os.replace(backup, target)
            raise
    if backup.is_dir() and not backup.is_symlink():
        shutil.rmtree(backup, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            backup.unlink()


@contextlib.contextmanager
def atomic_directory(
    target: str | Path,
    overwrite: bool = False,
    kind: OutputKind | None = None,
    inputs: Iterable[str | Path | None] = (),
) -> Iterator[Path]:
    """Build a directory under a temporary name next to ``target`` and rename it into place at the end.

    If ``target`` exists it is refused unless ``overwrite``, and (given ``kind``) unless it is a previous output of
    that kind (:func:`~siu3r_core.io.ownership.check_output`); then it is replaced only after the new directory is
    complete, so a crash never leaves a half-written bundle under the target name.
    """
    target = Path(target)
    if kind is not None:
        check_output(target, overwrite, kind, inputs)
    else:  # one of our own internal directories (a training step): no kind to test, the same leftovers rule
        recover_interrupted_replace(target)
        check_output_free(target, overwrite)
    target.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temporaries(target)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        (tmp / TMP_MARKER).write_text(
            json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "created": time.time()})
        )
        yield tmp
        (tmp / TMP_MARKER).unlink()
        os.chmod(tmp, 0o777 & ~_UMASK)  # mkdtemp creates 0700 directories
        replace_directory(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
