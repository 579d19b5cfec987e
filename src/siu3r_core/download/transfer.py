"""Resumable HTTP(S) download of one file: ``Range`` requests on a ``.part`` file, checked before anyone uses it.

A ``.part`` file survives a crash, a kill or a dropped connection; the next call sends
``Range: bytes=<have>-`` (with ``If-Range: <etag>``) and appends. A server that ignores the range (200) restarts
the file. The finished file must have the expected size and hash (SHA-256, or the git blob SHA-1 of a small
non-LFS file on the Hub); otherwise it is deleted and refused, so nothing unverified ever reaches the cache.
"""
from __future__ import annotations

import contextlib
import hashlib
import http.client
import json
import os
import re
import socket
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol

from ..errors import Siu3rError, fill_params

CHUNK = 1 << 20
TIMEOUT_S = 30.0


class DownloadError(Siu3rError):
    """A download that cannot be completed or whose content is wrong (CLI exit code 2)."""

    exit_code = 2


class NetworkError(DownloadError):
    """The server cannot be reached (no network, refused, offline mode). Names the URL and the manual route.

    ``manual`` is the parameter that takes a file fetched by hand, as a ``ParameterError`` template (``"{checkpoint}
    PATH"``): ``str()`` names the Python parameter, ``spelled`` lets the CLI name its flag.
    """

    def __init__(self, url: str, why: str, manual: str = "{checkpoint} PATH"):
        self.url, self.why, self.manual = url, why, manual
        self.params = tuple(re.findall(r"\{(\w+)\}", manual))
        super().__init__(self.spelled(lambda p: p))

    def spelled(self, spell: Callable[[str], str]) -> str:
        return f"cannot download {self.url}: {self.why}; fetch it by hand and pass " \
               f"{fill_params(self.manual, self.params, spell)}"

    def __reduce__(self):
        return (type(self), (self.url, self.why, self.manual))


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


@dataclass
class Fetched:
    path: Path
    size: int
    sha256: str
    etag: str | None
    url: str
    resumed_from: int


def is_offline() -> bool:
    """``HF_HUB_OFFLINE`` / ``TRANSFORMERS_OFFLINE`` (as huggingface_hub reads them): no network at all."""
    return os.environ.get("HF_HUB_OFFLINE", os.environ.get("TRANSFORMERS_OFFLINE", "")).strip().upper() in (
        "1", "ON", "YES", "TRUE")


def _sidecar(part: Path) -> Path:
    return part.with_name(part.name + ".json")


def _read_sidecar(part: Path) -> dict:
    with contextlib.suppress(OSError, ValueError):
        return json.loads(_sidecar(part).read_text())
    return {}


def discard(part: Path) -> None:
    """Remove a partial download and its sidecar."""
    for p in (part, _sidecar(part)):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def _hash_existing(part: Path, n: int, hashers: list) -> None:
    with open(part, "rb") as fh:
        left = n
        while left > 0:
            buf = fh.read(min(CHUNK, left))
            if not buf:
                break
            for h in hashers:
                h.update(buf)
            left -= len(buf)


def _open(url: str, offset: int, etag: str | None, headers: dict[str, str], auth: str | None):
    req = urllib.request.Request(url, headers={"Accept-Encoding": "identity", **headers})
    if auth:  # never forwarded to the host a redirect points at (the Hub sends LFS files to a CDN)
        req.add_unredirected_header("Authorization", auth)
    if offset:
        req.add_header("Range", f"bytes={offset}-")
        if etag:
            req.add_header("If-Range", etag)
    return urllib.request.urlopen(req, timeout=TIMEOUT_S)


