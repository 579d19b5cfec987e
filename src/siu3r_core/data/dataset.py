"""Torch dataset over the processed layout, and its collate function.

Item (a dict; Vc context views, Vt target views, M segments, T referral texts):
    scene: str; context_ids [Vc] / target_ids [Vt]: frame ids (lists of int)
    context_images [Vc,3,H,W] float32 in [0,1]; context_intrinsics [Vc,3,3] normalised (row 0 / W, row 1 / H)
    context_extrinsics [Vc,4,4] camera-to-world relative to context view 1 (view 1 is the identity)
    context_depths [Vc,H,W] metres (0 invalid)
    context_semantic / context_instance / context_panoptic [Vc,H,W] int64 (semantic 0..20; panoptic 1000*s + i)
    target_* : the same for the target views (targets include the contexts, as in the reference)
    mask_classes [M] int64 model index 0..19; mask_targets [M,Vc,H,W] bool; mask_ids [M] int64 panoptic-style
        id (1000*semantic + instance; stuff rows carry instance 0): one row per stuff class present (all its
        pixels) and one per thing instance over all context views
    optional (refer=True): text [T] strings, text_target_index [T] int64 rows into mask_classes/mask_targets
        (with ``pairs_file="val_refer_pair.json"``: contexts only, T = 1, the entry's object)
Training draws (reference §5.3): context 1 at random, context 2 10..100 positions later with 0.3 < IoU < 0.8,
2 extra targets strictly between; validation reads ``val_pair.json``.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from ..classes import PANOPTIC_ID_DIVISOR, SCANNET20
from ..errors import BadInputError
from ..types import normalised_intrinsics
from . import layout
from .pairs import NoValidPairError, PairRules, sample_training_views

_STUFF = set(SCANNET20.stuff_ids)


def relative_extrinsics(c2w: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Poses [V,4,4] expressed in the frame of the camera ``ref`` [4,4]: inv(ref) @ c2w."""
    r, t = ref[:3, :3], ref[:3, 3]
    inv = np.eye(4)
    inv[:3, :3], inv[:3, 3] = r.T, -r.T @ t
    return inv[None] @ c2w


