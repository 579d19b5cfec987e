"""Lazy re-exports for the ``siu3r`` package and its submodules: a name's module is imported on first use, so
importing ``siu3r`` (or ``siu3r.train`` ...) costs nothing until a name is used (no torch on the CLI's help path).

Each public module holds one table, ``EXPORTS = {core module: (names...)}``, and ends in one
``lazy_module(__name__, EXPORTS, globals())`` call. Tools read the same tables through the checked-in ``.pyi``
stubs beside each module, written by ``scripts/gen_facade_stubs.py`` (``tests/test_facade.py`` fails when a
stub is out of date, and basedpyright resolves every stub import against the core in CI).
"""

from __future__ import annotations

from importlib import import_module
from typing import Callable

# core module -> the names it gives, under the same names
Exports = dict[str, tuple[str, ...]]


def exported_names(exports: Exports) -> dict[str, str]:
    """public name -> the core module it comes from (a name listed twice is a mistake in the table)."""
    where: dict[str, str] = {}
    for module, names in exports.items():
        for name in names:
            if name in where:
                raise ValueError(f"{name!r} is exported from both {where[name]} and {module}")
            where[name] = module
    return where


def lazy_module(
    module_name: str,
    exports: Exports,
    namespace: dict,
    submodules: tuple[str, ...] = (),
    computed: dict[str, Callable[[], object]] | None = None,
) -> None:
    """Give the module ``module_name`` (whose globals are ``namespace``) ``__all__``, ``__getattr__`` and
    ``__dir__``: the names of ``exports``, its public ``submodules`` (``siu3r.train`` without ``import siu3r.train``
    first) and ``computed`` values (made on first use, like ``__version__``)."""
    where = exported_names(exports)
    computed = computed or {}

    def __getattr__(name: str):
        if name in computed:
            value = computed[name]()
        elif name in submodules:
            return import_module(f"{module_name}.{name}")
        elif name in where:
            value = getattr(import_module(where[name]), name)
        else:
            raise AttributeError(f"module {module_name!r} has no attribute {name!r}")
        namespace[name] = value  # later lookups skip __getattr__
        return value

    def __dir__() -> list[str]:
        return sorted({*namespace["__all__"], *submodules})

    namespace.update(__all__=[*computed, *where], __getattr__=__getattr__, __dir__=__dir__)
