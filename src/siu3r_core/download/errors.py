"""What a download can fail with; each maps to CLI exit code 2 with one line."""

from __future__ import annotations

import re
from typing import Callable

from ..errors import Siu3rError, fill_params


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
        return (
            f"cannot download {self.url}: {self.why}; fetch it by hand and pass "
            f"{fill_params(self.manual, self.params, spell)}"
        )

    def __reduce__(self):
        return (type(self), (self.url, self.why, self.manual))


class DiskFullError(DownloadError):
    """Not enough free space for a download or its conversion; what was fetched is kept."""


class DownloadBusyError(DownloadError):
    """Another process is downloading the same name into the same cache."""
