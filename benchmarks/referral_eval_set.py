"""A ``siu3r eval`` dataset whose text-referral pairs are relational sentences with same-class distractors (issue 31).

Input: a processed synthetic dataset (``siu3r prepare synthetic``; its ``scene.json`` per scene is the generator's
exact geometry). For every val pair of ``val_pair.json`` the pair's context views (their stored instance maps) and
its first context camera get the sentences of ``bench_referral.room_sentences``: every thing class with 2-4
instances seen in the two views, left / right / "the second ... from the left" by mean pixel column in context
view 0, closest to / farthest from that camera, biggest / smallest / tallest, "next to the <unique anchor>", each
decided by the room's own geometry with margins (see that module). "the two <class>s" is left out: a referral pair
scores one object. Each sentence becomes one referral pair carrying its own ``"text"`` (the pair format's optional
per-pair sentence, ``layout.read_text_referrals``) and ``"kind"``.

Output ``--out``: ``val`` (a symbolic link to the input's ``val/``), the input's ``val_refer_seg_data.json``,
``val_pair.json`` (the input's pairs that got a sentence, at most ``--pairs-per-scene`` per scene) and
``val_refer_pair.json`` (their sentences), plus ``referral_eval_set.json`` (counts per kind). Then::

    siu3r eval --data OUT [--no-relations] [--checkpoint ...]

``--no-module-checkpoint FILE`` also writes the bundled model (or ``--checkpoint``) without its text module's
tensors (``text_referral.*``; native format, provenance ``text_module_trained: false``): the same weights otherwise,
so ``Predictor.text_module_trained`` is false and ``--text`` falls back to class names, as with the authors' release.

    PYTHONPATH=src python benchmarks/referral_eval_set.py --data SYNTH --out REFEVAL [--pairs-per-scene 1] \
        [--no-module-checkpoint tiny_no_text.safetensors]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


class _View:
    """What ``room_sentences`` reads of a rendered view: its instance map."""

    def __init__(self, instance):
        self.instance = instance


def pair_sentences(scene_dir: Path, context_ids: list[int]) -> list[tuple[str, str, list[int]]]:
    """(sentence, kind, target instance ids) for one pair's context views, from the scene's stored geometry."""
    import numpy as np
    from bench_referral import room_sentences

    from siu3r_core.data import layout
    from siu3r_core.data.synthetic.room import RoomScene

    sd = layout.SceneDir(scene_dir)
    scene = RoomScene.from_json(layout.read_json(sd.path / layout.SCENE_FILE))
    views = [_View(sd.panoptic(int(f))[1].astype(np.int32)) for f in context_ids]
    return room_sentences(scene, views, sd.extrinsic(int(context_ids[0])), views[0].instance.shape)


def build(data: Path, out: Path, pairs_per_scene: int | None = None) -> dict:
    from siu3r_core.data import layout
    from siu3r_core.errors import BadInputError

    data, out = Path(data).resolve(), Path(out)
    pairs_path = data / layout.VAL_PAIR_FILE
    if not pairs_path.is_file() or not (data / "val").is_dir():
        raise BadInputError(data, "not a processed dataset with a val split and val_pair.json")
    pairs, refer, kinds, per_scene = [], [], Counter(), Counter()
    for pair in layout.read_val_pairs(pairs_path):
        scene_dir = data / "val" / pair["scan"]
        if not (scene_dir / layout.SCENE_FILE).is_file():
            raise BadInputError(scene_dir, "no scene.json (only synthetic scenes carry their geometry)")
        if pairs_per_scene is not None and per_scene[pair["scan"]] >= pairs_per_scene:
            continue
        sents = [s for s in pair_sentences(scene_dir, pair["context_ids"]) if len(s[2]) == 1]
        if not sents:
            continue
        per_scene[pair["scan"]] += 1
        pairs.append(pair)
        for text, kind, ids in sents:
            refer.append(
                {
                    "scene_name": pair["scan"],
                    "context_views_id": list(pair["context_ids"]),
                    "context_objects": int(ids[0]),
                    "text": text,
                    "kind": kind,
                }
            )
            kinds[kind] += 1
    if not refer:
        raise BadInputError(data, "no val pair has a class with 2-4 instances seen in its context views")
    out.mkdir(parents=True, exist_ok=True)
    link = out / "val"
    if link.is_symlink() or link.exists():
        if not (link.is_symlink() and Path(os.readlink(link)) == data / "val"):
            raise BadInputError(link, "exists and is not a link to this dataset's val/")
    else:
        link.symlink_to(data / "val", target_is_directory=True)
    seg = data / layout.refer_seg_file("val")
    if seg.is_file():
        tmp = out / (seg.name + ".tmp")
        shutil.copyfile(seg, tmp)
        os.replace(tmp, out / seg.name)
    layout.write_json(out / layout.VAL_PAIR_FILE, pairs)
    layout.write_json(out / layout.VAL_REFER_PAIR_FILE, refer)
    summary = {
        "source": str(data),
        "pairs": len(pairs),
        "scenes": len(per_scene),
        "sentences": len(refer),
        "kinds": dict(sorted(kinds.items())),
    }
    layout.write_json(out / "referral_eval_set.json", summary)
    return summary


def write_without_text_module(src: str | Path | None, dst: Path) -> dict:
    """``src`` (default: the bundled model) saved natively to ``dst`` without the ``text_referral.*`` tensors."""
    import json

    from siu3r_core.checkpoints import load_model, read_metadata, save_native
    from siu3r_core.checkpoints.apply import OPTIONAL_PREFIXES
    from siu3r_core.checkpoints.native import is_safetensors
    from siu3r_core.predictor import BUNDLED_MODEL

    src = Path(src) if src is not None else BUNDLED_MODEL
    model, _ = load_model(src, "cpu")
    provenance = {}
    if is_safetensors(src):
        provenance = json.loads(read_metadata(src).get("provenance", "{}"))
    drop = [k for k in model.state_dict() if k.startswith(OPTIONAL_PREFIXES)]
    provenance.update(
        text_module_trained=False,
        derived_from=src.name,
        derivation=f"{len(drop)} text-module tensors dropped (benchmarks/referral_eval_set.py)",
    )
    save_native(model, dst, model.classes, provenance=provenance, exclude=drop)
    return {"checkpoint": str(dst), "dropped_tensors": len(drop)}


def kind_report(refeval: Path, eval_dirs: list[Path]) -> str:
    """Markdown rows: per ``siu3r eval`` output on ``refeval``, context / novel text mIoU (%) per sentence kind."""
    import json

    import numpy as np

    from siu3r_core.data import layout
    from siu3r_core.errors import BadInputError

    refer = layout.read_json(Path(refeval) / layout.VAL_REFER_PAIR_FILE)
    kinds = sorted({r["kind"] for r in refer})
    lines = ["| eval | " + " | ".join(["all"] + kinds) + " |", "|---|" + "---|" * (len(kinds) + 1)]
    for d in eval_dirs:
        caches = sorted(Path(d).glob("cache/*/fingerprint.json"))
        if len(caches) != 1:
            raise BadInputError(d, f"expected one evaluation cache, found {len(caches)}")
        by_kind: dict[str, list] = {k: [] for k in ["all"] + kinds}
        for i, r in enumerate(refer):
            f = caches[0].parent / f"text_{i:05d}_{r['scene_name']}.json"
            if not f.is_file():
                raise BadInputError(f, "missing: the evaluation did not finish, or ran on another set")
            rec = json.loads(f.read_text())
            if rec["text"] != r["text"]:
                raise BadInputError(f, f"holds {rec['text']!r}, not {r['text']!r}: another set")
            for k in ("all", r["kind"]):
                by_kind[k].append(rec)

        def cell(recs):
            c = [x["intersection"] / x["union"] for x in recs if x["union"]]
            t = [x["target_intersection"] / x["target_union"] for x in recs if x.get("target_union")]
            ct = f"{100 * np.mean(c):.1f}" if c else "-"
            tt = f"{100 * np.mean(t):.1f}" if t else "-"
            return f"{ct} / {tt}"

        cells = [cell(by_kind["all"]) + f" n={len(by_kind['all'])}"] + [
            cell(by_kind[k]) + f" n={len(by_kind[k])}" for k in kinds
        ]
        lines.append(f"| {Path(d).name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=False, help="processed synthetic dataset (siu3r prepare synthetic)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--pairs-per-scene", type=int, default=None, help="keep at most this many val pairs per scene")
    ap.add_argument(
        "--no-module-checkpoint",
        type=Path,
        default=None,
        help="also write --checkpoint (default: the bundled model) here without its text module",
    )
    ap.add_argument("--checkpoint", type=Path, default=None)
    ap.add_argument(
        "--report",
        type=Path,
        nargs="+",
        default=None,
        help="siu3r eval --out directories run on --out: per-kind text mIoU (builds nothing)",
    )
    args = ap.parse_args(argv)
    if args.data is None and not args.report:
        print("error: --data is required (except with --report)", file=sys.stderr)
        return 2
    if args.pairs_per_scene is not None and args.pairs_per_scene < 1:
        print("error: --pairs-per-scene must be >= 1", file=sys.stderr)
        return 2
    from siu3r_core.errors import Siu3rError

    try:
        if args.report:
            print(kind_report(args.out, args.report))
            return 0
        summary = build(args.data, args.out, args.pairs_per_scene)
        if args.no_module_checkpoint is not None:
            summary["no_module_checkpoint"] = write_without_text_module(args.checkpoint, args.no_module_checkpoint)
    except Siu3rError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
