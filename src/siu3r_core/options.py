"""Options declared once: a dataclass field is an option's name (the core's parameter name), its type (a
``Literal`` lists the choices), its default and its help. The core checks an instance (``check_choices``); each
front end builds its own controls from the fields (the CLI: one typer option per field, ``siu3r_cli/options.py``).

Field metadata, written by :func:`option`:

- ``help``: what the option does; another option is written ``{name}`` (each front end spells it its own way);
- ``flag``: the command-line word when it is not the field name with dashes (``fov_deg`` -> ``fov``);
- ``short``: a one-letter alias; ``negate``: the command-line switch sets the field to False (``labels`` is set by
  ``no-labels``); ``cli=False``: an option of the Python API only.

This module imports nothing heavy: the CLI reads it to build ``--help``.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Literal, get_args, get_origin

from .errors import ParameterError

__all__ = [
    "option",
    "choices",
    "choices_text",
    "check_choice",
    "check_choices",
    "option_fields",
    "options_from",
    "Literal",
    "get_args",
    "or_list",
]


def option(
    default: Any = dataclasses.MISSING,
    help: str = "",
    *,
    flag: str | None = None,
    short: str | None = None,
    negate: str | None = None,
    cli: bool = True,
) -> Any:
    """A dataclass field that is a user-facing option (see the module docstring for the metadata)."""
    metadata = {"help": help, "flag": flag, "short": short, "negate": negate, "cli": cli}
    if isinstance(default, (list, dict, set)):
        value = default
        return dataclasses.field(default_factory=lambda: type(value)(value), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _hints(cls: type) -> dict[str, Any]:
    import sys

    return typing.get_type_hints(cls, vars(sys.modules[cls.__module__]))


def _literal(hint: Any) -> tuple | None:
    """The choices of ``Literal[...]`` or ``Literal[...] | None``; None for any other type."""
    if get_origin(hint) is Literal:
        return get_args(hint)
    for arg in get_args(hint):
        if get_origin(arg) is Literal:
            return get_args(arg)
    return None


def option_fields(cls: type) -> list[tuple[dataclasses.Field, Any]]:
    """(field, resolved type) of each option of the dataclass ``cls``, in declaration order."""
    hints = _hints(cls)
    return [(f, hints[f.name]) for f in dataclasses.fields(cls)]


def choices(cls: type, name: str) -> tuple:
    """The allowed values of the ``Literal`` field ``name`` of ``cls``."""
    allowed = _literal(_hints(cls)[name])
    if allowed is None:
        raise TypeError(f"{cls.__name__}.{name} is not a Literal field")
    return allowed


def choices_text(hint: Any) -> str:
    """``"rgb | semantic | instance"`` for a ``Literal`` type, "" for any other."""
    allowed = _literal(hint)
    return " | ".join(str(v) for v in allowed) if allowed else ""


def or_list(values: tuple) -> str:
    words = [str(v) for v in values]
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]


def check_choice(name: str, value: Any, allowed: tuple) -> None:
    """Raise ``ParameterError`` naming the parameter ``name`` when ``value`` is not one of ``allowed``."""
    if value not in allowed:
        raise ParameterError(name, f"{{{name}}} must be {or_list(allowed)} (got {value!r})")


def check_choices(obj: Any) -> None:
    """Raise ``ParameterError`` naming the first ``Literal`` field of the dataclass ``obj`` whose value is not one
    of its choices (None passes where the type allows it)."""
    for f, hint in option_fields(type(obj)):
        allowed = _literal(hint)
        value = getattr(obj, f.name)
        if allowed is not None and not (value is None and type(None) in get_args(hint)):
            check_choice(f.name, value, allowed)


def options_from(cls: type, given: dict[str, Any], where: str, where_param: str | None = None) -> Any:
    """``cls(**given)``, but a name ``cls`` has no field for is a ``ParameterError`` naming it and ``where``
    (e.g. "the colmap format"; ``where_param`` is the parameter that chose it, named in the message too)."""
    names = [f.name for f in dataclasses.fields(cls)]
    foreign = [k for k in given if k not in names]
    if foreign:
        takes = ", ".join("{" + n + "}" for n in names) or "no options"
        params = [foreign[0], *([where_param] if where_param else []), *names]
        prefix = "{" + where_param + "} " if where_param else ""
        raise ParameterError(params, f"{{{foreign[0]}}} does not apply to {prefix}{where} (it takes {takes})")
    return cls(**given)
