"""CLI conventions shared by every subcommand.

- errors: a ``Siu3rError`` (``BadInputError`` and friends) becomes one line on stderr and its exit code
  (2 for bad input or usage); anything unexpected becomes one line and exit code 1 (``SIU3R_DEBUG=1``
  shows the traceback). The core names parameters in its own terms (``ParameterError.params``: ``fov_deg``,
  ``overwrite``); each is spelled as the command's option of that Python name (``--fov``), else with dashes;
- output: rich progress and tables on a TTY, plain lines otherwise; ``--json`` prints one JSON object on stdout;
  ``--quiet`` silences progress;
- never a prompt.
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from siu3r import Siu3rError

from .options import command_flags

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2

_stderr = Console(stderr=True, highlight=False, soft_wrap=True)
_stdout = Console(highlight=False, soft_wrap=True)


# set per invocation by handle_errors: the command was given --json, so a failure is also one JSON object on stdout
_json_failures = [False]


def fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    """Print one error line on stderr (and with ``--json`` one ``{"error", "exit_code"}`` object on stdout) and
    exit with ``code``."""
    _stderr.print(f"error: {message}", markup=False)
    if _json_failures[0]:
        sys.stdout.write(json.dumps({"error": message, "exit_code": code}) + "\n")
        sys.stdout.flush()
    raise typer.Exit(code)


def flag_for(flags: dict[str, str], param: str) -> str:
    """The flag that sets the core's parameter ``param``: the command's own option of that Python name (``flags``,
    from ``options.command_flags``: ``fov_deg`` -> ``--fov``), else the name with dashes (``--overwrite``)."""
    return flags.get(param) or "--" + param.replace("_", "-")


def error_message(exc: BaseException, flags: dict[str, str]) -> str:
    """A core error as a command reports it: parameters named by the command's flags (``flags``)."""
    if isinstance(exc, Siu3rError):
        return exc.spelled(lambda p: flag_for(flags, p))
    return str(exc)


def _non_finite(value: Any) -> bool:
    if isinstance(value, float):
        return not math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return any(_non_finite(v) for v in value)
    return False


