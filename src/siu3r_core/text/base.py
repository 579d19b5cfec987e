"""Text-encoder interface for text-referred segmentation, with a per-string embedding cache.

An encoder maps a list of strings to L2-normalised embeddings ``[T, E]`` (float32, CPU). The encoders by name live
in :mod:`siu3r_core.text.registry` (which imports the implementations, e.g. :mod:`siu3r_core.text.minilm`; this
module imports neither, so imports point one way: registry -> minilm -> base). The text-referral module projects
``E`` to its own width, so the encoder's ``dim`` must match the checkpoint's text projection.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import OrderedDict
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from ..errors import BadInputError

__all__ = ["CachedTextEncoder", "TextEncoder"]


@runtime_checkable
class TextEncoder(Protocol):
    """What the rest of siu3r needs from a text encoder."""

    @property
    def name(self) -> str:
        """Stable identifier (stored in checkpoints / bundles next to the embeddings' provenance)."""
        ...

    @property
    def dim(self) -> int:
        """Embedding width E."""
        ...

    def encode(self, texts: Sequence[str]) -> Tensor:
        """``texts`` (T strings) -> ``[T, E]`` float32 CPU tensor, each row of unit L2 norm."""
        ...


class CachedTextEncoder(ABC):
    """Base class that caches embeddings per string (LRU, ``cache_size`` entries).

    Subclasses implement :meth:`_encode_uncached` for the strings not yet in the cache.
    """

    def __init__(self, cache_size: int = 4096) -> None:
        self._cache: OrderedDict[str, Tensor] = OrderedDict()
        self._cache_size = cache_size

    @property
    @abstractmethod
    def name(self) -> str: ...

    @property
    @abstractmethod
    def dim(self) -> int: ...

    @abstractmethod
    def _encode_uncached(self, texts: list[str]) -> Tensor:
        """Distinct ``texts`` -> ``[T, E]`` normalised embeddings."""

    def encode(self, texts: Sequence[str]) -> Tensor:
        """``texts`` -> ``[T, E]`` normalised float32 CPU embeddings (cached per string)."""
        if isinstance(texts, str):
            raise TypeError("encode() takes a list of strings, not a single string")
        texts = list(texts)
        if not texts:
            return torch.zeros((0, self.dim), dtype=torch.float32)
        for t in texts:
            if not isinstance(t, str) or not t.strip():
                raise BadInputError(None, f"text prompts must be non-empty strings, got {t!r}")
        missing = list(dict.fromkeys(t for t in texts if t not in self._cache))
        if missing:
            emb = self._encode_uncached(missing).detach().to("cpu", torch.float32)
            for t, e in zip(missing, emb):
                self._cache[t] = e.clone()
        out = []
        for t in texts:
            self._cache.move_to_end(t)
            out.append(self._cache[t])
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return torch.stack(out)

    def clear_cache(self) -> None:
        self._cache.clear()

    @property
    def cache_len(self) -> int:
        return len(self._cache)
