"""Referral accuracy with same-class distractors (issue 31): class name only vs the 3D relation resolver vs the
trained text module vs module + resolver, on synthetic rooms with 2-4 visible instances of the target class.

For each room (``data.synthetic.room.generate_room``) two context frames are rendered at the model's resolution;
every thing class with 2-4 instances seen in them gets relational sentences whose answer the generator's own
geometry decides (world frame, z up, independent of the resolver's estimate of up):

- "the <c> on the left / on the right": the instance whose view-0 pixels have the smallest / largest mean column,
  every instance of the class seen in view 0 and columns apart by >= 10% of the width;
- "the second <c> from the left / right" (3-4 instances, the same margin);
- "the <c> closest to / farthest from the camera": 3D distance of the box centre to camera 0, 15% margin;
- "the biggest / smallest / tallest <c>": box volume / top height, 20% / 15% margin;
- "the <c> next to the <a>": footprint gap <= 0.35 m to the only <a> of the room, every other <c> > 0.8 m from it;
- "the two <c>s" (exactly two seen): both.

Each sentence is answered four ways by one ``Predictor`` on the same images and ground-truth poses: (a) class
name only (today without a text module), (b) 3D resolver, (c) the trained text module alone, (d) module +
resolver. Scores: "picked" (the selection singles out the target among its class: ``picked_target``), Acc@0.5
(IoU of the selected mask with the target's ground-truth mask on the two context views >= 0.5) and the text mIoU
(mean of those IoUs, the quantity ``siu3r eval`` reports as context_text_miou). An
"oracle" row resolves the same sentences on the ground-truth instances (depth unprojected, true labels): the
resolver's own accuracy, free of segmentation errors, against picking the first instance of the class.

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benchmarks/bench_referral.py --rooms 40

``--checkpoint`` runs another model (a checkpoint without a trained text module answers (a) and (b) only), e.g.
the authors' layout with the golden fixture's deterministic weights (``large``; about 3 GB of RAM)::

    python tests/fixtures/official_siu3r/make_state_dict.py tests/fixtures/official_siu3r/manifest.json --out sd.pt
    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benchmarks/bench_referral.py --rooms 10 --threads 1 --checkpoint sd.pt
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import setup_threads  # noqa: E402


def room_sentences(scene, views, c2w0, size):
    """(sentence, kind, GT instance ids) for the room's ambiguous classes, from its own geometry (``views``: the
    rendered context frames, ``c2w0``: view 0's camera-to-world in the room's z-up frame)."""
    import numpy as np

    from siu3r_core.data.synthetic.referral import noun
    from siu3r_core.data.synthetic.room import footprint_distance

    h, w = size
    seen = {}
    for v in views:
        ids, counts = np.unique(v.instance[v.instance > 0], return_counts=True)
        for i, c in zip(ids.tolist(), counts.tolist()):
            seen[i] = seen.get(i, 0) + c
    objs = [o for o in scene.objects if seen.get(o.instance, 0) >= 0.004 * h * w * len(views)]
    cam = c2w0[:3, 3]
    out = []
    by_class = defaultdict(list)
    for o in objs:
        by_class[o.cls].append(o)
    counts_all = defaultdict(int)
    for o in scene.objects:
        counts_all[o.cls] += 1

    def box(o):
        pts = np.concatenate([p.corners() for p in o.parts])
        return pts.min(0), pts.max(0)

    for cls, group in by_class.items():
        if not 2 <= len(group) <= 4 or cls in ("wall", "floor"):
            continue
        nn = noun(cls)
        # lateral order in view 0 by the mean pixel column (every instance seen in view 0)
        v0 = views[0].instance
        cols = {}
        for o in group:
            ys, xs = np.nonzero(v0 == o.instance)
            if len(xs) >= 0.002 * h * w:
                cols[o.instance] = float(xs.mean())
        if len(cols) == len(group):
            order = sorted(cols, key=cols.get)
            gaps = np.diff([cols[i] for i in order])
            if gaps.min() >= 0.10 * w:
                out.append((f"the {nn} on the left", "left/right", [order[0]]))
                out.append((f"the {nn} on the right", "left/right", [order[-1]]))
                if len(order) >= 3:
                    out.append((f"the second {nn} from the left", "ordinal", [order[1]]))
                    out.append((f"the second {nn} from the right", "ordinal", [order[-2]]))
        dist = {o.instance: float(np.linalg.norm((sum(box(o)) / 2) - cam)) for o in group}
        ds = sorted(dist, key=dist.get)
        if dist[ds[1]] > 1.15 * dist[ds[0]]:
            out.append((f"the {nn} closest to the camera", "camera", [ds[0]]))
        if dist[ds[-1]] > 1.15 * dist[ds[-2]]:
            out.append((f"the {nn} farthest from the camera", "camera", [ds[-1]]))
        for word, key, margin in (
            ("biggest", lambda o: o.volume(), 0.2),
            ("smallest", lambda o: -o.volume(), 0.2),
            ("tallest", lambda o: float(box(o)[1][2]), 0.15),
        ):
            vals = sorted(group, key=key, reverse=True)
            a, b = abs(key(vals[0])), abs(key(vals[1]))
            if (a > (1 + margin) * b) if word != "smallest" else (b > (1 + margin) * a):
                out.append((f"the {word} {nn}", "size", [vals[0].instance]))
        for anchor in objs:
            if anchor.cls == cls or counts_all[anchor.cls] != 1 or anchor.cls in ("wall", "floor"):
                continue
            for o in group:
                if footprint_distance(o, anchor) <= 0.35 and all(
                    footprint_distance(p, anchor) > 0.8 for p in group if p is not o
                ):
                    out.append((f"the {nn} next to the {noun(anchor.cls)}", "next to", [o.instance]))
        if len(group) == 2:
            out.append((f"the two {nn}s", "count", sorted(o.instance for o in group)))
    return out


def picked_target(mask, inst, ids, cls_of) -> bool:
    """The selection singles out the target(s) among the same-class instances: every target covers a larger share
    of its pixels with the mask than any same-class distractor does (and at least 5%). Segmentation quality aside,
    this is what the sentence asked (Acc@0.5 also needs a good mask)."""

    cls = cls_of[ids[0]]
    share = {}
    for i, c in cls_of.items():
        if c != cls:
            continue
        g = inst == i
        if g.any():
            share[i] = float((mask & g).sum()) / float(g.sum())
    worst = min(share.get(i, 0.0) for i in ids)
    others = [v for i, v in share.items() if i not in ids]
    return bool(worst > max(others + [0.05]))


def oracle_geometry(views, k_px, poses, classes):
    """SceneGeometry of the ground truth: every pixel unprojected with its true depth and labels (view-0 frame)."""
    import numpy as np

    from siu3r_core.text.referral import scene_geometry

    pts, ins, sem = [], [], []
    kinv = np.linalg.inv(k_px)
    for v, c2w in zip(views, poses):
        h, w = v.depth.shape
        ys, xs = np.mgrid[0:h, 0:w]
        rays = np.stack([xs + 0.5, ys + 0.5, np.ones_like(xs)], -1).reshape(-1, 3) @ kinv.T
        p = rays * v.depth.reshape(-1, 1)
        ok = v.depth.reshape(-1) > 0
        pts.append((p @ c2w[:3, :3].T + c2w[:3, 3])[ok])
        ins.append(v.instance.reshape(-1)[ok])
        sem.append(v.semantic.reshape(-1)[ok])
    return scene_geometry(np.concatenate(pts), np.concatenate(ins), np.concatenate(sem), classes, np.asarray(poses))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--rooms", type=int, default=40, help="rooms to try (those without a 2-4 instance class add no sentence)"
    )
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--frames", type=str, default="0,5", help="the two context frames of each room's path")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None, help="also write the per-sentence records here")
    ap.add_argument(
        "--checkpoint",
        type=str,
        default=None,
        help="model file or name (default: the bundled tiny model); e.g. the authors' layout: the golden "
        "fixture's state dict saved by its make_state_dict.py --out",
    )
    ap.add_argument("--config", type=str, default=None, help="model config for checkpoints without one (default large)")
    args = ap.parse_args()
    setup_threads(args.threads)
    import numpy as np
    import torch

    torch.set_num_threads(args.threads)
    from siu3r_core.data.synthetic.generate import scene_seed
    from siu3r_core.data.synthetic.render import render_view
    from siu3r_core.data.synthetic.room import generate_room
    from siu3r_core.predictor import Predictor
    from siu3r_core.text.referral import resolve_referral

    pred = Predictor(args.checkpoint, config=args.config)
    h, w = pred.cfg.image_size
    frames = [int(f) for f in args.frames.split(",")]
    methods = {
        "a_class_name": (False, False),
        "b_resolver": (False, True),
        "c_text_module": (True, False),
        "d_module_resolver": (True, True),
    }
    has_module = pred.text_module_trained
    records = []
    t0 = time.perf_counter()
    for r in range(args.rooms):
        scene = generate_room(scene_seed(args.seed, r), f"bench{r:03d}", 30)
        poses_w = scene.extrinsics[frames]
        k = scene.intrinsics.copy()
        k[0] *= w
        k[1] *= h
        views = [render_view(scene, k, c2w, w, h) for c2w in poses_w]
        sents = room_sentences(scene, views, poses_w[0], (h, w))
        if not sents:
            continue
        texts = [s for s, _, _ in sents]
        ref_inv = np.linalg.inv(poses_w[0])
        poses = np.stack([ref_inv @ p for p in poses_w]).astype(np.float32)
        images = np.stack([v.rgb for v in views])
        gt_masks = [np.stack([np.isin(v.instance, ids) for v in views]) for _, _, ids in sents]
        inst = np.stack([v.instance for v in views])
        cls_of = {o.instance: o.cls for o in scene.objects}
        oracle = oracle_geometry(views, k, poses, pred.class_table)
        for text, kind, ids in sents:
            ref = resolve_referral(text, oracle, pred.text_encoder, pred.class_table)
            first = (
                min(o.id for o in oracle.objects if o.class_id == (ref.class_id if ref else -1))
                if ref is not None and ref.class_id is not None
                else -1
            )
            ok = bool(ref is not None and ref.instance_ids == ids)
            records.append(
                {
                    "room": r,
                    "text": text,
                    "kind": kind,
                    "method": "oracle_resolver",
                    "correct": ok,
                    "picked": ok,
                    "iou": None,
                    "note": ref.note if ref is not None else "plain",
                }
            )
            records.append(
                {
                    "room": r,
                    "text": text,
                    "kind": kind,
                    "method": "oracle_first_of_class",
                    "correct": ids == [first],
                    "picked": ids == [first],
                    "iou": None,
                }
            )
        for name, (module, relations) in methods.items():
            if module and not has_module:
                continue
            pred.text_module_trained, pred.relations = module, relations
            out = pred.predict_views(images, k, poses=poses, texts=texts)
            for (text, kind, ids), gt, sel in zip(sents, gt_masks, out.texts):
                m = sel.masks.numpy().astype(bool)
                inter, union = int((m & gt).sum()), int((m | gt).sum())
                iou = inter / union if union else 0.0
                records.append(
                    {
                        "room": r,
                        "text": text,
                        "kind": kind,
                        "method": name,
                        "iou": iou,
                        "correct": iou >= 0.5,
                        "picked": picked_target(m, inst, ids, cls_of),
                        "selected": int(sel.instance_id),
                        "note": sel.note,
                    }
                )
        pred.text_module_trained = has_module
        print(f"room {r}: {len(sents)} sentences ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    rows = defaultdict(list)
    for rec in records:
        rows[(rec["method"], "all")].append(rec)
        rows[(rec["method"], rec["kind"])].append(rec)
    names = ["oracle_first_of_class", "oracle_resolver"] + [m for m in methods if (m[0] in "ab" or has_module)]
    kinds = ["all"] + sorted({rec["kind"] for rec in records})
    n = len({(rec["room"], rec["text"]) for rec in records})
    print(
        f"{n} sentences in {len({rec['room'] for rec in records})} rooms; checkpoint {pred.checkpoint.name}; "
        f"{time.perf_counter() - t0:.0f} s"
    )
    print("cells: picked the target among its class % / Acc@0.5 % / text mIoU (oracle rows: exact instance)")
    print("| method | " + " | ".join(kinds) + " |")
    print("|---|" + "---|" * len(kinds))
    for m in names:
        cells = []
        for kd in kinds:
            rs = rows.get((m, kd), [])
            if not rs:
                cells.append("-")
                continue
            acc = 100 * sum(x["correct"] for x in rs) / len(rs)
            pick = 100 * sum(x["picked"] for x in rs) / len(rs)
            ious = [x["iou"] for x in rs if x["iou"] is not None]
            cells.append(f"{pick:.0f} / {acc:.0f} / {100 * float(np.mean(ious)):.1f}" if ious else f"{pick:.0f}")
            if kd == "all":
                cells[-1] += f" n={len(rs)}"
        print(f"| {m} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
