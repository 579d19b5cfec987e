"""siu3r from Python: two photos of different sizes and their intrinsics in, a labelled 3D scene out, then an edit.

Run from the repository root: ``python examples/api_quickstart.py [OUT_DIR]`` (default ``out/api_quickstart``).
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np

import siu3r


def intrinsics(path: Path) -> np.ndarray:
    k = json.loads(path.read_text())
    return np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1]], dtype=np.float64)


def main(out: Path) -> None:
    room = Path(__file__).resolve().parent / "room1"
    a = cv2.imread(str(room / "view1.jpg"))[..., ::-1]  # [256, 256, 3] RGB uint8
    b = cv2.imread(str(room / "view2.jpg"))[..., ::-1]
    K = intrinsics(room / "intrinsics.json")
    # the second photo at twice the size: a list of images may mix sizes, with one K per image ([V, 3, 3])
    b2 = cv2.resize(np.ascontiguousarray(b), (512, 512), interpolation=cv2.INTER_CUBIC)
    K2 = np.diag([2.0, 2.0, 1.0]) @ K  # pixel-centre convention: a 2x resize scales fx, fy, cx, cy by 2
    predictor = siu3r.Predictor(device="cpu")
    pred = predictor.predict_views([a, b2], np.stack([K, K2]))
    scene = pred.scene
    print(f"siu3r {siu3r.__version__}: {len(scene.gaussians)} Gaussians, {len(scene.instances)} instances")
    for inst in scene.instances:
        print(f"  {inst.id:3d} {inst.class_name:14s} {inst.num_gaussians:6d} Gaussians")
    semantic, _ = pred.labels(1)  # in the 512x512 photo's frame
    print("view 1 labels:", semantic.shape, "pose of view 1 (camera-to-view-0):")
    print(np.round(scene.cameras.extrinsics[1].numpy(), 3))
    bundle = siu3r.write_bundle(scene, out / "scene", overwrite=True)
    # an edit on the bundle: drop the largest thing (or the largest instance) and write a new bundle
    things = [i for i in scene.instances if i.is_thing] or scene.instances
    target = max(things, key=lambda i: i.num_gaussians)
    loaded = siu3r.read_bundle(bundle)
    sel = siu3r.select(loaded, bundle, ids=[target.id])
    res = siu3r.edit.finish(
        loaded, siu3r.remove(loaded.gaussians, sel), "remove", {}, sel, out / "removed", overwrite=True
    )
    print(
        f"removed instance {target.id} ({target.class_name}): {res.gaussians_before} -> {res.gaussians_after} "
        f"Gaussians, wrote {res.out}"
    )


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out/api_quickstart"))
