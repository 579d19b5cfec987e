"""Training checkpoints that survive a kill at any moment.

A checkpoint is a directory ``RUN_DIR/checkpoints/step-NNNNNNN/`` with ``model.safetensors`` (native format, usable
by ``siu3r infer`` as is), ``state.pt`` (optimizer, scheduler, RNG states, step; tensors and plain containers only, so
it loads with ``weights_only=True``) and ``meta.json``. It is built under a temporary name and renamed into place, so
a reader sees a complete checkpoint or none. ``RUN_DIR/model.safetensors`` is a copy of the newest model.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch

from ..checkpoints import save_native
from ..errors import BadInputError
from ..io.atomic import atomic_directory, atomic_path

PREFIX = "step-"


def checkpoint_dir(run_dir: Path, step: int) -> Path:
    return run_dir / "checkpoints" / f"{PREFIX}{step:07d}"


def save_checkpoint(
    run_dir: Path, step: int, model: torch.nn.Module, state: dict[str, Any], classes, provenance: dict, keep: int = 3
) -> Path:
    """Write checkpoint ``step`` atomically, refresh ``RUN_DIR/model.safetensors``, prune old ones."""
    target = checkpoint_dir(run_dir, step)
    with atomic_directory(target, overwrite=True) as tmp:
        save_native(model, tmp / "model.safetensors", classes, provenance)
        with open(tmp / "state.pt", "wb") as fh:
            torch.save(state, fh)
            fh.flush()
            os.fsync(fh.fileno())
        (tmp / "meta.json").write_text(json.dumps({"step": step, "complete": True}))
    with atomic_path(run_dir / "model.safetensors") as tmp:
        shutil.copyfile(target / "model.safetensors", tmp)
    for old in list_checkpoints(run_dir)[:-keep] if keep > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
    return target


def list_checkpoints(run_dir: Path) -> list[Path]:
    """Complete checkpoints, oldest first (half-written temporary directories are ignored)."""
    root = run_dir / "checkpoints"
    if not root.is_dir():
        return []
    out = []
    for p in root.iterdir():
        if p.is_dir() and p.name.startswith(PREFIX) and (p / "meta.json").is_file() and (p / "state.pt").is_file():
            try:
                out.append((int(p.name[len(PREFIX) :]), p))
            except ValueError:
                continue
    return [p for _, p in sorted(out)]


def latest_checkpoint(run_dir: Path) -> Path | None:
    ckpts = list_checkpoints(run_dir)
    return ckpts[-1] if ckpts else None


def load_state(ckpt: Path) -> dict[str, Any]:
    try:
        return torch.load(ckpt / "state.pt", map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - a corrupt file is a user-facing error
        raise BadInputError(ckpt / "state.pt", f"unreadable training state ({type(exc).__name__}: {exc})") from None
