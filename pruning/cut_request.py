"""The pruning stage's output type: one requested cut, with its pose, where it came from and why.

A :class:`CutRequest` is what the pruning side asks the robot to cut. Its JSON form is one item of
``pruning.json``'s ``cuts`` (``vinebench.pruning/1``, docs/pruning.md): :meth:`CutRequest.to_json`
writes the keys that format has always had, and :meth:`CutRequest.from_json` reads them back.

Field names carry their units; the JSON keys keep the format's names (``position`` is
``position_m``, ``image_xy`` is ``image_xy_px``). Fields an evaluation on a simulated vine sets
(``organ``, ``s_m``, ``label_distance_m``, ``match``) stay None on a real capture.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class CutMatch:
    """How an evaluation matched a cut: the index of its ground-truth cut (None: no match) and the
    distance between them [mm] (None without a match)."""

    gt_index: int | None
    error_mm: float | None = None


@dataclass
class CutRequest:
    """One cut the pruning stage requests, in the world frame (m; z up, x along the row)."""

    cut_type: str | None  # "clean", "base_bud", "spur" or "replacement" (the paper's cut types)
    position_m: Vec3  # [m] the cutting point
    orientation_wxyz: tuple[float, float, float, float]  # tool frame: x organ axis, z approach
    rule: str | None = None  # the rule that made it ("spur:parent", "other_cane", ...)
    image_xy_px: tuple[float, float] | None = None  # [px] the cutting point in its view's image
    region: int | None = None  # the perceived organ id of the region (arm or spur) the cut belongs to
    item: int | None = None  # the plant-model item cut (its view's model)
    item_type: str | None = None  # the item's organ class
    region_item: int | None = None  # the plant-model item of the region
    alpha_rad: float | None = None  # [rad] image orientation of the organ's chord at the cut
    moved_px: int | None = None  # [px] how far the pruning point was moved onto the mask
    #: unit world direction of the organ at the cut, towards its far end (the way ``room_m`` counts)
    along: Vec3 | None = None
    #: [m] how far the cut may move back (negative) or on along ``along`` and stay in its window
    room_m: tuple[float, float] | None = None
    view: int | None = None  # the view whose plant model made the cut (several views)
    diameter_m: float | None = None  # [m] the organ's diameter where known exactly (ground-truth targets)
    # --- set by an evaluation against a simulated vine (vinebench.evaluation) ---
    organ: int | None = None  # the spec organ the cut lies on (None: none within reach, or not labelled)
    s_m: float | None = None  # [m] arc length of the cut on ``organ``
    label_distance_m: float | None = None  # [m] distance to the nearest spec centreline (None: not labelled)
    window: dict[str, Any] | None = None  # a ground-truth cut's window ({organ, s_min, s_max, below, above})
    match: CutMatch | None = None  # the scoring's match (None: not scored)
    #: keys of a cut record this type does not model (a user's own annotations), kept for the round trip
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def position(self) -> np.ndarray:
        """[m] the cutting point as an array."""
        return np.asarray(self.position_m, float)

    def to_json(self) -> dict[str, Any]:
        """The ``pruning.json`` cut record: the format's keys, in its order; optional keys only when set."""
        d: dict[str, Any] = {"organ": self.organ, "cut_type": self.cut_type, "position": list(self.position_m),
                             "orientation": list(self.orientation_wxyz),
                             "image_xy": None if self.image_xy_px is None else list(self.image_xy_px),
                             "region": self.region, "rule": self.rule, "item": self.item}
        for key, value in (("item_type", self.item_type), ("region_item", self.region_item),
                           ("alpha_rad", self.alpha_rad), ("moved_px", self.moved_px),
                           ("along", None if self.along is None else list(self.along)),
                           ("room_m", None if self.room_m is None else list(self.room_m)),
                           ("view", self.view), ("diameter_m", self.diameter_m), ("window", self.window)):
            if value is not None:
                d[key] = value
        if self.label_distance_m is not None or self.s_m is not None:
            d["s"] = self.s_m
        if self.label_distance_m is not None:
            d["label_distance_m"] = self.label_distance_m
        if self.match is not None:
            d["match"] = self.match.gt_index
            if self.match.error_mm is not None:
                d["error_mm"] = self.match.error_mm
        d.update(self.extra)
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "CutRequest":
        """A cut record of ``pruning.json`` (or a user's cut with at least ``position`` and ``orientation``)."""
        def vec(key: str, n: int) -> tuple | None:
            v = d.get(key)
            if v is None:
                return None
            if len(v) != n:
                raise ValueError(f"cut {key}: {n} numbers expected, got {len(v)}")
            return tuple(float(x) for x in v)

        known = {"organ", "cut_type", "position", "orientation", "image_xy", "region", "rule", "item", "item_type",
                 "region_item", "alpha_rad", "moved_px", "along", "room_m", "view", "diameter_m", "window", "s",
                 "label_distance_m", "match", "error_mm"}
        for key in ("position", "orientation"):
            if d.get(key) is None:
                raise ValueError(f"cut: no {key!r}")
        return cls(
            cut_type=d.get("cut_type"), position_m=vec("position", 3), orientation_wxyz=vec("orientation", 4),
            rule=d.get("rule"), image_xy_px=vec("image_xy", 2), region=d.get("region"), item=d.get("item"),
            item_type=d.get("item_type"), region_item=d.get("region_item"), alpha_rad=d.get("alpha_rad"),
            moved_px=d.get("moved_px"), along=vec("along", 3), room_m=vec("room_m", 2), view=d.get("view"),
            diameter_m=d.get("diameter_m"), organ=d.get("organ"), s_m=d.get("s"),
            label_distance_m=d.get("label_distance_m"), window=d.get("window"),
            match=CutMatch(d["match"], d.get("error_mm")) if "match" in d else None,
            extra={k: v for k, v in d.items() if k not in known})


def cuts_to_json(cuts: Sequence[CutRequest]) -> list[dict[str, Any]]:
    """``pruning.json``'s ``cuts`` list."""
    return [c.to_json() for c in cuts]


def cuts_from_json(items: Sequence[Mapping[str, Any]]) -> list[CutRequest]:
    """:class:`CutRequest` of each item of a ``cuts`` list."""
    return [CutRequest.from_json(d) for d in items]
