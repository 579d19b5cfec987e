"""The options of inference declared once (``siu3r infer`` builds its flags from them; ``Predictor`` and the
intrinsics resolver take them): where the intrinsics come from, and how photos are fitted to the model's input.

Light on purpose (no numpy, no torch): ``siu3r infer --help`` reads it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from .errors import ParameterError
from .options import Literal, check_choices, option

CropMode = Literal["center", "pad"]
OutputSize = Literal["original", "model"]


@dataclass
class IntrinsicsSpec:
    """User-provided intrinsics, in original-image pixels; each list has one value (shared) or one per view."""

    fx: Sequence[float] | None = option(None, "Focal length x in original pixels.")
    fy: Sequence[float] | None = option(None, "Focal length y in original pixels.")
    cx: Sequence[float] | None = option(None, "Principal point x in original pixels.")
    cy: Sequence[float] | None = option(None, "Principal point y in original pixels.")
    fov_deg: float | None = option(None, "Horizontal field of view in degrees.", flag="fov")
    file: Path | str | None = option(None, "cameras.json, a JSON with fx/fy/cx/cy, or COLMAP cameras.txt.",
                                     flag="intrinsics")

    def __post_init__(self) -> None:
        """Refuse sources that contradict each other instead of silently ignoring one of them."""
        given = [n for n in ("fx", "fy", "cx", "cy") if getattr(self, n)]
        if self.file is not None and (given or self.fov_deg is not None):
            others = given + (["fov_deg"] if self.fov_deg is not None else [])
            raise ParameterError(["file", *others], "{file} conflicts with " + ", ".join(_ref(o) for o in others)
                                 + ": give one source of intrinsics")
        focal = [g for g in given if g in ("fx", "fy")]
        if self.fov_deg is not None and focal:
            raise ParameterError(["fov_deg", *focal], "{fov_deg} conflicts with " + " and ".join(map(_ref, focal))
                                 + ": both set the focal length")


def _ref(param: str) -> str:
    """How a ParameterError message template names a parameter."""
    return "{" + param + "}"


@dataclass(frozen=True)
class FramingOptions:
    """How photos are fitted to the model's square input, and at which size the per-view maps are written
    (``Predictor(crop=..., output_size=...)``)."""

    output_size: OutputSize = option("original", "Per-view maps (depth, semantic, instance, panoptic, text) at "
                                                 "each photo's own size and framing (original; pixels the model "
                                                 "did not see are 0 = unknown) or at the model's resolution "
                                                 "(model).")

    crop: CropMode = option("center", "Fit photos to the model's square input by a centre crop (center; warns "
                                      "when it drops over 10%) or by letterboxing the whole photo (pad).")
    def __post_init__(self) -> None:
        check_choices(self)
