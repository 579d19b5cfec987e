"""Resumable HTTP(S) download of one file: ``Range`` requests on a ``.part`` file, checked before anyone uses it.

A ``.part`` file survives a crash, a kill or a dropped connection; the next call sends
``Range: bytes=<have>-`` (with ``If-Range: <etag>``) and appends. The ``.part.json`` sidecar keys the partial
state on what the file *is* (its size and SHA-256, or git blob SHA-1), not on the URL, so a resume survives the
Hub's ``main`` moving to a new commit that leaves the file unchanged; only a file without a known hash falls back
to its URL. A server that ignores the range (200) restarts the file. Connection errors, stalls, 5xx and 429 are
retried with backoff (:mod:`.retry`), each attempt resuming from the bytes already on disk. The finished file must
have the expected size and hash; otherwise it is deleted and refused, so nothing unverified ever reaches the cache.
A complete ``.part`` is verified locally, without a request (a server would answer its range with 416).
"""

from __future__ import annotations

import contextlib
import hashlib
import http.client
import json
import os
import socket
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol

from ..io.atomic import write_text_atomic
from .errors import DownloadError, NetworkError
from .retry import RETRY_STATUS, RetryPolicy, Transient, parse_retry_after, run_with_retries
from .space import disk_errors

CHUNK = 1 << 20

__all__ = [
    "DownloadError",
    "Expected",
    "Fetched",
    "NetworkError",
    "Progress",
    "discard",
    "fetch",
    "finish_part",
    "is_offline",
    "reuse_verified",
]


class Progress(Protocol):
    def start(self, label: str, total: int | None, done: int) -> None: ...

    def advance(self, n: int) -> None: ...

    def finish(self) -> None: ...


class _NoProgress:
    def start(self, label, total, done):
        pass

    def advance(self, n):
        pass

    def finish(self):
        pass


@dataclass
class Expected:
    """What the finished file must be; None = not known in advance (then recorded from the download)."""

    size: int | None = None
    sha256: str | None = None
    git_sha1: str | None = None  # a non-LFS file of a git repo: sha1(b"blob <size>\0" + content)

    def key(self) -> str | None:
        """The identity partial state is keyed on (None when no hash is known)."""
        if self.sha256:
            return f"sha256:{self.sha256.lower()}:{self.size}"
        if self.git_sha1:
            return f"git:{self.git_sha1.lower()}:{self.size}"
        return None


@dataclass
class Fetched:
    path: Path
    size: int
    sha256: str
    etag: str | None
    url: str
    resumed_from: int  # bytes already on disk when this call started
    received: int = 0  # bytes that came over the network in this call


def is_offline() -> bool:
    """``HF_HUB_OFFLINE`` / ``TRANSFORMERS_OFFLINE`` (as huggingface_hub reads them): no network at all."""
    return os.environ.get("HF_HUB_OFFLINE", os.environ.get("TRANSFORMERS_OFFLINE", "")).strip().upper() in (
        "1",
        "ON",
        "YES",
        "TRUE",
    )


def _sidecar(part: Path) -> Path:
    return part.with_name(part.name + ".json")


def _read_sidecar(part: Path) -> dict:
    with contextlib.suppress(OSError, ValueError):
        data = json.loads(_sidecar(part).read_text())
        return data if isinstance(data, dict) else {}
    return {}


def _write_sidecar(part: Path, side: dict) -> None:
    part.parent.mkdir(parents=True, exist_ok=True)
    with disk_errors(part, part.name):
        write_text_atomic(_sidecar(part), json.dumps(side, sort_keys=True))


def discard(part: Path) -> None:
    """Remove a partial download and its sidecar."""
    for p in (part, _sidecar(part)):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def _stat_key(path: Path) -> list[int]:
    st = path.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ino]


class _Hashes:
    def __init__(self, expected: Expected):
        self.sha = hashlib.sha256()
        self.git = hashlib.sha1() if expected.git_sha1 else None
        if self.git is not None:
            self.git.update(f"blob {expected.size}\0".encode())

    def update(self, buf: bytes) -> None:
        self.sha.update(buf)
        if self.git is not None:
            self.git.update(buf)

    def add_file(self, path: Path, n: int) -> None:
        with open(path, "rb") as fh:
            left = n
            while left > 0:
                buf = fh.read(min(CHUNK, left))
                if not buf:
                    break
                self.update(buf)
                left -= len(buf)


def _same_file(side: dict, expected: Expected, url: str) -> bool:
    """Whether a leftover ``.part`` is a piece of the file asked for now."""
    key = expected.key()
    if key is not None and side.get("key") is not None:
        return side.get("key") == key
    if key is not None and "key" in side:
        return False
    return side.get("url") == url and (expected.size is None or side.get("size") == expected.size)


