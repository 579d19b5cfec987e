"""COCO-pretrained segmentation ``.ckpt`` -> SIU3R initialisation (ViT-adapter + query decoder), reference §2.3.

The file is a Lightning checkpoint whose ``state_dict`` keys start with ``model.``. Dropped: every key containing
``class_predictor`` (COCO has 133+1 classes), ``criterion`` or ``backbone`` (the encoder comes from DUSt3R).
The learned queries (``queries_embedder`` / ``queries_features``) are copied into the first rows of the model's
own query tables (the remaining rows keep their fresh values; extra pretrained rows are cut).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

_DROP = ("class_predictor", "criterion", "backbone")
_QUERIES = ("queries_embedder", "queries_features")


def looks_like_coco_seg(sd: Mapping[str, torch.Tensor]) -> bool:
    keys = list(sd)
    has_seg = any(k.startswith(("model.adapter.", "model.mask2former.")) for k in keys)
    has_geo = any(
        k.startswith(("model.downstream_head", "model.gaussian_param_head", "model.backbone.dec_blocks")) for k in keys
    )
    return has_seg and not has_geo


def map_coco_seg_state_dict(
    sd: Mapping[str, torch.Tensor], model_sd: Mapping[str, torch.Tensor]
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """COCO seg ``ckpt["state_dict"]`` -> (our partial state dict, ignored keys).

    Args:
        sd: the checkpoint's state dict (``model.``-prefixed keys).
        model_sd: the target model's current state dict (for the query tables' shapes and fresh rows).
    """
    out: dict[str, torch.Tensor] = {}
    ignored: list[str] = []
    for key, value in sd.items():
        if any(d in key for d in _DROP) or not key.startswith("model."):
            ignored.append(key)
            continue
        new = key[len("model.") :]
        if any(q in key for q in _QUERIES) and new in model_sd:
            table = model_sd[new].detach().clone()
            n = min(table.shape[0], value.shape[0])
            if value.shape[1:] != table.shape[1:]:
                out[new] = value  # let the shape check name it
                continue
            table[:n] = value[:n].to(table.dtype)
            value = table
        out[new] = value
    return out, ignored
