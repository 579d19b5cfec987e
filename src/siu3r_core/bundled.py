"""The model that ships with siu3r (the default of every command): where it is, without importing the model code."""

from __future__ import annotations

from pathlib import Path

from .errors import ParameterError

ASSETS = Path(__file__).resolve().parent / "assets"
BUNDLED_MODEL = ASSETS / "models" / "siu3r_tiny_synthetic.safetensors"


def default_checkpoint() -> Path:
    """The bundled tiny model (trained by us on synthetic rooms)."""
    if not BUNDLED_MODEL.is_file():
        raise ParameterError(
            "checkpoint",
            "the bundled default model is missing from this installation; pass {checkpoint}",
            BUNDLED_MODEL,
        )
    return BUNDLED_MODEL
