"""What ``siu3r download`` knows by name: where each artefact lives, what it is, its licence, how to check it.

Sizes here are lower bounds from the parameter counts (float32), shown before a download; the exact size and the
SHA-256 come from the server at download time (the Hub's LFS metadata; Content-Length for plain HTTP) unless an
entry pins them. ``SIU3R_REGISTRY`` (a JSON file ``{name: {field: value}}``) overrides fields of an entry (a
mirror URL, a pinned hash, the model config); ``SIU3R_MAST3R_URL`` overrides the MASt3R download URL alone.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import BadInputError

HF_REPO = "insomnia7/SIU3R"
HF_REPO_TYPE = "dataset"
MAST3R_URL = (
    "https://download.europe.naverlabs.com/ComputerVision/MASt3R/MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth"
)

_AUTHORS_TERMS = (
    "no licence stated by the authors (WU-CVGL/SIU3R has no LICENSE; see the dataset card of "
    "huggingface.co/datasets/insomnia7/SIU3R); built on MASt3R (CC BY-NC-SA 4.0) and trained on "
    "ScanNet (ScanNet Terms of Use: non-commercial research)"
)


@dataclass(frozen=True)
class Entry:
    """One downloadable (or bundled) artefact.

    Attributes:
        name: the name users type (``siu3r download NAME``, ``--checkpoint NAME``).
        kind: ``model`` (a full SIU3R network), ``init`` (a partial training initialisation), ``dataset`` or
            ``bundled`` (ships with siu3r).
        source: ``hf`` (Hugging Face repo ``repo``, file ``filename``), ``http`` (``url``) or ``bundled``.
        formats: checkpoint formats the file must hold (checked after the safe load).
        config: model config for a full checkpoint without one: a name (``large`` / ``tiny``) or a config dict.
        sha256 / size: pinned values; None = learned from the server at download.
        min_size: lower bound shown before download (bytes; 0 = unknown).
    """

    name: str
    kind: str
    description: str
    licence: str
    source: str
    repo: str | None = None
    repo_type: str = HF_REPO_TYPE
    filename: str | None = None
    revision: str = "main"
    url: str | None = None
    formats: tuple[str, ...] = ()
    config: Any = None
    sha256: str | None = None
    size: int | None = None
    min_size: int = 0
    subdir: str | None = None
    manual_route: str = "{checkpoint} PATH"
    extra: dict = field(default_factory=dict)

    def source_url(self) -> str:
        """Human URL of the artefact (the Hub's file page, the plain URL or the bundled path)."""
        if self.source == "hf":
            path = self.filename or self.subdir or ""
            return (
                f"https://huggingface.co/datasets/{self.repo}/tree/{self.revision}/{path}"
                if self.subdir
                else f"https://huggingface.co/datasets/{self.repo}/blob/{self.revision}/{path}"
            )
        return self.url or ""


_BUILTIN: tuple[Entry, ...] = (
    Entry(
        "tiny",
        "bundled",
        "bundled tiny SIU3R trained by siu3r on synthetic rooms (the default model)",
        "Apache-2.0 (siu3r)",
        "bundled",
    ),
    Entry(
        "siu3r-large",
        "model",
        "the authors' SIU3R release (2 views, 256x256, ScanNet-20), siu3r_epoch100.ckpt",
        _AUTHORS_TERMS,
        "hf",
        repo=HF_REPO,
        filename="siu3r_epoch100.ckpt",
        formats=("siu3r-lightning", "siu3r-state-dict"),
        config="large",
        min_size=655_500_000 * 4,
    ),
    Entry(
        "coco-seg-init",
        "init",
        "the authors' COCO-panoptic-pretrained ViT-adapter + mask decoder (training init)",
        _AUTHORS_TERMS,
        "hf",
        repo=HF_REPO,
        filename="panoptic_coco_pretrain_vitadapter_maskdecoder_epoch60.ckpt",
        formats=("coco-seg",),
        min_size=43_500_000 * 4,
        manual_route="{init} PATH",
    ),
    Entry(
        "mast3r-init",
        "init",
        "NAVER LABS' MASt3R ViT-L/ViT-B metric checkpoint (backbone + pts3d heads init)",
        "CC BY-NC-SA 4.0 (non-commercial), plus the licences of MASt3R's training sets (see its CHECKPOINTS_NOTICE)",
        "http",
        url=MAST3R_URL,
        formats=("mast3r", "dust3r"),
        min_size=578_000_000 * 4,
        manual_route="{init} PATH",
    ),
    Entry(
        "scannet",
        "dataset",
        "the authors' processed ScanNet (256x256 frames, panoptic PNGs, iou.pt) with "
        "val_pair.json and the referral JSON files",
        "ScanNet Terms of Use (non-commercial research and education; agree to them at scan-net.org first)",
        "hf",
        repo=HF_REPO,
        subdir="scannet",
        manual_route="{data} DIR",
    ),
)

_OVERRIDABLE = {"repo", "repo_type", "filename", "revision", "url", "config", "sha256", "size", "subdir"}


def _overrides() -> dict[str, dict]:
    path = os.environ.get("SIU3R_REGISTRY")
    out: dict[str, dict] = {}
    if path:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise BadInputError(path, f"SIU3R_REGISTRY: cannot read ({exc})") from None
        if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
            raise BadInputError(path, "SIU3R_REGISTRY must be a JSON object {name: {field: value}}")
        for name, fields in data.items():
            bad = set(fields) - _OVERRIDABLE
            if bad:
                raise BadInputError(
                    path,
                    f"SIU3R_REGISTRY: {name}: fields {sorted(bad)} cannot be overridden "
                    f"(allowed: {sorted(_OVERRIDABLE)})",
                )
            out[name] = fields
    if os.environ.get("SIU3R_MAST3R_URL"):
        out.setdefault("mast3r-init", {})["url"] = os.environ["SIU3R_MAST3R_URL"]
    return out


def entries() -> list[Entry]:
    """Every known name, overrides applied, in display order."""
    over = _overrides()
    unknown = set(over) - {e.name for e in _BUILTIN}
    if unknown:
        raise BadInputError(os.environ.get("SIU3R_REGISTRY"), f"SIU3R_REGISTRY: unknown names {sorted(unknown)}")
    return [dataclasses.replace(e, **over.get(e.name, {})) for e in _BUILTIN]


def get(name: str) -> Entry | None:
    """The entry called ``name`` (None if it is not a known name)."""
    return next((e for e in entries() if e.name == name), None)


def names() -> list[str]:
    return [e.name for e in _BUILTIN]
