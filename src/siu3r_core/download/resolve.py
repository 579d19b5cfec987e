"""Checkpoint arguments that may be names: ``--checkpoint siu3r-large``, ``--init mast3r-init``, ``SIU3R_CHECKPOINT``.

A name's converted file is checked against the size and SHA-256 its manifest record holds before it is used.
An existing file always wins over a name of the same spelling; anything that is neither a file nor a known name is
passed through unchanged, so the loaders report the missing file as before.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import BadInputError, ParameterError
from ..io.checksum import sha256_file
from . import registry
from .cache import Cache

ENV_CHECKPOINT = "SIU3R_CHECKPOINT"


def resolve_checkpoint(value: str | Path | None, *, use_env: bool = True) -> Path | None:
    """A checkpoint option's value -> the file to load (None = the bundled default model).

    ``None`` falls back to ``$SIU3R_CHECKPOINT`` when ``use_env`` (itself a name or a path), then to None.
    Raises:
        BadInputError: a known name that is not downloaded (the message gives the ``siu3r download`` command),
            or a dataset name given as a checkpoint.
    """
    if value is None:
        env = os.environ.get(ENV_CHECKPOINT, "").strip() if use_env else ""
        return resolve_checkpoint(env, use_env=False) if env else None
    text = os.fspath(value)
    path = Path(text).expanduser()
    if path.is_file():
        return path
    entry = registry.get(text)
    if entry is None:
        return path
    if entry.kind == "bundled":
        from ..bundled import default_checkpoint

        return default_checkpoint()
    if entry.kind == "dataset":
        raise ParameterError(
            "data", f"{text} is a dataset, not a checkpoint (use it with {{data}} after `siu3r download {text}`)"
        )
    rec = Cache().record(text)
    if rec and Path(rec.get("path", "")).is_file():
        return _checked(text, rec)
    raise BadInputError(
        None, f"{text} is not downloaded: run `siu3r download {text}` first (or pass a checkpoint file path)"
    )


def _checked(name: str, rec: dict) -> Path:
    """The recorded converted file, once its size and SHA-256 match the manifest (a changed file is refused).

    Hashing siu3r-large takes seconds, so a file is hashed again only when its (size, mtime, inode) differ from
    those of its last successful check (kept in the record as ``verified_stat``, the way rsync and make decide
    that a file changed)."""
    path = Path(rec["path"])
    want_size, want_sha = rec.get("converted_size"), rec.get("converted_sha256")
    st = path.stat()
    stat_key = [st.st_size, st.st_mtime_ns, st.st_ino]
    problem = None
    if want_size is not None and st.st_size != want_size:
        problem = f"{st.st_size} bytes, the manifest records {want_size}"
    elif want_sha and rec.get("verified_stat") != stat_key:
        got = sha256_file(path)
        if got != want_sha:
            problem = f"SHA-256 {got}, the manifest records {want_sha}"
        else:
            try:
                Cache().put(name, {**rec, "verified_stat": stat_key})
            except OSError:  # a read-only SIU3R_HOME: check again next time
                pass
    if problem:
        raise BadInputError(
            path,
            f"{name}: the converted file changed since it was downloaded ({problem}); run "
            f"`siu3r download {name} --force`",
        )
    return path
