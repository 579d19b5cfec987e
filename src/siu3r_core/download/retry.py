"""When and how long a download waits before trying again: connection errors, stalls, HTTP 5xx and 429.

Delays double from ``SIU3R_DOWNLOAD_BACKOFF_S`` (default 1 s, at most 60 s, with jitter so parallel workers do not
retry in lockstep); a server's ``Retry-After`` is honoured (up to ``RETRY_AFTER_MAX_S``, beyond that the download
gives up and says so). ``SIU3R_DOWNLOAD_RETRIES`` attempts per file (default 6); an attempt that made progress
resets the count, so a flaky connection on a long transfer never runs out of attempts while bytes keep coming.
``SIU3R_DOWNLOAD_TIMEOUT_S`` (default 30 s) is how long a silent connection is waited for (a stall).
"""

from __future__ import annotations

import email.utils
import os
import random
import time
from dataclasses import dataclass

RETRY_STATUS = frozenset({429, 500, 502, 503, 504})
RETRY_AFTER_MAX_S = 600.0


class Transient(Exception):
    """A failure worth another attempt (the caller keeps what was received and resumes)."""

    def __init__(self, why: str, retry_after: float | None = None):
        super().__init__(why)
        self.why, self.retry_after = why, retry_after


def _env_float(name: str, default: float) -> float:
    try:
        value = float(os.environ.get(name, "") or default)
    except ValueError:
        return default
    return value if value >= 0 else default


def parse_retry_after(value: str | None, now: float | None = None) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta-seconds or an HTTP date); None when absent/unreadable."""
    if not value:
        return None
    value = value.strip()
    if value.isdigit():
        return float(value)
    try:
        when = email.utils.parsedate_to_datetime(value).timestamp()
    except (TypeError, ValueError, IndexError, OverflowError):
        return None
    return max(0.0, when - (time.time() if now is None else now))


@dataclass(frozen=True)
class RetryPolicy:
    attempts: int = 6
    base_s: float = 1.0
    max_s: float = 60.0
    timeout_s: float = 30.0

    @classmethod
    def from_env(cls) -> "RetryPolicy":
        return cls(
            attempts=max(1, int(_env_float("SIU3R_DOWNLOAD_RETRIES", 6))),
            base_s=_env_float("SIU3R_DOWNLOAD_BACKOFF_S", 1.0),
            timeout_s=_env_float("SIU3R_DOWNLOAD_TIMEOUT_S", 30.0) or 30.0,
        )

    def delay(self, attempt: int, retry_after: float | None) -> float:
        """Seconds before attempt ``attempt + 1`` (``attempt`` counts from 0)."""
        backoff = min(self.max_s, self.base_s * (2**attempt)) * (0.5 + 0.5 * random.random())
        return max(backoff, retry_after) if retry_after is not None else backoff


def run_with_retries(attempt_fn, policy: RetryPolicy, *, what: str, note=None, give_up=None):
    """Call ``attempt_fn(progress_flag)`` until it returns; it raises :class:`Transient` for a retryable failure.

    ``attempt_fn`` receives a one-element list it sets to True when it made progress (the count then restarts).
    ``give_up(why)`` builds the exception raised when attempts run out or ``Retry-After`` is too long.
    """
    tries = 0
    while True:
        progressed = [False]
        try:
            return attempt_fn(progressed)
        except Transient as exc:
            tries = 0 if progressed[0] else tries
            tries += 1
            if exc.retry_after is not None and exc.retry_after > RETRY_AFTER_MAX_S:
                raise give_up(f"{exc.why}; the server asks to retry after {exc.retry_after:.0f} s") from None
            if tries >= policy.attempts:
                raise give_up(f"{exc.why} (gave up after {tries} attempts)") from None
            wait = policy.delay(tries - 1, exc.retry_after)
            if note is not None:
                note(f"{what}: {exc.why}; retry {tries}/{policy.attempts - 1} in {wait:.1f} s")
            time.sleep(wait)
