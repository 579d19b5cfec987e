"""User-facing error types. The core raises them; the CLI turns them into one line and an exit code.

The core speaks in its own terms: an error about a parameter names the parameter as the Python API spells it
(``fov_deg``, ``overwrite``), never a command-line flag. ``ParameterError`` carries the names, so a front end can
show its own spelling (the CLI maps each to its flag, ``--fov``, ``--overwrite``) through ``spelled``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence


class Siu3rError(Exception):
    """Base class of every error siu3r reports to a user (never a traceback)."""

    exit_code = 1
    params: tuple[str, ...] = ()  # names of the parameters the message is about (see ParameterError)

    def spelled(self, spell: Callable[[str], str]) -> str:
        """The message with each parameter named by ``spell(name)``; errors without parameters: ``str(self)``."""
        return str(self)


def fill_params(template: str, params: Sequence[str], spell: Callable[[str], str]) -> str:
    """``template`` with each ``{name}`` of ``params`` replaced by ``spell(name)`` (other braces left alone)."""
    for p in params:
        template = template.replace("{" + p + "}", spell(p))
    return template


class BadInputError(Siu3rError):
    """Bad user input: a missing or malformed file, a wrong option value. CLI exit code 2.

    ``BadInputError(path, reason)`` renders as ``"<path>: <reason>"``; ``path`` may be None.
    """

    exit_code = 2

    def __init__(self, path: str | Path | None, reason: str):
        self.path = None if path is None else str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}" if self.path else reason)

    def __reduce__(self):  # picklable across worker processes (the constructor takes two arguments)
        return (type(self), (self.path, self.reason))


class ParameterError(BadInputError):
    """A bad value (or combination) of named parameters, e.g. ``ParameterError("fov_deg", "{fov_deg} must be
    between 1 and 179 degrees, got 200")``.

    ``params`` are the parameters' Python names; ``template`` writes each as ``{name}``. ``str()`` (and ``reason``)
    show the Python names (``fov_deg must be ...``); ``spelled(spell)`` shows ``spell(name)`` instead, which is
    how the CLI prints ``--fov must be ...``. ``param`` is the first (the main) one. ``path``, when given, prefixes
    the message as in ``BadInputError``.
    """

    def __init__(self, params: str | Sequence[str], template: str, path: str | Path | None = None):
        self.params = (params,) if isinstance(params, str) else tuple(params)
        self.template = template
        super().__init__(path, fill_params(template, self.params, lambda p: p))

    @property
    def param(self) -> str:
        return self.params[0]

    def spelled(self, spell: Callable[[str], str]) -> str:
        reason = fill_params(self.template, self.params, spell)
        return f"{self.path}: {reason}" if self.path else reason

    def __reduce__(self):
        return (type(self), (self.params, self.template, self.path))


class CheckpointError(BadInputError):
    """A checkpoint that cannot be used (unknown format, wrong architecture, missing keys)."""
