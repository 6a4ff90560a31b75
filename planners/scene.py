"""Scene parsing of the ``cam_high`` image with OpenCV: which task objects are there, and roughly where.

The simulated scenes (and most real ones) are a tabletop seen from above with a few strongly
coloured objects. The parser finds the table (the largest uniformly coloured warm region), then
the saturated colour blobs that are not the table, plus darker blotches on the table (a dirty
patch). ``SCENE_OBJECTS`` says which blobs count as which task object; it is data, so a new
prop is one line. The parser is a coarse check, not a detector: it answers "is there a green
thing on the table, left of centre", which is what the offline planner needs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planners.base import Image, PlanError

HUE_RANGES: tuple[tuple[str, int, int], ...] = (
    ("red", 0, 6),
    ("orange", 7, 19),
    ("yellow", 20, 34),
    ("green", 35, 85),
    ("cyan", 86, 99),
    ("blue", 100, 130),
    ("purple", 131, 169),
    ("red", 170, 180),
)
"""OpenCV hue (0..180) bands -> colour names."""

MIN_SATURATION = 90
MIN_VALUE = 50
MIN_BLOB_FRACTION = 1.2e-4
"""Smallest blob kept, as a fraction of the image (about 9 pixels at 240 x 320)."""
MAX_BLOB_FRACTION = 0.15
TABLE_MIN_FRACTION = 0.04


@dataclass(frozen=True)
class ObjectCue:
    """Which blobs count as one kind of task object."""

    colours: tuple[str, ...]
    min_area: float = MIN_BLOB_FRACTION
    max_area: float = 0.05
    max_aspect: float = 4.0
    min_aspect: float = 1.0
    on_table: bool = False


SCENE_OBJECTS: dict[str, ObjectCue] = {
    "trash": ObjectCue(colours=("green",)),
    "sponge": ObjectCue(colours=("yellow",)),
    "stain": ObjectCue(colours=("brown",), on_table=True),
    "cube": ObjectCue(colours=("red",), max_aspect=2.5),
    "peg": ObjectCue(colours=("red",), min_aspect=2.5, max_aspect=8.0),
    "socket": ObjectCue(colours=("blue",)),
    "piece": ObjectCue(colours=("red", "green", "blue", "yellow"), max_area=0.0015, max_aspect=2.5),
    "bin": ObjectCue(colours=("blue",), max_area=0.15),
}
"""Task object name -> how it looks in ``cam_high``. Tuned on the simulated scenes."""


@dataclass(frozen=True)
class Blob:
    """One coloured region: colour name, area (fraction of the image), centre and box (normalised 0..1)."""

    colour: str
    area: float
    centre: tuple[float, float]
    """(u, v): u from the left edge, v from the top edge."""
    box: tuple[float, float, float, float]
    """(u0, v0, u1, v1)."""
    on_table: bool = False

    @property
    def aspect(self) -> float:
        w = max(self.box[2] - self.box[0], 1e-6)
        h = max(self.box[3] - self.box[1], 1e-6)
        return max(w / h, h / w)

    @property
    def where(self) -> str:
        """Rough position in the image: left / centre / right, far / middle / near (top to bottom)."""
        u, v = self.centre
        horiz = "left" if u < 0.4 else "right" if u > 0.6 else "centre"
        depth = "far" if v < 0.4 else "near" if v > 0.65 else "middle"
        return f"{depth} {horiz}"


@dataclass
class Scene:
    """What the parser saw: the blobs, the table box (if found), the image size."""

    blobs: list[Blob] = field(default_factory=list)
    table: tuple[float, float, float, float] | None = None
    size: tuple[int, int] = (0, 0)

    def colours(self) -> list[str]:
        """Colours of the blobs, largest first, each once."""
        out: list[str] = []
        for b in sorted(self.blobs, key=lambda b: -b.area):
            if b.colour not in out:
                out.append(b.colour)
        return out

    def find(self, name: str) -> list[Blob]:
        """Blobs that look like task object ``name`` (see ``SCENE_OBJECTS``)."""
        if name not in SCENE_OBJECTS:
            raise KeyError(f"unknown scene object {name!r}; known: {', '.join(sorted(SCENE_OBJECTS))}")
        cue = SCENE_OBJECTS[name]
        return [
            b
            for b in self.blobs
            if b.colour in cue.colours
            and cue.min_area <= b.area <= cue.max_area
            and cue.min_aspect <= b.aspect <= cue.max_aspect
            and (b.on_table or not cue.on_table)
        ]

    def has(self, name: str) -> bool:
        return bool(self.find(name))

    def describe(self) -> str:
        """One line for a reasoning text: the table and every blob with its rough place."""
        known = {id(b) for name in SCENE_OBJECTS for b in self.find(name)}
        shown = [b for b in self.blobs if id(b) in known]
        if not shown:
            return "no distinct coloured objects" + (" on the table" if self.table else "")
        parts = [f"a {b.colour} object ({b.where}, {100 * b.area:.2f}% of the view)" for b in shown[:8]]
        more = f" and {len(shown) - 8} more" if len(shown) > 8 else ""
        return ("a table with " if self.table else "") + ", ".join(parts) + more


def _hue_name(h: np.ndarray) -> np.ndarray:
    names = np.full(h.shape, "", dtype=object)
    for name, lo, hi in HUE_RANGES:
        names[(h >= lo) & (h <= hi)] = name
    return names


def parse_scene(image: Image) -> Scene:
    """Find the table and the coloured blobs in an RGB uint8 image."""
    import cv2

    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] < 3:
        raise PlanError(f"the scene image must be an RGB uint8 array of shape HxWx3, got {arr.dtype} {arr.shape}")
    rgb = np.ascontiguousarray(arr[:, :, :3])
    h_img, w_img = rgb.shape[:2]
    total = float(h_img * w_img)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    hue, sat, val = (hsv[:, :, i].astype(np.int32) for i in range(3))
    saturated = (sat >= MIN_SATURATION) & (val >= MIN_VALUE)

    # the table: the largest saturated warm region (wood, tan); its colour is then excluded
    table_box = None
    table_mask = np.zeros(hue.shape, dtype=bool)
    warm = saturated & (hue >= 5) & (hue <= 30)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(warm.astype(np.uint8), connectivity=8)
    if n > 1:
        biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[biggest, cv2.CC_STAT_AREA] >= TABLE_MIN_FRACTION * total:
            region = labels == biggest
            th, ts, tv = (int(np.median(c[region])) for c in (hue, sat, val))
            table_mask = region & (np.abs(hue - th) <= 5) & (np.abs(sat - ts) <= 45) & (np.abs(val - tv) <= 45)
            x, y, w, h = (int(v) for v in stats[biggest, :4])
            table_box = (x / w_img, y / h_img, (x + w) / w_img, (y + h) / h_img)
            brown = region & ~table_mask & (val < 0.8 * tv) & (np.abs(hue - th) <= 10)
        else:
            brown = np.zeros(hue.shape, dtype=bool)
    else:
        brown = np.zeros(hue.shape, dtype=bool)

    names = _hue_name(hue)
    blobs: list[Blob] = []
    masks: dict[str, np.ndarray] = {}
    for colour in {c for c, _, _ in HUE_RANGES}:
        masks[colour] = saturated & ~table_mask & ~brown & (names == colour)
    masks["brown"] = brown
    for colour, mask in masks.items():
        if not mask.any():
            continue
        n, labels, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        for i in range(1, n):
            area = stats[i, cv2.CC_STAT_AREA] / total
            if not MIN_BLOB_FRACTION <= area <= MAX_BLOB_FRACTION:
                continue
            x, y, w, h = (int(v) for v in stats[i, :4])
            cu, cv_ = float(cents[i][0]) / w_img, float(cents[i][1]) / h_img
            inside = (
                table_box is not None and table_box[0] <= cu <= table_box[2] and table_box[1] <= cv_ <= table_box[3]
            )
            blobs.append(
                Blob(
                    colour=colour,
                    area=float(area),
                    centre=(cu, cv_),
                    box=(x / w_img, y / h_img, (x + w) / w_img, (y + h) / h_img),
                    on_table=bool(inside),
                )
            )
    blobs.sort(key=lambda b: (b.centre[0], b.centre[1]))
    return Scene(blobs=blobs, table=table_box, size=(h_img, w_img))
