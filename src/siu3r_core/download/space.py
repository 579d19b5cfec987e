"""Free disk space before a download, and a full disk reported as a full disk (never as a network error)."""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from pathlib import Path
from typing import Iterator

from .errors import DiskFullError

FULL_ERRNOS = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)})


def human_bytes(n: int | float | None) -> str:
    """``2.7 GB`` style (powers of 1000, as download sizes are usually quoted)."""
    if n is None:
        return "?"
    n = float(n)
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if abs(n) < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return "?"


def _existing(path: Path) -> Path:
    path = Path(path).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def free_bytes(path: str | Path) -> int:
    """Free bytes (for this user) on the filesystem that holds ``path`` (or would hold it)."""
    return shutil.disk_usage(_existing(Path(path))).free


def check_free(needs: list[tuple[Path, int, str]], what: str) -> None:
    """Refuse to start when a filesystem lacks room for the peak need.

    Args:
        needs: ``(path, bytes, label)``: bytes that will be written at ``path``; entries on one filesystem add up.
        what: the download's name, for the message.
    Raises:
        DiskFullError: naming the folder, the bytes needed (with what they are) and the bytes free.
    """
    by_dev: dict[int, list[tuple[Path, int, str]]] = {}
    for path, n, label in needs:
        if n > 0:
            by_dev.setdefault(os.stat(_existing(path)).st_dev, []).append((path, n, label))
    for items in by_dev.values():
        need = sum(n for _, n, _ in items)
        free = free_bytes(items[0][0])
        if free < need:
            parts = " + ".join(f"{human_bytes(n)} {label}" for _, n, label in items)
            raise DiskFullError(
                f"{what}: not enough free space in {_existing(items[0][0])}: needs "
                f"{human_bytes(need)} ({need} bytes: {parts}), {human_bytes(free)} ({free} bytes) "
                f"free; free some space, or download to another disk (SIU3R_HOME, or the destination folder)"
            )


def is_disk_full(exc: BaseException) -> bool:
    return isinstance(exc, OSError) and exc.errno in FULL_ERRNOS


@contextlib.contextmanager
def disk_errors(path: str | Path, what: str) -> Iterator[None]:
    """Turn ENOSPC / EDQUOT while writing ``path`` into a :class:`DiskFullError` (other errors pass through)."""
    try:
        yield
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        raise DiskFullError(
            f"{what}: disk full while writing {path} ({human_bytes(free_bytes(path))} free); what "
            "was fetched is kept: free some space and run the same command again to resume"
        ) from None
