"""SHA-256 of a file, read in chunks (checkpoints are hundreds of MB): what provenance records and downloads verify."""

from __future__ import annotations

import hashlib
from pathlib import Path

CHUNK = 1 << 22  # 4 MiB reads


def sha256_file(path: str | Path, chunk: int = CHUNK) -> str:
    """Hex SHA-256 digest of the file at ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for buf in iter(lambda: fh.read(chunk), b""):
            h.update(buf)
    return h.hexdigest()
