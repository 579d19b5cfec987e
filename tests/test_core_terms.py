"""The core speaks in its own terms: its messages name Python parameters, never CLI flags; the CLI maps them.

Also: the CLI reaches the library only through the public ``siu3r`` package.
"""

from __future__ import annotations

import ast
import importlib
import json
import re
from pathlib import Path

import pytest

from conftest import run_cli

REPO = Path(__file__).resolve().parents[1]
CORE = REPO / "src" / "siu3r_core"
CLI = REPO / "src" / "siu3r_cli"
ROOM = REPO / "examples" / "room3"
FLAG = re.compile(r"(?<![\w-])--[a-z]")

# (file under src/siu3r_core, text in the literal) -> why a flag may appear there
ALLOWED_FLAG_TEXT = {
    ("viewer.py", " --id "): "the viewer shows the `siu3r edit ... --id N` command for the user to copy",
    ("text/minilm.py", "pip install --no-deps"): "a pip command line, not a siu3r flag",
    ("intrinsics.py", "intrinsics from --fx/--fy"): "provenance note stored in scene.json (bundle content)",
    ("intrinsics.py", "intrinsics from --fov "): "provenance note stored in scene.json (bundle content)",
    ("intrinsics.py", "(no --fx/--fov/EXIF given)"): "provenance note stored in scene.json (bundle content)",
    ("predictor.py", "--crop pad keeps all of it"): "a warning printed by the CLI and stored in the bundle's notes",
    ("download/resolve.py", " --force`"): "the `siu3r download NAME --force` command for the user to copy (the "
    "error comes from any command that takes a name)",
}


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                ids.add(id(first.value))
    return ids


