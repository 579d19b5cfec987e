"""Putting a (key-mapped) state dict into an SIU3R model: tied keys, shape checks, missing / unexpected keys."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from ..errors import CheckpointError

# model parts a checkpoint may legitimately lack (the release has no text module)
OPTIONAL_PREFIXES: tuple[str, ...] = ("text_referral.",)


@dataclass
class LoadReport:
    """What a checkpoint load did.

    Attributes:
        format: detected format ("siu3r-lightning", "siu3r-state-dict", "native", "dust3r", "mast3r", "coco-seg").
        loaded: model keys filled from the checkpoint (tied aliases included).
        missing: model keys the checkpoint lacks (they keep their current / fresh values).
        optional_missing: missing keys under :data:`OPTIONAL_PREFIXES` (expected, not an error).
        unexpected: checkpoint keys the model does not have.
        ignored: checkpoint keys dropped on purpose (e.g. the unused ``backbone.mask_token``, a COCO class head).
    """

    format: str
    loaded: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    optional_missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """One line: counts plus a few key names of each non-empty group."""
        parts = [f"{self.format}: {len(self.loaded)} keys loaded"]
        for name in ("missing", "optional_missing", "unexpected", "ignored"):
            keys = getattr(self, name)
            if keys:
                shown = ", ".join(keys[:3]) + (", ..." if len(keys) > 3 else "")
                parts.append(f"{len(keys)} {name.replace('_', ' ')} ({shown})")
        return "; ".join(parts)


def alias_groups(model: nn.Module) -> list[list[str]]:
    """Groups of state-dict names that refer to the same tensor (e.g. ``layer_rn.0`` and ``layer1_rn``)."""
    by_id: dict[int, list[str]] = {}
    for name, t in model.state_dict(keep_vars=True).items():
        by_id.setdefault(id(t), []).append(name)
    return [names for names in by_id.values() if len(names) > 1]


def _fill_aliases(sd: dict[str, torch.Tensor], groups: list[list[str]], path: str | Path | None) -> None:
    """Make every alias of a tied group point at one tensor; refuse a checkpoint whose copies disagree."""
    for names in groups:
        present = [n for n in names if n in sd]
        if not present:
            continue
        ref = sd[present[0]]
        for n in present[1:]:
            t = sd[n]
            same = t.data_ptr() == ref.data_ptr() and t.shape == ref.shape and t.stride() == ref.stride()
            if not same and (t.shape != ref.shape or not torch.equal(t, ref)):
                raise CheckpointError(path, f"tied keys {present[0]} and {n} hold different values")
        for n in names:
            sd[n] = ref


def apply_state_dict(
    model: nn.Module,
    sd: Mapping[str, torch.Tensor],
    fmt: str,
    *,
    path: str | Path | None = None,
    allow_missing: bool = False,
    assign: bool = False,
    ignored: list[str] | None = None,
) -> LoadReport:
    """Load ``sd`` (already in our key names) into ``model``.

    Args:
        model: target (possibly built on the meta device, then use ``assign=True``).
        sd: state dict in the model's key names.
        fmt: format name for the report.
        path: checkpoint path for error messages.
        allow_missing: accept checkpoints that cover only part of the model (initialisation weights).
        assign: adopt the checkpoint tensors instead of copying (no second copy; required for a meta model).
        ignored: checkpoint keys already dropped by the format mapper (reported).

    Raises:
        CheckpointError: shape mismatches (naming the keys), or missing keys when ``allow_missing`` is False.
    """
    sd = dict(sd)
    _fill_aliases(sd, alias_groups(model), path)
    target = model.state_dict(keep_vars=True)
    mismatched = [
        f"{k} (checkpoint {list(sd[k].shape)}, model {list(t.shape)})"
        for k, t in target.items()
        if k in sd and tuple(sd[k].shape) != tuple(t.shape)
    ]
    if mismatched:
        more = f" and {len(mismatched) - 5} more" if len(mismatched) > 5 else ""
        raise CheckpointError(
            path,
            "shape mismatch for " + "; ".join(mismatched[:5]) + more + " (wrong model config for this checkpoint?)",
        )
    report = LoadReport(format=fmt, ignored=list(ignored or []))
    report.unexpected = [k for k in sd if k not in target]
    for k in target:
        if k in sd:
            report.loaded.append(k)
        elif k.startswith(OPTIONAL_PREFIXES):
            report.optional_missing.append(k)
        else:
            report.missing.append(k)
    if report.missing and not allow_missing:
        more = f" and {len(report.missing) - 8} more" if len(report.missing) > 8 else ""
        raise CheckpointError(
            path, f"checkpoint lacks {len(report.missing)} model keys: " + ", ".join(report.missing[:8]) + more
        )
    sub = {}
    for k in report.loaded:
        t = sd[k]
        want = target[k]
        if t.dtype != want.dtype:
            t = t.to(want.dtype)
        sub[k] = t
    model.load_state_dict(sub, strict=False, assign=assign)
    return report
