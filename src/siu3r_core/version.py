"""The installed siu3r's version, read once where it is asked for (``siu3r.__version__``, ``siu3r --version``,
``scene.json``'s provenance): importlib.metadata costs ~35 ms, so nothing reads it at import time."""

from __future__ import annotations


def package_version() -> str:
    """The version of the installed ``siu3r`` distribution; in a source tree on sys.path that is not installed,
    the one pyproject.toml declares; "unknown" when neither says."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("siu3r")
    except PackageNotFoundError:
        import re
        from pathlib import Path

        pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
        if pyproject.is_file():
            m = re.search(r'^version\s*=\s*"([^"]+)"', pyproject.read_text(), re.MULTILINE)
            if m:
                return m.group(1)
        return "unknown"
