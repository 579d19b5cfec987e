"""io.images is the one owner of the image codecs: channel order on disk, depth and id encodings, errors, and no
other module of siu3r_core encoding or decoding images itself."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

import siu3r_core
from conftest import REPO, run_cli
from siu3r_core.data import layout
from siu3r_core.errors import BadInputError
from siu3r_core.io import images as im


def test_png_is_rgb_in_memory_and_standard_on_disk(tmp_path):
    red = np.zeros((4, 5, 3), np.uint8)
    red[..., 0] = 255
    im.write_png(tmp_path / "red.png", red)
    bgr = cv2.imread(str(tmp_path / "red.png"), cv2.IMREAD_UNCHANGED)  # what any other program sees
    assert bgr[..., 2].min() == 255 and bgr[..., :2].max() == 0
    np.testing.assert_array_equal(im.read_image_raw(tmp_path / "red.png"), red)
    np.testing.assert_array_equal(im.read_rgb8(tmp_path / "red.png"), red)
    rgba = np.dstack([red, np.full((4, 5), 7, np.uint8)])
    np.testing.assert_array_equal(im.decode_image(im.encode_png(rgba)), rgba)
    np.testing.assert_array_equal(im.decode_rgb8(im.encode_png(rgba)), red)  # alpha dropped


def test_rgb8_expands_grey_and_reduces_16_bit():
    grey16 = np.arange(20, dtype=np.uint16).reshape(4, 5) * 3000
    raw = im.decode_image(im.encode_png(grey16))
    assert raw.dtype == np.uint16 and raw.ndim == 2
    np.testing.assert_array_equal(raw, grey16)
    rgb = im.decode_rgb8(im.encode_png(grey16))
    assert rgb.shape == (4, 5, 3) and rgb.dtype == np.uint8
    assert (rgb[..., 0] == rgb[..., 2]).all() and rgb.max() == (grey16 >> 8).max()


def test_jpeg_keeps_the_channel_order():
    img = np.zeros((16, 16, 3), np.uint8)
    img[..., 0] = 250  # red
    back = im.decode_rgb8(im.encode_jpeg(img, 95))
    assert back[..., 0].mean() > 240 and back[..., 2].mean() < 10
    with pytest.raises(ValueError, match="uint8 RGB"):
        im.encode_jpeg(img.astype(np.float32))


def test_depth_png_units_and_the_two_out_of_range_policies(tmp_path):
    d = np.array([[0.0, 0.0012, 1.5, 70.0], [np.nan, np.inf, -1.0, 65.535]])
    assert im.depth_to_uint16_mm(d).tolist() == [[0, 1, 1500, 65535], [0, 0, 0, 65535]]
    assert im.depth_to_uint16_mm(d, saturate=False).tolist() == [[0, 1, 1500, 0], [0, 0, 0, 65535]]
    layout.write_depth(tmp_path / "d.png", d)
    units = im.read_depth_png(tmp_path / "d.png")
    assert units.dtype == np.uint16
    np.testing.assert_array_equal(layout.read_depth(tmp_path / "d.png"), units.astype(np.float32) / np.float32(1000))
    im.write_png(tmp_path / "d8.png", np.ones((2, 2), np.uint8))
    with pytest.raises(BadInputError, match="single-channel uint16"):
        im.read_depth_png(tmp_path / "d8.png")
    assert im.read_depth_png(tmp_path / "d8.png", uint16_only=False).tolist() == [[1, 1], [1, 1]]


def test_panoptic_and_id_encodings_agree(tmp_path):
    rng = np.random.default_rng(0)
    sem = rng.integers(0, 21, (6, 7))
    ins = rng.integers(0, im.PANOPTIC_ID_DIVISOR, (6, 7))
    ids = sem * im.PANOPTIC_ID_DIVISOR + ins
    rgb = im.encode_panoptic(sem, ins)
    np.testing.assert_array_equal(rgb, im.ids_to_rgb(ids))
    np.testing.assert_array_equal(im.rgb_to_ids(rgb), ids)
    s, i = im.decode_panoptic(rgb)
    np.testing.assert_array_equal(s, sem)
    np.testing.assert_array_equal(i, ins)
    layout.write_panoptic(tmp_path / "p.png", sem, ins)  # the dataset's file is the same standard RGB id PNG
    np.testing.assert_array_equal(im.rgb_to_ids(im.read_rgb8(tmp_path / "p.png")), ids)
    s2, i2 = layout.read_panoptic(tmp_path / "p.png")
    np.testing.assert_array_equal(s2, sem)
    np.testing.assert_array_equal(i2, ins)
    with pytest.raises(ValueError, match="instance ids"):
        im.encode_panoptic(sem, ins + im.PANOPTIC_ID_DIVISOR)


@pytest.mark.parametrize("content", [None, b"", b"not a png at all"])
def test_decoders_name_the_file_and_the_context(tmp_path, content):
    p = tmp_path / "x.png"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(BadInputError) as exc:
        im.read_rgb8(p, "sample s_context0_1")
    msg = str(exc.value)
    assert "x.png" in msg and "(sample s_context0_1)" in msg


def test_no_other_module_encodes_or_decodes_images():
    root = Path(siu3r_core.__file__).parent
    codec = re.compile(r"\bcv2\.(imread|imwrite|imdecode|imencode)\b|\bimageio\b|\bPIL\b")
    # io/ owns the codecs (images; video when the orbit GIF/MP4 moves there from infer_job, issue 15 item 5)
    offenders = [
        str(p.relative_to(root))
        for p in sorted(root.rglob("*.py"))
        if p.parent != root / "io" and p != root / "infer_job.py" and codec.search(p.read_text(encoding="utf-8"))
    ]
    assert offenders == []


def _png_claiming(path: Path, width: int, height: int) -> Path:
    """A tiny PNG whose header claims width x height pixels (a decompression bomb)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(b"\x00" * 64))
        + chunk(b"IEND", b"")
    )
    return path