def _verify(part: Path, total: int, hashes: _Hashes, expected: Expected, url: str) -> str:
    digest = hashes.sha.hexdigest()
    problem = None
    if expected.size is not None and total != expected.size:
        problem = f"{total} bytes, expected {expected.size}"
    elif expected.sha256 and digest != expected.sha256.lower():
        problem = f"SHA-256 {digest}, expected {expected.sha256.lower()}"
    elif hashes.git is not None and hashes.git.hexdigest() != expected.git_sha1.lower():
        problem = f"git blob SHA-1 {hashes.git.hexdigest()}, expected {expected.git_sha1.lower()}"
    if problem:
        discard(part)
        raise DownloadError(
            f"{url}: downloaded file has {problem} (corrupt or changed on the server); refused, nothing was cached"
        )
    return digest


def _open(url: str, offset: int, etag: str | None, headers: dict[str, str], auth: str | None, timeout: float):
    req = urllib.request.Request(url, headers={"Accept-Encoding": "identity", **headers})
    if auth:  # never forwarded to the host a redirect points at (the Hub sends LFS files to a CDN)
        req.add_unredirected_header("Authorization", auth)
    if offset:
        req.add_header("Range", f"bytes={offset}-")
        if etag:
            req.add_header("If-Range", etag)
    return urllib.request.urlopen(req, timeout=timeout)


def _complete(
    part: Path,
    total: int,
    expected: Expected,
    url: str,
    side: dict,
    resumed_from: int,
    received: int,
    hashes: _Hashes | None = None,
) -> Fetched:
    """Verify a complete ``part`` (hashing it unless ``hashes`` already saw every byte) and mark it verified."""
    if hashes is None:
        if side.get("verified") == [*_stat_key(part), side.get("sha256")] and side.get("sha256"):
            digest = side["sha256"]  # verified by an earlier run, untouched since
            if (expected.sha256 and digest != expected.sha256.lower()) or (
                expected.size is not None and total != expected.size
            ):
                discard(part)
                raise DownloadError(f"{url}: the partial file does not match the listing; refused, nothing cached")
            return Fetched(part, total, digest, side.get("etag"), url, resumed_from, received)
        hashes = _Hashes(expected)
        hashes.add_file(part, total)
    digest = _verify(part, total, hashes, expected, url)
    _write_sidecar(part, {**side, "size": total, "sha256": digest, "verified": [*_stat_key(part), digest]})
    return Fetched(part, total, digest, side.get("etag"), url, resumed_from, received)


def fetch(
    url: str,
    part: Path,
    expected: Expected,
    *,
    headers: dict[str, str] | None = None,
    auth: str | None = None,
    progress: Progress | None = None,
    label: str = "",
    manual: str = "{checkpoint} PATH",
    note: Callable[[str], None] | None = None,
    policy: RetryPolicy | None = None,
    on_size: Callable[[int, int], None] | None = None,
) -> Fetched:
    """Download ``url`` into ``part`` (resuming what an earlier call left there) and verify it.

    ``on_size(total, have)`` is called once the file's size is known from the server and before a byte is written
    (a free-space check for a file whose size was not known in advance); what it raises stops the download.

    Returns:
        :class:`Fetched` for the complete, verified file at ``part`` (its sidecar marks it verified).
    Raises:
        NetworkError: offline, no DNS, or still failing after the retries (the ``.part`` is kept).
        DiskFullError: no space left while writing (the ``.part`` is kept).
        DownloadError: an HTTP error, or a size / hash mismatch (the ``.part`` is deleted).
    """
    progress = progress or _NoProgress()
    policy = policy or RetryPolicy.from_env()
    side = _read_sidecar(part)
    have = part.stat().st_size if part.is_file() else 0
    if have and (not _same_file(side, expected, url) or (expected.size is not None and have > expected.size)):
        discard(part)  # a leftover of another file or version: start over
        have, side = 0, {}
    if not have:
        side = {}
    side.update({"key": expected.key(), "url": url, "size": expected.size or side.get("size")})
    state = {"resumed_from": have, "received": 0}
    known = side.get("size")
    if have and known is not None and have == known:
        return _complete(part, have, expected, url, side, have, 0)  # nothing to ask the server for
    if is_offline():
        raise NetworkError(url, "offline mode (HF_HUB_OFFLINE=1)", manual)

    def attempt(progressed: list[bool]) -> Fetched:
        return _attempt(
            url, part, expected, side, headers or {}, auth, progress, label, manual, policy, state, progressed, on_size
        )

    try:
        return run_with_retries(
            attempt,
            policy,
            what=label or part.name,
            note=note,
            give_up=lambda why: NetworkError(url, why + "; run the same command again to resume", manual),
        )
    finally:
        progress.finish()


