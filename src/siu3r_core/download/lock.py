"""One download of a name at a time per ``$SIU3R_HOME``: an OS lock (``flock``) on ``locks/<name>.lock``.

The kernel releases the lock when its holder exits, however it exits (Ctrl-C, ``kill -9``, a power cut ends the
process too), so a stale lock file never blocks anyone. A second process waits (after one notice) or, with
``wait=False``, stops with exit code 2.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from typing import Iterator

from .cache import Cache
from .errors import DownloadBusyError


@contextlib.contextmanager
def name_lock(name: str, cache: Cache | None = None, *, wait: bool = True, note=None) -> Iterator[None]:
    """Hold the per-name download lock for the ``with`` body."""
    cache = cache or Cache()
    folder = cache.root / "locks"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.lock"
    fh = open(path, "a+")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "?"
            if not wait:
                raise DownloadBusyError(
                    f"{name}: another siu3r download of it is running (pid {holder}, lock "
                    f"{path}); wait for it to finish, or let this run wait for it"
                ) from None
            if note is not None:
                note(f"{name}: another siu3r download of it is running (pid {holder}); waiting for it to finish")
            fcntl.flock(fh, fcntl.LOCK_EX)
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                fh.seek(0)
                fh.truncate()
            fcntl.flock(fh, fcntl.LOCK_UN)
    finally:
        fh.close()
