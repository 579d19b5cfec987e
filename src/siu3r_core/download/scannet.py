"""``siu3r download scannet``: the authors' processed ScanNet from the Hub, only the scenes asked for, laid out
where ``siu3r eval`` / ``siu3r train`` look (``./data/scannet`` or ``$SIU3R_DATA``).

The repo tree is listed first. Two layouts are handled, since the repo's exact form could not be checked offline:
per-scene folders (``scannet/<split>/<scene>/color/...``: only our loader's files are fetched, see
:data:`SCENE_PARTS`) and archives (``scannet/<split>/<scene>.tar|.tar.gz|.tgz|.zip`` per scene, or one
``scannet/<split>.<ext>`` for the split). The JSON files are taken from ``scannet/`` or the repo root.

Every file is checked against the Hub's size and hash (LFS SHA-256 or git blob SHA-1) and retried with backoff on
connection errors, stalls, 5xx and 429. The pair/referral JSON files are installed first; the bytes still to fetch
are announced (and checked against the free space) before the first scene byte. A scene is assembled in
``<dest>/.siu3r-partial/`` (files there survive a kill and are reused), checked with our own loader, then renamed
into ``<dest>/<split>/<scene>``; the finished dataset is opened with :class:`ProcessedScanNet` before it is recorded.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import posixpath
import shutil
import tarfile
import threading
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from ..errors import BadInputError, ParameterError
from ..io.atomic import replace_directory
from .cache import Cache
from .errors import DownloadError, NetworkError
from .hub import Hub, RemoteFile
from .registry import Entry
from .space import check_free, disk_errors, human_bytes
from .transfer import Progress, discard, fetch, finish_part

SCENE_PARTS = ("color/", "depth/", "extrinsic/", "panoptic/")  # instance/, semantic/, iou.png: never read
SCENE_FILES = ("intrinsic.txt", "iou.pt")
META_FILES = {
    "val": ("val_pair.json", "val_refer_pair.json", "val_refer_seg_data.json"),
    "train": ("train_refer_seg_data.json",),
}
REQUIRED_META = {"val": ("val_pair.json",), "train": ()}
ARCHIVE_EXTS = (".tar.gz", ".tgz", ".tar", ".zip")
PARTIAL_DIR = ".siu3r-partial"
WORKERS = 8


def _archive_stem(name: str) -> str | None:
    base = posixpath.basename(name)
    for ext in ARCHIVE_EXTS:
        if base.endswith(ext):
            return base[: -len(ext)]
    return None


def _wanted(rel: str) -> bool:
    return rel in SCENE_FILES or rel.startswith(SCENE_PARTS)


class _Shared:
    """Thread-safe fan-in of per-file progress into one bar per scene."""

    def __init__(self, parent: Progress | None):
        self.parent, self.lock = parent, threading.Lock()

    def start(self, label, total, done):
        pass

    def advance(self, n):
        if self.parent is not None:
            with self.lock:
                self.parent.advance(n)

    def finish(self):
        pass


def _file_ok(path: Path, f: RemoteFile) -> bool:
    """An already-staged file is reused only when its size and hash still match the listing."""
    if not path.is_file() or path.stat().st_size != f.size:
        return False
    data = path.read_bytes()
    if f.sha256:
        return hashlib.sha256(data).hexdigest() == f.sha256
    return f.blob_id is None or hashlib.sha1(f"blob {len(data)}\0".encode() + data).hexdigest() == f.blob_id


def _fetch_file(hub: Hub, f: RemoteFile, target: Path, progress: Progress | None, note=None) -> int:
    """Fetch one listed file to ``target`` (reused when already there and matching); returns the bytes received."""
    if _file_ok(target, f):
        return 0
    got = fetch(
        f.url,
        target.with_name(target.name + ".part"),
        f.expected(),
        headers=hub.headers(),
        auth=hub.auth_header(),
        progress=progress,
        manual="{data} DIR",
        note=note,
        label=posixpath.basename(f.path),
    )
    finish_part(got.path, target)
    return got.received


def _safe_member(name: str) -> str | None:
    """Normalised relative member path, or None for absolute paths and ``..`` escapes."""
    name = name.replace("\\", "/")
    if name.startswith("/") or not name:
        return None
    norm = posixpath.normpath(name)
    if norm == "." or norm.startswith("../") or norm == ".." or "/../" in f"/{norm}/":
        return None
    return norm


def _safe_scene_name(name: str) -> bool:
    """A scene name from a listing or an archive is used as a folder name: one plain path component only."""
    return bool(name) and name not in (".", "..") and "/" not in name and "\\" not in name and "\0" not in name


def _scene_rel(member: str, split: str, scene: str | None) -> tuple[str, str] | None:
    """(scene, path inside the scene) of an archive member, or None when it is not a scene file we keep.

    ``scene`` is the archive's scene for a per-scene archive (members may or may not start with its name);
    for a whole-split archive the scene is the component after ``<split>/`` or the first one.
    """
    parts = member.split("/")
    if scene is not None:
        if scene in parts[:-1]:
            parts = parts[parts.index(scene) + 1 :]
        rel = "/".join(parts)
        return (scene, rel) if _wanted(rel) else None
    if split in parts[:-2]:
        parts = parts[parts.index(split) + 1 :]
    if len(parts) < 2:
        return None
    rel = "/".join(parts[1:])
    return (parts[0], rel) if _wanted(rel) else None


def _extract(archive: Path, split: str, scene: str | None, staging_root: Path, keep: set[str] | None) -> set[str]:
    """Extract the scene files of ``archive`` into ``staging_root/<scene>/`` (regular files only, no links, no
    path escapes). ``keep`` limits a whole-split archive to these scenes (None = all). Returns the scenes seen."""
    seen: set[str] = set()

    def put(name: str, opener) -> None:
        norm = _safe_member(name)
        hit = _scene_rel(norm, split, scene) if norm else None
        if hit is None:
            return
        sc, rel = hit
        seen.add(sc)
        if keep is not None and sc not in keep:
            return
        out = staging_root / sc / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        with opener() as src, open(tmp, "wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)
        os.replace(tmp, out)

    try:
        if archive.name.endswith(".zip"):
            with zipfile.ZipFile(archive) as zf:
                for info in zf.infolist():
                    is_link = (info.external_attr >> 16) & 0o170000 == 0o120000
                    if not info.is_dir() and not is_link:
                        put(info.filename, lambda info=info: zf.open(info))
        else:
            with tarfile.open(archive, "r:*") as tf:
                for m in tf:
                    if m.isfile():
                        put(m.name, lambda m=m: tf.extractfile(m))
    except (tarfile.TarError, zipfile.BadZipFile, EOFError, OSError) as exc:
        raise DownloadError(f"{archive.name}: cannot extract ({exc})") from None
    return seen


def check_scene(path: Path) -> int:
    """Open a scene with our loader (frame list, intrinsics, iou, first frame); returns its frame count."""
    from ..data.layout import SceneDir

    sd = SceneDir(path)
    ids = sd.frame_ids()
    if not ids:
        raise BadInputError(path, "scene has no frames")
    sd.intrinsics()
    sd.iou()
    f = ids[0]
    rgb, dep, (sem, _) = sd.color(f), sd.depth(f), sd.panoptic(f)
    sd.extrinsic(f)
    if dep.shape != rgb.shape[:2] or sem.shape != rgb.shape[:2]:
        raise BadInputError(path, f"frame {f}: colour {rgb.shape[:2]}, depth {dep.shape}, panoptic {sem.shape}")
    return len(ids)


def _install(staging: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    replace_directory(staging, target)


def _order(available: list[str], meta_dir: Path, split: str) -> list[str]:
    """Scenes of ``val_pair.json`` first (in its order), so ``--limit N`` gives scenes that eval can score."""
    from ..data.layout import read_json

    order: list[str] = []
    pairs = meta_dir / "val_pair.json"
    if split == "val" and pairs.is_file():
        with contextlib.suppress(BadInputError, TypeError, AttributeError):
            for p in read_json(pairs):
                s = p.get("scan") if isinstance(p, dict) else None
                if s in available and s not in order:
                    order.append(s)
    return order + [s for s in sorted(available) if s not in order]


def _present_offline(
    entry: Entry, dest: Path, split: str, scenes: list[str] | None, limit: int | None, cache: Cache
) -> dict[str, Any] | None:
    """Without the Hub: the summary of a request that ``dest`` already satisfies (None when it does not, or when
    that cannot be known offline, as for a whole split)."""
    if any(not (dest / name).is_file() for name in REQUIRED_META[split]):
        return None
    wanted = list(dict.fromkeys(scenes)) if scenes else None
    if wanted is None and limit:
        rec = cache.record(entry.name) or {}
        known = (
            (rec.get("splits") or {}).get(split, {}).get("scenes", []) if rec.get("path") == str(dest.resolve()) else []
        )
        ordered = _order(list(known), dest, split)
        wanted = ordered[:limit] if len(ordered) >= limit else None
    if not wanted:
        return None
    info: dict[str, int] = {}
    for scene in wanted:
        try:
            info[scene] = check_scene(dest / split / scene)
        except (BadInputError, OSError):
            return None
    return {
        "name": entry.name,
        "status": "present",
        "path": str(dest.resolve()),
        "split": split,
        "scenes": list(info),
        "frames": sum(info.values()),
        "bytes": 0,
        "total_bytes": 0,
        "layout": None,
        "revision": None,
        "check": _check_dataset(dest, split, list(info)),
        "seconds": 0.0,
    }


def download_scannet(
    entry: Entry,
    dest: Path,
    split: str = "val",
    scenes: list[str] | None = None,
    limit: int | None = None,
    *,
    force: bool = False,
    progress_factory=None,
    info=None,
    cache: Cache | None = None,
) -> dict[str, Any]:
    """Fetch a split (or some scenes of it) into ``dest``; returns a summary (also recorded in the manifest).

    Order: the repo is listed, the pair/referral JSON files are installed into ``dest`` first (so an aborted run
    never leaves scenes without ``val_pair.json``), the total bytes still to fetch are announced through ``info``
    and checked against the free space, then the scenes are fetched (each file retried with backoff).
    Offline (or with the Hub unreachable), a request whose scenes are all present already is a success.

    Args:
        scenes: scene ids to fetch (None = all, or the first ``limit``).
        progress_factory: ``(label, total_bytes) -> Progress`` for one bar per scene (None = silent).
        info: callable for one-line notes (None = silent).
    """
    if split not in META_FILES:
        raise ParameterError("split", f"{{split}} must be val or train, got {split!r}")
    if limit is not None and limit <= 0:
        raise ParameterError("limit", "{limit} must be positive")
    cache = cache or Cache()
    note = info or (lambda msg: None)
    dest = Path(dest)
    hub = Hub(entry.repo, entry.repo_type, entry.revision, "{data} DIR", target=None, note=note)
    sub = entry.subdir or "scannet"
    hub.shown = hub.page_url(sub)
    try:
        top_files, top_folders = hub.list(sub)
    except NetworkError as exc:
        local = None if force else _present_offline(entry, dest, split, scenes, limit, cache)
        if local is None:
            raise
        note(f"{entry.name}: the Hub is not reachable ({exc.why}); every asked scene is present in {dest}")
        return local
    root_files, _ = hub.list("")
    by_path = {f.path: f for f in top_files + root_files}
    staging_root = dest / PARTIAL_DIR
    meta_stage = staging_root / "meta"
    t0 = time.perf_counter()
    nbytes = 0
    meta_found: list[RemoteFile] = []
    for name in META_FILES[split]:
        f = by_path.get(f"{sub}/{name}") or by_path.get(name)
        if f is None:
            if name in REQUIRED_META[split]:
                raise DownloadError(f"{hub.page_url(sub)}: no {name} in {sub}/ or the repo root")
            note(f"note: {name} is not in the repo; skipped")
            continue
        meta_found.append(f)
    meta_todo = [f for f in meta_found if not _file_ok(dest / posixpath.basename(f.path), f)]
    if meta_todo:
        meta_bytes = sum(f.size for f in meta_todo)
        note(f"{entry.name}: pair/referral JSON first: {len(meta_todo)} files, {human_bytes(meta_bytes)}")
        check_free([(dest, meta_bytes, "pair/referral JSON")], entry.name)
    for f in meta_todo:  # installed first: scenes are never without val_pair.json
        nbytes += _fetch_file(hub, f, meta_stage / posixpath.basename(f.path), None, note)
        with disk_errors(dest, entry.name):
            os.replace(meta_stage / posixpath.basename(f.path), dest / posixpath.basename(f.path))

    split_dir = f"{sub}/{split}"
    sources: dict[str, tuple[str, Any]] = {}
    split_archive: RemoteFile | None = None
    if split_dir in top_folders:
        files, folders = hub.list(split_dir)
        for d in folders:
            if _safe_scene_name(posixpath.basename(d)):
                sources[posixpath.basename(d)] = ("folder", d)
        for f in files:
            stem = _archive_stem(f.path)
            if stem and _safe_scene_name(stem):
                sources.setdefault(stem, ("archive", f))
        layout = "per-scene folders" if any(k == "folder" for k, _ in sources.values()) else "per-scene archives"
    else:
        split_archive = next((by_path[p] for p in (f"{split_dir}{e}" for e in ARCHIVE_EXTS) if p in by_path), None)
        if split_archive is None:
            raise DownloadError(
                f"{hub.page_url(sub)}: neither a {split}/ folder nor a {split} archive "
                f"({', '.join(ARCHIVE_EXTS)}) in the repo"
            )
        layout = "split archive"

    scene_info: dict[str, int] = {}
    total = 0
    if split_archive is None:
        available = list(sources)
        if scenes:
            missing = [s for s in scenes if s not in sources]
            if missing:
                raise ParameterError(
                    "scenes",
                    f"{{scenes}} {missing[0]}: not in {split} (the repo has "
                    f"{len(available)} {split} scenes, e.g. "
                    f"{', '.join(sorted(available)[:3])})",
                )
            chosen = list(dict.fromkeys(scenes))
        else:
            chosen = _order(available, dest, split)
        chosen = chosen[:limit] if limit else chosen
        plan: list[tuple[str, str, Any]] = []
        for scene in chosen:
            target = dest / split / scene
            if target.is_dir() and not force:
                with contextlib.suppress(BadInputError):
                    scene_info[scene] = check_scene(target)
                    note(f"{scene}: present in {target}")
                    continue
            kind, src = sources[scene]
            if kind == "folder":
                files, _ = hub.list(src, recursive=True)
                rels = [(f, _safe_member(f.path[len(src) + 1 :])) for f in files]
                plan.append((scene, kind, [(f, rel) for f, rel in rels if rel is not None and _wanted(rel)]))
            else:
                plan.append((scene, kind, src))
        staged = sum(
            f.size
            for scene, kind, todo in plan
            if kind == "folder"
            for f, rel in todo
            if _staged_size_ok(staging_root / split / scene / rel, f)
        )
        total = sum(sum(f.size for f, _ in todo) if kind == "folder" else todo.size for _, kind, todo in plan)
        biggest = max([todo.size for _, kind, todo in plan if kind == "archive"] or [0])
        note(
            f"{entry.name}: {len(plan)} of {len(chosen)} asked {split} scenes to fetch: {human_bytes(total - staged)}"
            f" ({total - staged} bytes)" + (f", {human_bytes(staged)} already staged" if staged else "")
        )
        check_free(
            [
                (dest, total - staged, "scene files" if not biggest else "extracted scenes (at least)"),
                (cache.download_dir("scannet"), biggest, "largest archive (deleted after extraction)"),
            ],
            entry.name,
        )
        for scene, kind, src in plan:
            target = dest / split / scene
            staging = staging_root / split / scene
            if kind == "folder":
                todo = src
                prog = progress_factory(scene, sum(f.size for f, _ in todo)) if progress_factory else None
                shared = _Shared(prog)
                pool = ThreadPoolExecutor(WORKERS)
                try:
                    futs = [pool.submit(_fetch_file, hub, f, staging / rel, shared, note) for f, rel in todo]
                    nbytes += sum(fu.result() for fu in futs)
                except BaseException:  # Ctrl-C, SIGTERM or a failed file: do not fetch the rest of the queue
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
                finally:
                    if prog is not None:
                        prog.finish()
                pool.shutdown(wait=True)
            else:
                nbytes += _fetch_archive(hub, src, cache, progress_factory, scene, note)
                archive = cache.download_dir("scannet") / posixpath.basename(src.path)
                with disk_errors(staging, entry.name):
                    _extract(archive, split, scene, staging_root / split, None)
                archive.unlink()
            scene_info[scene] = check_scene(staging)
            with disk_errors(target, entry.name):
                _install(staging, target)
    else:
        total = split_archive.size
        note(f"{entry.name}: the {split} archive: {human_bytes(total)} ({total} bytes)")
        archive = cache.download_dir("scannet") / posixpath.basename(split_archive.path)
        check_free(
            [
                (archive, 0 if archive.is_file() else total, "split archive (deleted after extraction)"),
                (dest, total if not scenes else 0, "extracted scenes (at least)"),
            ],
            entry.name,
        )
        nbytes += _fetch_archive(hub, split_archive, cache, progress_factory, f"{split} archive", note)
        keep = set(scenes) if scenes else None
        with disk_errors(staging_root, entry.name):
            seen = _extract(archive, split, None, staging_root / split, keep)
        if scenes and set(scenes) - seen:
            raise ParameterError("scenes", f"{{scenes}} {sorted(set(scenes) - seen)[0]}: not in {split_archive.path}")
        chosen = list(dict.fromkeys(scenes)) if scenes else _order(sorted(seen), dest, split)
        chosen = chosen[:limit] if limit else chosen
        for scene in chosen:
            staging = staging_root / split / scene
            scene_info[scene] = check_scene(staging)
            with disk_errors(dest, entry.name):
                _install(staging, dest / split / scene)
        archive.unlink()

    shutil.rmtree(staging_root, ignore_errors=True)
    check = _check_dataset(dest, split, list(scene_info))
    rec = cache.record(entry.name) or {"name": entry.name, "kind": "dataset", "splits": {}}
    splits = dict(rec.get("splits") or {})
    prev = splits.get(split, {}) if rec.get("path") == str(dest.resolve()) else {}
    all_scenes = sorted(set(prev.get("scenes", [])) | set(scene_info))
    splits[split] = {"scenes": all_scenes, "frames": {**prev.get("frames", {}), **scene_info}}
    record = {
        "name": entry.name,
        "kind": "dataset",
        "source": hub.page_url(sub),
        "repo": entry.repo,
        "revision": hub.commit(),
        "layout": layout,
        "path": str(dest.resolve()),
        "splits": splits,
        "meta_files": {posixpath.basename(f.path): f.sha256 or f.blob_id for f in meta_found},
        "downloaded_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    with disk_errors(cache.manifest_path, entry.name):
        cache.put(entry.name, record)
    return {
        "name": entry.name,
        "status": "downloaded",
        "path": str(dest.resolve()),
        "split": split,
        "scenes": list(scene_info),
        "frames": sum(scene_info.values()),
        "bytes": nbytes,
        "total_bytes": total + sum(f.size for f in meta_todo),
        "layout": layout,
        "revision": hub.commit(),
        "check": check,
        "seconds": round(time.perf_counter() - t0, 3),
    }


def _staged_size_ok(path: Path, f: RemoteFile) -> bool:
    """A staged file of the right size (checked by hash when used): counted as not to fetch in the announcement."""
    try:
        return path.stat().st_size == f.size
    except OSError:
        return False


def _fetch_archive(hub: Hub, f: RemoteFile, cache: Cache, progress_factory, label: str, note=None) -> int:
    target = cache.download_dir("scannet") / posixpath.basename(f.path)
    if _file_ok(target, f):  # fetched by an earlier run that stopped before extracting it
        return 0
    part = target.with_name(target.name + ".part")
    prog = progress_factory(label, f.size) if progress_factory else None
    try:
        got = fetch(
            f.url,
            part,
            f.expected(),
            headers=hub.headers(),
            auth=hub.auth_header(),
            progress=_Shared(prog),
            manual="{data} DIR",
            note=note,
            label=label,
        )
    finally:
        if prog is not None:
            prog.finish()
    finish_part(got.path, target)
    return got.received


def _check_dataset(dest: Path, split: str, scenes: list[str]) -> str:
    """Open the result the way eval / train will and load one sample."""
    from ..data.dataset import ProcessedScanNet

    try:
        ds = ProcessedScanNet(dest, split, seed=0)
    except BadInputError as exc:
        if "no pair refers" in str(exc):
            return "no pair of val_pair.json uses the fetched scenes (eval will find nothing to score)"
        raise
    if split == "val":
        usable = [p for p in ds.pairs if p["scan"] in set(scenes)] if scenes else ds.pairs
        if not usable:
            return "no pair of val_pair.json uses the fetched scenes"
        p = usable[0]
        ds.load_sample(p["scan"], [int(v) for v in p["context_ids"]], [int(v) for v in p["target_ids"]])
        return f"ok: {len(ds.pairs)} val pairs over {len(ds.scenes)} scenes"
    return f"ok: {len(ds.scenes)} train scenes"


__all__ = ["download_scannet", "check_scene", "discard"]
