"""Checkpoint loading and conversion for SIU3R, auto-detected by content, never executing pickled code.

Supported: the authors' Lightning ``.ckpt`` (restricted unpickler), bare SIU3R state dicts, our native
``.safetensors`` (weights + JSON config / classes / provenance), and, as partial initialisations for training,
DUSt3R / MASt3R ``.pth`` (backbone + pts3d heads) and the COCO-pretrained segmentation ``.ckpt``
(adapter + query decoder).

Public API::

    model, report = load_model(path, device="cpu")           # full SIU3R checkpoints (release / native)
    report = load_pretrained(model, path)                      # DUSt3R / MASt3R / COCO-seg into a built model
    report = convert_checkpoint(src, dst)                      # any full format -> native .safetensors
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..classes import SCANNET20, ClassTable
from ..errors import BadInputError, CheckpointError, ParameterError
from .apply import OPTIONAL_PREFIXES, LoadReport, alias_groups, apply_state_dict
from .coco_seg import map_coco_seg_state_dict
from .detect import FORMATS, RawCheckpoint, check_checkpoint_file, detect_format, read_checkpoint
from .dust3r import map_dust3r_state_dict
from .native import read_metadata, save_native
from .official import map_official_state_dict
from .safe_unpickle import Placeholder, safe_torch_load

__all__ = [
    "FORMATS",
    "LoadReport",
    "OPTIONAL_PREFIXES",
    "Placeholder",
    "RawCheckpoint",
    "alias_groups",
    "apply_state_dict",
    "check_checkpoint_file",
    "convert_checkpoint",
    "detect_format",
    "load_model",
    "load_pretrained",
    "read_checkpoint",
    "read_metadata",
    "safe_torch_load",
    "save_native",
]

PARTIAL_FORMATS = ("dust3r", "mast3r", "coco-seg")


def _to_model_keys(raw: RawCheckpoint) -> tuple[dict[str, torch.Tensor], list[str]]:
    if raw.format == "siu3r-lightning":
        return map_official_state_dict(raw.state_dict, prefixed=True)
    if raw.format == "siu3r-state-dict":
        return map_official_state_dict(raw.state_dict, prefixed=False)
    return dict(raw.state_dict), []


def load_model(path: str | Path, device: str | torch.device = "cpu", config=None):
    """Build an SIU3R model directly from a full checkpoint, weights adopted without a second copy.

    The model is built on the meta device (no allocation, no random init), then the checkpoint tensors
    (memory-mapped on CPU, or mapped onto ``device``) become its parameters. Optional parts the checkpoint
    lacks (the text-referral module of the release) are created fresh and reported in
    ``report.optional_missing``.

    Args:
        path: checkpoint file (format detected by content), or a name of ``siu3r download`` (``"siu3r-large"``).
        device: where the weights live.
        config: :class:`~siu3r_core.model.configs.SIU3RConfig`; default: the native file's own config, else ``large``.

    Returns:
        (model in eval mode, :class:`LoadReport`); ``model.classes`` holds the class table.

    Raises:
        CheckpointError: unreadable / unknown file, a partial (initialisation) checkpoint, shape mismatches,
            missing keys.
    """
    from ..model.configs import SIU3RConfig, large
    from ..model.siu3r import SIU3R

    path = _resolve_name(path)
    device = torch.device(device)
    raw = read_checkpoint(path, device)
    if raw.format in PARTIAL_FORMATS:
        raise CheckpointError(
            path,
            f"{raw.format} checkpoint holds only part of the network; build a model and "
            "use load_pretrained() to initialise it for training",
        )
    classes: ClassTable = SCANNET20
    if raw.format == "native":
        classes = raw.extra["classes"]
        if config is None:
            try:
                config = SIU3RConfig.from_dict(raw.extra["config"])
            except (TypeError, ValueError) as exc:
                raise CheckpointError(path, f"bad model config in native checkpoint: {exc}") from exc
    cfg = config or large()
    sd, ignored = _to_model_keys(raw)
    with torch.device("meta"):
        model = SIU3R(cfg)
    report = apply_state_dict(model, sd, raw.format, path=path, assign=True, ignored=ignored)
    model.materialize_(device)
    model.classes = classes
    model.eval()
    return model, report


def _resolve_name(path: str | Path) -> str | Path:
    """A name of ``siu3r download`` (``"siu3r-large"``) -> its downloaded file, as the CLI resolves it; an existing
    file of that spelling wins, and anything else is returned unchanged."""
    if isinstance(path, (str, Path)) and not Path(path).exists():
        from ..download.resolve import resolve_checkpoint

        return resolve_checkpoint(path, use_env=False)
    return path


@torch.no_grad()
def load_pretrained(model: torch.nn.Module, path: str | Path) -> LoadReport:
    """Copy a DUSt3R / MASt3R / COCO-seg initialisation (or a full SIU3R checkpoint) into ``model``.

    Everything the file does not cover keeps its current values (``report.missing``).
    """
    raw = read_checkpoint(path)
    model_sd = model.state_dict()
    if raw.format in ("dust3r", "mast3r"):
        sd, ignored = map_dust3r_state_dict(raw.state_dict, set(model_sd))
    elif raw.format == "coco-seg":
        sd, ignored = map_coco_seg_state_dict(raw.state_dict, model_sd)
    else:
        sd, ignored = _to_model_keys(raw)
    return apply_state_dict(model, sd, raw.format, path=path, allow_missing=True, ignored=ignored)


def convert_checkpoint(
    src: str | Path,
    dst: str | Path,
    config=None,
    overwrite: bool = False,
    half: bool = False,
    source_name: str | None = None,
) -> LoadReport:
    """Convert any full SIU3R checkpoint to the native format (safetensors + JSON metadata), atomically.

    ``half`` stores floating-point tensors as float16 (half the size; loads back into float32 models).
    A native source keeps its provenance (for example whether its text module was trained).
    Optional parts the source lacks (the release's text module) are left out of the file, not filled with fresh
    random values: one source always converts to the same bytes. ``source_name``: the name provenance records
    (default ``src``'s file name).

    ``config``: the model config for formats that carry none (a ``SIU3RConfig`` or its name, ``large`` | ``tiny``).

    Raises:
        BadInputError / CheckpointError: ``src`` is not a file, ``dst`` is not a ``.safetensors`` path or exists
        without ``overwrite`` (or is not ours), an unknown config name, or ``src`` cannot be loaded.
    """
    import platform

    from ..io.ownership import CHECKPOINT, check_output
    from ..model.configs import get_config

    if not Path(src).is_file():
        raise BadInputError(src, "no such checkpoint file")
    if Path(dst).suffix != ".safetensors":
        raise BadInputError(dst, "the native format is a .safetensors file")
    if isinstance(config, str):
        try:
            config = get_config(config)
        except ValueError as exc:
            raise ParameterError("config", f"{{config}}: {exc}") from None
    check_output(dst, overwrite, CHECKPOINT, inputs=[src])
    model, report = load_model(src, "cpu", config)
    inherited: dict = {}
    if report.format == "native":
        import json

        inherited = json.loads(read_metadata(src).get("provenance", "{}") or "{}")
    provenance = {
        **inherited,
        "text_module_trained": bool(inherited.get("text_module_trained", False)),
        "stored_dtype": "float16" if half else "float32",
        "source": source_name or str(Path(src).name),
        "source_format": report.format,
        "load_report": report.summary(),
        "torch": torch.__version__,
        "python": platform.python_version(),
    }
    if half:
        model = model.half()
    save_native(model, dst, classes=model.classes, provenance=provenance, exclude=report.optional_missing)
    return report
