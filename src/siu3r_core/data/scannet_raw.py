"""Raw ScanNet release: the ``.sens`` RGB-D stream (read and, for tests and the synthetic raw mode, written),
exported frame folders, the 2-D label zips and the label table.

``.sens`` layout (little-endian, ScanNet SensReader format version 4):
    header: uint32 version, uint64 name length + name bytes, 4 float32 4x4 matrices (colour intrinsics,
    colour extrinsics, depth intrinsics, depth extrinsics), int32 colour compression (-1 unknown, 0 raw,
    1 png, 2 jpeg), int32 depth compression (-1 unknown, 0 raw uint16, 1 zlib uint16, 2 occi),
    uint32 colour width, height, depth width, height, float32 depth shift (units per metre), uint64 frame count;
    per frame: float32 4x4 camera-to-world, uint64 colour and depth timestamps, uint64 colour and depth byte
    sizes, then the two payloads. (IMU records may follow; they are not read.)
Label images: ``<scene>_2d-label-filt.zip`` holds ``label-filt/<frame>.png`` (uint16 raw label ids of
``scannetv2-labels.combined.tsv``); ``<scene>_2d-instance-filt.zip`` holds ``instance-filt/<frame>.png``
(object id + 1, 0 = none).
"""

from __future__ import annotations

import csv
import io
import struct
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ..classes import SCANNET20
from ..errors import BadInputError
from ..io.atomic import atomic_path, write_bytes_atomic, write_text_atomic
from ..io.images import decode_image, decode_rgb8, encode_jpeg, encode_png, read_depth_png
from .layout import read_color, read_matrix

SENS_VERSION = 4
COLOR_COMPRESSION = {-1: "unknown", 0: "raw", 1: "png", 2: "jpeg"}
DEPTH_COMPRESSION = {-1: "unknown", 0: "raw_ushort", 1: "zlib_ushort", 2: "occi_ushort"}
SCANNET_DEPTH_SHIFT = 1000.0  # ScanNet's raw depth units per metre (its sensor's millimetres)

# NYU40 ids of the ScanNet-20 benchmark classes, in the class table's order (ScanNet VALID_CLASS_IDS)
NYU40_OF_SCANNET20 = (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39)
SCANNET20_OF_NYU40 = {nyu: i + 1 for i, nyu in enumerate(NYU40_OF_SCANNET20)}
assert len(NYU40_OF_SCANNET20) == len(SCANNET20)


@dataclass
class SensHeader:
    sensor_name: str
    intrinsic_color: np.ndarray  # [4, 4]
    extrinsic_color: np.ndarray
    intrinsic_depth: np.ndarray
    extrinsic_depth: np.ndarray
    color_compression: str
    depth_compression: str
    color_width: int
    color_height: int
    depth_width: int
    depth_height: int
    depth_shift: float
    num_frames: int


@dataclass
class SensFrame:
    index: int
    camera_to_world: np.ndarray  # [4, 4] float64
    color_bytes: bytes
    depth_bytes: bytes


