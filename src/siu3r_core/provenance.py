"""Where a scene came from, typed: the ``provenance`` object of ``scene.json`` (docs/FORMAT.md).

``Provenance`` has one field per key this version writes; a key it does not know (an older or newer bundle, a
test's own) is kept in ``extra``. It is written back exactly as it was read: the keys a bundle has, in its order
(a key set later goes last, as in a dict), so a bundle read and written again is byte-identical. A field is
``ABSENT`` when its key is not in the object (``text_method: null`` is present, and None).

Reading by key (``scene.provenance["crop"]``, ``.get``, ``in``, ``dict(...)``) still works, for scripts written
when this was a dict; new code reads the attributes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Iterator


class _Absent:
    """The value of a provenance field whose key the object does not have."""

    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "ABSENT"

    def __bool__(self) -> bool:
        return False

    def __reduce__(self):
        return (_Absent, ())


ABSENT: Any = _Absent()


@dataclass
class Provenance:
    """The model, inputs and methods behind a scene (the order is the order ``Predictor`` writes them)."""

    model: str = ABSENT  # the model config's name
    checkpoint: str = ABSENT  # the checkpoint file that made the scene
    checkpoint_format: str = ABSENT
    checkpoint_sha256: str = ABSENT
    inputs: list[str] = ABSENT  # the input files (or "image i" for arrays)
    input_sizes: list[list[int]] = ABSENT  # [width, height] of each input image
    intrinsics_source: list[str] = ABSENT  # per view: where its intrinsics came from
    model_resolution: list[int] = ABSENT  # [width, height] of the model's input
    crop: str = ABSENT  # "center" or "pad"
    precision: dict = ABSENT  # PrecisionChoice.to_json(): requested, used, reason
    output_frame: str = ABSENT  # "original" or "model"
    segmentation: str = ABSENT  # "multi-view mask aggregation" or "2D-only decoding"
    text_method: str | None = ABSENT  # None when there were no text queries
    pose_estimation: list[str] = ABSENT  # per view: how its pose was found
    depth_scale_note: str = ABSENT
    siu3r_version: str = ABSENT
    warnings: list[str] = ABSENT  # what the run warned about (also printed by the CLI)
    video: dict = ABSENT  # a video input: the keyframes chosen and why (KeyframeSelection.provenance())
    refilled_from: str = ABSENT  # ``edit remove --refill``: the bundle it was rebuilt from
    extra: dict[str, Any] = field(default_factory=dict)  # keys this version does not know, as read
    _order: list[str] = field(default_factory=list, repr=False, compare=False)  # the keys' order, as read

    @classmethod
    def from_json(cls, data: Any) -> "Provenance":
        """From scene.json's ``provenance`` object (any keys; a non-object reads as empty)."""
        data = data if isinstance(data, dict) else {}
        known = {f.name for f in dataclasses.fields(cls)} - {"extra", "_order"}
        prov = cls(
            **{k: v for k, v in data.items() if k in known}, extra={k: v for k, v in data.items() if k not in known}
        )
        prov._order = list(data)
        return prov

    def to_json(self) -> dict[str, Any]:
        """scene.json's ``provenance`` object: the keys present, in the order read (later ones after)."""
        present = [k for k in self._fields() if getattr(self, k) is not ABSENT] + list(self.extra)
        order = [k for k in self._order if k in present] + [k for k in present if k not in self._order]
        return {k: self.extra[k] if k in self.extra else getattr(self, k) for k in order}

    def copy(self) -> "Provenance":
        """An independent copy (lists and dicts one level deep), order included."""
        values = {k: _shallow(getattr(self, k)) for k in self._fields()}
        prov = Provenance(**values, extra={k: _shallow(v) for k, v in self.extra.items()})
        prov._order = list(self._order)
        return prov

    @classmethod
    def _fields(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls) if f.name not in ("extra", "_order")]

    # reading by key, as when this was a dict
    def __getitem__(self, key: str) -> Any:
        if key in self.extra:
            return self.extra[key]
        if key in self._fields() and getattr(self, key) is not ABSENT:
            return getattr(self, key)
        raise KeyError(key)

    def get(self, key: str, default: Any = None) -> Any:
        try:
            return self[key]
        except KeyError:
            return default

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and self.get(key, ABSENT) is not ABSENT

    def keys(self) -> list[str]:
        return list(self.to_json())

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys())


def _shallow(value: Any) -> Any:
    return list(value) if isinstance(value, list) else dict(value) if isinstance(value, dict) else value
