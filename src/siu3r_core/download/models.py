"""Download one checkpoint by name, verify it, convert it once to our safetensors format, record it.

The raw file (the authors' pickled ``.ckpt`` / NAVER's ``.pth``) is read only through the restricted unpickler
(:func:`~siu3r_core.checkpoints.read_checkpoint`), never with code execution. Full SIU3R checkpoints become native
files (:func:`~siu3r_core.checkpoints.convert_checkpoint`); partial inits keep their own key names in an init
safetensors file that ``load_pretrained`` maps as before.

Every step can be interrupted (Ctrl-C, ``kill -9``, a full disk, a lost connection) and the same command resumes
without fetching a byte twice: the transfer resumes its ``.part``; the verified raw file stays in
``downloads/<name>/`` (with a sidecar keyed on its size and SHA-256) until the converted file is verified, in
place and recorded, and only then is it deleted. The conversion is deterministic (the text module the release
lacks is left out, never filled with random values), so a rerun produces the same file.
"""

from __future__ import annotations

import contextlib
import hashlib
import shutil
import time
from pathlib import Path
from typing import Any

from ..errors import BadInputError, CheckpointError, ParameterError
from ..io.checksum import sha256_file
from .cache import Cache
from .errors import DownloadError, NetworkError
from .hub import Hub
from .registry import Entry
from .space import check_free, disk_errors, human_bytes
from .transfer import Expected, Fetched, Progress, discard, fetch, finish_part, reuse_verified


def present(entry: Entry, cache: Cache | None = None) -> dict[str, Any] | None:
    """The manifest record of ``entry`` when its converted file is there (None otherwise)."""
    rec = (cache or Cache()).record(entry.name)
    return rec if rec and Path(rec.get("path", "")).is_file() else None


def _config(entry: Entry):
    from ..model.configs import SIU3RConfig, get_config

    if entry.config is None:
        return None
    if isinstance(entry.config, dict):
        return SIU3RConfig.from_dict(entry.config)
    return get_config(str(entry.config))


def _locate(entry: Entry, note=None) -> tuple[str, Expected, dict[str, Any], dict[str, str], str | None]:
    """(url, expected size/hash, provenance fields, headers, auth) of the raw file."""
    if entry.source == "hf":
        hub = Hub(entry.repo, entry.repo_type, entry.revision, entry.manual_route, target=entry.filename, note=note)
        remote = hub.file(entry.filename)
        expected = remote.expected()
        if entry.sha256 and expected.sha256 and entry.sha256.lower() != expected.sha256.lower():
            raise DownloadError(
                f"{remote.url}: the Hub lists SHA-256 {expected.sha256}, but siu3r pins {entry.sha256}; refused"
            )
        if entry.sha256:
            expected.sha256 = entry.sha256
        prov = {
            "repo": entry.repo,
            "filename": entry.filename,
            "revision": hub.commit(),
            "sha256_source": "pinned" if entry.sha256 else ("hub-lfs" if remote.sha256 else "hub-git-blob"),
        }
        return remote.url, expected, prov, hub.headers(), hub.auth_header()
    expected = Expected(size=entry.size, sha256=entry.sha256)
    return entry.url, expected, {"sha256_source": "pinned" if entry.sha256 else "computed-at-download"}, {}, None


def _raw_name(entry: Entry, url: str) -> str:
    return Path(entry.filename or url.rsplit("/", 1)[-1]).name


def _out_path(entry: Entry, cache: Cache, dest: Path | None) -> Path:
    return (Path(dest) / f"{entry.name}.safetensors") if dest is not None else cache.model_path(entry.name)


def _cleanup(work: Path) -> None:
    """Our own leftovers of a finished download (its partial and raw files, their sidecars)."""
    shutil.rmtree(work, ignore_errors=True)


