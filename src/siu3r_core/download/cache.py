"""The download cache: ``$SIU3R_HOME`` (default ``$XDG_CACHE_HOME/siu3r``, i.e. ``~/.cache/siu3r``).

Layout::

    manifest.json                      {"version": 1, "entries": {name: record}}
    models/<name>.safetensors          converted checkpoints (native or init safetensors, memory-mapped on load)
    downloads/<name>/<file>.part       partial downloads (+ ``.part.json``: size + SHA-256 key, url, etag) that a
                                       rerun resumes; ``<file>`` (+ ``.json``): the verified raw file, kept until
                                       the converted file is verified and recorded
    locks/<name>.lock                  the per-name download lock (flock; see ``lock``)

A record is written only after the file passed its size and hash checks and its conversion; the manifest is
rewritten atomically under an exclusive lock, so two concurrent downloads never lose each other's entry.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from pathlib import Path
from typing import Any, Iterator

from ..errors import BadInputError
from ..io.atomic import write_text_atomic

MANIFEST_VERSION = 1


def cache_home() -> Path:
    """``$SIU3R_HOME``, else ``$XDG_CACHE_HOME/siu3r``, else ``~/.cache/siu3r`` (not created here)."""
    env = os.environ.get("SIU3R_HOME")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "siu3r"


class Cache:
    """The cache directory and its manifest."""

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else cache_home()

    @property
    def manifest_path(self) -> Path:
        return self.root / "manifest.json"

    def model_path(self, name: str) -> Path:
        return self.root / "models" / f"{name}.safetensors"

    def download_dir(self, name: str) -> Path:
        return self.root / "downloads" / name

    def records(self) -> dict[str, dict[str, Any]]:
        """All manifest records (empty when there is no manifest yet)."""
        p = self.manifest_path
        if not p.is_file():
            return {}
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise BadInputError(p, f"unreadable download manifest ({exc}); delete it and download again") from None
        if not isinstance(data, dict) or data.get("version") != MANIFEST_VERSION:
            raise BadInputError(p, "download manifest of an unknown version; delete it and download again")
        return dict(data.get("entries") or {})

    def record(self, name: str) -> dict[str, Any] | None:
        return self.records().get(name)

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".manifest.lock", "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def put(self, name: str, record: dict[str, Any]) -> None:
        """Add or replace one record (read-modify-write under the lock, atomic rename)."""
        with self._locked():
            entries = self.records()
            entries[name] = record
            write_text_atomic(
                self.manifest_path,
                json.dumps({"version": MANIFEST_VERSION, "entries": entries}, indent=1, sort_keys=True),
            )
