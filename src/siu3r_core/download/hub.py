"""The Hugging Face Hub side of a download, through ``huggingface_hub`` (it honours ``HF_ENDPOINT``, ``HF_TOKEN``,
``HF_HOME`` for the stored token and ``HF_HUB_OFFLINE``).

The client resolves the revision to a commit, lists the repo tree (sizes, LFS SHA-256, git blob ids) and builds
the file URLs and auth headers; the bytes then go through :func:`transfer.fetch`, which resumes a killed download
(the client's own downloader restarts from zero in a new process) and checks the hash the Hub published.
"""

from __future__ import annotations

import posixpath
from dataclasses import dataclass

from .errors import DownloadError, NetworkError
from .retry import RETRY_STATUS, RetryPolicy, Transient, parse_retry_after, run_with_retries
from .transfer import Expected, is_offline


@dataclass(frozen=True)
class RemoteFile:
    """One file of a Hub repo at a fixed commit."""

    path: str
    size: int
    sha256: str | None  # LFS files
    blob_id: str | None  # git blob SHA-1 (of the pointer for LFS files)
    url: str

    def expected(self) -> Expected:
        return Expected(size=self.size, sha256=self.sha256, git_sha1=None if self.sha256 else self.blob_id)


def _transport_errors() -> tuple[type[BaseException], ...]:
    """The HTTP client's connection-level errors (huggingface_hub releases used requests, then httpx, then httpx2)."""
    errors: list[type[BaseException]] = []
    for module, name in (
        ("httpx2", "TransportError"),
        ("httpx", "TransportError"),
        ("requests", "ConnectionError"),
        ("requests", "Timeout"),
    ):
        try:
            errors.append(getattr(__import__(module), name))
        except (ImportError, AttributeError):
            continue
    return tuple(errors)


def _map_errors(what: str, manual: str):
    """Context manager turning client exceptions into one-line siu3r errors."""
    import contextlib

    from huggingface_hub import errors as hf_errors

    transport = _transport_errors()

    @contextlib.contextmanager
    def cm():
        try:
            yield
        except hf_errors.OfflineModeIsEnabled:
            raise NetworkError(what, "offline mode (HF_HUB_OFFLINE=1)", manual) from None
        except hf_errors.GatedRepoError:
            raise DownloadError(f"{what}: gated repository; accept its terms on the Hub and set HF_TOKEN") from None
        except hf_errors.RepositoryNotFoundError:
            raise DownloadError(f"{what}: repository not found (or private: set HF_TOKEN)") from None
        except hf_errors.RevisionNotFoundError:
            raise DownloadError(f"{what}: revision not found") from None
        except hf_errors.EntryNotFoundError:
            raise DownloadError(f"{what}: no such file in the repository") from None
        except hf_errors.HfHubHTTPError as exc:
            code = getattr(getattr(exc, "response", None), "status_code", None)
            if code is None or code >= 500:
                raise NetworkError(what, f"Hub error {code}", manual) from None
            raise DownloadError(f"{what}: Hub answered HTTP {code}") from None
        except (*transport, OSError) as exc:
            raise NetworkError(what, f"{type(exc).__name__}: {exc} (no network?)", manual) from None

    return cm()


class Hub:
    """A dataset (or model) repo on the Hub, pinned to one commit once :meth:`commit` ran."""

    def __init__(
        self,
        repo: str,
        repo_type: str = "dataset",
        revision: str = "main",
        manual: str = "{checkpoint} PATH",
        target: str | None = None,
        note=None,
    ):
        """``target``: the repo path errors name (a file: its download URL; default the repo's tree page).
        ``note``: callable for one-line notices (a retry after a 5xx / 429 / lost connection)."""
        from huggingface_hub import HfApi, constants, hf_hub_url

        self.repo, self.repo_type, self.revision, self.manual = repo, repo_type, revision, manual
        self.note = note
        self.api = HfApi()
        self.endpoint = constants.ENDPOINT
        self.shown = hf_hub_url(repo, target, repo_type=repo_type, revision=revision) if target else self.page_url()
        self._commit: str | None = None

    def _call(self, fn):
        """``fn()`` (one Hub API call), retried on 5xx / 429 (``Retry-After`` honoured) and connection errors."""
        from huggingface_hub import errors as hf_errors

        transport = _transport_errors()

        def attempt(progressed):
            try:
                return fn()
            except hf_errors.OfflineModeIsEnabled:
                raise
            except hf_errors.HfHubHTTPError as exc:
                resp = getattr(exc, "response", None)
                code = getattr(resp, "status_code", None)
                if code in RETRY_STATUS:
                    after = parse_retry_after(getattr(resp, "headers", {}).get("Retry-After"))
                    raise Transient(f"Hub error HTTP {code}", after) from None
                raise
            except transport as exc:
                raise Transient(f"{type(exc).__name__}: {exc}") from None

        with _map_errors(self.shown, self.manual):
            return run_with_retries(
                attempt,
                RetryPolicy.from_env(),
                what=self.shown,
                note=self.note,
                give_up=lambda why: NetworkError(self.shown, why, self.manual),
            )

    def page_url(self, path: str = "") -> str:
        kind = "datasets/" if self.repo_type == "dataset" else ""
        return f"{self.endpoint}/{kind}{self.repo}/tree/{self.revision}/{path}".rstrip("/")

    def commit(self) -> str:
        """The commit ``revision`` points at (every later call reads that commit)."""
        if self._commit is None:
            if is_offline():
                raise NetworkError(self.shown, "offline mode (HF_HUB_OFFLINE=1)", self.manual)
            info = self._call(lambda: self.api.repo_info(self.repo, repo_type=self.repo_type, revision=self.revision))
            if not info.sha:
                raise DownloadError(f"{self.page_url()}: the Hub did not report a commit for {self.revision!r}")
            self._commit = info.sha
        return self._commit

    def list(self, path: str = "", recursive: bool = False) -> tuple[list[RemoteFile], list[str]]:
        """(files, folder paths) under ``path`` at the pinned commit."""
        from huggingface_hub import hf_hub_url
        from huggingface_hub.hf_api import RepoFile

        commit = self.commit()
        files, folders = [], []
        listing = self._call(
            lambda: list(
                self.api.list_repo_tree(
                    self.repo, path_in_repo=path or None, recursive=recursive, repo_type=self.repo_type, revision=commit
                )
            )
        )
        for e in listing:
            if isinstance(e, RepoFile):
                files.append(
                    RemoteFile(
                        e.path,
                        int(e.size),
                        e.lfs.sha256 if e.lfs else None,
                        e.blob_id,
                        hf_hub_url(self.repo, e.path, repo_type=self.repo_type, revision=commit),
                    )
                )
            else:
                folders.append(e.path)
        return files, folders

    def file(self, path: str) -> RemoteFile:
        """The listing entry of one file (its size and hash come from the Hub's tree)."""
        files, _ = self.list(posixpath.dirname(path))
        for f in files:
            if f.path == path:
                return f
        raise DownloadError(f"{self.page_url(path)}: no such file in {self.repo} at {self.revision}")

    def auth_header(self) -> str | None:
        """``Bearer <token>`` from HF_TOKEN or the token stored under HF_HOME (None when anonymous)."""
        from huggingface_hub.utils import build_hf_headers

        return build_hf_headers().get("authorization")

    def headers(self) -> dict[str, str]:
        from huggingface_hub.utils import build_hf_headers

        return {k: v for k, v in build_hf_headers().items() if k.lower() == "user-agent"}
