"""Learning-rate schedule: linear warm-up from 1/3 of each group's rate, then cosine to an absolute minimum
(the release's LinearLR(1/3) + CosineAnnealing(eta_min), here stepped per optimisation step)."""

from __future__ import annotations

import math

import torch


def lr_factor(step: int, warmup: int, total: int, base: float, lr_min: float) -> float:
    """Multiplier of ``base`` at ``step`` (0-based)."""
    if warmup > 0 and step < warmup:
        return 1.0 / 3.0 + (2.0 / 3.0) * step / warmup
    span = max(1, total - warmup)
    t = min(1.0, (step - warmup) / span)
    lo = min(lr_min, base) / base if base > 0 else 0.0
    return lo + (1.0 - lo) * 0.5 * (1.0 + math.cos(math.pi * t))


def make_scheduler(
    opt: torch.optim.Optimizer, warmup: int, total: int, lr_min: float
) -> torch.optim.lr_scheduler.LambdaLR:
    bases = [g["lr"] for g in opt.param_groups]
    fns = [lambda s, b=b: lr_factor(s, warmup, total, b, lr_min) for b in bases]
    return torch.optim.lr_scheduler.LambdaLR(opt, fns)