class SensReader:
    """Streams a ``.sens`` file frame by frame (constant memory)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise BadInputError(self.path, "file not found")
        with open(self.path, "rb") as fh:
            self.header = self._read_header(fh)
            self._frames_offset = fh.tell()

    def _read(self, fh, n: int, what: str) -> bytes:
        data = fh.read(n)
        if len(data) != n:
            raise BadInputError(self.path, f"truncated .sens file (while reading {what})")
        return data

    def _read_header(self, fh) -> SensHeader:
        (version,) = struct.unpack("<I", self._read(fh, 4, "version"))
        if version != SENS_VERSION:
            raise BadInputError(self.path, f"not a ScanNet .sens v{SENS_VERSION} file (version field {version})")
        (strlen,) = struct.unpack("<Q", self._read(fh, 8, "header"))
        if strlen > 4096:
            raise BadInputError(self.path, "corrupt .sens header (sensor name too long)")
        name = self._read(fh, strlen, "header").decode("utf-8", "replace")
        mats = np.frombuffer(self._read(fh, 4 * 64, "header"), dtype="<f4").reshape(4, 4, 4).astype(np.float64)
        cc, dc = struct.unpack("<ii", self._read(fh, 8, "header"))
        cw, ch, dw, dh = struct.unpack("<IIII", self._read(fh, 16, "header"))
        (shift,) = struct.unpack("<f", self._read(fh, 4, "header"))
        (n,) = struct.unpack("<Q", self._read(fh, 8, "header"))
        if cc not in COLOR_COMPRESSION or dc not in DEPTH_COMPRESSION:
            raise BadInputError(self.path, f"corrupt .sens header (compression codes {cc}, {dc})")
        return SensHeader(
            name,
            mats[0],
            mats[1],
            mats[2],
            mats[3],
            COLOR_COMPRESSION[cc],
            DEPTH_COMPRESSION[dc],
            cw,
            ch,
            dw,
            dh,
            float(shift),
            int(n),
        )

    def frames(self, every: int = 1) -> Iterator[SensFrame]:
        """Frames 0, every, 2*every, ... (the payloads of the others are seeked over, not read)."""
        size = self.path.stat().st_size
        with open(self.path, "rb") as fh:
            fh.seek(self._frames_offset)
            for i in range(self.header.num_frames):
                what = f"frame {i}"
                pose = np.frombuffer(self._read(fh, 64, what), dtype="<f4").reshape(4, 4).astype(np.float64)
                _, _, csize, dsize = struct.unpack("<QQQQ", self._read(fh, 32, what))
                if csize > (1 << 31) or dsize > (1 << 31):
                    raise BadInputError(self.path, f"corrupt .sens file (frame {i} payload sizes)")
                if i % every:
                    if fh.tell() + csize + dsize > size:
                        raise BadInputError(self.path, f"truncated .sens file (while reading {what})")
                    fh.seek(csize + dsize, 1)
                    continue
                yield SensFrame(i, pose, self._read(fh, csize, what), self._read(fh, dsize, what))

    def decode_color(self, frame: SensFrame) -> np.ndarray:
        """RGB uint8 [H, W, 3]."""
        h = self.header
        if h.color_compression == "raw":
            img = np.frombuffer(frame.color_bytes, np.uint8)
            if img.size != h.color_width * h.color_height * 3:
                raise BadInputError(self.path, f"frame {frame.index}: raw colour has the wrong size")
            return img.reshape(h.color_height, h.color_width, 3).copy()
        return decode_rgb8(frame.color_bytes, self.path, f"colour of frame {frame.index}")

    def decode_depth(self, frame: SensFrame) -> np.ndarray:
        """Depth in metres, float32 [Hd, Wd] (0 = invalid)."""
        h = self.header
        if h.depth_compression == "zlib_ushort":
            try:
                raw = zlib.decompress(frame.depth_bytes)
            except zlib.error as exc:
                raise BadInputError(self.path, f"frame {frame.index}: corrupt zlib depth ({exc})") from exc
        elif h.depth_compression == "raw_ushort":
            raw = frame.depth_bytes
        else:
            raise BadInputError(self.path, f"depth compression {h.depth_compression!r} is not supported")
        d = np.frombuffer(raw, dtype="<u2")
        if d.size != h.depth_width * h.depth_height:
            raise BadInputError(
                self.path, f"frame {frame.index}: depth has {d.size} values, expected {h.depth_width}x{h.depth_height}"
            )
        return d.reshape(h.depth_height, h.depth_width).astype(np.float32) / h.depth_shift


def write_sens(
    path: str | Path,
    colors: list[np.ndarray],
    depths_m: list[np.ndarray],
    poses: list[np.ndarray],
    k_color: np.ndarray,
    k_depth: np.ndarray,
    depth_shift: float = SCANNET_DEPTH_SHIFT,
    jpeg_quality: int = 95,
) -> None:
    """Write a ``.sens`` file (JPEG colour, zlib uint16 depth). colors: RGB uint8 [H,W,3]; k_*: [3,3] or [4,4]."""

    def k4(k):
        m = np.eye(4)
        m[:3, :3] = np.asarray(k, float)[:3, :3]
        return m

    ch, cw = colors[0].shape[:2]
    dh, dw = depths_m[0].shape
    name = b"siu3r-synthetic"
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(struct.pack("<IQ", SENS_VERSION, len(name)) + name)
        for m in (k4(k_color), np.eye(4), k4(k_depth), np.eye(4)):
            fh.write(np.asarray(m, "<f4").tobytes())
        fh.write(struct.pack("<iiIIIIfQ", 2, 1, cw, ch, dw, dh, depth_shift, len(colors)))
        for i, (rgb, dep, pose) in enumerate(zip(colors, depths_m, poses)):
            jpg = encode_jpeg(rgb, jpeg_quality)
            units = np.round(np.nan_to_num(dep, nan=0, posinf=0) * depth_shift)
            units[(units < 0) | (units > 65535)] = 0
            dz = zlib.compress(units.astype("<u2").tobytes())
            fh.write(np.asarray(pose, "<f4").tobytes())
            fh.write(struct.pack("<QQQQ", i, i, len(jpg), len(dz)))
            fh.write(jpg)
            fh.write(dz)


# ----------------------------------------------------------------------------- labels
def read_label_table(path: str | Path) -> dict[int, int]:
    """``scannetv2-labels.combined.tsv`` -> {raw label id: ScanNet-20 semantic id (0 = not in the 20)}."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(path, "label table not found (scannetv2-labels.combined.tsv)")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh, delimiter="\t"))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise BadInputError(path, f"cannot parse label table ({exc})") from exc
    if not rows or "id" not in rows[0] or "nyu40id" not in rows[0]:
        raise BadInputError(path, "label table needs tab-separated 'id' and 'nyu40id' columns")
    out = {}
    for r in rows:
        try:
            out[int(r["id"])] = SCANNET20_OF_NYU40.get(int(r["nyu40id"]), 0)
        except (TypeError, ValueError):
            continue  # rows without a numeric id/nyu40id are unlabelled
    return out