def download_model(
    entry: Entry,
    *,
    force: bool = False,
    dest: Path | None = None,
    progress: Progress | None = None,
    cache: Cache | None = None,
    note=None,
    progress_factory=None,
) -> dict[str, Any]:
    """Fetch, verify, convert and record ``entry`` (a ``model`` or ``init``); returns its manifest record.

    Args:
        dest: folder for the converted file (default the cache's ``models/``).
        force: download and convert again even when present (every partial state of the name is dropped).
        note: callable for one-line notices (retries, a reused raw file).
        progress_factory: ``(label, total_bytes) -> Progress``, called once the size is known.
    Raises:
        NetworkError / DownloadError / DiskFullError / CheckpointError: exit code 2, nothing recorded, what was
        fetched and verified kept for the rerun.
    """
    cache = cache or Cache()
    note = note or (lambda msg: None)
    if entry.kind not in ("model", "init"):
        raise BadInputError(None, f"{entry.name} is not a checkpoint")
    work = cache.download_dir(entry.name)
    rec = present(entry, cache)
    if rec and not force:
        _cleanup(work)  # a run killed after recording, before deleting the raw file
        return {**rec, "status": "present", "bytes_fetched": 0}
    if force:
        _cleanup(work)
    url, expected, prov, headers, auth = _locate(entry, note)
    raw = work / _raw_name(entry, url)
    part = raw.with_name(raw.name + ".part")
    out = _out_path(entry, cache, dest)
    t0 = time.perf_counter()
    got = reuse_verified(raw, expected, url)
    if got is not None:
        note(
            f"{entry.name}: reusing the verified {human_bytes(got.size)} file kept by an earlier run "
            f"({raw}); nothing to fetch"
        )
    else:
        discard(raw)

        def check_space(size: int, have: int) -> None:
            # peak: the rest of the raw file + the converted file (about the raw file's size) side by side
            check_free(
                [
                    (part, max(0, size - have), "rest of the download"),
                    (out, size, "converted file (the raw file is deleted after)"),
                ],
                entry.name,
            )

        if expected.size is not None:  # else once the server states the size, before the first byte
            check_space(expected.size, part.stat().st_size if part.is_file() else 0)
        prog = progress_factory(entry.name, expected.size) if progress_factory else progress
        got = fetch(
            url,
            part,
            expected,
            headers=headers,
            auth=auth,
            progress=prog,
            label=entry.name,
            manual=entry.manual_route,
            note=note,
            on_size=check_space,
        )
        with disk_errors(raw, entry.name):
            finish_part(got.path, raw, keep_sidecar=True)
        got = Fetched(raw, got.size, got.sha256, got.etag, got.url, got.resumed_from, got.received)
    fetch_s = time.perf_counter() - t0
    check_free([(out, got.size, "converted file")], entry.name)
    try:
        fmt, report, conv_sha = _convert_verified(entry, raw, out, raw.name)
    except CheckpointError as exc:
        discard(raw)  # the content is wrong: nothing of it is worth keeping
        raise DownloadError(
            f"{url}: downloaded file is not the expected checkpoint ({exc.reason}); refused, nothing was cached"
        ) from None
    record = {
        "name": entry.name,
        "kind": entry.kind,
        "source": url,
        **prov,
        "etag": got.etag,
        "size": got.size,
        "sha256": got.sha256,
        "path": str(out.resolve()),
        "format": fmt,
        "load_report": report,
        "converted_size": out.stat().st_size,
        "converted_sha256": conv_sha,
        "downloaded_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "download_s": round(fetch_s, 3),
        "resumed_from": got.resumed_from,
    }
    with disk_errors(cache.manifest_path, entry.name):
        cache.put(entry.name, record)
    _cleanup(work)  # only now: the converted file is verified, in place and recorded
    return {**record, "status": "downloaded", "bytes_fetched": got.received}


