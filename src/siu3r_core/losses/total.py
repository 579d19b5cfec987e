"""Weighted training objective (paper Eq. "loss"):

    L = l1 * photometric + l2 * LPIPS + l3 * L_mask + l4 * L_cont + l5 * L_text

with the paper's lambda_1..5 = 1, 0.5, 0.05, 0.05, 1 (the release implements the first four with the same
weights: MSE 1, LPIPS 0.5 at 128x128, Mask2Former loss 0.05, depth smoothness 0.05; it has no text term).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

import torch

from ..errors import BadInputError

__all__ = ["LossWeights", "TERMS", "total_loss"]

# term name -> the paper's lambda index
TERMS = ("photometric", "lpips", "mask", "continuity", "text")


@dataclass(frozen=True)
class LossWeights:
    """Lambda of each term (paper / supplementary Table "details" (b))."""

    photometric: float = 1.0  # lambda_1, ||I(G) - I_gt|| (MSE in the release)
    lpips: float = 0.5  # lambda_2, LPIPS-VGG
    mask: float = 0.05  # lambda_3, L_mask (Mask2Former CE/BCE/dice, all decoder layers)
    continuity: float = 0.05  # lambda_4, L_cont (mask-guided depth continuity)
    text: float = 1.0  # lambda_5, L_text (text referral)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], source: str | None = None) -> "LossWeights":
        """Build from a config mapping; unknown keys or non-numbers raise ``BadInputError(source, ...)``."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise BadInputError(source, f"unknown loss weight(s) {unknown}; known: {sorted(known)}")
        parsed: dict[str, float] = {}
        for key, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise BadInputError(source, f"loss weight {key!r} must be a number, got {value!r}")
            if value < 0:
                raise BadInputError(source, f"loss weight {key!r} must be >= 0, got {value}")
            parsed[key] = float(value)
        return cls(**parsed)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def total_loss(
    terms: Mapping[str, torch.Tensor | None], weights: LossWeights = LossWeights()
) -> dict[str, torch.Tensor]:
    """Weighted sum of the available loss terms.

    Args:
        terms: scalar tensors keyed by a subset of :data:`TERMS`; a missing or None term (e.g. LPIPS without
            weights, no texts in the batch) is left out of the sum. A zero weight also drops its term.
        weights: the lambdas.

    Returns:
        The unweighted terms that were given (same keys) plus ``"total"`` = sum of weight * term.
    """
    unknown = sorted(set(terms) - set(TERMS))
    if unknown:
        raise ValueError(f"unknown loss term(s) {unknown}; known: {list(TERMS)}")
    out: dict[str, torch.Tensor] = {}
    weighted = []
    for name in TERMS:
        value = terms.get(name)
        if value is None:
            continue
        out[name] = value
        w = getattr(weights, name)
        if w != 0.0:
            weighted.append(w * value)
    if not weighted:
        raise ValueError("no loss term to optimise (all missing or zero-weighted)")
    out["total"] = torch.stack([t.float().reshape(()) for t in weighted]).sum()
    return out
