"""Download the authors' weights, the training inits or the processed ScanNet by name (`siu3r models` lists them).

Checkpoints go to the cache ($SIU3R_HOME, default ~/.cache/siu3r), checked against the server's size and
SHA-256 and converted once to siu3r's safetensors format; then `--checkpoint NAME` / `--init NAME` find them.
`scannet` goes to --dest (default $SIU3R_DATA or ./data/scannet), where `siu3r eval` and `siu3r train` look.
Nothing is downloaded unless asked; an interrupted download resumes when the command is run again.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import List, Optional

import typer

from siu3r.options import DownloadOptions

from .common import JsonOption, QuietOption, Reporter, _stderr, fail, handle_errors
from .options import expand_options, fields_of


def _human(n: int | None) -> str:
    from siu3r.download import human_bytes

    return human_bytes(n) if n else "?"


class _Bar:
    """One download's progress: a rich bar (size, speed, ETA) on a TTY, a line per 10% otherwise. The rich bar
    starts with the first bytes and is stopped by :meth:`finish` (the command stops every bar on any exit)."""

    def __init__(self, label: str, total: int | None, quiet: bool):
        self.label, self.total, self.quiet, self.done = label, total, quiet, 0
        self.lock = threading.Lock()
        self._rich = None
        self._last = -1
        self._t0 = time.perf_counter()

    def _start_rich(self) -> None:
        from rich.progress import (
            BarColumn,
            DownloadColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
            TransferSpeedColumn,
        )

        self._rich = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            DownloadColumn(),
            TransferSpeedColumn(),
            TimeRemainingColumn(),
            console=_stderr,
            transient=True,
        )
        self._rich.start()
        self._task = self._rich.add_task(self.label, total=self.total)

    def start(self, label: str, total: int | None, done: int) -> None:
        with self.lock:
            self.total, self.done = total, done
            if self._rich is None and not self.quiet and sys.stderr.isatty():
                self._start_rich()
            if self._rich is not None:
                self._rich.update(self._task, total=total, completed=done)
            elif not self.quiet and done:
                _stderr.print(f"{self.label}: resuming at {_human(done)} of {_human(total)}", markup=False)

    def advance(self, n: int) -> None:
        with self.lock:
            self.done += n
            if self._rich is None and not self.quiet and sys.stderr.isatty():
                self._start_rich()
            if self._rich is not None:
                self._rich.update(self._task, advance=n)
            elif not self.quiet and self.total:
                tenth = int(10 * self.done / self.total)
                if tenth != self._last:
                    self._last = tenth
                    rate = self.done / max(time.perf_counter() - self._t0, 1e-6)
                    _stderr.print(
                        f"{self.label}: {_human(self.done)} / {_human(self.total)} ({_human(int(rate))}/s)",
                        markup=False,
                    )

    def finish(self) -> None:
        with self.lock:
            if self._rich is not None:
                self._rich.stop()  # restores the cursor
                self._rich = None


@handle_errors
@expand_options
def download(
    names: List[str] = typer.Argument(
        ..., help="What to download (see `siu3r models`): siu3r-large, coco-seg-init, mast3r-init, scannet."
    ),
    options: DownloadOptions = fields_of(DownloadOptions),
    json_out: bool = JsonOption,
    quiet: bool = QuietOption,
) -> None:
    from siu3r.download import download_all

    rep = Reporter(json_out, quiet)
    bars: list[_Bar] = []

    def new_bar(label: str, total: int | None) -> _Bar:
        bars.append(_Bar(label, total, quiet))
        return bars[-1]

    def on_done(entry, res: dict) -> None:
        _say_done(rep, entry, res, options.split, options.source)

    try:
        results = download_all(names, options, progress_factory=new_bar, info=rep.info, on_done=on_done)
    except KeyboardInterrupt:
        for bar in bars:
            bar.finish()
        fail("interrupted; what was fetched is kept: run the same command again to resume", 130)
    finally:
        for bar in bars:
            bar.finish()
    human = "\n".join(f"{r['name']}\t{r.get('status')}\t{r.get('path')}" for r in results)
    rep.result({"downloads": results}, human)


def _say_done(rep: Reporter, e, res: dict, split: str, source: Optional[Path]) -> None:
    """One line on what became of one download."""
    if res.get("status") == "present":
        rep.info(f"{e.name}: already present at {res['path']} (--force to fetch again)")
    elif res.get("status") == "registered":
        how = f"verified ({res['sha256_source']})" if res.get("verified") else "not verified (no known hash)"
        rep.info(f"{e.name}: {source} {how}, converted to {res['path']}")
    elif e.kind == "dataset":
        rep.info(
            f"{e.name}: {len(res['scenes'])} {split} scenes, {res['frames']} frames in {res['path']} "
            f"({_human(res['bytes'])} fetched; {res['check']})"
        )
    elif res.get("status") == "downloaded":
        rep.info(
            f"{e.name}: {_human(res['size'])} verified (sha256 {res['sha256'][:12]}...), converted to {res['path']}"
        )


@handle_errors
def models(json_out: bool = JsonOption, quiet: bool = QuietOption) -> None:
    """List what `siu3r download` knows: name, what it is, size, licence, source, whether present and where."""
    from siu3r.download import entries, status

    rep = Reporter(json_out, quiet)
    rows, out = [], []
    for e in entries():
        st = status(e)
        size = st.get("size") or e.size
        size_text = _human(size) if size else (f">= {_human(e.min_size)}" if e.min_size else "listed at download")
        out.append(
            {
                "name": e.name,
                "kind": e.kind,
                "description": e.description,
                "size": size,
                "min_size": e.min_size or None,
                "licence": e.licence,
                "source": e.source_url() or "bundled",
                **st,
            }
        )
        rows.append(
            [
                e.name,
                e.kind,
                size_text,
                "yes" if st["present"] else "no",
                st.get("where") or "-",
                e.source_url() or "bundled",
            ]
        )
    rep.table("siu3r models", ["name", "kind", "size", "present", "where", "source"], rows)
    if not json_out and not quiet:
        for e in entries():
            rep.info(f"{e.name}: {e.description}. Licence: {e.licence}")
    rep.result({"models": out}, None)
