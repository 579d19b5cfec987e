"""The ``siu3r`` command-line tool (typer). Subcommands live in their own modules; each only parses arguments,
reports progress and calls the library through its public package, ``siu3r``."""

from __future__ import annotations

import sys

import typer
from rich.markup import escape

from . import convert as convert_cmd
from . import download as download_cmd
from . import edit as edit_cmd
from . import eval as eval_cmd
from . import export as export_cmd
from . import infer as infer_cmd
from . import info as info_cmd
from . import prepare as prepare_cmd
from . import train as train_cmd
from . import view as view_cmd

app = typer.Typer(
    name="siu3r",
    help="Understood 3D Gaussian scenes from unposed photos (SIU3R). Exit codes: 0 ok, 1 internal error, "
    "2 bad input or usage.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _first_line(doc: str | None) -> str:
    return (doc or "").strip().split("\n")[0]


def _command(name: str, module, fn, **kw) -> None:
    # help is rendered as rich markup: escape it, or "pip install 'siu3r[viewer]'" loses its "[viewer]"
    doc = escape(module.__doc__ or "")
    app.command(name, help=doc, short_help=_first_line(doc), **kw)(fn)


_command("infer", infer_cmd, infer_cmd.infer, no_args_is_help=True)
_command("export", export_cmd, export_cmd.export)
_command("info", info_cmd, info_cmd.info)
_command("train", train_cmd, train_cmd.train)
_command("eval", eval_cmd, eval_cmd.eval_cmd)
_command("convert", convert_cmd, convert_cmd.convert)
_command("download", download_cmd, download_cmd.download, no_args_is_help=True)
app.command("models", help=download_cmd.models.__doc__)(download_cmd.models)
_command("view", view_cmd, view_cmd.view)
app.add_typer(
    prepare_cmd.app,
    name="prepare",
    short_help="Build datasets: raw ScanNet (+ScanRefer) or synthetic rooms, in the paper's processed layout.",
)
app.add_typer(
    edit_cmd.app, name="edit", short_help="3D editing of a scene bundle: remove, recolor, move, extract, duplicate."
)


def _version_callback(value: bool) -> None:
    if value:
        from siu3r import __version__

        typer.echo(f"siu3r {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    pass


def _usage_line(exc) -> str:
    """A usage error as the one stderr line the CLI promises (click's own report is a multi-line box)."""
    ctx = getattr(exc, "ctx", None)
    where = ctx.command_path if ctx is not None else "siu3r"
    msg = " ".join(exc.format_message().split())
    return f"error: {where}: {msg} (see '{where} --help')"


def main(argv: list[str] | None = None) -> None:
    """Run the CLI. Usage errors exit 2 with one line; everything else is mapped in common.handle_errors."""
    try:
        from typer._click.exceptions import ClickException, NoArgsIsHelpError
    except ImportError:  # typer releases that still use click itself
        from click.exceptions import ClickException, NoArgsIsHelpError
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        code = app(args=args, prog_name="siu3r", standalone_mode=False)
    except NoArgsIsHelpError:
        try:  # a command given without arguments shows its help, as before (exit 2: nothing was done)
            app(args=[*args, "--help"], prog_name="siu3r")
        except SystemExit:
            pass
        code = 2
    except typer.Abort:
        code = 130
    except ClickException as exc:
        line = _usage_line(exc)
        print(line, file=sys.stderr)
        code = exc.exit_code
        if "--json" in args:  # a script asked for JSON: it gets the failure as one object too
            import json

            print(json.dumps({"error": line.removeprefix("error: "), "exit_code": code}))
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
