"""Our native checkpoint: one ``.safetensors`` file whose header metadata carries the JSON description.

Metadata keys (all strings, as safetensors requires):

* ``format`` = ``"siu3r-native"``, ``format_version`` = ``"1"``;
* ``config``: JSON of :class:`~siu3r_core.model.configs.SIU3RConfig`;
* ``classes``: JSON of the class table (:meth:`ClassTable.to_json`);
* ``provenance``: JSON dict (source file, its detected format, load report summary, tool versions).

Tied tensors (the DPT ``layer_rn`` aliases) are stored once under their first name; loading restores the ties.
Loading memory-maps the file, so the weights are read lazily and not copied a second time.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import torch
from torch import nn

from ..classes import SCANNET20, ClassTable
from ..errors import CheckpointError
from ..io.atomic import atomic_path
from .apply import alias_groups

FORMAT_NAME = "siu3r-native"
FORMAT_VERSION = "1"
_MAX_HEADER = 100 * 1024 * 1024


def is_safetensors(path: str | Path) -> bool:
    """True when the file starts like a safetensors file (u64 header length, then a JSON object)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(9)
    except OSError:
        return False
    if len(head) < 9:
        return False
    (n,) = struct.unpack("<Q", head[:8])
    return 2 <= n <= _MAX_HEADER and head[8:9] == b"{"


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``__metadata__`` dict of a safetensors file (empty if none)."""
    try:
        with open(path, "rb") as fh:
            (n,) = struct.unpack("<Q", fh.read(8))
            if n > _MAX_HEADER:
                raise CheckpointError(path, "safetensors header too large")
            raw = fh.read(n)
        if len(raw) != n:
            raise CheckpointError(path, "truncated safetensors file (header cut short)")
        header = json.loads(raw)
    except (OSError, struct.error, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(path, f"unreadable safetensors header ({exc})") from None
    if not isinstance(header, dict):
        raise CheckpointError(path, "unreadable safetensors header (not a JSON object)")
    return dict(header.get("__metadata__") or {})


def check_safetensors_complete(path: str | Path) -> None:
    """Refuse a truncated file: the header's tensor offsets must end exactly at the end of the file."""
    with open(path, "rb") as fh:
        (n,) = struct.unpack("<Q", fh.read(8))
        header = json.loads(fh.read(n))
    end = 0
    for key, info in header.items():
        if key == "__metadata__":
            continue
        try:
            end = max(end, int(info["data_offsets"][1]))
        except (KeyError, TypeError, ValueError, IndexError):
            raise CheckpointError(path, f"malformed safetensors header entry {key!r}") from None
    size = Path(path).stat().st_size
    if size != 8 + n + end:
        raise CheckpointError(
            path, f"truncated or padded safetensors file ({size} bytes, the header describes {8 + n + end})"
        )


def canonical_header(path: str | Path) -> None:
    """Rewrite a safetensors header in place with its keys sorted: the writer emits them in hash-map order, so one
    state dict would otherwise give different bytes on each save (and a different SHA-256)."""
    with open(path, "r+b") as fh:
        (n,) = struct.unpack("<Q", fh.read(8))
        header = json.loads(fh.read(n))
        new = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
        if len(new) > n:  # not expected (same content, same escaping); keep the writer's bytes then
            return
        fh.seek(8)
        fh.write(new + b" " * (n - len(new)))  # the format pads its header with spaces


def save_native(
    model: nn.Module, path: str | Path, classes: ClassTable = SCANNET20, provenance: dict | None = None, exclude=()
) -> Path:
    """Write ``model`` (an :class:`~siu3r_core.model.SIU3R`) atomically to ``path`` in the native format.

    ``exclude``: state-dict keys left out (optional parts the source did not have; they load as missing)."""
    from safetensors.torch import save_file

    path = Path(path)
    sd = model.state_dict()
    for k in exclude:
        sd.pop(k, None)
    for names in alias_groups(model):
        for n in names[1:]:
            sd.pop(n, None)
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in sd.items()}
    meta = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "config": json.dumps(model.cfg.to_dict()),
        "classes": json.dumps(classes.to_json()),
        "provenance": json.dumps(provenance or {}),
    }
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)
        canonical_header(tmp)
    return path


def read_native(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[dict[str, torch.Tensor], dict, ClassTable, dict]:
    """Native file -> (state dict, config dict, class table, provenance); tensors memory-mapped on CPU."""
    meta = read_metadata(path)
    if meta.get("format") != FORMAT_NAME:
        raise CheckpointError(path, "safetensors file without siu3r metadata (not a native siu3r checkpoint)")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(path, f"unsupported native format version {meta.get('format_version')!r}")
    try:
        config = json.loads(meta["config"])
        classes = ClassTable.from_json(json.loads(meta.get("classes", "null")) or SCANNET20.to_json())
        provenance = json.loads(meta.get("provenance", "{}"))
    except (KeyError, ValueError) as exc:
        raise CheckpointError(path, f"malformed native metadata: {exc}") from exc
    return _load_tensors(path, device), config, classes, provenance


def _load_tensors(path: str | Path, device: str | torch.device) -> dict[str, torch.Tensor]:
    """All tensors of a complete safetensors file; a truncated or corrupt one is a CheckpointError (exit 2)."""
    from safetensors.torch import load_file

    check_safetensors_complete(path)
    dev = torch.device(device)
    try:
        return load_file(str(path), device=dev.type if dev.index is None else f"{dev.type}:{dev.index}")
    except Exception as exc:  # noqa: BLE001 - SafetensorError and friends: a corrupt file for the user
        raise CheckpointError(path, f"corrupt safetensors file ({type(exc).__name__}: {exc})") from None


# ----------------------------------------------------------------------------- partial initialisations
INIT_FORMAT_NAME = "siu3r-init"


def save_init(state_dict, source_format: str, path: str | Path, provenance: dict | None = None) -> Path:
    """Write a partial initialisation (a DUSt3R/MASt3R or COCO-seg state dict, in the file's own key names)
    atomically as safetensors; :func:`~siu3r_core.checkpoints.read_checkpoint` reads it back as ``source_format``.

    Tensors sharing storage (tied aliases) are stored as separate equal copies, as safetensors requires.
    """
    from safetensors.torch import save_file

    seen: set[int] = set()
    tensors = {}
    for k, v in state_dict.items():
        t = v.detach().to("cpu")
        ptr = t.untyped_storage().data_ptr()
        if ptr in seen or not t.is_contiguous():
            t = t.clone(memory_format=torch.contiguous_format)
        seen.add(ptr)
        tensors[k] = t
    meta = {
        "format": INIT_FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "source_format": source_format,
        "provenance": json.dumps(provenance or {}),
    }
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)
        canonical_header(tmp)
    return Path(path)


def read_init(path: str | Path, device: str | torch.device = "cpu") -> tuple[str, dict[str, torch.Tensor]]:
    """Init safetensors -> (source format, state dict in the source's key names)."""
    meta = read_metadata(path)
    if meta.get("format") != INIT_FORMAT_NAME or not meta.get("source_format"):
        raise CheckpointError(path, "not a siu3r init safetensors file")
    return meta["source_format"], _load_tensors(path, device)
