"""Key mapping for the authors' checkpoints: the Lightning ``.ckpt`` (``siu3r_epoch100.ckpt``) and bare state dicts.

The Lightning file holds ``{"state_dict": {"model.<our key>": tensor, ...}, "hyper_parameters": <pickled config>,
...}``. Our module names equal the authors', so the mapping strips the ``model.`` prefix. Keys of other
``Pipeline`` members (e.g. ``lpips.*``) and the unused ``backbone.mask_token`` of the multi-view model are
dropped and reported as ignored.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

LIGHTNING_PREFIX = "model."
# present in the authors' multi-view checkpoints but never read by the forward pass
UNUSED_KEYS = frozenset({"backbone.mask_token"})


def is_tensor_mapping(obj: object) -> bool:
    return (
        isinstance(obj, Mapping)
        and len(obj) > 0
        and all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items())
    )


def map_official_state_dict(
    sd: Mapping[str, torch.Tensor], prefixed: bool = True
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Authors' state dict -> (our state dict, ignored keys).

    Args:
        sd: ``ckpt["state_dict"]`` of the Lightning file (``prefixed=True``) or a bare ``SIU3RModel.state_dict()``.
        prefixed: whether model keys carry the Lightning ``model.`` prefix.
    """
    out: dict[str, torch.Tensor] = {}
    ignored: list[str] = []
    for key, value in sd.items():
        if prefixed:
            if not key.startswith(LIGHTNING_PREFIX):
                ignored.append(key)
                continue
            key = key[len(LIGHTNING_PREFIX) :]
        if key in UNUSED_KEYS:
            ignored.append(key)
            continue
        out[key] = value
    return out, ignored
