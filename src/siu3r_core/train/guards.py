"""Guards that keep a non-finite value out of the trained model.

- :class:`StepGuard` decides, before each optimizer step, whether the step is applied or skipped (non-finite loss
  or total gradient norm), counts skips and stops the run after ``max_consecutive`` skips in a row. Under DDP the
  decision is all-reduced, so every rank skips together and the replicas never drift apart.
- :class:`BatchNormSnapshot` undoes what a skipped step's forward did to BatchNorm running statistics (the only
  model state a forward changes), so a skipped step leaves the model exactly as it was.
- :func:`nonfinite_tensors` is the check run on ``--init`` files, before every checkpoint and at the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import torch

from ..distributed import DistInfo, all_reduce_any
from ..errors import Siu3rError


class TrainingStoppedError(Siu3rError):
    """Training cannot go on (diverged, or a non-finite model would be written). CLI exit code 1."""

    exit_code = 1


def nonfinite_tensors(named: Iterable[tuple[str, torch.Tensor]]) -> list[str]:
    """Names of the floating-point tensors holding a NaN or an infinity (integer tensors cannot)."""
    return [name for name, t in named if t.is_floating_point() and not bool(torch.isfinite(t).all())]


def check_model_finite(model: torch.nn.Module, what: str) -> None:
    """Raise :class:`TrainingStoppedError` if a parameter or buffer of ``model`` is not finite."""
    bad = nonfinite_tensors(model.state_dict().items())
    if bad:
        raise TrainingStoppedError(
            f"refusing to write {what}: {len(bad)} tensor(s) of the model are not finite (e.g. {bad[0]})"
        )


@dataclass
class StepDecision:
    skip: bool
    reason: str | None  # e.g. "grad_norm=nan" (this rank's view; another rank may have caused the skip)


class StepGuard:
    """Skip bookkeeping of one run; ``consecutive`` and ``total`` are checkpointed for an exact resume."""

    def __init__(self, max_consecutive: int, consecutive: int = 0, total: int = 0):
        self.max_consecutive = max_consecutive
        self.consecutive = consecutive
        self.total = total

    def decide(self, loss: float, grad_norm: float, info: DistInfo, device: str) -> StepDecision:
        """Skip when this rank's loss or the (all-reduced) gradient norm is non-finite, or another rank skips."""
        reasons = [f"{name}={v}" for name, v in (("loss", loss), ("grad_norm", grad_norm)) if not math.isfinite(v)]
        skip = all_reduce_any(bool(reasons), info, device)
        if skip:
            self.consecutive += 1
            self.total += 1
        else:
            self.consecutive = 0
        return StepDecision(skip, ", ".join(reasons) or ("another rank's loss" if skip else None))

    @property
    def exhausted(self) -> bool:
        return self.consecutive >= self.max_consecutive

    def state(self) -> dict[str, int]:
        return {"consecutive_skips": self.consecutive, "skipped_steps": self.total}


class BatchNormSnapshot:
    """Running statistics of every BatchNorm layer, taken before a forward and put back if the step is skipped."""

    def __init__(self, model: torch.nn.Module):
        self._buffers = [
            b for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for b in m.buffers()
        ]
        self._saved: list[torch.Tensor] = []

    def take(self) -> None:
        self._saved = [b.detach().clone() for b in self._buffers]

    @torch.no_grad()
    def restore(self) -> None:
        for b, s in zip(self._buffers, self._saved):
            b.copy_(s)
