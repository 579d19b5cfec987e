"""Text encoders by name: ``get_text_encoder("minilm")``, and :func:`register_text_encoder` for other weights
(e.g. a CLIP text tower). Built-in encoders are imported on first use (MiniLM's module pulls its tokenizer).
"""

from __future__ import annotations

from collections.abc import Callable

from ..errors import BadInputError
from .base import TextEncoder

__all__ = ["available_text_encoders", "get_text_encoder", "register_text_encoder"]

_REGISTRY: dict[str, Callable[..., TextEncoder]] = {}
_INSTANCES: dict[str, TextEncoder] = {}


def register_text_encoder(name: str, factory: Callable[..., TextEncoder]) -> None:
    """Make ``get_text_encoder(name)`` build encoders with ``factory(**kwargs)``."""
    _REGISTRY[name] = factory
    _INSTANCES.pop(name, None)


def available_text_encoders() -> list[str]:
    _ensure_builtin()
    return sorted(_REGISTRY)


def get_text_encoder(name: str = "minilm", **kwargs) -> TextEncoder:
    """The named encoder; without kwargs one shared instance per name (so its cache is shared too).

    Raises:
        BadInputError: unknown name.
    """
    _ensure_builtin()
    if name not in _REGISTRY:
        raise BadInputError(None, f"unknown text encoder {name!r}; available: {', '.join(sorted(_REGISTRY))}")
    if kwargs:
        return _REGISTRY[name](**kwargs)
    if name not in _INSTANCES:
        _INSTANCES[name] = _REGISTRY[name]()
    return _INSTANCES[name]


def _ensure_builtin() -> None:
    if "minilm" not in _REGISTRY:
        from .minilm import MiniLMEncoder

        _REGISTRY["minilm"] = MiniLMEncoder
