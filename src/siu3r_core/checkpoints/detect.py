"""Checkpoint format detection by content (never by file name)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ..errors import CheckpointError
from .coco_seg import looks_like_coco_seg
from .dust3r import is_mast3r, looks_like_dust3r
from .native import is_safetensors
from .official import is_tensor_mapping
from .safe_unpickle import safe_torch_load

FORMATS = ("native", "siu3r-lightning", "siu3r-state-dict", "dust3r", "mast3r", "coco-seg")


@dataclass
class RawCheckpoint:
    """A checkpoint read from disk.

    Attributes:
        format: one of :data:`FORMATS`.
        state_dict: the tensors as stored (keys in the file's own naming), possibly memory-mapped.
        extra: format-specific data (native: ``config``, ``classes``, ``provenance``).
    """

    format: str
    state_dict: Mapping[str, torch.Tensor]
    extra: dict[str, Any] = field(default_factory=dict)


def classify_object(obj: Any, path: str | Path | None = None) -> tuple[str, Mapping[str, torch.Tensor]]:
    """(format, raw state dict) of an unpickled checkpoint object."""
    if isinstance(obj, Mapping):
        sd = obj.get("state_dict")
        if is_tensor_mapping(sd):
            if looks_like_coco_seg(sd):
                return "coco-seg", sd
            if any(k.startswith("model.") for k in sd):
                return "siu3r-lightning", sd
        model = obj.get("model")
        if is_tensor_mapping(model) and looks_like_dust3r(model):
            return ("mast3r" if is_mast3r(model) else "dust3r"), model
        if is_tensor_mapping(obj):
            if looks_like_dust3r(obj):
                return ("mast3r" if is_mast3r(obj) else "dust3r"), obj
            if any(k.startswith(("backbone.", "adapter.", "mask2former.")) for k in obj):
                return "siu3r-state-dict", obj
    raise CheckpointError(
        path,
        "unrecognised checkpoint content (expected an SIU3R Lightning checkpoint, a "
        "DUSt3R/MASt3R .pth, a COCO segmentation .ckpt or a native .safetensors file)",
    )


def check_checkpoint_file(path: str | Path) -> None:
    """Cheap checks before a long job starts (no tensor is read): the file exists, is not a directory or empty,
    is not a TorchScript archive and, for safetensors, is complete.

    Raises:
        CheckpointError: any of the above.
    """
    from .native import check_safetensors_complete, read_metadata
    from .safe_unpickle import _is_zip, refuse_torchscript

    path = Path(path)
    _check_path(path)
    if is_safetensors(path):
        read_metadata(path)
        check_safetensors_complete(path)
    elif _is_zip(path):
        refuse_torchscript(path)


def _check_path(path: Path) -> None:
    if path.is_dir():
        raise CheckpointError(path, "is a directory, expected a checkpoint file")
    if not path.is_file():
        raise CheckpointError(path, "no such checkpoint file")
    if path.stat().st_size == 0:
        raise CheckpointError(path, "empty file (0 bytes), not a checkpoint")


def read_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> RawCheckpoint:
    """Read any supported checkpoint; pickles go through the restricted unpickler (no code runs)."""
    from .native import read_native

    path = Path(path)
    _check_path(path)
    if is_safetensors(path):
        from .native import INIT_FORMAT_NAME, read_init, read_metadata

        if read_metadata(path).get("format") == INIT_FORMAT_NAME:  # a converted DUSt3R/MASt3R/COCO-seg init
            fmt, sd = read_init(path, device)
            return RawCheckpoint(fmt, sd)
        sd, config, classes, provenance = read_native(path, device)
        return RawCheckpoint("native", sd, {"config": config, "classes": classes, "provenance": provenance})
    obj = safe_torch_load(path, map_location=device)
    fmt, sd = classify_object(obj, path)
    return RawCheckpoint(fmt, sd)


def detect_format(path: str | Path) -> str:
    """Format name of the checkpoint at ``path`` (reads it: pickles are unpickled safely, tensors mmapped)."""
    return read_checkpoint(path).format
