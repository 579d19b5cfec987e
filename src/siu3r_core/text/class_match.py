"""Which class of the table a sentence names, by the text encoder alone (no trained text module needed):
the sentence against "a <class name>" for every class, cosine similarity, a floor below which nothing matches.

Used by the class-name fallback of ``text.selection``, by ``text.referral`` for targets and anchors, and by
``edit --text``.
"""

from __future__ import annotations

import re

import torch

from ..classes import SCANNET20, ClassTable

# Cosine similarity of a sentence to "a <class>" below which the class is not what the sentence names: MiniLM puts
# unrelated pairs at 0.35-0.5 ("the wardrobe" / "a floor" 0.39) and a named class at 0.7-0.9.
MIN_CLASS_SIMILARITY = 0.55


def rank_classes_by_text(text: str, encoder, class_table: ClassTable = SCANNET20) -> tuple[list[int], torch.Tensor]:
    """Class indices (0-based) from best to worst match of ``text`` against "a <class name>", and the cosine
    similarities [K] (the text encoder's embeddings are normalised)."""
    emb = encoder.encode([text] + [f"a {n}" for n in class_table.names])
    sims = (emb[1:] @ emb[0]).float()
    return torch.argsort(sims, descending=True).tolist(), sims


def match_class(text: str, encoder, class_table: ClassTable, present: set[int]) -> tuple[int | None, float, str]:
    """The class a sentence names among the semantic ids ``present`` in the scene.

    A stuff class (wall, floor) is chosen only when the sentence names it, never as the nearest thing for an object
    phrase. Returns (semantic id or None, similarity, note); the note says why nothing matched.
    """
    names = class_table.names
    order, sims = rank_classes_by_text(text, encoder, class_table)
    words = set(re.findall(r"[a-z]+", text.lower()))
    for ci in order:
        cid, sim = ci + 1, float(sims[ci])
        if sim < MIN_CLASS_SIMILARITY:
            break
        if cid not in present:
            continue
        info = class_table.by_id(cid)
        if not info.is_thing and not (set(re.findall(r"[a-z]+", info.name.lower())) <= words):
            continue
        note = f"matched the class name '{names[ci]}' (similarity {sim:.2f})"
        if ci != order[0]:
            note += f"; the best-matching class '{names[order[0]]}' has no instance in this scene"
        return cid, sim, note
    best = order[0]
    return (
        None,
        float(sims[best]),
        (
            f"no match: no instance of this scene is a class the sentence names (closest "
            f"class '{names[best]}', similarity {float(sims[best]):.2f})"
        ),
    )
