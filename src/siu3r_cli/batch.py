"""``siu3r infer --batch FILE``: the batch file, one scene per line, read into jobs."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import TYPE_CHECKING, Optional

from siu3r import BadInputError

if TYPE_CHECKING:
    from siu3r.infer_job import SceneJob


def parse_times(value: str, where: str) -> list[float]:
    """``"1.5,4,7.25"`` -> [1.5, 4.0, 7.25] (seconds); ``where`` names the flag or line in the error."""
    try:
        return [float(t) for t in value.split(",") if t.strip()]
    except ValueError:
        raise BadInputError(None, f"{where}: expects comma-separated seconds like 1.5,4.0 (got {value!r})") from None


def parse_batch_file(
    path: Path,
    default_texts: list[str],
    out_root: Path,
    default_frames: Optional[int] = None,
    default_frames_at: Optional[list[float]] = None,
) -> "list[SceneJob]":
    """One scene per line: image paths (or one video), then optionally ``--text "..."`` (repeatable),
    ``--out DIR`` and, for a video, ``--frames N`` or ``--frames-at T1,T2,...``.

    Relative paths are relative to the batch file; blank lines and ``#`` comments are skipped. A line without
    ``--out`` writes to ``out_root/sceneNNN_<first image>``; one without ``--text`` uses ``default_texts``; a video
    line without ``--frames`` / ``--frames-at`` uses the defaults.
    """
    from siu3r.infer_job import SceneJob, is_video_path  # here, not at the top: the CLI's start stays light

    if not path.is_file():
        raise BadInputError(path, "no such batch file")
    try:
        text = path.read_text()
    except (UnicodeDecodeError, OSError) as exc:
        raise BadInputError(path, f"not a readable text file ({type(exc).__name__}: {exc})") from None
    jobs = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            tokens = shlex.split(line, comments=True)  # an inline "# comment" is not image paths
        except ValueError as exc:
            raise BadInputError(path, f"line {n}: {exc}") from None
        if not tokens:
            continue
        images, texts, out, frames, frames_at = [], [], None, None, None
        i = 0
        while i < len(tokens):
            tok = tokens[i]
            if tok in ("--text", "--out", "--frames", "--frames-at"):
                if i + 1 >= len(tokens):
                    raise BadInputError(path, f"line {n}: {tok} needs a value")
                if tok == "--text":
                    texts.append(tokens[i + 1])
                elif tok == "--out":
                    out = tokens[i + 1]
                elif tok == "--frames":
                    try:
                        frames = int(tokens[i + 1])
                    except ValueError:
                        raise BadInputError(
                            path, f"line {n}: --frames needs a whole number (got {tokens[i + 1]!r})"
                        ) from None
                else:
                    frames_at = parse_times(tokens[i + 1], f"{path}: line {n}: --frames-at")
                i += 2
                continue
            images.append((path.parent / tok) if not Path(tok).is_absolute() else Path(tok))
            i += 1
        out_dir = Path(out) if out else out_root / f"scene{len(jobs):03d}_{images[0].stem if images else 'empty'}"
        if out and not out_dir.is_absolute():
            out_dir = path.parent / out_dir
        if len(images) == 1 and is_video_path(images[0]) and frames is None and frames_at is None:
            frames, frames_at = default_frames, default_frames_at
        jobs.append(SceneJob(images, out_dir, texts or list(default_texts), frames, frames_at))
    if not jobs:
        raise BadInputError(path, "the batch file lists no scenes")
    return jobs
