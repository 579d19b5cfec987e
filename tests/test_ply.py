"""PLY conventions against hand-computed values, round trips, the authors' layout, degree cap, filters."""

import math

import numpy as np
import pytest
import torch
from plyfile import PlyData, PlyElement

from siu3r_core.errors import BadInputError
from siu3r_core.io.ply import read_ply, write_ply
from siu3r_core.types import Gaussians


def make_gaussians(n=50, degree=3, seed=0, labels=True):
    g = torch.Generator().manual_seed(seed)
    k = (degree + 1) ** 2
    return Gaussians(
        means=torch.randn(n, 3, generator=g),
        quats=torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=1),
        scales=torch.rand(n, 3, generator=g) * 0.1 + 0.001,
        opacities=torch.rand(n, generator=g) * 0.9 + 0.05,
        sh=torch.randn(n, k, 3, generator=g),
        semantic_label=torch.randint(0, 21, (n,), generator=g).int() if labels else None,
        instance_label=torch.randint(0, 9, (n,), generator=g).int() if labels else None,
    )


def test_field_conventions(tmp_path):
    sh = torch.zeros(1, 16, 3)
    # band coefficient k (1..15) of channel c gets value 100*c + k, so the layout is readable
    for c in range(3):
        for k in range(16):
            sh[0, k, c] = 100 * c + k
    g = Gaussians(
        means=torch.tensor([[1.0, 2.0, 3.0]]),
        quats=torch.tensor([[0.9, 0.1, 0.2, 0.3]]),
        scales=torch.tensor([[0.01, 0.02, 0.03]]),
        opacities=torch.tensor([0.9]),
        sh=sh,
        semantic_label=torch.tensor([5], dtype=torch.int32),
        instance_label=torch.tensor([7], dtype=torch.int32),
    )
    write_ply(tmp_path / "a.ply", g)
    v = PlyData.read(str(tmp_path / "a.ply"))["vertex"]
    assert v["opacity"][0] == pytest.approx(2.1972246, abs=1e-5)  # logit(0.9)
    assert v["scale_0"][0] == pytest.approx(-4.6051702, abs=1e-5)  # log(0.01)
    assert v["scale_2"][0] == pytest.approx(math.log(0.03), abs=1e-5)
    assert [v[f"rot_{i}"][0] for i in range(4)] == pytest.approx([0.9, 0.1, 0.2, 0.3])  # w first
    assert [v[f"f_dc_{c}"][0] for c in range(3)] == [0.0, 100.0, 200.0]
    names = [p.name for p in v.properties]
    assert sum(n.startswith("f_rest_") for n in names) == 45
    # channel-major: f_rest_0..14 = R bands 1..15, f_rest_15..29 = G, f_rest_30..44 = B
    assert v["f_rest_0"][0] == 1 and v["f_rest_14"][0] == 15
    assert v["f_rest_15"][0] == 101 and v["f_rest_44"][0] == 215
    assert v["semantic_label"][0] == 5 and v["instance_label"][0] == 7
    assert v["semantic_label"].dtype == np.int32
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    ply = PlyData.read(str(tmp_path / "a.ply"))
    assert ply.byte_order == "<" and not ply.text


@pytest.mark.parametrize("degree", [0, 1, 2, 3, 4])
def test_round_trip_lossless(tmp_path, degree):
    g = make_gaussians(degree=degree)
    write_ply(tmp_path / "r.ply", g, max_sh_degree=None, min_opacity=None)
    back, info = read_ply(tmp_path / "r.ply")
    assert info.sh_degree == degree and info.opacity_stored_as == "logit" and not info.warnings
    assert torch.equal(back.means, g.means)
    assert torch.equal(back.sh, g.sh)
    assert torch.equal(back.quats, g.quats)
    torch.testing.assert_close(back.scales, g.scales, rtol=1e-6, atol=0)
    torch.testing.assert_close(back.opacities, g.opacities, rtol=1e-6, atol=1e-7)
    assert torch.equal(back.semantic_label, g.semantic_label)
    assert torch.equal(back.instance_label, g.instance_label)


def test_degree_cap_and_filters(tmp_path):
    g = make_gaussians(n=20, degree=4)
    g.opacities[0] = 0.001  # below 1/255
    g.means[1, 0] = float("nan")
    g.scales[2, 1] = float("inf")
    info = write_ply(tmp_path / "c.ply", g)  # default cap 3
    assert info.sh_degree == 3 and info.written == 17
    assert info.dropped_transparent == 1 and info.dropped_nonfinite == 2
    back, rinfo = read_ply(tmp_path / "c.ply")
    assert rinfo.sh_degree == 3 and len(back) == 17
    assert torch.equal(back.sh, g.sh[3:, :16])


