"""Lazy re-exports for the ``siu3r`` package and its submodules: a name's module is imported on first use, so
importing ``siu3r`` (or ``siu3r.train`` ...) costs nothing until a name is used (no torch on the CLI's help path)."""
from __future__ import annotations

from importlib import import_module
from typing import Callable

# public name -> (module, attribute); attribute None = the module itself
Exports = dict[str, tuple[str, "str | None"]]


def lazy_exports(module_name: str, exports: Exports, namespace: dict) -> tuple[Callable, Callable]:
    """``__getattr__`` and ``__dir__`` for the module ``module_name`` whose globals are ``namespace``."""

    def __getattr__(name: str):
        try:
            module, attr = exports[name]
        except KeyError:
            raise AttributeError(f"module {module_name!r} has no attribute {name!r}") from None
        value = import_module(module) if attr is None else getattr(import_module(module), attr)
        namespace[name] = value  # later lookups skip __getattr__
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace.get("__all__", ())) | set(exports))

    return __getattr__, __dir__