def check_finite_options(kwargs: dict[str, Any], flags: dict[str, str]) -> None:
    """Refuse NaN / inf in any numeric option or argument (typer parses 'nan' and 'inf' as floats)."""
    for name, value in kwargs.items():
        if isinstance(value, dict):  # the options a command received as a group (options.given_fields_of)
            check_finite_options(value, flags)
        elif _non_finite(value):
            fail(f"{flag_for(flags, name.rstrip('_'))}: numbers must be finite, got {value!r}")


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so every ``finally`` / atomic-write cleanup runs before exiting."""


def _on_sigterm(signum, frame) -> None:
    raise Terminated()


def _exit_cleanly_on_sigterm() -> None:
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)


_READ_ONLY_COMMANDS = ("view", "info", "models")  # they write nothing, so an interruption removes nothing
_outputs_pending = [True]  # False once the running command has written all it writes (infer --view serving)


def outputs_complete() -> None:
    """Say that the running command's outputs are all in place: a later SIGTERM (say while ``infer --view``
    serves the result) removes nothing, and the message must not claim it did."""
    _outputs_pending[0] = False


def handle_errors(fn: Callable) -> Callable:
    """Decorator for command functions: non-finite numbers refused; exceptions mapped to one line + exit code."""

    writes = fn.__name__ not in _READ_ONLY_COMMANDS

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        _json_failures[0] = bool(kwargs.get("json_out"))
        _outputs_pending[0] = True
        _exit_cleanly_on_sigterm()
        try:
            check_finite_options(kwargs, command_flags(fn))
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort, SystemExit):
            raise
        except Siu3rError as exc:
            fail(error_message(exc, command_flags(fn)), exc.exit_code)
        except KeyboardInterrupt:
            fail("interrupted", 130)
        except Terminated:
            fail(
                "terminated (SIGTERM); partial outputs removed"
                if writes and _outputs_pending[0]
                else "terminated (SIGTERM)",
                143,
            )
        except MemoryError:
            fail("out of memory", EXIT_INTERNAL)
        except Exception as exc:  # noqa: BLE001 - the CLI promises one line, never a traceback
            if os.environ.get("SIU3R_DEBUG"):
                raise
            fail(f"internal error: {type(exc).__name__}: {exc} (set SIU3R_DEBUG=1 for a traceback)", EXIT_INTERNAL)

    return wrapper


def quiet_precision_warning(build: Callable[[], Any]) -> Any:
    """Build a ``Predictor`` with its Python ``PrecisionWarning`` muted: the CLI says it as one
    ``warning:`` line instead (``report_precision``)."""
    import warnings

    from siu3r import PrecisionWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PrecisionWarning)
        return build()


def report_precision(rep: "Reporter", choice: Any) -> None:
    """The precision notice (what runs and why), and the warning when an explicit fast mode will be slow."""
    if choice.warning:
        rep.warn(choice.warning)
    rep.info(choice.notice())


class Reporter:
    """Progress and result output for one command invocation.

    Notes and progress go to stderr; a command's data (its result, tables, lists) to stdout, so pipes and
    ``| grep`` see it; with ``--json`` stdout holds only the one JSON object. Rich on a TTY, plain otherwise.
    """

    def __init__(self, json_mode: bool = False, quiet: bool = False):
        self.json_mode = json_mode
        self.quiet = quiet
        self.is_tty = sys.stderr.isatty()
        self._timings: dict[str, float] = {}

    def info(self, message: str) -> None:
        if not self.quiet:
            _stderr.print(message, markup=False)

    def warn(self, message: str) -> None:
        _stderr.print(f"warning: {message}", markup=False)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time a named stage; shows a spinner on a TTY."""
        t0 = time.perf_counter()
        if self.is_tty and not self.quiet:
            with _stderr.status(name):
                yield
        else:
            if not self.quiet:
                _stderr.print(f"{name} ...", markup=False)
            yield
        self._timings[name] = self._timings.get(name, 0.0) + time.perf_counter() - t0

    @property
    def timings(self) -> dict[str, float]:
        return dict(self._timings)

    def progress(self, iterable, total: int | None = None, description: str = ""):
        """Iterate with a progress bar on a TTY; plain periodic lines otherwise."""
        if self.quiet:
            yield from iterable
            return
        if self.is_tty:
            from rich.progress import track

            yield from track(iterable, total=total, description=description, console=_stderr, transient=True)
            return
        total = total if total is not None else (len(iterable) if hasattr(iterable, "__len__") else None)
        for i, item in enumerate(iterable):
            if total and (i == 0 or (i + 1) % max(1, total // 10) == 0 or i + 1 == total):
                _stderr.print(f"{description} {i + 1}/{total}", markup=False)
            yield item

    def table(self, title: str, columns: list[str], rows: list[list[Any]]) -> None:
        if self.quiet or self.json_mode:
            return
        if sys.stdout.isatty():
            t = Table(title=escape(title))
            for c in columns:
                t.add_column(c)
            for r in rows:
                t.add_row(*[escape(str(v)) for v in r])
            _stdout.print(t)
        else:
            _stdout.print(title, markup=False)
            _stdout.print("\t".join(columns), markup=False)
            for r in rows:
                _stdout.print("\t".join(str(v) for v in r), markup=False)

    def result(self, data: dict, human: str | None = None) -> None:
        """The command's result: JSON on stdout with ``--json``, else a human line on stdout."""
        if self.json_mode:
            sys.stdout.write(json.dumps(data, indent=2, default=_json_default) + "\n")
            sys.stdout.flush()
        elif human is not None and not self.quiet:
            _stdout.print(human, markup=False)


def _json_default(obj: Any) -> Any:
    try:
        import numpy as np

        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:  # pragma: no cover
        pass
    if hasattr(obj, "__fspath__"):
        return os.fspath(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


# Reusable option declarations, so every command spells them the same way.
JsonOption = typer.Option(False, "--json", help="Print one machine-readable JSON object on stdout.")
QuietOption = typer.Option(False, "--quiet", "-q", help="No progress output.")
OverwriteOption = typer.Option(False, "--overwrite", help="Replace an existing output.")
DeviceOption = typer.Option("auto", "--device", help="auto | cpu | cuda | cuda:N")


def resolve_device(name: str) -> str:
    """'auto' -> 'cuda' when available else 'cpu'; validates explicit names."""
    import torch

    name = name.strip().lower()
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            fail(f"--device {name}: CUDA is not available on this machine")
        return name
    fail(f"--device must be auto, cpu or cuda[:N], got {name!r}")
    return "cpu"  # unreachable