def register_file(
    entry: Entry, source: str | Path, *, dest: Path | None = None, cache: Cache | None = None, note=None
) -> dict[str, Any]:
    """``siu3r download NAME --from FILE``: adopt a file fetched by hand under ``entry``'s name.

    The file is checked against the size and SHA-256 siu3r knows for it (a pinned hash, else the Hub's listing
    when the Hub answers; a plain-HTTP file without a pinned hash cannot be checked and is recorded as such),
    converted like a download and recorded. ``source`` itself is only read, never moved or deleted.

    Raises:
        ParameterError(source): not a file. DownloadError: size / hash mismatch, or not the expected checkpoint.
    """
    cache = cache or Cache()
    note = note or (lambda msg: None)
    if entry.kind not in ("model", "init"):
        raise BadInputError(None, f"{entry.name}: only checkpoints can be registered from a file")
    src = Path(source).expanduser()
    if not src.is_file():
        raise ParameterError("source", f"{{source}} {src}: no such file")
    expected, how = Expected(size=entry.size, sha256=entry.sha256), "pinned" if entry.sha256 else None
    if not entry.sha256 and entry.source == "hf":
        try:
            _, expected, _, _, _ = _locate(entry, note)
            how = "hub-lfs" if expected.sha256 else "hub-git-blob"
        except NetworkError as exc:
            note(f"{entry.name}: the Hub is not reachable ({exc.why}); {src} is converted without a hash check")
    size = src.stat().st_size
    digest = sha256_file(src)
    problem = None
    if expected.size is not None and size != expected.size:
        problem = f"{size} bytes, expected {expected.size}"
    elif expected.sha256 and digest != expected.sha256.lower():
        problem = f"SHA-256 {digest}, expected {expected.sha256.lower()}"
    elif expected.git_sha1:
        git = hashlib.sha1(f"blob {size}\0".encode())
        with open(src, "rb") as fh:
            for buf in iter(lambda: fh.read(1 << 20), b""):
                git.update(buf)
        problem = (
            None
            if git.hexdigest() == expected.git_sha1
            else f"git blob SHA-1 {git.hexdigest()}, expected {expected.git_sha1}"
        )
    if problem:
        raise DownloadError(f"{src}: has {problem} ({how}); not the file of {entry.name}, refused")
    out = _out_path(entry, cache, dest)
    check_free([(out, size, "converted file")], entry.name)
    try:
        fmt, report, conv_sha = _convert_verified(entry, src, out, src.name)
    except CheckpointError as exc:
        raise DownloadError(f"{src}: not the expected checkpoint for {entry.name} ({exc.reason}); refused") from None
    record = {
        "name": entry.name,
        "kind": entry.kind,
        "source": str(src.resolve()),
        "registered_from": str(src),
        "sha256_source": how or "unverified (no known hash)",
        "size": size,
        "sha256": digest,
        "path": str(out.resolve()),
        "format": fmt,
        "load_report": report,
        "converted_size": out.stat().st_size,
        "converted_sha256": conv_sha,
        "downloaded_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    with disk_errors(cache.manifest_path, entry.name):
        cache.put(entry.name, record)
    return {**record, "status": "registered", "verified": bool(how), "bytes_fetched": 0}


def _convert_verified(entry: Entry, raw: Path, out: Path, source_name: str) -> tuple[str, str, str]:
    """Convert, then check the converted file is complete and ours; returns (format, load summary, its SHA-256).

    The output is written to a temporary file and renamed (an interrupted conversion leaves no half file)."""
    from ..checkpoints.native import check_safetensors_complete, read_metadata

    with disk_errors(out, entry.name):
        fmt, report = _convert(entry, raw, out, source_name)
    check_safetensors_complete(out)
    if read_metadata(out).get("format") not in ("siu3r-native", "siu3r-init"):
        with contextlib.suppress(FileNotFoundError):
            out.unlink()
        raise CheckpointError(out, "the converted file has no siu3r metadata")
    return fmt, report, sha256_file(out)


def _convert(entry: Entry, raw: Path, out: Path, source_name: str) -> tuple[str, str]:
    """Raw checkpoint -> our safetensors at ``out``; returns (source format, load summary)."""
    from ..checkpoints import convert_checkpoint, read_checkpoint
    from ..checkpoints.native import save_init

    if entry.kind == "model":
        report = convert_checkpoint(
            raw, out, _config(entry), overwrite=True, source_name=source_name
        )  # one safe read of the pickle
        if entry.formats and report.format not in entry.formats:
            out.unlink()
            raise CheckpointError(raw, f"holds a {report.format} checkpoint, expected {' or '.join(entry.formats)}")
        return report.format, report.summary()
    rawck = read_checkpoint(raw)
    if entry.formats and rawck.format not in entry.formats:
        raise CheckpointError(raw, f"holds a {rawck.format} checkpoint, expected {' or '.join(entry.formats)}")
    save_init(rawck.state_dict, rawck.format, out, {"source": source_name, "name": entry.name})
    return rawck.format, f"{rawck.format}: {len(rawck.state_dict)} tensors kept in the source's key names"
