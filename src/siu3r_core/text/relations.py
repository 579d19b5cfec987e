"""Referring sentences parsed into a target phrase and spatial relations ("the chair next to the cabinet").

``parse_referral(text)`` is a small rule parser for the relation phrases of ScanRefer-style sentences. It knows
nothing of classes: it splits a sentence into the phrase that names the target (``head``), the anchor phrases of
binary relations ("next to the cabinet" -> anchor phrase "the cabinet"), unary selectors ("on the right", "the
biggest", "the second ... from the left", "closest to the camera"), a count ("the two chairs" -> 2) and the view
whose camera the sentence speaks from ("as seen from view 1"). A sentence with none of these is ``plain`` and the
caller keeps its class-name path. The 3D evaluation of what it finds is ``text.referral``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

NUMBER_WORDS = {"one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "both": 2, "pair of": 2}
ORDINAL_WORDS = {
    "first": 1,
    "second": 2,
    "third": 3,
    "fourth": 4,
    "fifth": 5,
    "sixth": 6,
    "last": -1,
    "1st": 1,
    "2nd": 2,
    "3rd": 3,
    "4th": 4,
    "5th": 5,
    "6th": 6,
}

# binary relation keyword -> relation kind; the longest keyword wins where several start at one place
BINARY = {
    "to the left of": "left_of",
    "on the left of": "left_of",
    "on the left side of": "left_of",
    "left of": "left_of",
    "to the right of": "right_of",
    "on the right of": "right_of",
    "on the right side of": "right_of",
    "right of": "right_of",
    "in front of": "in_front_of",
    "behind": "behind",
    "in back of": "behind",
    "at the back of": "behind",
    "on top of": "on",
    "on": "on",
    "atop": "on",
    "sitting on": "on",
    "standing on": "on",
    "resting on": "on",
    "under": "under",
    "underneath": "under",
    "beneath": "under",
    "below": "below",
    "above": "above",
    "over": "above",
    "next to": "near",
    "beside": "near",
    "besides": "near",
    "near": "near",
    "close to": "near",
    "by": "near",
    "adjacent to": "near",
    "alongside": "near",
    "closest to": "closest",
    "nearest to": "closest",
    "nearest": "closest",
    "closest": "closest",
    "far from": "far",
    "away from": "far",
    "farthest from": "farthest",
    "furthest from": "farthest",
    "between": "between",
    "in between": "between",
}
DETERMINERS = ("the ", "a ", "an ", "this ", "that ", "these ", "those ", "my ", "your ", "two ", "both ")
CAMERA_WORDS = ("the camera", "the viewer", "me", "us", "you", "the observer", "camera")
# adjectives of the head phrase that select among the target's instances (word -> selector kind)
HEAD_SELECTORS = {
    "left": "leftmost",
    "leftmost": "leftmost",
    "left-most": "leftmost",
    "right": "rightmost",
    "rightmost": "rightmost",
    "right-most": "rightmost",
    "middle": "middle",
    "center": "middle",
    "centre": "middle",
    "central": "middle",
    "front": "camera_nearest",
    "frontmost": "camera_nearest",
    "nearest": "camera_nearest",
    "closest": "camera_nearest",
    "near": "camera_nearest",
    "back": "camera_farthest",
    "rear": "camera_farthest",
    "farthest": "camera_farthest",
    "furthest": "camera_farthest",
    "far": "camera_farthest",
    "distant": "camera_farthest",
    "biggest": "biggest",
    "largest": "biggest",
    "bigger": "biggest",
    "larger": "biggest",
    "smallest": "smallest",
    "smaller": "smallest",
    "tiniest": "smallest",
    "tallest": "tallest",
    "taller": "tallest",
    "shortest": "shortest",
    "shorter": "shortest",
    "highest": "highest",
    "higher": "highest",
    "top": "highest",
    "upper": "highest",
    "lowest": "lowest",
    "lower": "lowest",
    "bottom": "lowest",
}
# unary phrases anywhere in the sentence (not followed by "of": "on the left of the bed" is binary)
UNARY_PHRASES = [
    (r"(?:on|to|at|in) the (?:far |very )?left(?: side| hand side| end)?(?! of)", "leftmost"),
    (r"(?:on|to|at|in) the (?:far |very )?right(?: side| hand side| end)?(?! of)", "rightmost"),
    (r"(?:in|at) the (?:very )?(?:middle|center|centre)(?! of)", "middle"),
    (r"(?:in|at) the (?:very )?front(?! of)", "camera_nearest"),
    (r"(?:in|at) the (?:very )?(?:back|rear)(?! of)", "camera_farthest"),
    (r"(?:that is |which is )?(?:the )?(?:closest|nearest) to (?:the camera|the viewer|me|us|you)", "camera_nearest"),
    (
        r"(?:that is |which is )?(?:the )?(?:farthest|furthest) (?:away )?from (?:the camera|the viewer|me|us|you)",
        "camera_farthest",
    ),
    (r"(?:that is |which is )?far(?:ther)? (?:away )?from (?:the camera|the viewer|me|us|you)", "camera_farthest"),
]
ORDINAL_DIRECTIONS = {
    "left": "leftmost",
    "right": "rightmost",
    "front": "camera_nearest",
    "camera": "camera_nearest",
    "back": "camera_farthest",
    "rear": "camera_farthest",
}
FILLERS = {
    "the",
    "a",
    "an",
    "that",
    "which",
    "who",
    "is",
    "are",
    "stands",
    "standing",
    "sits",
    "sitting",
    "located",
    "placed",
    "positioned",
    "one",
    "ones",
    "object",
    "thing",
    "item",
    "and",
    "of",
    "its",
    "it",
    "side",
    "most",
    "very",
    "from",
}


@dataclass
class Relation:
    """A binary relation of the target to anchor phrase(s): ``kind`` in BINARY's values; ``anchors`` the noun
    phrases ("the cabinet"; two for "between the bed and the desk", one plural for "between the chairs");
    ``camera``: the anchor is the viewer ("closest to the camera")."""

    kind: str
    anchors: list[str]
    phrase: str
    camera: bool = False


@dataclass
class Selector:
    """A unary choice among the target's instances: ``kind`` (leftmost, rightmost, middle, camera_nearest,
    camera_farthest, biggest, smallest, tallest, shortest, highest, lowest), ``rank`` 1 = the extreme one
    ("the second chair from the left" is leftmost rank 2, "the last" -1)."""

    kind: str
    phrase: str
    rank: int = 1


@dataclass
class ParsedReferral:
    """A sentence split for 3D resolution. ``head``: the words naming the target ("chair"; "" for "the one next
    to ...": any object); ``count``: how many instances it names (None = one, the definite singular; -1 = all);
    ``view``: the input view whose camera frames left / right / front / behind (None = view 0)."""

    text: str
    head: str
    relations: list[Relation] = field(default_factory=list)
    selectors: list[Selector] = field(default_factory=list)
    count: int | None = None
    view: int | None = None

    @property
    def plain(self) -> bool:
        """No relation, selector or count: the class-name / text-module path answers it unchanged."""
        return not (self.relations or self.selectors or self.count is not None)


def _norm(text: str) -> str:
    t = text.lower().replace("’", "'")
    t = re.sub(r"[^a-z0-9' -]+", " ", t)
    return re.sub(r"\s+", " ", t).strip()


def _view_of(t: str) -> tuple[str, int | None]:
    """Strip "(as seen) from view 1" / "in the second image" and return the view index (0-based as the bundle's
    view names: "view 1" is view1; "the first image" is view0)."""
    pat = r"(?:as )?(?:seen |viewed |looking )?(?:from|in) (?:the )?(?:view|camera|image|photo|picture|frame) ?(\d+)"
    m = re.search(pat, t)
    if m:
        return (t[: m.start()] + t[m.end() :]).strip(), int(m.group(1))
    ords = "|".join(k for k in ORDINAL_WORDS if ORDINAL_WORDS[k] > 0)
    m = re.search(
        rf"(?:as )?(?:seen |viewed |looking )?(?:from|in) the ({ords}) (?:view|camera|image|photo|picture|frame)", t
    )
    if m:
        return (t[: m.start()] + t[m.end() :]).strip(), ORDINAL_WORDS[m.group(1)] - 1
    return t, None


def _clean_phrase(p: str) -> str:
    p = re.sub(r"^(?:and |that is |which is |who is |is |are |it is )+", "", p.strip())
    p = re.sub(r"(?: and| that| which| is| are| it)+$", "", p)
    return p.strip()


def _split_anchors(kind: str, arg: str) -> list[str]:
    if kind == "between":
        parts = [_clean_phrase(x) for x in re.split(r"\band\b|,", arg) if _clean_phrase(x)]
        return parts or [arg]
    return [arg]


def _count_of(words: list[str]) -> tuple[int | None, list[str]]:
    """Counts of the head phrase: "the two chairs" -> 2, "both chairs" -> 2, "all (the) chairs" / "the chairs"
    -> -1 (every one). Returns the count and the words without the count word."""
    out, count = [], None
    for w in words:
        if w in NUMBER_WORDS and w != "one" and count is None:
            count = NUMBER_WORDS[w]
            continue
        if w.isdigit() and count is None and 1 < int(w) < 100:
            count = int(w)
            continue
        if w in ("all", "every", "each") and count is None:
            count = -1
            continue
        out.append(w)
    if count is None and out:
        last = out[-1]
        # a plural head noun: "the chairs" (a singular noun ending in s, "glass", "bus", stays singular)
        if len(last) > 3 and last.endswith("s") and not last.endswith(("ss", "us", "is")):
            count = -1
    if count is not None and out and out[-1].endswith("s") and not out[-1].endswith(("ss", "us", "is")):
        out[-1] = out[-1][:-1]  # the class name is singular ("walls" must name the stuff class "wall")
    return count, out


def parse_referral(text: str) -> ParsedReferral:
    """Split a referring sentence into target phrase, relations, selectors, count and view (see the module doc)."""
    t, view = _view_of(_norm(text))
    selectors: list[Selector] = []
    # ordinals: "the second chair from the left", "the second from the right chair", "the last chair on the left"
    ords = "|".join(ORDINAL_WORDS)
    dirs = "|".join(ORDINAL_DIRECTIONS)
    m = re.search(rf"\b({ords})\b((?: [a-z]+){{0,3}}?) (?:from|on|to|at) the ({dirs})(?: side)?(?! of)\b", t)
    if m:
        rank = ORDINAL_WORDS[m.group(1)]
        selectors.append(Selector(ORDINAL_DIRECTIONS[m.group(3)], m.group(0), rank))
        t = (t[: m.start()] + m.group(2) + t[m.end() :]).strip()
    for pat, kind in UNARY_PHRASES:
        m = re.search(rf"\b{pat}\b", t)
        if m:
            selectors.append(Selector(kind, m.group(0)))
            t = (t[: m.start()] + " " + t[m.end() :]).strip()
    t = re.sub(r"\s+", " ", t)
    # binary relations: the keyword occurrences, longest first at each position
    keys = sorted(BINARY, key=len, reverse=True)
    pat = re.compile(r"\b(" + "|".join(re.escape(k) for k in keys) + r")\b")
    hits = []
    pos = 0
    while True:
        m = pat.search(t, pos)
        if not m:
            break
        rest = t[m.end() :].strip()
        # a one-word keyword needs a determiner after it: "the nearest chair" / "the near chair" name a selector
        if " " not in m.group(1) and not (rest.startswith(DETERMINERS) or rest in CAMERA_WORDS):
            pos = m.end()
            continue
        hits.append(m)
        pos = m.end()
    head = t[: hits[0].start()] if hits else t
    relations: list[Relation] = []
    for k, m in enumerate(hits):
        end = hits[k + 1].start() if k + 1 < len(hits) else len(t)
        arg = _clean_phrase(t[m.end() : end])
        kind = BINARY[m.group(1)]
        if not arg:
            continue
        camera = arg in CAMERA_WORDS or arg.endswith(" camera")
        if camera and kind in ("closest", "near"):
            selectors.append(Selector("camera_nearest", m.group(0) + " " + arg))
            continue
        if camera and kind in ("far", "farthest"):
            selectors.append(Selector("camera_farthest", m.group(0) + " " + arg))
            continue
        relations.append(Relation(kind, _split_anchors(kind, arg), f"{m.group(1)} {arg}", camera))
    words = [w for w in _clean_phrase(head).split() if w]
    # "the left one of the two chairs": the class is named after "of"
    group = "of" in words and any(w in ("one", "ones") for w in words[: words.index("of")])
    if group:
        i = words.index("of")
        mods, words = words[:i], words[i + 1 :]
        words = [w for w in mods if w in HEAD_SELECTORS] + words
    kept = []
    for w in words:
        if w in HEAD_SELECTORS:
            selectors.append(Selector(HEAD_SELECTORS[w], w))
        else:
            kept.append(w)
    count, kept = _count_of(kept)
    if group:  # "the left one of the two chairs": the count is the group's, the target is one of them
        count = None
    head_words = [w for w in kept if w not in FILLERS]
    return ParsedReferral(text, " ".join(head_words), relations, selectors, count, view)
