"""The shipped authors'-code fixture (tests/fixtures/official_siu3r) is complete and self-consistent.

A clone must prove weight compatibility exactly as CI does, so a missing, truncated or replaced file (a Git LFS
pointer, a partial checkout) fails here, and a missing shipped file fails every test that reads it, never skips.
"""

import hashlib

import numpy as np
import pytest

HAND_EDITED = ("README.md", "cut_fixture.py")  # not in SHA256SUMS (text kept by hand)


def test_every_shipped_file_is_present_and_intact(official_fixture):
    listed = {}
    for line in official_fixture.path("SHA256SUMS").read_text().splitlines():
        digest, name = line.split("  ", 1)
        listed[name] = digest
    assert {
        "golden.npz",
        "golden_3view.npz",
        "manifest.json",
        "manifest_multi.json",
        "make_state_dict.py",
        "buffers.npz",
        "state_dict_sha256.json",
    } <= set(listed)
    for name, digest in listed.items():
        data = official_fixture.path(name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == digest, f"{name} differs from the shipped file"
    for name in HAND_EDITED:
        official_fixture.path(name)
    here = {p.name for p in official_fixture.root.iterdir() if p.is_file()}
    assert here - set(listed) - set(HAND_EDITED) - {"SHA256SUMS"} == set(), "files not listed in SHA256SUMS"


def test_a_missing_shipped_file_fails_and_never_skips(official_fixture, tmp_path):
    broken = type(official_fixture)(tmp_path)  # an empty directory stands for a partial checkout
    with pytest.raises(pytest.fail.Exception, match="repository ships it"):
        broken.path("golden.npz")
    with pytest.raises(pytest.fail.Exception):
        broken.npz("golden_3view.npz")


@pytest.mark.parametrize("name", ["golden.npz", "golden_3view.npz"])
def test_index_sets_agree_between_pixel_and_gaussian_arrays(official_fixture, name):
    """Gaussian i of view v is pixel p = i - v*H*W of pts3d(v) (the authors' means are the pts3d maps); where the
    kept Gaussian and pixel index sets meet, the two cuts must hold the same authors' values, bit for bit."""
    g = official_fixture.npz(name)
    hw = 256 * 256
    pix, gi = g["pix_idx"], g["gauss_idx"]
    views = g["input_images"].shape[1]
    assert np.all(np.diff(pix) > 0) and 0 <= pix[0] and pix[-1] < hw
    assert np.all(np.diff(gi) > 0) and 0 <= gi[0] and gi[-1] < views * hw
    means = g["gauss_means_at_idx"][0]
    met = 0
    for v in range(views):
        pts = g[f"pts3d_view{v + 1}_at_pix"][0]
        local = gi - v * hw
        both, at_g, at_p = np.intersect1d(local, pix, return_indices=True)
        np.testing.assert_array_equal(means[at_g], pts[at_p])
        met += len(both)
    assert met >= 10  # the check above compared real entries
    for key in g.files:  # every float array the tests compare has the std its tolerance is scaled by
        if not key.startswith("std/") and np.issubdtype(g[key].dtype, np.floating):
            assert np.isfinite(g["std/" + key]) and g["std/" + key] > 0, key


def test_generator_reproduces_the_recorded_tensor_hashes(official_fixture):
    """The weight generator on this torch draws the recorded tensors (else every golden check would fail for a
    reason that is not ours: torch's CPU random stream changed). Small tensors only, one of each rule."""
    gen = official_fixture.generator()
    recorded = official_fixture.json("state_dict_sha256.json")["per_key_sha256"]
    with official_fixture.npz("buffers.npz") as z:
        real = {k: z[k] for k in z.files}
    entries = official_fixture.json("manifest.json")["entries"]
    small = [e for e in entries if "alias_of" not in e and np.prod(e["shape"]) <= 4096]
    picked = {e["key"]: e for e in small[:40]}
    picked.update(
        {e["key"]: e for e in small if e["key"] in real or e["key"].endswith(("running_var", "num_batches_tracked"))}
    )
    assert len(picked) >= 40
    for key, e in picked.items():
        t = gen.make_tensor(key, e["shape"], e["dtype"], real)
        assert gen.tensor_sha256(t) == recorded[key], f"{key}: generated tensor differs from the recorded hash"