def _attempt(url, part, expected, side, headers, auth, progress, label, manual, policy, state, progressed, on_size):
    have = part.stat().st_size if part.is_file() else 0
    hashes = _Hashes(expected)
    if have:  # hash what is on disk before asking (no connection held open meanwhile)
        hashes.add_file(part, have)
    try:
        resp = _open(url, have, side.get("etag"), headers, auth, policy.timeout_s)
    except urllib.error.HTTPError as exc:
        code = exc.code
        retry_after = parse_retry_after(exc.headers.get("Retry-After") if exc.headers else None)
        if code == 416 and have:
            crange = (exc.headers.get("Content-Range") or "") if exc.headers else ""
            total = crange.rsplit("/", 1)[-1].strip() if "/" in crange else ""
            if total.isdigit() and int(total) == have:  # the part already holds the whole file
                return _complete(part, have, expected, url, side, state["resumed_from"], state["received"], hashes)
            discard(part)  # the part is longer than the file or of another version: start over
            side.pop("etag", None)
            raise Transient("the server refused the resume range (HTTP 416); starting over") from None
        if code in RETRY_STATUS:
            raise Transient(f"HTTP {code}", retry_after) from None
        raise DownloadError(f"cannot download {url}: HTTP {code} {exc.reason}") from None
    except urllib.error.URLError as exc:
        reason = exc.reason
        if isinstance(reason, socket.gaierror):
            raise NetworkError(url, f"{reason} (no network?)", manual) from None
        raise Transient(f"{reason}") from None
    except (OSError, http.client.HTTPException) as exc:  # timeouts, resets while reading the headers
        raise Transient(f"{type(exc).__name__}: {exc}") from None

    with resp:
        offset = have
        if have and resp.status == 200:  # the server ignored the range (or the file changed): start over
            offset = 0
            hashes = _Hashes(expected)
        elif have and resp.status == 206:
            start = (resp.headers.get("Content-Range") or "").replace("bytes ", "").split("-")[0]
            if start.strip() != str(have):
                raise DownloadError(
                    f"cannot download {url}: the server answered range {start!r} to a request for bytes {have}-"
                )
        length = resp.headers.get("Content-Length")
        total = offset + int(length) if length is not None and length.isdigit() else None
        if expected.size is not None and total is not None and total != expected.size:
            discard(part)
            raise DownloadError(
                f"{url}: the server sends {total} bytes, expected {expected.size}; refused, nothing was cached"
            )
        if on_size is not None and total is not None and expected.size is None:
            on_size(total, offset)
        side["etag"] = resp.headers.get("ETag") or side.get("etag")
        side["size"] = expected.size or total
        _write_sidecar(part, side)
        progress.start(label or part.name, total, offset)
        got = offset
        with disk_errors(part, label or part.name):
            with open(part, "ab" if offset else "wb") as fh:
                while True:
                    try:
                        buf = resp.read1(CHUNK)  # what has arrived: a stall loses no received byte
                    except (OSError, http.client.HTTPException) as exc:  # a stall (timeout) or a reset
                        fh.flush()
                        raise Transient(f"connection lost after {got} bytes ({type(exc).__name__}: {exc})") from None
                    if not buf:
                        break
                    fh.write(buf)
                    hashes.update(buf)
                    got += len(buf)
                    state["received"] += len(buf)
                    progressed[0] = True
                    progress.advance(len(buf))
                fh.flush()
                os.fsync(fh.fileno())
        if total is not None and got != total:
            raise Transient(f"connection closed after {got} of {total} bytes")
    return _complete(part, got, expected, url, side, state["resumed_from"], state["received"], hashes)


def reuse_verified(raw: Path, expected: Expected, url: str) -> Fetched | None:
    """A raw file an earlier run verified and kept (``finish_part(..., keep_sidecar=True)``), when it is still the
    file asked for (same size and hash) and untouched since; else None (the caller fetches again)."""
    side = _read_sidecar(raw)
    if not raw.is_file() or not side or not _same_file(side, expected, url):
        return None
    digest = side.get("sha256")
    if not digest or side.get("verified") != [*_stat_key(raw), digest]:
        hashes = _Hashes(expected)
        hashes.add_file(raw, raw.stat().st_size)
        digest = hashes.sha.hexdigest()
        if digest != side.get("sha256") or (hashes.git is not None and hashes.git.hexdigest() != expected.git_sha1):
            return None
    if (expected.sha256 and digest != expected.sha256.lower()) or (
        expected.size is not None and raw.stat().st_size != expected.size
    ):
        return None
    return Fetched(raw, raw.stat().st_size, digest, side.get("etag"), url, raw.stat().st_size, 0)


def finish_part(part: Path, target: Path, keep_sidecar: bool = False) -> Path:
    """Move a verified ``.part`` to ``target`` (same filesystem, atomic).

    ``keep_sidecar``: ``target`` keeps the verified state as its own sidecar (written first, so a kill at any
    point leaves either the complete ``.part`` or the verified ``target``); otherwise the sidecar is dropped.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    side = _read_sidecar(part)
    if keep_sidecar:
        _write_sidecar(target, side)
    os.replace(part, target)  # keeps size, mtime and inode: the verified stamp stays valid
    with contextlib.suppress(FileNotFoundError):
        _sidecar(part).unlink()
    return target
