"""Typer options from the core's option dataclasses (``siu3r.options``): each option is declared once, as a field
(name, type, default, help), and becomes one flag here.

A command parameter whose default is ``fields_of(Cls)`` is replaced by one option per field of ``Cls`` and the
command receives a ``Cls`` instance; ``given_fields_of(ClsA, ClsB, ...)`` gives the union of their fields as options
and the command receives a dict of only those the user gave (so the core can refuse one that does not apply).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import types
import typing
from pathlib import Path
from typing import Any, List, Literal, Optional, get_args, get_origin

import typer

from siu3r.options import choices_text, option_fields


@dataclasses.dataclass(frozen=True)
class _Fields:
    classes: tuple[type, ...]
    given_only: bool


def fields_of(cls: type) -> Any:
    """Default of a command parameter that receives a ``cls`` built from one option per field."""
    return _Fields((cls,), False)


def given_fields_of(*classes: type) -> Any:
    """Default of a command parameter that receives {field: value} of the options the user gave."""
    return _Fields(classes, True)


def flag_name(f: dataclasses.Field) -> str:
    """The long flag of an option field: ``--fov`` for ``fov_deg`` (its metadata), ``--color-by`` for ``color_by``."""
    word = f.metadata.get("negate") or f.metadata.get("flag") or f.name.replace("_", "-")
    return "--" + word


def _cli_type(hint: Any) -> Any:
    """The type typer parses for a field's type: Literal -> str (the core checks the choice), sequences -> List."""
    origin, args = get_origin(hint), get_args(hint)
    if origin is Literal:
        return type(args[0])
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return Optional[_cli_type(inner[0])] if len(inner) == 1 else _cli_type(inner[0])
    if origin is tuple and args and args[-1] is not Ellipsis:
        return tuple[tuple(_cli_type(a) for a in args)]
    if origin in (list, tuple) or (origin is not None and getattr(origin, "__name__", "") == "Sequence"):
        return List[_cli_type(args[0])]
    if hint is Path or (origin is None and isinstance(hint, type)):
        return hint
    if get_args(hint) and Path in get_args(hint):
        return Path
    return hint


def _help(cls_list: tuple[type, ...], f: dataclasses.Field, hint: Any, where: str) -> str:
    text = spell_help(f.metadata.get("help", ""), cls_list)
    allowed = choices_text(hint)
    if allowed and allowed not in text:
        text = f"{text} {allowed}." if text else f"{allowed}."
    return f"{where}: {text}" if where else text


def spell_help(text: str, classes: tuple[type, ...]) -> str:
    """A help text's ``{name}`` references as the flags that set them."""
    for cls in classes:
        for f, _ in option_fields(cls):
            text = text.replace("{" + f.name + "}", flag_name(f))
    return text


def _shows_default(default: Any) -> bool:
    """Help shows a default unless it is "not given" (None, off, empty, required); 0 is shown (0 == False)."""
    return not (default is None or default is False or default is ... or (isinstance(default, list) and not default))


def _parameters(spec: _Fields, where_of) -> list[inspect.Parameter]:
    seen: dict[str, inspect.Parameter] = {}
    for cls in spec.classes:
        for f, hint in option_fields(cls):
            if not f.metadata.get("cli", True) or f.name in seen:
                continue
            default = (
                f.default
                if f.default is not dataclasses.MISSING
                else (f.default_factory() if f.default_factory is not dataclasses.MISSING else ...)
            )
            flags = [flag_name(f)] + ([f.metadata["short"]] if f.metadata.get("short") else [])
            if f.metadata.get("negate"):
                annotation, default = bool, False
            else:
                annotation = _cli_type(hint)
            opt = typer.Option(
                default,
                *flags,
                help=_help(spec.classes, f, hint, where_of(f.name)),
                show_default=_shows_default(default),
            )
            seen[f.name] = inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=opt, annotation=annotation)
    return list(seen.values())


def expand_options(fn=None, *, where=None):
    """Decorator: expand the ``fields_of`` / ``given_fields_of`` parameters of a command into their options.
    ``where(name)``: an optional prefix of an option's help (e.g. the export formats that take it)."""
    if fn is None:
        return functools.partial(expand_options, where=where)
    where_of = where or (lambda name: "")
    sig = inspect.signature(fn)
    hints = typing.get_type_hints(fn)
    params, groups = [], {}
    for p in sig.parameters.values():
        if isinstance(p.default, _Fields):
            expanded = _parameters(p.default, where_of)
            groups[p.name] = (p.default, [q.name for q in expanded])
            params.extend(expanded)
        else:
            params.append(p.replace(annotation=hints.get(p.name, p.annotation)))
    ctx_name = "_siu3r_ctx"
    params.append(inspect.Parameter(ctx_name, inspect.Parameter.KEYWORD_ONLY, annotation=typer.Context))
    # typer wants keyword parameters only where a default exists: keep them keyword-only, as declared
    params = [q.replace(kind=inspect.Parameter.KEYWORD_ONLY) for q in params]

    @functools.wraps(fn)
    def command(**kwargs):
        ctx = kwargs.pop(ctx_name)
        for name, (spec, names) in groups.items():
            values = {n: kwargs.pop(n) for n in names}
            # negated switches: --no-labels given = labels False (once per option, though several classes
            # declare it)
            negated = {f.name for cls in spec.classes for f, _ in option_fields(cls) if f.metadata.get("negate")}
            for n in negated & values.keys():
                values[n] = not values[n]
            if spec.given_only:
                kwargs[name] = {n: v for n, v in values.items() if _given(ctx, n)}
            else:
                kwargs[name] = spec.classes[0](**values)
        return fn(**kwargs)

    command.__signature__ = sig.replace(parameters=params)
    command.__annotations__ = {q.name: q.annotation for q in params}
    return command


def _given(ctx, name: str) -> bool:
    source = ctx.get_parameter_source(name)
    return source is not None and source.name not in ("DEFAULT", "DEFAULT_MAP")


def command_flags(fn) -> dict[str, str]:
    """{python parameter: its long flag} of a typer command function (the flag its option declares first)."""
    flags = {}
    for p in inspect.signature(fn).parameters.values():
        decls = getattr(p.default, "param_decls", None) or ()
        long = [d for d in decls if d.startswith("--")]
        if long:
            flags[p.name] = long[0].split("/")[0]
    return flags
