"""The facade as tools see it: the checked-in stubs equal what the export tables generate, a type checker resolves
every public name against the core (the same basedpyright check as scripts/test.sh), and it does report a name
that does not exist."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BASEDPYRIGHT = Path(sys.executable).with_name("basedpyright")
needs_basedpyright = pytest.mark.skipif(
    not BASEDPYRIGHT.is_file(), reason="basedpyright is not installed (bash scripts/setup.sh test)"
)


def _generator():
    spec = importlib.util.spec_from_file_location("gen_facade_stubs", REPO / "scripts" / "gen_facade_stubs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _basedpyright(*files: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(BASEDPYRIGHT), "--pythonpath", sys.executable, *files],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )


def test_checked_in_stubs_are_what_the_tables_generate():
    gen = _generator()
    stale = gen.stale_files(gen.expected_files())
    assert not stale, f"out of date (run python scripts/gen_facade_stubs.py): {[str(p) for p in stale]}"


def test_a_name_added_to_a_table_makes_its_stub_stale(monkeypatch):
    import siu3r.viewer

    gen = _generator()
    monkeypatch.setitem(
        siu3r.viewer.EXPORTS, "siu3r_core.viewer", (*siu3r.viewer.EXPORTS["siu3r_core.viewer"], "SOMETHING_NEW")
    )
    monkeypatch.setattr(siu3r.viewer, "__all__", [*siu3r.viewer.__all__, "SOMETHING_NEW"])
    files = gen.expected_files()
    assert "from siu3r_core.viewer import SOMETHING_NEW as SOMETHING_NEW" in files[gen.PACKAGE / "viewer.pyi"]
    assert "siu3r.viewer.SOMETHING_NEW," in files[gen.NAMES_FILE]
    assert set(gen.stale_files(files)) == {gen.PACKAGE / "viewer.pyi", gen.NAMES_FILE}


def test_every_table_name_is_in_the_stubs_and_the_names_file():
    import siu3r

    text = (REPO / "src" / "siu3r" / "__init__.pyi").read_text()
    names = (REPO / "tests" / "typing" / "facade_names.py").read_text()
    for module, exported in siu3r.EXPORTS.items():
        for name in exported:
            assert f"from {module} import {name} as {name}\n" in text
            assert f"    siu3r.{name},\n" in names
    for sub in siu3r.SUBMODULES:
        mod = importlib.import_module(f"siu3r.{sub}")
        for name in mod.__all__:
            assert f"    siu3r.{sub}.{name},\n" in names


@pytest.mark.slow
@needs_basedpyright
def test_basedpyright_resolves_every_public_name():
    proc = _basedpyright()  # pyrightconfig.json: src/siu3r and tests/typing, basic mode
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 errors" in proc.stdout


@pytest.mark.slow
@needs_basedpyright
def test_basedpyright_reports_a_missing_name(tmp_path):
    bad = tmp_path / "uses_missing_names.py"
    bad.write_text(
        "import siu3r\nimport siu3r.infer_job\nfrom siu3r.io import read_bundles\n"
        "from siu3r_core.predictor import Predictors as Predictors\n"
        "x = siu3r.Predictr\ny = siu3r.infer_job.run_scenes\nz = siu3r.Predictor\n"
    )
    proc = _basedpyright(str(bad))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    errors = [ln for ln in proc.stdout.splitlines() if " - error: " in ln]
    for missing in ("read_bundles", "Predictors", "Predictr", "run_scenes"):
        assert any(f'"{missing}"' in ln for ln in errors), (missing, proc.stdout)
    assert len(errors) == 4, proc.stdout  # and siu3r.Predictor itself resolves


def test_public_modules_are_the_cores_objects_and_old_names_still_work():
    import siu3r
    import siu3r.edit
    import siu3r.infer
    import siu3r.infer_job
    from siu3r_core import edit, infer_job

    assert siu3r.infer is siu3r.infer_job  # the old name is the same module: patching one patches both
    assert siu3r.infer.run_scene is infer_job.run_scene
    assert siu3r.edit.finish is edit.finish and siu3r.remove is siu3r.edit.remove is edit.remove
    assert set(siu3r.SUBMODULES) <= set(dir(siu3r)) and set(siu3r.__all__) <= set(dir(siu3r))
    with pytest.raises(ValueError, match="'x' is exported from both a and b"):
        from siu3r._lazy import exported_names

        exported_names({"a": ("x",), "b": ("x",)})
