"""precision="auto" | "exact" | "fast": what each resolves to per machine (CPU flags / CUDA capability, both
mocked), what the predictor then runs, and `siu3r infer --precision` end to end."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import siu3r_core.precision as precision
from siu3r_core.errors import ParameterError
from siu3r_core.precision import CpuInfo, PrecisionWarning, resolve_precision

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

AVX2_ONLY = CpuInfo("AMD EPYC 7B13", frozenset({"sse4_2", "avx", "avx2", "fma"}))
AVX512_NO_BF16 = CpuInfo("Intel Xeon Platinum 8272CL", frozenset({"avx2", "avx512f", "avx512bw"}))
SAPPHIRE_RAPIDS = CpuInfo(
    "Intel Xeon Platinum 8481C", frozenset({"avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "amx_int8"})
)
COOPER_LAKE = CpuInfo("Intel Xeon Platinum 8380H", frozenset({"avx2", "avx512f", "avx512_bf16"}))


@pytest.fixture
def cpu(monkeypatch):
    """Pretend to run on the given CPU."""

    def use(info: CpuInfo) -> None:
        monkeypatch.setattr(precision, "cpu_info", lambda: info)

    return use


@pytest.mark.parametrize("info", [AVX2_ONLY, AVX512_NO_BF16])
def test_auto_is_float32_without_native_bf16(cpu, info):
    cpu(info)
    choice = resolve_precision("auto", torch.device("cpu"))
    assert not choice.fast and choice.used == "exact" and choice.warning is None
    assert "no native bf16" in choice.reason and info.model in choice.reason


@pytest.mark.parametrize("info", [SAPPHIRE_RAPIDS, COOPER_LAKE])
def test_auto_is_bf16_with_native_bf16(cpu, info):
    cpu(info)
    choice = resolve_precision("auto", torch.device("cpu"), "large")
    assert choice.fast and choice.used == "fast" and choice.warning is None
    assert "has native bf16" in choice.reason and info.model in choice.reason
    assert choice.to_json() == {"requested": "auto", "used": "fast", "reason": choice.reason}


def test_auto_keeps_unverified_models_exact_even_with_native_bf16(cpu):
    cpu(SAPPHIRE_RAPIDS)
    choice = resolve_precision("auto", "cpu", "tiny")
    assert not choice.fast and "verified" in choice.reason and "'tiny'" in choice.reason
    assert resolve_precision("fast", "cpu", "tiny").fast  # asked for explicitly: honoured, no warning
    assert resolve_precision("fast", "cpu", "tiny").warning is None


def test_a_onednn_isa_cap_below_bf16_makes_it_emulated_again(cpu):
    capped = CpuInfo(SAPPHIRE_RAPIDS.model, SAPPHIRE_RAPIDS.flags, onednn_isa="AVX2")
    assert not capped.native_bf16
    cpu(capped)
    assert not resolve_precision("auto", "cpu", "large").fast
    assert CpuInfo(SAPPHIRE_RAPIDS.model, SAPPHIRE_RAPIDS.flags, onednn_isa="avx512_core_amx").native_bf16


def test_exact_and_fast_are_honoured_and_fast_warns_where_emulated(cpu):
    cpu(SAPPHIRE_RAPIDS)
    assert not resolve_precision("exact", "cpu").fast
    native = resolve_precision("fast", "cpu")
    assert native.fast and native.warning is None
    cpu(AVX2_ONLY)
    emulated = resolve_precision("fast", "cpu")
    assert emulated.fast
    assert "no native bf16" in emulated.warning and "slower than exact" in emulated.warning


@pytest.mark.parametrize("capability, fast", [((8, 0), True), ((9, 0), True), ((7, 5), False), ((6, 1), False)])
def test_cuda_by_device_capability(monkeypatch, capability, fast):
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: capability)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device=None: "Test GPU")
    choice = resolve_precision("auto", torch.device("cuda"), "large")
    assert choice.fast is fast
    assert f"sm_{capability[0]}{capability[1]}" in choice.reason
    assert (resolve_precision("fast", torch.device("cuda")).warning is None) is fast


def test_unknown_precision_names_the_parameter():
    with pytest.raises(ParameterError) as err:
        resolve_precision("half", "cpu")
    assert err.value.params == ("precision",) and "half" in str(err.value)


def test_cpuinfo_parsing(tmp_path, monkeypatch):
    f = tmp_path / "cpuinfo"
    f.write_text(
        "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz\n"
        "flags\t\t: fpu avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n\nprocessor\t: 1\n"
        "model name\t: other\nflags\t\t: fpu\n"
    )
    model, flags = precision._read_proc_cpuinfo(str(f))
    assert model == "Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz"
    info = CpuInfo(model, flags)
    assert info.avx2 and info.avx512f and info.avx512_bf16 and info.amx and info.native_bf16
    assert "avx512_bf16 yes" in info.summary() and "amx yes" in info.summary()
    assert precision._read_proc_cpuinfo(str(tmp_path / "missing")) is None


def test_this_machine_is_described():
    info = precision.cpu_info()
    assert info.model and isinstance(info.native_bf16, bool)
    assert info.to_json()["native_bf16"] == info.native_bf16


# ------------------------------------------------------------------------------------------------ the predictor
@pytest.fixture(scope="module")
def room1():
    return [EXAMPLES / "room1" / "view1.jpg", EXAMPLES / "room1" / "view2.jpg"]


def _intrinsics():
    from siu3r_core.intrinsics import IntrinsicsSpec

    return IntrinsicsSpec(file=EXAMPLES / "room1" / "intrinsics.json")


def test_predictor_auto_without_bf16_is_exactly_exact_mode(cpu, room1):
    from siu3r_core.predictor import Predictor

    cpu(AVX2_ONLY)
    auto = Predictor(precision="auto")
    assert not auto.precision.fast
    a = auto.predict(room1, _intrinsics())
    b = Predictor(precision="exact").predict(room1, _intrinsics())
    for name in ("means", "scales", "quats", "opacities", "sh", "semantic_label", "instance_label"):
        assert torch.equal(getattr(a.scene.gaussians, name), getattr(b.scene.gaussians, name)), name
    assert a.scene.provenance["precision"]["used"] == "exact"
    assert a.scene.provenance["precision"]["requested"] == "auto"
    assert "no native bf16" in a.scene.provenance["precision"]["reason"]


@pytest.mark.slow
def test_predictor_auto_with_bf16_runs_fast_mode(cpu, room1, monkeypatch):
    from siu3r_core.predictor import Predictor

    cpu(SAPPHIRE_RAPIDS)
    assert not Predictor().precision.fast  # the bundled tiny model is not one auto runs fast
    monkeypatch.setattr(precision, "AUTO_FAST_MODELS", ("large", "tiny"))
    pred = Predictor()
    assert pred.precision.fast and pred.precision.requested == "auto"
    seen = []
    forward = type(pred.model).forward

    def spy(self, *args, **kwargs):
        seen.append(kwargs.get("fast"))
        return forward(self, *args, **kwargs)

    monkeypatch.setattr(type(pred.model), "forward", spy)
    fast = pred.predict(room1, _intrinsics())
    assert seen == [True]
    assert fast.scene.provenance["precision"]["used"] == "fast"
    exact = Predictor(precision="exact").predict(room1, _intrinsics())
    # bf16 decoder and heads: the geometry moves a little, the label path stays float32
    g, e = fast.scene.gaussians.means, exact.scene.gaussians.means
    assert not torch.equal(g, e) and float((g - e).norm() / e.norm()) < 0.05


def test_explicit_fast_on_emulated_bf16_warns_once(cpu, monkeypatch):
    from siu3r_core.predictor import Predictor

    cpu(AVX2_ONLY)
    monkeypatch.setattr(precision, "_WARNED", set())
    with pytest.warns(PrecisionWarning, match="no native bf16"):
        p = Predictor(precision="fast")
    assert p.precision.fast
    with warnings.catch_warnings():
        warnings.simplefilter("error", PrecisionWarning)
        Predictor(precision="fast")  # the second one is silent


def test_predictor_rejects_an_unknown_precision():
    from siu3r_core.predictor import Predictor

    with pytest.raises(ParameterError, match="precision"):
        Predictor(precision="bf16")


# ------------------------------------------------------------------------------------------------ the CLI
def _infer(cli, room1, out, *flags, env=None):
    return cli(
        "infer",
        *map(str, room1),
        "--intrinsics",
        str(EXAMPLES / "room1" / "intrinsics.json"),
        "--out",
        str(out),
        *flags,
        env=env,
    )


@pytest.mark.slow
def test_cli_precision(cli, room1, tmp_path):
    # ONEDNN_MAX_CPU_ISA=AVX2 caps oneDNN below its bf16 kernels: bf16 is emulated on any x86 machine
    emulated = {"ONEDNN_MAX_CPU_ISA": "AVX2"}
    r = _infer(cli, room1, tmp_path / "auto", env=emulated)
    assert r.returncode == 0, r.stderr
    assert "precision: exact (float32), auto: this CPU has no native bf16" in r.stderr
    prov = json.loads((tmp_path / "auto" / "scene.json").read_text())["provenance"]["precision"]
    assert prov["requested"] == "auto" and prov["used"] == "exact"

    r = _infer(cli, room1, tmp_path / "exact", "--precision", "exact", "--json", env=emulated)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["scenes"][0]["precision"]["used"] == "exact"
    for f in ("scene.ply", "views/view0_semantic.png", "views/view1_instance.png", "views/view1_depth.npy"):
        assert (tmp_path / "auto" / f).read_bytes() == (tmp_path / "exact" / f).read_bytes(), f

    r = _infer(cli, room1, tmp_path / "fast", "--precision", "fast", env=emulated)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    warned = [ln for ln in lines if ln.startswith("warning: precision fast:")]
    assert len(warned) == 1 and "slower than exact" in warned[0]
    assert "PrecisionWarning" not in r.stderr  # one CLI line, not Python's warning format
    prov = json.loads((tmp_path / "fast" / "scene.json").read_text())["provenance"]["precision"]
    assert prov == {"requested": "fast", "used": "fast", "reason": prov["reason"]}
    fast_depth = np.load(tmp_path / "fast" / "views" / "view1_depth.npy")
    exact_depth = np.load(tmp_path / "exact" / "views" / "view1_depth.npy")
    assert not np.array_equal(fast_depth, exact_depth)

    r = _infer(cli, room1, tmp_path / "fast2", "--fast", "--quiet", env=emulated)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "fast2" / "scene.ply").read_bytes() == (tmp_path / "fast" / "scene.ply").read_bytes()

    r = _infer(cli, room1, tmp_path / "bad", "--fast", "--precision", "exact")
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "error: --fast is --precision fast; it contradicts --precision exact"
    ]
    r = _infer(cli, room1, tmp_path / "bad", "--precision", "half")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["error: --precision must be auto, exact or fast (got 'half')"]
    assert not (tmp_path / "bad").exists()


def test_cli_eval_precision_is_checked_first(cli, tmp_path):
    r = cli("eval", "--precision", "half", "--data", str(tmp_path / "missing"))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["error: --precision must be auto, exact or fast (got 'half')"]


def test_eval_cache_fingerprint_only_changes_in_fast_mode(cpu, tmp_path):
    from siu3r_core.evaluate import EvalOptions, cache_fingerprint
    from siu3r_core.predictor import Predictor

    pairs = tmp_path / "pairs.json"
    pairs.write_text("[]")
    cpu(AVX2_ONLY)
    exact = cache_fingerprint(Predictor(precision="exact"), tmp_path, "val", pairs, EvalOptions())
    assert "precision" not in exact  # caches written before precision existed stay valid
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PrecisionWarning)
        fast = cache_fingerprint(Predictor(precision="fast"), tmp_path, "val", pairs, EvalOptions())
    assert fast == {**exact, "precision": "fast"}