def video_mask_targets(semantic: np.ndarray, instance: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Video-level segments over V views.

    Args:
        semantic, instance: [V,H,W] ints.
    Returns:
        classes [M] (model index = semantic - 1), masks [M,V,H,W] bool, ids [M] (1000*semantic + instance).
        Stuff: one row per class (instance ids ignored). Things: one row per instance id, class = the
        instance's majority semantic. Rows sorted by id.
    """
    rows = []
    for s in sorted(_STUFF):
        m = semantic == s
        if m.any():
            rows.append((s * PANOPTIC_ID_DIVISOR, s, m))
    thing = (instance > 0) & (semantic > 0) & ~np.isin(semantic, list(_STUFF))
    for i in np.unique(instance[thing]).tolist():
        m = thing & (instance == i)
        vals, counts = np.unique(semantic[m], return_counts=True)
        s = int(vals[counts.argmax()])
        rows.append((s * PANOPTIC_ID_DIVISOR + i, s, m))
    rows.sort(key=lambda r: r[0])
    v, h, w = semantic.shape
    if not rows:
        return np.zeros(0, np.int64), np.zeros((0, v, h, w), bool), np.zeros(0, np.int64)
    return (
        np.array([r[1] - 1 for r in rows], np.int64),
        np.stack([r[2] for r in rows]),
        np.array([r[0] for r in rows], np.int64),
    )


class ProcessedScanNet(Dataset):
    """Context/target samples from a processed dataset (the authors' ScanNet layout or our synthetic rooms).

    Args:
        root: dataset folder (holding ``train/``, ``val/`` and the json files).
        split: "train" (random draws by the authors' recipe) or "val" (pairs from ``val_pair.json``).
        rules: training pair rules. num_extra_targets: override the number of extra targets (train only).
        refer: add referral texts when ``<split>_refer_seg_data.json`` exists.
        seed: base seed of the training draws (None = fresh randomness).
        max_retries: bounded retries (other scenes / pairs) when a draw fails or a frame is unreadable.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        rules: PairRules | None = None,
        refer: bool = False,
        seed: int | None = 0,
        max_retries: int = 10,
        pairs_file: str = layout.VAL_PAIR_FILE,
    ):
        if split not in ("train", "val", "test"):
            raise BadInputError(None, f"split must be train, val or test, got {split!r}")
        self.root = Path(root)
        self.split = split
        self.rules = rules or PairRules()
        self.seed = seed
        self.max_retries = max_retries
        self._draw = 0
        self._bad: dict[str, set[int]] = {}
        self.scenes = layout.list_scenes(self.root, "val" if split == "test" else split)
        self.scene_dir = self.root / ("val" if split == "test" else split)
        if not self.scenes:
            raise BadInputError(self.scene_dir, "no scenes")
        self.pairs: list[dict] = []
        if split != "train":
            data = layout.read_json(self.root / pairs_file)
            if not isinstance(data, list):
                raise BadInputError(self.root / pairs_file, "must be a JSON list of pairs")
            names = set(self.scenes)
            for n, p in enumerate(data):
                if isinstance(p, dict) and {"scene_name", "context_views_id", "context_objects"} <= set(p):
                    # val_refer_pair.json: contexts only, one referred object per entry
                    refer = True
                    p = {
                        "scan": p["scene_name"],
                        "context_ids": p["context_views_id"],
                        "target_ids": sorted(p["context_views_id"]),
                        "refer_object": int(p["context_objects"]),
                    }
                if not isinstance(p, dict) or not {"scan", "context_ids", "target_ids"} <= set(p):
                    raise BadInputError(self.root / pairs_file, f"entry {n} lacks scan/context_ids/target_ids")
                if p["scan"] in names:
                    self.pairs.append(p)
            if not self.pairs:
                raise BadInputError(self.root / pairs_file, "no pair refers to an existing scene")
        self.refer = None
        if refer:  # (also switched on by a val_refer_pair.json pairs file)
            p = self.root / layout.refer_seg_file("val" if split == "test" else split)
            self.refer = layout.read_json(p) if p.is_file() else None
        self._frames: dict[str, list[int]] = {}
        self._iou: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.scenes) if self.split == "train" else len(self.pairs)

    # ------------------------------------------------------------------ sampling
    def _scene(self, name: str) -> layout.SceneDir:
        return layout.SceneDir(self.scene_dir / name)

    def _frame_ids(self, name: str) -> list[int]:
        if name not in self._frames:
            self._frames[name] = self._scene(name).frame_ids()
        bad = self._bad.get(name, set())
        return [f for f in self._frames[name] if f not in bad]

    def _draw_views(self, name: str, rng: np.random.Generator) -> tuple[list[int], list[int]]:
        if name not in self._iou:
            self._iou[name] = self._scene(name).iou().numpy()
        iou = self._iou[name]
        ids = [f for f in self._frame_ids(name) if f < iou.shape[0]]
        return sample_training_views(iou, ids, rng, self.rules)

    def _rng(self, idx: int) -> np.random.Generator:
        self._draw += 1
        if self.seed is None:
            return np.random.default_rng()
        return np.random.default_rng([self.seed, idx, self._draw])

    def __getitem__(self, idx: int) -> dict[str, Any]:
        last: Exception | None = None
        offset = 0  # train: a bad frame redraws in the same scene, a scene without a valid pair moves on
        for attempt in range(self.max_retries + 1):
            if self.split == "train":
                name = self.scenes[(idx + offset) % len(self.scenes)]
                try:
                    ctx, tgt = self._draw_views(name, self._rng(idx))
                except NoValidPairError as exc:
                    last = BadInputError(self.scene_dir / name, str(exc))
                    offset += 1
                    continue
            else:
                p = self.pairs[(idx + attempt) % len(self.pairs)]
                name, ctx, tgt = p["scan"], [int(v) for v in p["context_ids"]], [int(v) for v in p["target_ids"]]
            try:
                return self.load_sample(name, ctx, tgt, (p.get("refer_object") if self.split != "train" else None))
            except BadInputError as exc:
                last = exc
                warnings.warn(f"skipping sample ({name} {ctx}): {exc}", RuntimeWarning, stacklevel=2)
                sd = self._scene(name)
                hit = [
                    f
                    for f in set(ctx) | set(tgt)
                    if exc.path
                    in {str(q) for q in (sd.color_path(f), sd.depth_path(f), sd.extrinsic_path(f), sd.panoptic_path(f))}
                ]
                for f in hit:
                    self._bad.setdefault(name, set()).add(f)
                if not hit:
                    offset += 1
        raise BadInputError(
            getattr(last, "path", None),
            f"no usable sample after {self.max_retries + 1} attempts (last error: {getattr(last, 'reason', last)})",
        )

    # ------------------------------------------------------------------ loading
    def _views(self, sd: layout.SceneDir, ids: list[int], k_pix: np.ndarray) -> dict[str, np.ndarray]:
        imgs, deps, exts, sems, inss = [], [], [], [], []
        for f in ids:
            rgb = sd.color(f)
            dep = sd.depth(f)
            sem, ins = sd.panoptic(f)
            if dep.shape != rgb.shape[:2] or sem.shape != rgb.shape[:2]:
                raise BadInputError(
                    sd.depth_path(f), f"size {dep.shape} / panoptic {sem.shape} differs from colour {rgb.shape[:2]}"
                )
            imgs.append(rgb)
            deps.append(dep)
            exts.append(sd.extrinsic(f))
            sems.append(sem)
            inss.append(ins)
        h, w = imgs[0].shape[:2]
        if any(i.shape[:2] != (h, w) for i in imgs):
            raise BadInputError(sd.path, "views of one sample have different sizes")
        k = normalised_intrinsics(torch.from_numpy(k_pix), w, h).numpy()
        return {
            "images": np.stack(imgs),
            "depths": np.stack(deps),
            "extrinsics": np.stack(exts),
            "semantic": np.stack(sems),
            "instance": np.stack(inss),
            "intrinsics": np.stack([k] * len(ids)),
        }

    def load_sample(
        self, name: str, context_ids: list[int], target_ids: list[int], refer_object: int | None = None
    ) -> dict[str, Any]:
        """Build one item for explicit frame ids (see the module docstring for the keys).

        ``refer_object`` (an instance id, from ``val_refer_pair.json``) restricts the texts to that object.
        """
        sd = self._scene(name)
        k_pix = sd.intrinsics()
        ctx = self._views(sd, context_ids, k_pix)
        tgt = self._views(sd, target_ids, k_pix)
        ref = ctx["extrinsics"][0].copy()
        item: dict[str, Any] = {"scene": name, "context_ids": list(context_ids), "target_ids": list(target_ids)}
        for prefix, v in (("context", ctx), ("target", tgt)):
            item[f"{prefix}_images"] = torch.from_numpy(v["images"]).permute(0, 3, 1, 2).float() / 255.0
            item[f"{prefix}_intrinsics"] = torch.from_numpy(v["intrinsics"]).float()
            item[f"{prefix}_extrinsics"] = torch.from_numpy(relative_extrinsics(v["extrinsics"], ref)).float()
            item[f"{prefix}_depths"] = torch.from_numpy(v["depths"]).float()
            item[f"{prefix}_semantic"] = torch.from_numpy(v["semantic"]).long()
            item[f"{prefix}_instance"] = torch.from_numpy(v["instance"]).long()
            item[f"{prefix}_panoptic"] = item[f"{prefix}_semantic"] * PANOPTIC_ID_DIVISOR + item[f"{prefix}_instance"]
        classes, masks, ids = video_mask_targets(ctx["semantic"], ctx["instance"])
        item["mask_classes"] = torch.from_numpy(classes)
        item["mask_targets"] = torch.from_numpy(masks)
        item["mask_ids"] = torch.from_numpy(ids)
        if self.refer is not None:
            texts, rows = [], []
            objects = self.refer.get(name, {}).get("objects", {})
            rng = np.random.default_rng(None if self.seed is None else [self.seed, len(name), *context_ids])
            for r, mid in enumerate(ids.tolist()):
                inst = mid % PANOPTIC_ID_DIVISOR
                if refer_object is not None and inst != refer_object:
                    continue
                obj = objects.get(str(inst)) if inst else None
                if obj and obj.get("text"):
                    t = obj["text"]
                    texts.append(t[int(rng.integers(len(t)))] if self.split == "train" else t[0])
                    rows.append(r)
            if refer_object is not None and not texts:
                raise BadInputError(
                    self.root / layout.VAL_REFER_PAIR_FILE,
                    f"object {refer_object} of {name} has no text or is not in views {context_ids}",
                )
            item["text"] = texts
            item["text_target_index"] = torch.tensor(rows, dtype=torch.long)
        return item


_VARIABLE = {
    "mask_classes",
    "mask_targets",
    "mask_ids",
    "text",
    "text_target_index",
    "scene",
    "context_ids",
    "target_ids",
}


def collate(batch: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack per-view tensors into [B, V, ...] (same view counts and image size required); variable-size fields
    (mask_*, text, text_target_index) and names/ids stay lists of length B."""
    if not batch:
        raise ValueError("empty batch")
    out: dict[str, Any] = {}
    for key in batch[0]:
        vals = [b[key] for b in batch]
        if key in _VARIABLE or not isinstance(vals[0], torch.Tensor):
            out[key] = vals
            continue
        shapes = {tuple(v.shape) for v in vals}
        if len(shapes) != 1:
            raise ValueError(f"cannot batch {key!r}: shapes differ {sorted(shapes)}")
        out[key] = torch.stack(vals)
    return out
