"""Class tables. The default is the ScanNet-20 panoptic set of the authors' release.

Conventions (see docs/FORMAT.md):
- *semantic id* (1..20, 0 = unlabeled) is what lives in panoptic PNGs (id = 1000*semantic + instance)
  and in the per-Gaussian ``semantic_label`` field;
- *model index* = semantic id - 1 (0..19); the model's class head has one more output, the no-object class.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class ClassInfo:
    id: int  # semantic id, 1-based
    name: str
    color: tuple[int, int, int]
    is_thing: bool


@dataclass(frozen=True)
class ClassTable:
    name: str
    classes: tuple[ClassInfo, ...]
    unlabeled_color: tuple[int, int, int] = (0, 0, 0)
    _by_name: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        ids = [c.id for c in self.classes]
        if ids != list(range(1, len(ids) + 1)):
            raise ValueError("class ids must be 1..K in order")
        self._by_name.update({c.name: c for c in self.classes})

    def __len__(self) -> int:
        return len(self.classes)

    @property
    def num_classes(self) -> int:
        """K, the number of real classes (the model's class head has K + 1 outputs)."""
        return len(self.classes)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.classes]

    @property
    def stuff_ids(self) -> list[int]:
        """Semantic ids (1-based) of stuff classes."""
        return [c.id for c in self.classes if not c.is_thing]

    @property
    def thing_ids(self) -> list[int]:
        return [c.id for c in self.classes if c.is_thing]

    def by_id(self, semantic_id: int) -> ClassInfo:
        return self.classes[semantic_id - 1]

    def by_name(self, name: str) -> ClassInfo | None:
        return self._by_name.get(name.strip().lower())

    def palette(self) -> list[tuple[int, int, int]]:
        """Colour per semantic id 0..K (index 0 = unlabeled)."""
        return [self.unlabeled_color] + [c.color for c in self.classes]

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "classes": [
                {"id": c.id, "name": c.name, "color": list(c.color), "type": "thing" if c.is_thing else "stuff"}
                for c in self.classes
            ],
        }

    @classmethod
    def from_json(cls, data: dict) -> "ClassTable":
        try:
            classes = tuple(
                ClassInfo(int(c["id"]), str(c["name"]), tuple(int(v) for v in c["color"]), c["type"] == "thing")
                for c in data["classes"]
            )
            return cls(str(data.get("name", "custom")), classes)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed class table: {exc}") from exc


_SCANNET20 = [
    ("wall", (174, 199, 232), False),
    ("floor", (152, 223, 138), False),
    ("cabinet", (31, 119, 180), True),
    ("bed", (255, 187, 120), True),
    ("chair", (188, 189, 34), True),
    ("sofa", (140, 86, 75), True),
    ("table", (255, 152, 150), True),
    ("door", (214, 39, 40), True),
    ("window", (197, 176, 213), True),
    ("bookshelf", (148, 103, 189), True),
    ("picture", (196, 156, 148), True),
    ("counter", (23, 190, 207), True),
    ("desk", (247, 182, 210), True),
    ("curtain", (219, 219, 141), True),
    ("refrigerator", (255, 127, 14), True),
    ("shower curtain", (158, 218, 229), True),
    ("toilet", (44, 160, 44), True),
    ("sink", (112, 128, 144), True),
    ("bathtub", (227, 119, 194), True),
    ("otherfurniture", (82, 84, 163), True),
]

SCANNET20 = ClassTable("scannet20", tuple(ClassInfo(i + 1, n, c, t) for i, (n, c, t) in enumerate(_SCANNET20)))
"""The ScanNet-20 panoptic table: wall and floor are stuff, 18 things; palette as in the authors' release."""

PANOPTIC_ID_DIVISOR = 1000
"""Official panoptic encoding: id = 1000 * semantic + instance, stored in PNG as R + 256 G + 65536 B."""
