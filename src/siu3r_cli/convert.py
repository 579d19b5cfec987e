"""Convert a checkpoint to the native format (safetensors weights + JSON config).

Accepts the authors' Lightning .ckpt, a bare SIU3R state dict or ours; the result loads memory-mapped and without
any pickle."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import JsonOption, OverwriteOption, QuietOption, Reporter, handle_errors


@handle_errors
def convert(
    src: Path = typer.Argument(..., help="Checkpoint to convert (format detected by content)."),
    dst: Path = typer.Argument(..., help="Output .safetensors file."),
    config: Optional[str] = typer.Option(
        None, "--config", help="Model config (large | tiny) for formats that carry none (default large)."
    ),
    half: bool = typer.Option(False, "--half", help="Store weights as float16 (half the size)."),
    overwrite: bool = OverwriteOption,
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    from siu3r.checkpoints import convert_checkpoint

    rep = Reporter(json_out, quiet)
    with rep.stage("converting"):
        report = convert_checkpoint(src, dst, config, overwrite=overwrite, half=half)
    rep.result(
        {
            "src": str(src),
            "dst": str(dst),
            "format": report.format,
            "loaded": len(report.loaded),
            "missing": report.missing,
            "optional_missing": report.optional_missing,
            "unexpected": report.unexpected,
            "ignored": report.ignored,
        },
        f"wrote {dst} ({report.summary()})",
    )