def fetch(url: str, part: Path, expected: Expected, *, headers: dict[str, str] | None = None,
          auth: str | None = None, progress: Progress | None = None, label: str = "",
          manual: str = "{checkpoint} PATH") -> Fetched:
    """Download ``url`` into ``part`` (resuming what an earlier call left there) and verify it.

    Returns:
        :class:`Fetched` for the complete, verified file at ``part``.
    Raises:
        NetworkError: offline, refused, DNS failure, timeout, a connection lost mid-way (the ``.part`` is kept).
        DownloadError: an HTTP error, or a size / hash mismatch (the ``.part`` is deleted).
    """
    progress = progress or _NoProgress()
    if is_offline():
        raise NetworkError(url, "offline mode (HF_HUB_OFFLINE=1)", manual)
    side = _read_sidecar(part)
    offset = part.stat().st_size if part.is_file() else 0
    if offset and (side.get("url") != url or (expected.size is not None and side.get("size") != expected.size)
                   or (expected.size is not None and offset > expected.size)):
        discard(part)  # a leftover of another file or version: start over
        offset, side = 0, {}
    etag = side.get("etag")
    try:
        try:
            resp = _open(url, offset, etag, headers or {}, auth)
        except urllib.error.HTTPError as exc:
            if exc.code == 416 and offset and expected.size == offset:
                resp = None  # the part is already complete
            else:
                raise
    except urllib.error.HTTPError as exc:
        if exc.code in (500, 502, 503, 504):
            raise NetworkError(url, f"server error HTTP {exc.code}", manual) from None
        raise DownloadError(f"cannot download {url}: HTTP {exc.code} {exc.reason}") from None
    except (urllib.error.URLError, OSError, socket.timeout, http.client.HTTPException) as exc:
        reason = getattr(exc, "reason", exc)
        raise NetworkError(url, f"{reason} (no network?)", manual) from None

    sha = hashlib.sha256()
    git = hashlib.sha1() if expected.git_sha1 else None
    if resp is None:
        total = offset
    else:
        with resp:
            if offset and resp.status == 200:  # the server ignored the range (or the file changed): start over
                offset = 0
            elif offset and resp.status == 206:
                start = (resp.headers.get("Content-Range") or "").replace("bytes ", "").split("-")[0]
                if start.strip() != str(offset):
                    raise DownloadError(f"cannot download {url}: the server answered range {start!r} to a "
                                        f"request for bytes {offset}-")
            length = resp.headers.get("Content-Length")
            total = offset + int(length) if length is not None and length.isdigit() else None
            if expected.size is not None and total is not None and total != expected.size:
                discard(part)
                raise DownloadError(f"{url}: the server sends {total} bytes, expected {expected.size}; refused, "
                                    "nothing was cached")
            etag = resp.headers.get("ETag") or etag
            part.parent.mkdir(parents=True, exist_ok=True)
            _sidecar(part).write_text(json.dumps({"url": url, "etag": etag, "size": expected.size or total}))
            if git is not None:
                git.update(f"blob {expected.size}\0".encode())
            if offset:
                _hash_existing(part, offset, [sha] + ([git] if git else []))
            progress.start(label or part.name, total, offset)
            got = offset
            try:
                with open(part, "ab" if offset else "wb") as fh:
                    while True:
                        buf = resp.read(CHUNK)
                        if not buf:
                            break
                        fh.write(buf)
                        sha.update(buf)
                        if git is not None:
                            git.update(buf)
                        got += len(buf)
                        progress.advance(len(buf))
                    fh.flush()
                    os.fsync(fh.fileno())
            except (OSError, socket.timeout, http.client.HTTPException) as exc:
                raise NetworkError(url, f"connection lost after {got} bytes ({exc}); run the same command again "
                                        "to resume", manual) from None
            finally:
                progress.finish()
            if total is not None and got != total:
                raise NetworkError(url, f"connection closed after {got} of {total} bytes; run the same command "
                                        "again to resume", manual)
            total = got
    if resp is None:
        if git is not None:
            git.update(f"blob {expected.size}\0".encode())
        _hash_existing(part, offset, [sha] + ([git] if git else []))
    digest = sha.hexdigest()
    problem = None
    if expected.size is not None and total != expected.size:
        problem = f"{total} bytes, expected {expected.size}"
    elif expected.sha256 and digest != expected.sha256.lower():
        problem = f"SHA-256 {digest}, expected {expected.sha256.lower()}"
    elif git is not None and git.hexdigest() != expected.git_sha1.lower():
        problem = f"git blob SHA-1 {git.hexdigest()}, expected {expected.git_sha1.lower()}"
    if problem:
        discard(part)
        raise DownloadError(f"{url}: downloaded file has {problem} (corrupt or changed on the server); refused, "
                            "nothing was cached")
    return Fetched(part, total, digest, etag, url, offset)


def finish_part(part: Path, target: Path) -> Path:
    """Move a verified ``.part`` to ``target`` (same filesystem, atomic) and drop its sidecar."""
    target.parent.mkdir(parents=True, exist_ok=True)
    os.replace(part, target)
    with contextlib.suppress(FileNotFoundError):
        _sidecar(part).unlink()
    return target


ProgressFactory = Callable[[], Progress]