def write_label_table(path: str | Path, entries: list[tuple[int, str, int, str]]) -> None:
    """Write a minimal label table: (raw id, raw category, nyu40 id, nyu40 class) rows."""
    lines = ["id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyuClass\tnyu40class"]
    for rid, name, nyu, nyu_name in entries:
        lines.append(f"{rid}\t{name}\t{name}\t1\t{nyu}\t0\t{nyu_name}\t{nyu_name}")
    write_text_atomic(path, "\n".join(lines) + "\n")


def map_labels(raw: np.ndarray, table: dict[int, int]) -> np.ndarray:
    """Raw label image -> ScanNet-20 semantic ids (unknown ids -> 0)."""
    lut_size = int(max(max(table, default=0), int(raw.max(initial=0)))) + 1
    lut = np.zeros(lut_size, dtype=np.int64)
    for k, v in table.items():
        if k >= 0:
            lut[k] = v
    return lut[raw.astype(np.int64)]


class LabelSource:
    """2-D label images of one scene, from the release zips or extracted ``label-filt/`` ``instance-filt/``."""

    def __init__(self, scene_dir: Path, scene: str):
        self.sources: dict[str, object] = {}
        for kind in ("label-filt", "instance-filt"):
            z = scene_dir / f"{scene}_2d-{kind}.zip"
            d = scene_dir / kind
            if z.is_file():
                try:
                    zf = zipfile.ZipFile(z)
                except zipfile.BadZipFile as exc:
                    raise BadInputError(z, f"corrupt zip ({exc})") from exc
                names = {Path(n).stem: n for n in zf.namelist() if n.endswith(".png")}
                self.sources[kind] = (z, zf, names)
            elif d.is_dir():
                self.sources[kind] = (d, None, None)
            else:
                raise BadInputError(z, f"label archive not found (nor an extracted folder {d.name}/)")

    def read(self, kind: str, frame: int) -> np.ndarray:
        src, zf, names = self.sources[kind]
        if zf is None:
            p = Path(src) / f"{frame}.png"
            if not p.is_file():
                raise BadInputError(p, "label image missing")
            data = np.fromfile(str(p), np.uint8)
            where = p
        else:
            if str(frame) not in names:
                raise BadInputError(src, f"no {kind}/{frame}.png in the archive")
            try:
                data = np.frombuffer(zf.read(names[str(frame)]), np.uint8)
            except (zipfile.BadZipFile, zlib.error, OSError) as exc:
                raise BadInputError(src, f"corrupt member {names[str(frame)]} ({exc})") from exc
            where = f"{src}:{names[str(frame)]}"
        img = decode_image(data, where, "label image")
        if img.ndim != 2:
            raise BadInputError(where, "cannot decode label image (expected a single-channel PNG)")
        return img

    def close(self) -> None:
        for _, zf, _ in self.sources.values():
            if zf is not None:
                zf.close()


def write_label_zip(path: str | Path, kind: str, images: dict[int, np.ndarray]) -> None:
    """Write ``<kind>/<frame>.png`` members (uint16 for label-filt, uint8 for instance-filt)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for fid, img in sorted(images.items()):
            zf.writestr(f"{kind}/{fid}.png", encode_png(img))
    write_bytes_atomic(path, buf.getvalue())


# ----------------------------------------------------------------------------- exported folders
class ExportedFrames:
    """An already exported scene: ``color/<i>.jpg``, ``depth/<i>.png`` (uint16, ``SCANNET_DEPTH_SHIFT`` units per metre), ``pose/<i>.txt``,
    ``intrinsic/intrinsic_color.txt`` and ``intrinsic/intrinsic_depth.txt``."""

    def __init__(self, scene_dir: Path, depth_shift: float = SCANNET_DEPTH_SHIFT):
        self.dir = scene_dir
        for sub in ("color", "depth", "pose", "intrinsic"):
            if not (scene_dir / sub).is_dir():
                raise BadInputError(scene_dir / sub, "missing folder of an exported scene")
        self.k_color = read_matrix(scene_dir / "intrinsic" / "intrinsic_color.txt")
        kd = scene_dir / "intrinsic" / "intrinsic_depth.txt"
        self.k_depth = read_matrix(kd) if kd.is_file() else None
        self.depth_shift = depth_shift
        self.ids = sorted(int(p.stem) for p in (scene_dir / "color").iterdir() if p.stem.isdigit())

    def pose(self, i: int) -> np.ndarray:
        return read_matrix(self.dir / "pose" / f"{i}.txt")

    def color(self, i: int) -> np.ndarray:
        return read_color(self.dir / "color" / f"{i}.jpg")

    def depth(self, i: int) -> np.ndarray:
        return read_depth_png(self.dir / "depth" / f"{i}.png", uint16_only=False).astype(np.float32) / self.depth_shift
