"""``siu3r infer --batch FILE``: the batch file, one scene per line, read into jobs."""
from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path

from siu3r import BadInputError


@dataclass
class SceneJob:
    """One scene to infer: its images, its output bundle and its referring sentences."""

    images: list[Path]
    out: Path
    texts: list[str]


def parse_batch_file(path: Path, default_texts: list[str], out_root: Path) -> list[SceneJob]:
    """One scene per line: image paths, then optionally ``--text "..."`` (repeatable) and ``--out DIR``.

    Relative paths are relative to the batch file; blank lines and ``#`` comments are skipped. A line without
    ``--out`` writes to ``out_root/sceneNNN_<first image>``; one without ``--text`` uses ``default_texts``.
    """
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
        images, texts, out = [], [], None
        i = 0
        while i < len(tokens):
            tok = tokens[i]
            if tok in ("--text", "--out"):
                if i + 1 >= len(tokens):
                    raise BadInputError(path, f"line {n}: {tok} needs a value")
                if tok == "--text":
                    texts.append(tokens[i + 1])
                else:
                    out = tokens[i + 1]
                i += 2
                continue
            images.append((path.parent / tok) if not Path(tok).is_absolute() else Path(tok))
            i += 1
        out_dir = Path(out) if out else out_root / f"scene{len(jobs):03d}_{images[0].stem if images else 'empty'}"
        if out and not out_dir.is_absolute():
            out_dir = path.parent / out_dir
        jobs.append(SceneJob(images, out_dir, texts or list(default_texts)))
    if not jobs:
        raise BadInputError(path, "the batch file lists no scenes")
    return jobs
