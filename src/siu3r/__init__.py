"""siu3r: understood 3D Gaussian scenes from unposed photos (an open reimplementation of SIU3R, NeurIPS 2025).

The one door into the library: everything a script needs is importable from here, and this is the surface kept
stable across releases (``siu3r_core.*`` internals may move).

    import siu3r
    predictor = siu3r.Predictor()                       # the bundled tiny model; or a checkpoint path
    pred = predictor.predict_views(images, K)           # [V, H, W, 3] images + [3, 3] pixel K
    semantic, instance = pred.labels(0)                 # view 0's labels in its image's own frame
    siu3r.write_bundle(pred.scene, "out/scene")

Attributes load lazily (module ``__getattr__``): ``import siu3r`` imports neither torch nor the model, so the
CLI's help path stays light. Beyond scripts' needs, the command-line tool's (which imports only ``siu3r``) are
public submodules, lazy too: ``siu3r.infer`` (one scene -> one bundle), ``siu3r.io`` (bundles, safe outputs),
``siu3r.checkpoints``, ``siu3r.download``, ``siu3r.train``, ``siu3r.evaluation``, ``siu3r.data``,
``siu3r.export``, ``siu3r.viewer``.
"""
from __future__ import annotations

from importlib import import_module

# public name -> (module, attribute)
_EXPORTS = {
    # predicting
    "Predictor": ("siu3r_core.predictor", "Predictor"),
    "Prediction": ("siu3r_core.predictor", "Prediction"),
    "LiftingConfig": ("siu3r_core.lifting", "LiftingConfig"),
    "IntrinsicsSpec": ("siu3r_core.intrinsics", "IntrinsicsSpec"),
    "load_model": ("siu3r_core.checkpoints", "load_model"),
    "PrecisionChoice": ("siu3r_core.precision", "PrecisionChoice"),
    "PrecisionWarning": ("siu3r_core.precision", "PrecisionWarning"),
    "cpu_info": ("siu3r_core.precision", "cpu_info"),
    # the scene and its bundle on disk
    "Scene": ("siu3r_core.scene", "Scene"),
    "ViewMaps": ("siu3r_core.scene", "ViewMaps"),
    "Gaussians": ("siu3r_core.types", "Gaussians"),
    "Cameras": ("siu3r_core.types", "Cameras"),
    "Provenance": ("siu3r_core.provenance", "Provenance"),
    "read_bundle": ("siu3r_core.io.bundle", "read_bundle"),
    "write_bundle": ("siu3r_core.io.bundle", "write_bundle"),
    # rendering and evaluation
    "render": ("siu3r_core.render", "render"),
    "LabelledViews": ("siu3r_core.render.labelled", "LabelledViews"),
    "evaluate": ("siu3r_core.evaluate", "evaluate"),
    # editing (siu3r.edit is the module: select, remove, recolor, move, extract, duplicate, refill, finish)
    "edit": ("siu3r_core.edit", None),
    "select": ("siu3r_core.edit", "select"),
    "remove": ("siu3r_core.edit", "remove"),
    "recolor": ("siu3r_core.edit", "recolor"),
    "move": ("siu3r_core.edit", "move"),
    "extract": ("siu3r_core.edit", "extract"),
    "duplicate": ("siu3r_core.edit", "duplicate"),
    "refill": ("siu3r_core.edit", "refill"),
    # errors (each carries the CLI exit code it maps to)
    "Siu3rError": ("siu3r_core.errors", "Siu3rError"),
    "BadInputError": ("siu3r_core.errors", "BadInputError"),
    "ParameterError": ("siu3r_core.errors", "ParameterError"),
    "CheckpointError": ("siu3r_core.errors", "CheckpointError"),
}

# public submodules (each a thin lazy re-export, see its docstring)
SUBMODULES = ("checkpoints", "data", "download", "evaluation", "export", "infer", "io", "options", "train", "viewer")

__all__ = ["__version__", *_EXPORTS]


def _version() -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("siu3r")
    except PackageNotFoundError:  # a source tree on sys.path, not installed: read pyproject.toml
        import re
        from pathlib import Path

        pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
        if pyproject.is_file():
            m = re.search(r'^version\s*=\s*"([^"]+)"', pyproject.read_text(), re.MULTILINE)
            if m:
                return m.group(1)
        return "unknown"


def __getattr__(name: str):
    if name == "__version__":  # read on first use: importlib.metadata costs ~35 ms of every CLI start
        globals()["__version__"] = value = _version()
        return value
    if name in SUBMODULES:  # `siu3r.train` without `import siu3r.train` first
        return import_module(f"{__name__}.{name}")
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'siu3r' has no attribute {name!r}") from None
    value = import_module(module) if attr is None else getattr(import_module(module), attr)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted([*__all__, *SUBMODULES])
