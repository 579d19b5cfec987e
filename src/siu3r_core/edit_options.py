"""The options of the edit operations declared once (``siu3r edit OP`` builds its flags from them;
``siu3r.edit.run`` takes them): which instances are selected, and each operation's own parameters.

Light on purpose (no numpy, no torch): ``siu3r edit OP --help`` reads it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .errors import ParameterError
from .options import Literal, check_choices, get_args, option

Operation = Literal["remove", "recolor", "move", "extract", "duplicate"]
InpaintMethod = Literal["telea", "ns"]
Pivot = Literal["centroid", "origin"]
OPERATIONS: tuple[str, ...] = get_args(Operation)
INPAINT_METHODS: tuple[str, ...] = get_args(InpaintMethod)
PIVOTS: tuple[str, ...] = get_args(Pivot)


@dataclass(frozen=True)
class SelectionOptions:
    """Which instances an edit applies to: exactly one of the three."""

    ids: list[int] = option([], "Instance id (repeatable).", flag="id")
    class_name: str | None = option(None, "Every instance of this class.", flag="class")
    text: str | None = option(None, "The instance a sentence refers to.")


@dataclass(frozen=True)
class RemoveOptions:
    """``remove``: drop the selected Gaussians; with ``refill``, rebuild the views they covered."""

    refill: bool = option(
        False, "Inpaint the holes in the input views and re-run inference on them (the paper's appendix recipe)."
    )
    checkpoint: Path | str | None = option(
        None, "Model file or name for {refill} (default: the one that made the bundle)."
    )
    inpaint: InpaintMethod = option("telea", "{refill} method (OpenCV inpainting).")

    def __post_init__(self) -> None:
        check_choices(self)


@dataclass(frozen=True)
class RecolorOptions:
    """``recolor``: a new colour or a hue rotation (exactly one)."""

    color: str | None = option(None, "New colour #RRGGBB (shading kept).")
    hue_shift: float | None = option(None, "Rotate the hue by DEG.")

    def __post_init__(self) -> None:
        if (self.color is None) == (self.hue_shift is None):
            raise ParameterError(["color", "hue_shift"], "recolor needs exactly one of {color} or {hue_shift}")


@dataclass(frozen=True)
class MoveOptions:
    """``move``: a rigid transform of the selection (rotation first, about ``around``, then the translation)."""

    translate: tuple[float, float, float] = option((0.0, 0.0, 0.0), "X Y Z in scene units.")
    rotate_deg: tuple[float, float, float] = option((0.0, 0.0, 0.0), "RX RY RZ degrees (x first).")
    around: Pivot = option("centroid", "The rotation's pivot.")
    snap_to_floor: bool = option(False, "Rest it on the floor plane.")

    def __post_init__(self) -> None:
        check_choices(self)


@dataclass(frozen=True)
class ExtractOptions:
    """``extract``: write only the selection as its own bundle (no parameters)."""


@dataclass(frozen=True)
class DuplicateOptions:
    """``duplicate``: copy the selection with new instance ids, translated."""

    translate: tuple[float, float, float] = option(help="X Y Z offset.")


OPERATION_OPTIONS: dict[str, type] = {
    "remove": RemoveOptions,
    "recolor": RecolorOptions,
    "move": MoveOptions,
    "extract": ExtractOptions,
    "duplicate": DuplicateOptions,
}
