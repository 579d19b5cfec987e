"""siu3r: understood 3D Gaussian scenes from unposed photos (an open reimplementation of SIU3R, NeurIPS 2025).

The one door into the library: everything a script needs is importable from here, and this is the surface kept
stable across releases (``siu3r_core.*`` internals may move).

    import siu3r
    predictor = siu3r.Predictor()                       # the bundled tiny model; or a checkpoint path
    pred = predictor.predict_views(images, K)           # [V, H, W, 3] images + [3, 3] pixel K
    semantic, instance = pred.labels(0)                 # view 0's labels in its image's own frame
    siu3r.write_bundle(pred.scene, "out/scene")

Attributes load lazily: ``import siu3r`` imports neither torch nor the model, so the CLI's help path stays
light; type checkers and IDEs read the checked-in stubs (``__init__.pyi`` and one beside each submodule, generated
from the ``EXPORTS`` tables by ``scripts/gen_facade_stubs.py``). Beyond scripts' needs, the command-line tool's
(which imports only ``siu3r``) are public submodules, lazy too, each named after the core module (or package) it
re-exports, ``siu3r.X`` <- ``siu3r_core.X``:

- ``siu3r.infer_job`` (one scene -> one bundle; keyframes, torchrun sharding), ``siu3r.io`` (bundles, safe
  outputs), ``siu3r.checkpoints``, ``siu3r.download``, ``siu3r.train``, ``siu3r.data``, ``siu3r.export``,
  ``siu3r.viewer``, ``siu3r.edit`` (select, remove, recolor, move, extract, duplicate, refill, finish; the edit
  operations are also here at the top level).
- One exception: ``siu3r.evaluation`` re-exports ``siu3r_core.evaluate``, because ``siu3r.evaluate`` is the
  function (as ``siu3r_core.evaluate.evaluate`` is in the core), like ``siu3r.render``.
- Old names kept working: ``siu3r.infer`` is ``siu3r.infer_job`` (the same module object).

Every name here is the core's own name for the same object; nothing is renamed on the way out.
"""

from __future__ import annotations

from ._lazy import lazy_module

EXPORTS = {
    # predicting
    "siu3r_core.predictor": ("Predictor", "Prediction"),
    "siu3r_core.infer_options": ("LiftingConfig", "IntrinsicsSpec"),
    "siu3r_core.checkpoints": ("load_model",),
    "siu3r_core.precision": ("PrecisionChoice", "PrecisionWarning", "cpu_info"),
    # the scene and its bundle on disk
    "siu3r_core.scene": ("Scene", "ViewMaps"),
    "siu3r_core.types": ("Gaussians", "Cameras"),
    "siu3r_core.provenance": ("Provenance",),
    "siu3r_core.io.bundle": ("read_bundle", "write_bundle"),
    # rendering and evaluation
    "siu3r_core.render": ("render",),
    "siu3r_core.render.labelled": ("LabelledViews",),
    "siu3r_core.evaluate": ("evaluate",),
    # editing (the rest of it in siu3r.edit)
    "siu3r_core.edit": ("select", "remove", "recolor", "move", "extract", "duplicate", "refill"),
    # errors (each carries the CLI exit code it maps to)
    "siu3r_core.errors": ("Siu3rError", "BadInputError", "ParameterError", "CheckpointError"),
}

# public submodules (each a lazy re-export, see its docstring); infer: the old name of infer_job
SUBMODULES = (
    "checkpoints",
    "data",
    "download",
    "edit",
    "evaluation",
    "export",
    "infer",
    "infer_job",
    "io",
    "options",
    "train",
    "viewer",
)


def _version() -> str:
    from siu3r_core.version import package_version

    return package_version()


# __version__ is read on first use: importlib.metadata costs ~35 ms of every CLI start
lazy_module(__name__, EXPORTS, globals(), SUBMODULES, {"__version__": _version})
