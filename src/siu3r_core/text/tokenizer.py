"""WordPiece token ids from a ``tokenizer.json``, the same under the ``tokenizers`` 0.x and 1.x APIs.

tokenizers 0.x edits and encodes on one object (``no_padding()``, ``enable_truncation(n)``, ``encode``); 1.x
sets ``padding`` / ``truncation`` as attributes on an editable ``Tokenizer`` and encodes with the
``CompiledTokenizer`` that ``compile()`` returns. Both truncate before the post-processor adds ``[CLS]`` /
``[SEP]``, so a truncated sentence still ends in ``[SEP]``: that is why we use the library's truncation rather
than cutting the ids ourselves. The ids are identical under both (tests/test_text_tokenizer.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

__all__ = ["TokenIds", "load_token_ids", "wrap_tokenizer"]


class TokenIds(Protocol):
    """Turns one sentence into its token ids: special tokens added, no padding, truncated to a maximum length."""

    max_length: int

    def __call__(self, text: str) -> list[int]: ...


class _Adapter:
    def __init__(self, encode, max_length: int, api: str):
        self._encode = encode
        self.max_length = max_length
        self.api = api  # "0.x" or "1.x", for messages and tests

    def __call__(self, text: str) -> list[int]:
        return list(self._encode(text).ids)


def wrap_tokenizer(tok: Any, max_length: int, truncation_cls: Any = None) -> _Adapter:
    """An id function over a loaded ``tokenizers.Tokenizer`` of either API, without padding, truncated.

    Args:
        tok: a ``tokenizers.Tokenizer`` (0.x or 1.x), as ``Tokenizer.from_file`` returns it.
        max_length: the longest id list returned, special tokens included.
        truncation_cls: 1.x's ``tokenizers.Truncation`` (looked up when None; tests pass their own).

    Raises:
        TypeError: ``tok`` has neither API.
    """
    if max_length < 2:
        raise ValueError(f"max_length must leave room for [CLS] and [SEP], got {max_length}")
    if hasattr(tok, "compile"):  # 1.x: settings are attributes; the compiled tokenizer encodes
        if truncation_cls is None:
            from tokenizers import Truncation as truncation_cls
        tok.padding = None
        tok.truncation = truncation_cls(max_length=max_length)
        return _Adapter(tok.compile().encode, max_length, "1.x")
    if hasattr(tok, "no_padding") and hasattr(tok, "enable_truncation"):  # 0.x
        tok.no_padding()
        tok.enable_truncation(max_length)
        return _Adapter(tok.encode, max_length, "0.x")
    raise TypeError(f"not a tokenizers.Tokenizer of a known API: {type(tok).__name__}")


def load_token_ids(path: str | Path, max_length: int) -> _Adapter:
    """Load ``tokenizer.json`` at ``path`` and return its id function (see ``wrap_tokenizer``)."""
    from tokenizers import Tokenizer

    return wrap_tokenizer(Tokenizer.from_file(str(path)), max_length)