def write_authors_style_ply(path, n=40, seed=0, queries=2):
    """What the authors' exporter writes: opacity as probability, degree-4 f_rest (72), class-logit columns."""
    rng = np.random.default_rng(seed)
    props = [(p, "f4") for p in ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]]
    props += [(f"f_rest_{i}", "f4") for i in range(72)]
    props += [("opacity", "f4")] + [(f"scale_{i}", "f4") for i in range(3)] + [(f"rot_{i}", "f4") for i in range(4)]
    props += [("semantic_label", "i4"), ("instance_label", "i4")]
    props += [(f"seg_query_class_logits_{i}", "f4") for i in range(queries * 21)]
    arr = np.zeros(n, dtype=props)
    for name, _ in props:
        arr[name] = rng.normal(size=n)
    prob = rng.uniform(0.01, 0.99, n).astype(np.float32)
    arr["opacity"] = prob
    arr["semantic_label"] = rng.integers(0, 21, n)
    arr["instance_label"] = rng.integers(0, 4, n)
    PlyData([PlyElement.describe(arr, "vertex")]).write(str(path))
    return arr, prob


def test_reads_authors_ply(tmp_path):
    arr, prob = write_authors_style_ply(tmp_path / "official.ply")
    g, info = read_ply(tmp_path / "official.ply")
    assert info.opacity_stored_as == "probability" and info.sh_degree == 4
    assert any("probability" in w for w in info.warnings)
    np.testing.assert_allclose(g.opacities.numpy(), prob, rtol=1e-6)
    assert np.array_equal(g.semantic_label.numpy(), arr["semantic_label"])
    # f_rest channel-major over 24 coefficients per channel
    assert g.sh[0, 1, 0].item() == pytest.approx(float(arr["f_rest_0"][0]))
    assert g.sh[0, 1, 1].item() == pytest.approx(float(arr["f_rest_24"][0]))
    assert g.sh[0, 24, 2].item() == pytest.approx(float(arr["f_rest_71"][0]))
    # converting to a standard file stores a logit
    write_ply(tmp_path / "std.ply", g, min_opacity=None)
    v = PlyData.read(str(tmp_path / "std.ply"))["vertex"]
    np.testing.assert_allclose(v["opacity"], np.log(prob / (1 - prob)), rtol=1e-4, atol=1e-5)


def test_plain_3dgs_without_labels(tmp_path):
    g = make_gaussians(n=30, degree=0, labels=False)
    write_ply(tmp_path / "p.ply", g, min_opacity=None)
    back, info = read_ply(tmp_path / "p.ply")
    assert not info.has_labels and back.semantic_label is None


@pytest.mark.parametrize("case", ["missing", "notply", "truncated", "noprops", "dir"])
def test_bad_files(tmp_path, case):
    p = tmp_path / "bad.ply"
    if case == "notply":
        p.write_bytes(b"hello world, not a ply at all")
    elif case == "truncated":
        write_ply(p, make_gaussians(n=200))
        p.write_bytes(p.read_bytes()[:-500])
    elif case == "noprops":
        arr = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
        PlyData([PlyElement.describe(arr, "vertex")]).write(str(p))
    elif case == "dir":
        p.mkdir()
    with pytest.raises(BadInputError) as err:
        read_ply(p)
    assert str(p) in str(err.value)


def test_nan_values_dropped_or_refused(tmp_path):
    g = make_gaussians(n=10)
    write_ply(tmp_path / "n.ply", g, drop_nonfinite=False, min_opacity=None)
    data = PlyData.read(str(tmp_path / "n.ply"), mmap=False)
    data["vertex"].data["x"][3] = np.nan
    data.write(str(tmp_path / "n.ply"))
    back, info = read_ply(tmp_path / "n.ply")
    assert len(back) == 9 and any("NaN" in w for w in info.warnings)
    with pytest.raises(BadInputError, match="NaN"):
        read_ply(tmp_path / "n.ply", drop_nonfinite=False)


def test_binary_read_never_parses_vertices_in_python(tmp_path, monkeypatch):
    """plyfile's non-mapped binary read loops over every vertex in Python (seconds per bundle): never used."""
    import plyfile

    g = make_gaussians(n=300)
    write_ply(tmp_path / "p.ply", g, min_opacity=None)

    def per_vertex_read(self, *args, **kwargs):
        raise AssertionError("plyfile's per-vertex binary read was used")

    monkeypatch.setattr(plyfile.PlyElement, "_read_bin", per_vertex_read)
    back, _ = read_ply(tmp_path / "p.ply")
    assert torch.equal(back.means, g.means) and torch.equal(back.sh, g.sh)


@pytest.mark.parametrize("cut", [1, 37, 5000])
def test_truncated_binary_ply_is_refused_not_mapped(tmp_path, cut):
    p = tmp_path / "t.ply"
    write_ply(p, make_gaussians(n=200), min_opacity=None)
    p.write_bytes(p.read_bytes()[:-cut])
    with pytest.raises(BadInputError, match="truncated"):
        read_ply(p)