def test_decompression_bomb_is_bad_input_naming_file_and_pixel_count(tmp_path):
    bomb = _png_claiming(tmp_path / "bomb.png", 100000, 100000)
    with pytest.raises(BadInputError) as err:
        im.load_rgb(bomb)
    assert str(bomb) in str(err.value) and "10,000,000,000 pixels" in str(err.value)


@pytest.mark.parametrize(
    "message",
    [
        "Image size (10000000000 pixels) exceeds limit of 178956970 pixels, could be decompression bomb DOS attack.",
        "image of 10,000,000,000 pixels is over the limit",  # another wording
        "too big",  # no number at all
    ],
)
def test_bomb_message_holds_for_any_pillow_wording(message):
    line = im._bomb_message(message, 89478485)
    assert "\n" not in line and "decompression bomb" in line and "178,956,970" in line
    assert ("10,000,000,000 pixels" in line) == ("10" in message)


@pytest.mark.slow
def test_decompression_bomb_through_the_cli_is_exit_2_with_one_line(tmp_path):
    bomb = _png_claiming(tmp_path / "bomb.png", 100000, 100000)
    before = bomb.read_bytes()
    photo = sorted((REPO / "examples" / "room1").glob("*.jpg"))[0]
    r = run_cli("infer", str(bomb), str(photo), "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error")]
    assert len(errors) == 1 and str(bomb) in errors[0] and "10,000,000,000 pixels" in errors[0]
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists() and bomb.read_bytes() == before


def test_decompression_bomb_is_refused_by_the_header_probe_too(tmp_path):
    bomb = _png_claiming(tmp_path / "bomb.png", 100000, 100000)
    with pytest.raises(BadInputError, match="10,000,000,000 pixels"):
        im.probe_image(bomb)
