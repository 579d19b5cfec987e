"""The options of ``siu3r prepare scannet`` declared once (the CLI builds its flags from them;
``siu3r.data.prepare_scannet`` takes them).

Light on purpose (no numpy, no torch): ``siu3r prepare scannet --help`` reads it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .errors import ParameterError
from .options import Literal, check_choices, option

Split = Literal["train", "val"]


@dataclass(frozen=True)
class ScannetPrepareOptions:
    """Which raw ScanNet scenes are converted, and how."""

    split: Split = option("train", "The split the scenes go to (val also (re)writes val_pair.json).")
    scenes: list[str] = option([], "Scene names (repeat); default: the split list or all.")
    frame_skip: int = option(10, "Keep every K-th raw frame.")
    size: int = option(256, "Output crop size in pixels (the paper: 256).")
    labels: Path | None = option(None, "scannetv2-labels.combined.tsv (default: found in the raw folder).")
    workers: int = option(1, "Scenes converted in parallel.")
    pairs_per_scene: int = option(6, "Validation pairs sampled per val scene.")
    seed: int = option(0, "Seed of the validation pair sampling.")

    def __post_init__(self) -> None:
        check_choices(self)
        for name, least in (("frame_skip", 1), ("size", 16), ("workers", 1), ("pairs_per_scene", 1)):
            if getattr(self, name) < least:
                raise ParameterError(name, f"{{{name}}} must be at least {least} (got {getattr(self, name)})")
