"""Downloads by name: the authors' checkpoints, the training inits and the processed ScanNet (``siu3r download``).

Public API::

    entries()                                   # the registry (names, licences, sources), overrides applied
    download(name, ...)                          # fetch + verify + convert + record; returns the manifest record
    download(name, source=FILE)                  # register a file fetched by hand (verified when a hash is known)
    status(entry)                                # present? where?
    resolve_checkpoint(value)                    # --checkpoint / --init values and SIU3R_CHECKPOINT -> a file

Modules: ``registry`` (names), ``cache`` ($SIU3R_HOME + manifest), ``transfer`` (resumable HTTP), ``retry``
(backoff), ``space`` (free disk space, a full disk), ``lock`` (one download per name), ``errors``,
``hub`` (huggingface_hub), ``models`` (checkpoints), ``scannet`` (the dataset), ``resolve`` (names -> files).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Sequence

from ..download_options import DownloadOptions
from ..errors import BadInputError, ParameterError
from .cache import Cache, cache_home
from .errors import DiskFullError, DownloadBusyError, DownloadError, NetworkError
from .registry import Entry, entries, get, names
from .resolve import ENV_CHECKPOINT, resolve_checkpoint
from .space import human_bytes

__all__ = [
    "Cache",
    "DiskFullError",
    "DownloadBusyError",
    "DownloadError",
    "ENV_CHECKPOINT",
    "Entry",
    "NetworkError",
    "cache_home",
    "default_data_dir",
    "download",
    "download_all",
    "entries",
    "get",
    "human_bytes",
    "names",
    "resolve_checkpoint",
    "status",
]


def default_data_dir() -> Path:
    """Where ``siu3r eval`` / ``siu3r train`` look for the processed dataset by default."""
    return Path(os.environ.get("SIU3R_DATA", "data/scannet"))


def lookup(name: str) -> Entry:
    entry = get(name)
    if entry is None:
        raise BadInputError(None, f"unknown name {name!r}; `siu3r models` lists {', '.join(names())}")
    return entry


def download(
    name: str,
    *,
    dest: Path | None = None,
    force: bool = False,
    progress_factory=None,
    info=None,
    split: str = "val",
    scenes: list[str] | None = None,
    limit: int | None = None,
    source: str | Path | None = None,
    wait: bool = True,
) -> dict[str, Any]:
    """Download ``name`` (or, with ``source``, register that hand-fetched file under it); see
    :func:`models.download_model`, :func:`models.register_file` and :func:`scannet.download_scannet`.

    One process at a time per name and ``$SIU3R_HOME``: a second one waits (``info`` says so) or, with
    ``wait=False``, raises :class:`DownloadBusyError`.
    """
    from .lock import name_lock

    entry = lookup(name)
    if entry.kind == "bundled":
        from ..bundled import default_checkpoint

        return {"name": name, "status": "bundled", "path": str(default_checkpoint()), "bytes_fetched": 0}
    if source is not None and entry.kind not in ("model", "init"):
        raise ParameterError("source", f"{{source}} registers a checkpoint file; {name} is a {entry.kind}")
    with name_lock(name, wait=wait, note=info):
        if entry.kind == "dataset":
            from .scannet import download_scannet

            return download_scannet(
                entry,
                dest or default_data_dir(),
                split,
                scenes,
                limit,
                force=force,
                progress_factory=progress_factory,
                info=info,
            )
        from .models import download_model, register_file

        if source is not None:
            return register_file(entry, source, dest=dest, note=info)
        return download_model(entry, force=force, dest=dest, note=info, progress_factory=progress_factory)


def download_all(
    names: Sequence[str],
    options: DownloadOptions | None = None,
    *,
    progress_factory=None,
    info=None,
    on_done: Callable[[Entry, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """``siu3r download NAME...`` as one call: each distinct name in turn with ``options`` (see :func:`download`);
    ``info(line)`` first names each one's source and licence; ``on_done(entry, result)`` after each. Options that cannot apply are refused before anything is fetched:
    ``scenes`` / ``limit`` without the dataset among ``names``, ``source`` with more than one name."""
    options = options or DownloadOptions()
    found = [lookup(n) for n in dict.fromkeys(names)]
    if (options.scenes or options.limit) and not any(e.kind == "dataset" for e in found):
        raise ParameterError(["scenes", "limit"], "{scenes} and {limit} apply to scannet only")
    if options.source is not None and len(found) != 1:
        raise ParameterError("source", "{source} registers one file: give exactly one NAME")
    results = []
    for entry in found:
        if info is not None:
            info(f"{entry.name}: {entry.source_url()} ({entry.licence})")
        res = download(
            entry.name,
            dest=options.dest,
            force=options.force,
            split=options.split,
            scenes=list(options.scenes) or None,
            limit=options.limit,
            progress_factory=progress_factory,
            info=info,
            source=options.source,
            wait=options.wait,
        )
        results.append(res)
        if on_done is not None:
            on_done(entry, res)
    return results


def status(entry: Entry, cache: Cache | None = None) -> dict[str, Any]:
    """``{"present": bool, "where": path or None, ...}`` for ``siu3r models``."""
    cache = cache or Cache()
    if entry.kind == "bundled":
        from ..bundled import BUNDLED_MODEL

        return {
            "present": BUNDLED_MODEL.is_file(),
            "where": str(BUNDLED_MODEL),
            "size": BUNDLED_MODEL.stat().st_size if BUNDLED_MODEL.is_file() else None,
        }
    rec = cache.record(entry.name)
    if not rec or not Path(rec.get("path", "")).exists():
        return {"present": False, "where": None, "size": entry.size}
    out = {
        "present": True,
        "where": rec["path"],
        "size": rec.get("size"),
        "sha256": rec.get("sha256"),
        "revision": rec.get("revision"),
    }
    if entry.kind == "dataset":
        out["splits"] = {k: len(v.get("scenes", [])) for k, v in (rec.get("splits") or {}).items()}
    return out
