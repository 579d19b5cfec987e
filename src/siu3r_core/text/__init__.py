"""Text encoders for text-referred segmentation (default: offline MiniLM, 384-d)."""

from .base import CachedTextEncoder, TextEncoder
from .registry import available_text_encoders, get_text_encoder, register_text_encoder

__all__ = [
    "CachedTextEncoder",
    "TextEncoder",
    "available_text_encoders",
    "get_text_encoder",
    "register_text_encoder",
]
