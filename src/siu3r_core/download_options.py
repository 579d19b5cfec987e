"""The options of ``siu3r download`` declared once (the CLI builds its flags from them;
``siu3r.download.download_all`` takes them).

Light on purpose (no network or hub library): ``siu3r download --help`` reads it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .errors import ParameterError
from .options import Literal, check_choices, option

DataSplit = Literal["val", "train"]


@dataclass(frozen=True)
class DownloadOptions:
    """Where a download goes and, for the ScanNet dataset, which part of it."""

    dest: Path | None = option(
        None,
        "scannet: dataset folder (default $SIU3R_DATA or ./data/scannet); "
        "checkpoints: folder for the converted file (default the cache).",
    )
    force: bool = option(False, "Download and convert again even if present (drops any partial download of the name).")
    split: DataSplit = option("val", "scannet: the split.")
    scenes: list[str] = option([], "scannet: only this scene (repeatable).", flag="scene")
    limit: int | None = option(None, "scannet: only the first N scenes (val: in val_pair.json order).")
    source: Path | None = option(
        None,
        "A checkpoint file fetched by hand: checked against the known size and "
        "SHA-256 (when known), converted and registered under NAME (the file "
        "itself is left as it is).",
        flag="from",
    )
    wait: bool = option(
        True,
        "Exit 2 if another download of the same name is running in this SIU3R_HOME (default: wait for it).",
        negate="no-wait",
    )

    def __post_init__(self) -> None:
        check_choices(self)
        if self.limit is not None and self.limit <= 0:
            raise ParameterError("limit", f"{{limit}} must be positive (got {self.limit})")
