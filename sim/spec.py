"""The vine spec format ``vinebench.vine/1``: load, validate, save.

A spec describes one cordon-trained vine as a tree of organs, each a centreline
polyline in the world frame (metres, z up, x along the row, vine near y = 0,
camera and robot on the y < 0 side). See ``docs/vine-spec.md``.

The parent/child rules are the seed paper's Table "Relationships between the
different types of organs" (section "Grapevine Plant Model Structure"): main
cordon -> arm, spur, cane; arm -> spur, cane; spur -> cane; cane -> node. Nodes
are not organs of their own in a spec: they are arc-length positions on a cane.
"""

from __future__ import annotations

import copy
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "vinebench.vine/1"

#: Organ types a spec may contain (the paper's five classes less ``node``).
ORGAN_TYPES: tuple[str, ...] = ("main_cordon", "arm", "spur", "cane")
#: COCO categories, in this order everywhere (ids 1..5).
CATEGORIES: tuple[str, ...] = ("main_cordon", "arm", "spur", "cane", "node")

#: Paper's relationship table: child type -> parent types allowed.
ALLOWED_PARENTS: dict[str, frozenset[str]] = {
    "main_cordon": frozenset(),
    "arm": frozenset({"main_cordon"}),
    "spur": frozenset({"main_cordon", "arm"}),
    "cane": frozenset({"main_cordon", "arm", "spur"}),
}

#: Largest distance (m) an organ's origin may lie outside its parent's surface.
ORIGIN_TOLERANCE_M = 0.01


class SpecError(ValueError):
    """A spec that breaks the format; the message names the organ and the field."""

    def __init__(self, message: str, organ_id: int | None = None, field_name: str | None = None):
        super().__init__(message)
        self.organ_id = organ_id
        self.field_name = field_name


def _err(organ_id: Any, field_name: str, what: str) -> SpecError:
    where = f"organ {organ_id}" if organ_id is not None else "spec"
    return SpecError(f"{where}: field '{field_name}': {what}", organ_id, field_name)


@dataclass
class Organ:
    """One organ: centreline ``points`` (N x 3, m, world), radius (m) tapering to ``tip_radius``.

    ``nodes`` are arc-length positions (m, measured from ``points[0]``) of buds; canes only.
    """

    id: int
    type: str
    parent: int | None
    points: np.ndarray
    radius: float
    tip_radius: float | None = None
    nodes: list[float] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    # -- geometry -----------------------------------------------------------
    @property
    def origin(self) -> np.ndarray:
        return self.points[0]

    @property
    def endpoint(self) -> np.ndarray:
        return self.points[-1]

    @property
    def cumulative_length(self) -> np.ndarray:
        """Arc length (m) at each polyline vertex, starting at 0."""
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length(self) -> float:
        return float(self.cumulative_length[-1])

    @property
    def end_radius(self) -> float:
        return float(self.tip_radius if self.tip_radius is not None else self.radius)

    def radius_at(self, s: float) -> float:
        """Radius (m) at arc length ``s`` (m), linear taper from base to tip."""
        return float(self.radii_at(float(s)))

    def point_at(self, s: float) -> np.ndarray:
        """Centreline point (m, world) at arc length ``s`` (clamped to the organ)."""
        return self.points_at(np.array([float(s)]))[0]

    def points_at(self, s: np.ndarray) -> np.ndarray:
        """Centreline points (N x 3, m, world) at arc lengths ``s`` (N, m), each clamped to the organ:
        linear between the polyline's vertices."""
        cum = self.cumulative_length
        s = np.clip(np.asarray(s, float).reshape(-1), 0.0, float(cum[-1]))
        i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
        seg = cum[i + 1] - cum[i]
        t = np.where(seg <= 0, 0.0, (s - cum[i]) / np.where(seg <= 0, 1.0, seg))
        return self.points[i] + t[:, None] * (self.points[i + 1] - self.points[i])

    def radii_at(self, s: np.ndarray) -> np.ndarray:
        """Radii (m) at arc lengths ``s`` (m; any shape), linear taper from base to tip."""
        L = self.length
        t = np.zeros(np.shape(s)) if L <= 0 else np.clip(np.asarray(s, float) / L, 0.0, 1.0)
        return self.radius + t * (self.end_radius - self.radius)

    def tangent_at(self, s: float) -> np.ndarray:
        """Unit centreline direction at arc length ``s``."""
        cum = self.cumulative_length
        s = min(max(float(s), 0.0), float(cum[-1]))
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2))
        d = self.points[i + 1] - self.points[i]
        n = np.linalg.norm(d)
        return d / n if n > 0 else np.array([0.0, 0.0, 1.0])

    def project(self, p: np.ndarray) -> tuple[float, float]:
        """Closest centreline point to ``p``: (arc length s [m], distance [m])."""
        p = np.asarray(p, dtype=float)
        cum = self.cumulative_length
        best = (0.0, math.inf)
        for i in range(len(self.points) - 1):
            a, b = self.points[i], self.points[i + 1]
            ab = b - a
            L2 = float(ab @ ab)
            t = 0.0 if L2 <= 0 else float(np.clip((p - a) @ ab / L2, 0.0, 1.0))
            d = float(np.linalg.norm(a + t * ab - p))
            if d < best[1]:
                best = (float(cum[i] + t * math.sqrt(L2)), d)
        return best

    def node_positions(self) -> np.ndarray:
        """Node centres on the centreline (K x 3, m, world)."""
        return np.array([self.point_at(s) for s in self.nodes]).reshape(-1, 3)

    # -- serialisation ------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "id": self.id,
            "type": self.type,
            "parent": self.parent,
            "points": [[round(float(v), 6) for v in p] for p in self.points],
            "radius": round(float(self.radius), 6),
        }
        if self.tip_radius is not None:
            d["tip_radius"] = round(float(self.tip_radius), 6)
        if self.nodes:
            d["nodes"] = [round(float(s), 6) for s in self.nodes]
        d.update(self.extra)
        return d


