"""Byte-level fingerprint of what the real `siu3r` commands write, to show that a refactor changes no output.

    python benchmarks/compare_outputs.py --out /tmp/outs --manifest ref.json          # record
    python benchmarks/compare_outputs.py --out /tmp/outs2 --compare ref.json           # check: exit 1 on a change
    python benchmarks/compare_outputs.py --src /path/to/other/checkout/src ...         # run another tree's code

The commands run in a fresh folder OUT, each a separate `python -m siu3r_cli` process (the CLI as users run it),
single-threaded (OMP_NUM_THREADS=1), on the shipped examples with the bundled tiny model:
  1. prepare synthetic --scenes 2 --val-scenes 1 --size 64 --frames 12 --seed 3      -> OUT/data
  2. infer examples/room1 (its intrinsics.json) with one --text query                -> OUT/room1
  3. edit remove --id I and edit recolor --id I --color #ff8000 on that bundle       -> OUT/remove, OUT/recolor
     (I = the bundle's largest instance, read from its scene.json)
  4. export the bundle in every format (mesh formats with 2 virtual views)           -> OUT/export/*
  5. eval --limit 1 on the synthetic val split (--precision exact)                    -> OUT/eval
The manifest maps each output file (path relative to OUT) to the sha256 of its normalised bytes, plus each
command's exit code and its --json result (normalised the same way).

Normalised, because they differ between two runs of the same code (found by running it twice):
  - OUT itself, the src/ folder of the code that ran (the bundled model's path in each bundle's provenance) and
    the repository root inside any text output (JSON strings, COLMAP/OBJ text) -> "<OUT>", "<SRC>", "<REPO>", so
    that two output folders or checkouts compare;
  - JSON keys that hold wall-clock times: any key in TIME_KEYS, and any key that ends in "_s" or "seconds"
    (durations of stages, e.g. "render_s" / "total_s" in a prepared scene's .complete), value -> "<time>";
    any file whose content is JSON counts, whatever its name (.complete);
  - torch.save zips (.pt, e.g. a scene's iou.pt): the zip's top folder is named after the temporary file of the
    atomic write, so each member is hashed by its name below that folder and its bytes;
  - the eval cache folder name (a hash of the evaluation's fingerprint, which holds the absolute --data path):
    eval/cache/<hex>/ -> eval/cache/<key>/ (the fingerprint.json inside is compared, paths normalised).
Everything else, images, PLY, safetensors and every other byte, is compared exactly.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOM = REPO / "examples" / "room1"
TEXT_QUERY = "the chair"
FORMATS = ("ply", "ply-dc", "instances", "points", "colmap", "nerfstudio", "mesh", "instance-meshes")
MESH_EXT = {"mesh": "mesh.ply", "ply": "scene.ply", "ply-dc": "scene_dc.ply", "points": "points.ply"}
TIME_KEYS = {"created", "created_at", "timestamp", "time", "date", "elapsed", "duration", "started", "finished"}
TEXT_SUFFIXES = {".json", ".txt", ".obj", ".mtl", ".tsv", ".csv", ".md", ".log"}


def _is_time_key(key: str) -> bool:
    k = key.lower()
    return k in TIME_KEYS or k.endswith("_s") or k.endswith("seconds")


Roots = tuple[tuple[Path, str], ...]  # (folder, the token that replaces it in text outputs)


def roots_of(out: Path, src: Path | None) -> Roots:
    """OUT, the src/ folder of the code that runs, the repository: longest first, as they nest."""
    return (out, "<OUT>"), (src or REPO / "src", "<SRC>"), (REPO, "<REPO>")


def _normalise_str(s: str, roots: Roots) -> str:
    for path, token in roots:
        s = s.replace(str(path.resolve()), token).replace(str(path), token)
    return s


def _normalise_json(value, roots: Roots):
    if isinstance(value, dict):
        return {k: "<time>" if _is_time_key(k) else _normalise_json(v, roots) for k, v in value.items()}
    if isinstance(value, list):
        return [_normalise_json(v, roots) for v in value]
    if isinstance(value, str):
        return _normalise_str(value, roots)
    return value


def normalised_bytes(path: Path, roots: Roots) -> bytes:
    data = path.read_bytes()
    if data.lstrip()[:1] in (b"{", b"["):
        try:
            return json.dumps(_normalise_json(json.loads(data), roots), sort_keys=True).encode()
        except ValueError:  # not JSON after all: compared as text or bytes
            pass
    if path.suffix == ".pt" and zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as z:
            return b"".join(
                info.filename.split("/", 1)[-1].encode() + b"\0" + z.read(info)
                for info in sorted(z.infolist(), key=lambda i: i.filename)
            )
    if path.suffix in TEXT_SUFFIXES:
        try:
            return _normalise_str(data.decode(), roots).encode()
        except UnicodeDecodeError:
            pass
    return data


def manifest_key(path: Path, out: Path) -> str:
    return re.sub(r"^eval/cache/[0-9a-f]+/", "eval/cache/<key>/", path.relative_to(out).as_posix())


class Runner:
    def __init__(self, out: Path, src: Path | None):
        self.out = out
        self.roots = roots_of(out, src)
        self.env = dict(
            os.environ,
            OMP_NUM_THREADS="1",
            NUMBA_NUM_THREADS="1",
            MKL_NUM_THREADS="1",
            OMP_WAIT_POLICY="PASSIVE",
            PYTHONHASHSEED="0",
        )
        if src is not None:  # another checkout's code first on the path (the editable install stays behind it)
            self.env["PYTHONPATH"] = os.pathsep.join([str(src), self.env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        self.results: dict[str, dict] = {}

    def __call__(self, name: str, *args: str) -> dict:
        cmd = [sys.executable, "-m", "siu3r_cli", *args, "--json"]
        print(f"[{name}] siu3r {' '.join(args)}", file=sys.stderr, flush=True)
        proc = subprocess.run(cmd, cwd=self.out, env=self.env, capture_output=True, text=True, stdin=subprocess.DEVNULL)
        if proc.returncode != 0:
            sys.exit(f"error: `siu3r {' '.join(args)}` exited {proc.returncode}:\n{proc.stderr[-3000:]}")
        result = json.loads(proc.stdout) if proc.stdout.strip() else None
        self.results[name] = {"rc": proc.returncode, "json": _normalise_json(result, self.roots)}
        return result


def largest_instance(bundle: Path) -> int:
    """The id of the instance with the most Gaussians (a stable choice for --id)."""
    instances = json.loads((bundle / "scene.json").read_text())["instances"]
    best = max(instances, key=lambda i: (i.get("num_gaussians", 0), -i["id"]))
    return int(best["id"])


def run_all(out: Path, src: Path | None) -> dict:
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    siu3r = Runner(out, src)
    siu3r(
        "prepare",
        "prepare",
        "synthetic",
        "--out",
        "data",
        "--scenes",
        "2",
        "--val-scenes",
        "1",
        "--size",
        "64",
        "--frames",
        "12",
        "--seed",
        "3",
    )
    siu3r(
        "infer",
        "infer",
        str(ROOM / "view1.jpg"),
        str(ROOM / "view2.jpg"),
        "--intrinsics",
        str(ROOM / "intrinsics.json"),
        "--text",
        TEXT_QUERY,
        "--out",
        "room1",
    )
    inst = str(largest_instance(out / "room1"))
    siu3r("edit-remove", "edit", "remove", "room1", "--id", inst, "--out", "remove")
    siu3r("edit-recolor", "edit", "recolor", "room1", "--id", inst, "--color", "#ff8000", "--out", "recolor")
    (out / "export").mkdir()
    for fmt in FORMATS:
        target = f"export/{MESH_EXT[fmt]}" if fmt in MESH_EXT else f"export/{fmt}"
        extra = ("--views", "2") if fmt in ("mesh", "instance-meshes") else ()
        siu3r(f"export-{fmt}", "export", "room1", "--format", fmt, "--out", target, *extra)
    siu3r("eval", "eval", "--data", "data", "--split", "val", "--limit", "1", "--precision", "exact", "--out", "eval")
    files = {
        manifest_key(p, out): hashlib.sha256(normalised_bytes(p, siu3r.roots)).hexdigest()
        for p in sorted(out.rglob("*"))
        if p.is_file()
    }
    return {"files": files, "commands": siu3r.results}


def compare(ref: dict, new: dict) -> list[str]:
    diffs = []
    for kind in ("files", "commands"):
        a, b = ref.get(kind, {}), new.get(kind, {})
        for key in sorted(set(a) | set(b)):
            if key not in b:
                diffs.append(f"{kind}: {key} missing now")
            elif key not in a:
                diffs.append(f"{kind}: {key} new (not in the reference)")
            elif a[key] != b[key]:
                what = "" if kind == "files" else f": {json.dumps(a[key])[:300]} -> {json.dumps(b[key])[:300]}"
                diffs.append(f"{kind}: {key} differs{what}")
    return diffs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="Working folder (replaced).")
    ap.add_argument("--manifest", type=Path, help="Write the manifest here (default OUT.manifest.json).")
    ap.add_argument("--compare", type=Path, metavar="REF_MANIFEST", help="Compare with a recorded manifest.")
    ap.add_argument("--src", type=Path, help="Run the code of this src/ folder (e.g. another worktree's).")
    args = ap.parse_args()
    out = args.out.resolve()
    manifest = run_all(out, args.src.resolve() if args.src else None)
    path = args.manifest or out.with_name(out.name + ".manifest.json")
    path.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    print(f"{len(manifest['files'])} files, {len(manifest['commands'])} commands; manifest: {path}")
    if args.compare:
        diffs = compare(json.loads(args.compare.read_text()), manifest)
        for d in diffs:
            print(d)
        print(f"{len(diffs)} differences against {args.compare}")
        sys.exit(1 if diffs else 0)


if __name__ == "__main__":
    main()