def _core_literals():
    """(relative path, line, text) of every string literal in siu3r_core except docstrings (f-string parts too)."""
    for path in sorted(CORE.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
                yield path.relative_to(CORE).as_posix(), node.lineno, node.value


def test_no_cli_flag_in_core_messages():
    found = [(rel, line, text) for rel, line, text in _core_literals() if FLAG.search(text)]
    unexplained = [
        f"{rel}:{line}: {text!r}"
        for rel, line, text in found
        if not any(rel == f and snippet in text for f, snippet in ALLOWED_FLAG_TEXT)
    ]
    assert not unexplained, "core messages must name parameters (ParameterError), not CLI flags:\n" + "\n".join(
        unexplained
    )


def test_flag_allow_list_is_not_stale():
    literals = list(_core_literals())
    stale = [k for k in ALLOWED_FLAG_TEXT if not any(rel == k[0] and k[1] in text for rel, _, text in literals)]
    assert not stale, f"allow-list entries that no longer match anything (remove them): {stale}"


def _core_parameter_names() -> set[str]:
    """Every parameter name a literal ``ParameterError(...)`` / ``NetworkError manual`` template in the core uses."""
    names = set()
    for path in sorted(CORE.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "ParameterError" and node.args:
                first = node.args[0]
                items = first.elts if isinstance(first, (ast.List, ast.Tuple)) else [first]
                names |= {i.value for i in items if isinstance(i, ast.Constant) and isinstance(i.value, str)}
            if (
                isinstance(node, ast.Call)
                and getattr(node.func, "id", None) == "check_choice"
                and node.args
                and isinstance(node.args[0], ast.Constant)
            ):
                names.add(node.args[0].value)  # a choice checked by name
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "_per_view" and len(node.args) == 3:
                names.add(node.args[2].value)  # intrinsics: the ParameterError names the list it checks
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                names |= set(re.findall(r"^\{(\w+)\} (?:PATH|DIR)$", node.value))  # download routes
    return names


def _cli_options() -> dict[str, set[str]]:
    """{Python parameter name: its flags} over every command of the CLI (the names the core's errors use)."""
    import typer.main

    from siu3r_cli.main import app

    options: dict[str, set[str]] = {}

    def walk(cmd):
        for sub in getattr(cmd, "commands", {}).values():
            walk(sub)
        for p in getattr(cmd, "params", []):
            options.setdefault(p.name, set()).update(p.opts)

    walk(typer.main.get_command(app))
    return options


def test_every_core_parameter_is_the_python_name_of_a_cli_option():
    """The CLI spells a core parameter as the option of the same Python name (one declaration: the option's
    field or parameter), so each parameter the core names in an error must be one."""
    names = _core_parameter_names()
    assert {"fx", "fov_deg", "file", "overwrite", "around", "color_by", "scenes", "init"} <= names
    missing = names - set(_cli_options())
    assert missing == set(), f"no CLI option has these Python names (rename the option's parameter): {missing}"


def test_flags_come_from_the_commands_own_options():
    from siu3r_cli.common import flag_for
    from siu3r_cli.infer import infer
    from siu3r_cli.options import command_flags

    flags = command_flags(infer)
    assert (flags["fov_deg"], flags["file"], flags["n_frames"], flags["crop"]) == (
        "--fov",
        "--intrinsics",
        "--frames",
        "--crop",
    )
    assert flag_for(flags, "overwrite") == "--overwrite" and flag_for(flags, "not_an_option") == "--not-an-option"
    assert _cli_options()["class_name"] == {"--class"} and _cli_options()["source"] == {"--from"}


# ------------------------------------------------------------------------------------------ the CLI spells flags
@pytest.fixture
def moved_bundle_args(demo_bundle):
    first = json.loads((demo_bundle / "scene.json").read_text())["instances"][-1]
    return ["edit", "move", str(demo_bundle), "--id", str(first["id"])]


@pytest.mark.parametrize("case", ["fov_and_fx", "existing_out", "around", "color_by"])
def test_cli_prints_the_flag_for_a_core_parameter_error(case, demo_bundle, moved_bundle_args, tmp_path):
    images = [str(ROOM / "view1.jpg"), str(ROOM / "view2.jpg")]
    existing = tmp_path / "taken"
    existing.mkdir()
    args, expected = {
        "fov_and_fx": (
            ["infer", *images, "--fov", "50", "--fx", "100", "-o", str(tmp_path / "o")],
            "error: --fov conflicts with --fx: both set the focal length",
        ),
        "existing_out": (
            ["infer", *images, "-o", str(existing)],
            f"error: {existing}: already exists (pass --overwrite to replace it)",
        ),
        "around": (
            [*moved_bundle_args, "--around", "sideways", "-o", str(tmp_path / "o")],
            "error: --around must be centroid or origin (got 'sideways')",
        ),
        "color_by": (
            ["export", str(demo_bundle), "--format", "points", "--color-by", "hue", "-o", str(tmp_path / "p.ply")],
            "error: --color-by must be rgb, semantic or instance (got 'hue')",
        ),
    }[case]
    r = run_cli(*args, "--quiet")
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [expected]
    assert not (tmp_path / "o").exists() and not (tmp_path / "p.ply").exists() and list(existing.iterdir()) == []


def test_batch_failures_spell_flags_too(tmp_path, tiny_checkpoint):
    lst = tmp_path / "list.txt"
    taken = tmp_path / "taken"
    taken.mkdir()
    lst.write_text(f"{ROOM / 'view1.jpg'} {ROOM / 'view2.jpg'} --out taken\n")
    r = run_cli("infer", "--batch", str(lst), "-c", str(tiny_checkpoint), "--json", "--quiet")
    assert r.returncode == 2, r.stderr
    assert json.loads(r.stdout)["failed"][0]["error"] == f"{taken}: already exists (pass --overwrite to replace it)"


# ------------------------------------------------------------------------------------ Python names the parameter
def test_python_api_errors_name_the_parameter(demo_bundle, tmp_path):
    import siu3r
    from siu3r.io import check_output_free

    with pytest.raises(siu3r.ParameterError) as e:
        siu3r.IntrinsicsSpec(fx=[100.0], fov_deg=50.0)
    assert e.value.params == ("fov_deg", "fx") and e.value.param == "fov_deg"
    assert str(e.value) == "fov_deg conflicts with fx: both set the focal length"
    assert e.value.exit_code == 2 and isinstance(e.value, siu3r.BadInputError)

    scene = siu3r.read_bundle(demo_bundle)
    sel = siu3r.select(scene, demo_bundle, ids=[scene.instances[-1].id])
    with pytest.raises(siu3r.ParameterError) as e:
        siu3r.move(scene, sel, around="sideways")
    assert e.value.param == "around" and str(e.value) == "around must be centroid or origin (got 'sideways')"

    with pytest.raises(siu3r.ParameterError) as e:
        check_output_free(demo_bundle, overwrite=False)
    assert e.value.param == "overwrite" and "--" not in str(e.value)
    assert str(e.value) == f"{demo_bundle}: already exists (pass overwrite to replace it)"


def test_parameter_errors_survive_pickling():
    """Worker processes (prepare --workers, eval shards) send errors back to the parent whole."""
    import pickle

    from siu3r import ParameterError
    from siu3r.download import NetworkError

    err = pickle.loads(pickle.dumps(ParameterError(["ids", "text"], "{ids} or {text}, not both", "b")))
    assert (err.params, err.path, str(err)) == (("ids", "text"), "b", "b: ids or text, not both")
    assert err.spelled(lambda p: f"--{p}") == "b: --ids or --text, not both"
    net = pickle.loads(pickle.dumps(NetworkError("https://x", "offline", "{init} PATH")))
    assert str(net).endswith("pass init PATH") and net.spelled(lambda p: "--" + p).endswith("pass --init PATH")


# -------------------------------------------------------------------------------- the CLI's one door: siu3r
def _cli_imports():
    """(module file, line, imported module, names) of every import in siu3r_cli, function bodies included."""
    for path in sorted(CLI.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                for a in node.names:
                    yield path.name, node.lineno, a.name, ()
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                yield path.name, node.lineno, node.module, tuple(a.name for a in node.names)


def test_cli_imports_only_the_public_siu3r_package():
    imports = list(_cli_imports())
    assert any(m.startswith("siu3r.") for _, _, m, _ in imports)  # the walk sees the lazy imports in functions
    core = [f"{f}:{line}: {m}" for f, line, m, _ in imports if m == "siu3r_core" or m.startswith("siu3r_core.")]
    assert not core, "the CLI must import the library through `siu3r`, not siu3r_core:\n" + "\n".join(core)


def test_every_name_the_cli_imports_from_siu3r_exists():
    """The lazy re-exports resolve (a name renamed in the core fails here, not at a user's first run)."""
    for f, line, module, names in _cli_imports():
        if module == "siu3r" or module.startswith("siu3r."):
            mod = importlib.import_module(module)
            for name in names:
                assert getattr(mod, name, None) is not None, f"{f}:{line}: {module} has no {name}"


def test_every_public_export_resolves():
    import siu3r

    for sub in siu3r.SUBMODULES:
        mod = importlib.import_module(f"siu3r.{sub}")
        assert getattr(siu3r, sub) is mod
        for name in mod.__all__:
            assert getattr(mod, name) is not None, f"siu3r.{sub}.{name}"
    for name in siu3r.__all__:
        assert getattr(siu3r, name) is not None, name
