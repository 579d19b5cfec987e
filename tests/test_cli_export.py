"""The real ``siu3r`` entry point: help, export in every format, --json, and every bad-input case."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement


def test_help_and_version(cli):
    r = cli("--help")
    assert r.returncode == 0 and "export" in r.stdout
    r = cli("--version")
    assert r.returncode == 0 and r.stdout.startswith("siu3r ")
    r = cli()
    assert "Usage" in r.stdout + r.stderr


@pytest.mark.parametrize(
    "fmt,out",
    [
        ("ply", "s.ply"),
        ("ply-dc", "dc.ply"),
        ("instances", "parts"),
        ("points", "pts.glb"),
        ("colmap", "colmap"),
        ("nerfstudio", "ns"),
    ],
)
@pytest.mark.slow
def test_export_formats_json(cli, demo_bundle, tmp_path, fmt, out):
    r = cli("export", str(demo_bundle), "--format", fmt, "--out", str(tmp_path / out), "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["format"] == fmt and data["files"]
    for f in data["files"]:
        assert (tmp_path / out).exists() and Path(f).exists()


@pytest.mark.slow
def test_export_never_overwrites_without_flag(cli, demo_bundle, tmp_path):
    target = tmp_path / "s.ply"
    target.write_text("precious")
    r = cli("export", str(demo_bundle), "-f", "ply", "-o", str(target))
    assert r.returncode == 2 and "overwrite" in r.stderr and target.read_text() == "precious"
    # --overwrite never replaces what is not ours (issue #25) ...
    r = cli("export", str(demo_bundle), "-f", "ply", "-o", str(target), "--overwrite")
    assert r.returncode == 2 and "--overwrite replaces only" in r.stderr
    assert target.read_text() == "precious"
    # ... and replaces a previous export of ours
    ours = tmp_path / "ours.ply"
    assert cli("export", str(demo_bundle), "-f", "ply", "-o", str(ours)).returncode == 0
    r = cli("export", str(demo_bundle), "-f", "ply", "-o", str(ours), "--overwrite")
    assert r.returncode == 0 and PlyData.read(str(ours))["vertex"].count > 0


def test_info(cli, demo_bundle):
    r = cli("info", str(demo_bundle), "--json")
    assert r.returncode == 0
    data = json.loads(r.stdout)
    assert data["cameras"] == 2 and len(data["instances"]) == 6


def _one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and lines[-1] == errors[0], r.stderr  # progress lines may precede it
    for n in needles:
        assert n in errors[0], errors[0]


def _bad_bundle(demo_bundle, tmp_path, case):
    b = tmp_path / "bundle"
    shutil.copytree(demo_bundle, b)
    ply = b / "scene.ply"
    if case == "not_ply":
        ply.write_text("this is not a ply")
    elif case == "truncated":
        ply.write_bytes(ply.read_bytes()[: len(ply.read_bytes()) // 2])
    elif case == "missing_props":
        arr = np.zeros(5, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
        PlyData([PlyElement.describe(arr, "vertex")]).write(str(ply))
    elif case == "nan":
        data = PlyData.read(str(ply), mmap=False)
        data["vertex"].data["x"][:] = np.nan
        data.write(str(ply))
    elif case == "no_scene_json":
        (b / "scene.json").unlink()
    return b


@pytest.mark.parametrize(
    "case,needle",
    [
        ("not_ply", "not a PLY"),
        ("truncated", "truncated"),
        ("missing_props", "missing properties"),
        ("no_scene_json", "scene.json"),
    ],
)
def test_bad_inputs(cli, demo_bundle, tmp_path, case, needle):
    b = _bad_bundle(demo_bundle, tmp_path, case)
    out = tmp_path / "out.ply"
    r = cli("export", str(b), "-f", "ply", "-o", str(out))
    _one_line_error(r, needle)
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


@pytest.mark.slow
def test_nan_ply_is_cleaned_not_crashing(cli, demo_bundle, tmp_path):
    b = _bad_bundle(demo_bundle, tmp_path, "nan")
    out = tmp_path / "out.ply"
    r = cli("export", str(b), "-f", "ply", "-o", str(out), "--json")
    # every Gaussian is NaN: they are dropped with a warning and the written file is empty but valid
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["gaussians"] == 0


@pytest.mark.slow
def test_missing_path_and_wrong_format(cli, demo_bundle, tmp_path):
    _one_line_error(
        cli("export", str(tmp_path / "nope"), "-f", "ply", "-o", str(tmp_path / "o.ply")), "no such scene directory"
    )
    _one_line_error(cli("export", str(demo_bundle), "-f", "obj", "-o", str(tmp_path / "o.obj")), "unknown format")
    _one_line_error(cli("export", str(demo_bundle), "-f", "points", "-o", str(tmp_path / "o.xyz")), ".glb")
    assert not (tmp_path / "o.obj").exists() and not (tmp_path / "o.xyz").exists()


def test_usage_error_exit_code(cli, demo_bundle):
    r = cli("export", str(demo_bundle))  # --format and --out missing
    assert r.returncode == 2


@pytest.mark.parametrize(
    "fmt,args,flag",
    [
        ("colmap", ["--color-by", "semantic"], "--color-by"),
        ("points", ["--sh-degree", "2"], "--sh-degree"),
        ("ply", ["--views", "4"], "--views"),
        ("nerfstudio", ["--no-labels"], "--no-labels"),
    ],
)
@pytest.mark.slow
def test_an_option_the_format_does_not_take_is_refused(cli, demo_bundle, tmp_path, fmt, args, flag):
    out = tmp_path / ("o.ply" if fmt in ("points", "ply") else "o")
    r = cli("export", str(demo_bundle), "-f", fmt, "-o", str(out), *args)
    _one_line_error(r, flag, f"--format {fmt}")
    assert r.stderr.strip().splitlines()[-1].startswith(f"error: {flag} does not apply to --format {fmt}")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_the_python_api_refuses_a_foreign_option_too(demo_bundle, tmp_path):
    import siu3r
    from siu3r.export import PointsOptions, export_scene

    scene = siu3r.read_bundle(demo_bundle)
    with pytest.raises(siu3r.ParameterError) as e:
        export_scene(scene, demo_bundle, "colmap", tmp_path / "c", color_by="semantic")
    assert e.value.params[:2] == ("color_by", "fmt") and str(e.value).startswith("color_by does not apply to fmt")
    res = export_scene(scene, demo_bundle, "points", tmp_path / "p.ply", options=PointsOptions(color_by="instance"))
    assert res.summary["color_by"] == "instance" and not (tmp_path / "c").exists()
