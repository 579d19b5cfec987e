"""DUSt3R / MASt3R ``.pth`` -> SIU3R initialisation (backbone + pts3d heads), as the authors' filter does.

Rules (reference §2.2): keys without ``downstream_head`` get the ``backbone.`` prefix; ``downstream_head{1,2}``
keys keep their names; the last pts3d conv (``dpt.head.4``) keeps its first 3 output channels (the confidence
channel is dropped). Keys the model lacks (MASt3R's local-feature heads, ``mask_token``, ...) are ignored.
A CroCo-style file without ``dec_blocks2`` gets it copied from ``dec_blocks``.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

_LAST_CONV = (
    "downstream_head1.dpt.head.4.weight",
    "downstream_head1.dpt.head.4.bias",
    "downstream_head2.dpt.head.4.weight",
    "downstream_head2.dpt.head.4.bias",
)


def looks_like_dust3r(sd: Mapping[str, torch.Tensor]) -> bool:
    return "patch_embed.proj.weight" in sd and any(k.startswith("enc_blocks.") for k in sd)


def is_mast3r(sd: Mapping[str, torch.Tensor]) -> bool:
    return any("head_local_features" in k for k in sd)


def map_dust3r_state_dict(
    sd: Mapping[str, torch.Tensor], model_keys: set[str]
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """DUSt3R/MASt3R ``ckpt["model"]`` -> (our partial state dict, ignored keys)."""
    src = dict(sd)
    if not any(k.startswith("dec_blocks2.") for k in src):
        for k in list(src):
            if k.startswith("dec_blocks."):
                src["dec_blocks2." + k[len("dec_blocks.") :]] = src[k]
    out: dict[str, torch.Tensor] = {}
    ignored: list[str] = []
    for key, value in src.items():
        new = key if "downstream_head" in key else "backbone." + key
        if new in _LAST_CONV:
            value = value[:3]
        if new not in model_keys:
            ignored.append(key)
            continue
        out[new] = value
    return out, ignored
