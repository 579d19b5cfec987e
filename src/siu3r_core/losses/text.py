"""Text-referral loss (the paper's L_text): cross-entropy over queries, the Hungarian-matched query as target.

For text t of a sample, the model scores every query (``Attn(f_text, Q) . q_n``, logits [T, Q]); the target is
the query that the Hungarian matching assigned to the ground-truth instance the text refers to.
"""

from __future__ import annotations

from typing import Literal, Sequence

import torch
import torch.nn.functional as F

__all__ = ["matched_query_targets", "text_referral_loss"]


def matched_query_targets(indices: tuple[torch.Tensor, torch.Tensor], text_targets: torch.Tensor) -> torch.Tensor:
    """Query index each text must select.

    Args:
        indices: one sample's matching ``(query_idx [n], target_idx [n])``.
        text_targets: [T] long, the ground-truth instance (index into that sample's targets) each text refers to;
            a negative entry marks a padding text.

    Returns:
        [T] long query indices; -1 where the referred instance has no matched query or the text is padding.
    """
    src, tgt = (t.long().cpu() for t in indices)
    refs = text_targets.long().cpu()
    size = int(max(int(tgt.max()) + 1 if tgt.numel() else 0, int(refs.max()) + 1 if refs.numel() else 0))
    lookup = torch.full((size + 1,), -1, dtype=torch.long)  # last slot answers padded (negative) references
    lookup[tgt] = src
    return lookup[torch.where(refs >= 0, refs, size)]


def text_referral_loss(
    text_logits: Sequence[torch.Tensor],
    indices: Sequence[tuple[torch.Tensor, torch.Tensor]],
    text_targets: Sequence[torch.Tensor] | None = None,
    reduction: Literal["mean", "sample_sum"] = "mean",
) -> torch.Tensor:
    """L_text over a batch.

    Args:
        text_logits: per sample [T_b, Q] text-to-query logits (pre-softmax); a [B, T, Q] tensor (the text-referral
            module's output) works as is.
        indices: per sample ``(query_idx, target_idx)`` from :func:`hungarian_match` between the queries and the
            referred ground-truth masks.
        text_targets: per sample [T_b] long (or a [B, T] tensor), the target index each text refers to, negative for
            padding. None: text t refers to target t (the release's layout, one referred mask per text).
        reduction: ``"mean"``: mean CE over all texts of the batch (the paper's 1/N_t sum); ``"sample_sum"``: mean
            per sample, summed over samples (the release).

    Returns:
        Scalar. Texts whose instance went unmatched are skipped; with no usable text it is a graph-connected zero.
    """
    if len(text_logits) != len(indices):
        raise ValueError(f"{len(text_logits)} samples of text logits but {len(indices)} matchings")
    per_text, per_sample = [], []
    for b, logits in enumerate(text_logits):
        num_texts = logits.shape[0]
        refs = torch.arange(num_texts) if text_targets is None else text_targets[b]
        if refs.shape[0] != num_texts:
            raise ValueError(f"sample {b}: {num_texts} texts but {refs.shape[0]} text targets")
        goal = matched_query_targets(indices[b], refs).to(logits.device)
        keep = goal >= 0
        if keep.any():
            ce = F.cross_entropy(logits[keep].float(), goal[keep], reduction="none")
            per_text.append(ce)
            per_sample.append(ce.mean())
    if not per_text:
        if not text_logits:
            return torch.zeros(())
        return torch.stack([lg.float().sum() for lg in text_logits]).sum() * 0.0
    if reduction == "mean":
        return torch.cat(per_text).mean()
    if reduction == "sample_sum":
        return torch.stack(per_sample).sum()
    raise ValueError(f"reduction must be 'mean' or 'sample_sum', got {reduction!r}")