@dataclass
class VineSpec:
    """A whole vine: organs plus optional ``trellis``, ``camera`` and ``scene`` blocks."""

    name: str
    organs: list[Organ]
    trellis: dict[str, Any] | None = None
    camera: dict[str, Any] | None = None
    scene: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._index = {o.id: o for o in self.organs}

    def organ(self, organ_id: int) -> Organ:
        return self._index[organ_id]

    def children(self, organ_id: int) -> list[Organ]:
        return [o for o in self.organs if o.parent == organ_id]

    def ancestors(self, organ_id: int) -> list[Organ]:
        """Parent, grandparent, ... up to the main cordon."""
        out = []
        o = self._index[organ_id]
        while o.parent is not None:
            o = self._index[o.parent]
            out.append(o)
        return out

    def descendants(self, organ_id: int) -> list[Organ]:
        out, stack = [], [organ_id]
        while stack:
            for c in self.children(stack.pop()):
                out.append(c)
                stack.append(c.id)
        return out

    @property
    def main_cordon(self) -> Organ:
        return next(o for o in self.organs if o.type == "main_cordon")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (m, world) of all organs, radii included."""
        pts = np.concatenate([o.points for o in self.organs])
        r = max(o.radius for o in self.organs)
        return pts.min(axis=0) - r, pts.max(axis=0) + r

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"format": FORMAT, "name": self.name, "organs": [o.to_dict() for o in self.organs]}
        for key in ("trellis", "camera", "scene"):
            v = getattr(self, key)
            if v is not None:
                d[key] = v
        d.update(self.extra)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1) + "\n"

    def copy(self) -> "VineSpec":
        return VineSpec.from_dict(copy.deepcopy(self.to_dict()), validate=False)

    @classmethod
    def from_dict(cls, data: Any, validate: bool = True) -> "VineSpec":
        spec = _parse(data)
        if validate:
            validate_spec(spec)
        return spec


# ---------------------------------------------------------------------------
def _number(x: Any, organ_id: Any, field_name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
        raise _err(organ_id, field_name, f"expected a finite number, got {x!r}")
    return float(x)


def _parse(data: Any) -> VineSpec:
    if not isinstance(data, dict):
        raise _err(None, "format", "a vine spec is a JSON object")
    if data.get("format") != FORMAT:
        raise _err(None, "format", f"expected '{FORMAT}', got {data.get('format')!r}")
    organs_raw = data.get("organs")
    if not isinstance(organs_raw, list) or not organs_raw:
        raise _err(None, "organs", "expected a non-empty list of organs")
    organs: list[Organ] = []
    known = {"id", "type", "parent", "points", "radius", "tip_radius", "nodes"}
    for k, raw in enumerate(organs_raw):
        if not isinstance(raw, dict):
            raise _err(None, f"organs[{k}]", "each organ is a JSON object")
        oid = raw.get("id")
        if isinstance(oid, bool) or not isinstance(oid, int):
            raise _err(f"#{k}", "id", f"expected an integer id, got {oid!r}")
        otype = raw.get("type")
        if otype not in ORGAN_TYPES:
            raise _err(oid, "type", f"unknown type {otype!r}; expected one of {', '.join(ORGAN_TYPES)}")
        parent = raw.get("parent")
        if parent is not None and (isinstance(parent, bool) or not isinstance(parent, int)):
            raise _err(oid, "parent", f"expected an organ id or null, got {parent!r}")
        pts = raw.get("points")
        if not isinstance(pts, list) or len(pts) < 2:
            raise _err(oid, "points", "expected at least 2 points [x, y, z]")
        for p in pts:
            if not isinstance(p, list) or len(p) != 3:
                raise _err(oid, "points", f"each point is [x, y, z] in metres, got {p!r}")
            for v in p:
                _number(v, oid, "points")
        points = np.asarray(pts, dtype=float)
        if np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) <= 0):
            raise _err(oid, "points", "consecutive points must differ")
        radius = _number(raw.get("radius"), oid, "radius")
        if radius <= 0:
            raise _err(oid, "radius", f"must be positive, got {radius}")
        tip = raw.get("tip_radius")
        if tip is not None:
            tip = _number(tip, oid, "tip_radius")
            if tip <= 0:
                raise _err(oid, "tip_radius", f"must be positive, got {tip}")
        nodes_raw = raw.get("nodes", [])
        if not isinstance(nodes_raw, list):
            raise _err(oid, "nodes", "expected a list of arc lengths in metres")
        nodes = [_number(s, oid, "nodes") for s in nodes_raw]
        extra = {k2: v for k2, v in raw.items() if k2 not in known}
        organs.append(Organ(oid, otype, parent, points, radius, tip, nodes, extra))
    blocks = {}
    for key in ("trellis", "camera", "scene"):
        v = data.get(key)
        if v is not None and not isinstance(v, dict):
            raise _err(None, key, "expected a JSON object")
        blocks[key] = v
    extra = {k: v for k, v in data.items() if k not in {"format", "name", "organs", "trellis", "camera", "scene"}}
    name = data.get("name", "vine")
    if not isinstance(name, str):
        raise _err(None, "name", "expected a string")
    return VineSpec(name, organs, blocks["trellis"], blocks["camera"], blocks["scene"], extra)


def validate_spec(spec: VineSpec) -> None:
    """Raise :class:`SpecError` on the first rule the spec breaks (see docs/vine-spec.md)."""
    seen: set[int] = set()
    for o in spec.organs:
        if o.id in seen:
            raise _err(o.id, "id", "duplicate id")
        seen.add(o.id)
    index = {o.id: o for o in spec.organs}
    cordons = [o for o in spec.organs if o.type == "main_cordon"]
    if len(cordons) != 1:
        raise _err(None, "organs", f"expected exactly one main_cordon, found {len(cordons)}")
    for o in spec.organs:
        if o.type == "main_cordon":
            if o.parent is not None:
                raise _err(o.id, "parent", "a main_cordon has no parent (null)")
            continue
        if o.parent is None:
            raise _err(o.id, "parent", f"a {o.type} needs a parent")
        if o.parent not in index:
            raise _err(o.id, "parent", f"parent {o.parent} does not exist")
    # Cycles before the type table, so that a loop is reported as one (the table alone would
    # refuse every loop, but with a less helpful message). A path longer than the organ count loops.
    for o in spec.organs:
        cur, steps = o, 0
        while cur.parent is not None:
            cur = index[cur.parent]
            steps += 1
            if steps > len(spec.organs) or cur.id == o.id:
                raise _err(o.id, "parent", "the parent chain forms a cycle")
    for o in spec.organs:
        if o.parent is None:
            continue
        ptype = index[o.parent].type
        if ptype not in ALLOWED_PARENTS[o.type]:
            allowed = ", ".join(sorted(ALLOWED_PARENTS[o.type]))
            raise _err(o.id, "parent", f"a {o.type} cannot grow on a {ptype} (allowed parents: {allowed})")
    for o in spec.organs:
        if o.nodes and o.type != "cane":
            raise _err(o.id, "nodes", "only canes carry nodes")
        L = o.length
        for s in o.nodes:
            if not (0.0 <= s <= L):
                raise _err(o.id, "nodes", f"node at {s:.4f} m lies outside the cane (length {L:.4f} m)")
        if o.parent is not None:
            p = index[o.parent]
            s, dist = p.project(o.origin)
            outside = dist - p.radius_at(s)
            if outside > ORIGIN_TOLERANCE_M:
                raise _err(
                    o.id, "points",
                    f"origin lies {outside * 1000:.1f} mm outside the surface of parent {p.id} (max {ORIGIN_TOLERANCE_M * 1000:.0f} mm)",
                )


def load_spec(path: str | os.PathLike) -> VineSpec:
    """Read and validate a spec file; :class:`SpecError` names what is wrong."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SpecError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    try:
        return VineSpec.from_dict(data)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}", exc.organ_id, exc.field_name) from None


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600; match a plain open()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_spec(spec: VineSpec, path: str | os.PathLike) -> None:
    atomic_write_text(path, spec.to_json())
