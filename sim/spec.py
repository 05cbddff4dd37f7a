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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control.tool_spec import CULTIVAR_STRENGTH_N_PER_MM2
from perception.base import CATEGORIES  # the COCO categories (ids 1..5), perception's classes
from sim import spec_limits as lim

FORMAT = "vinebench.vine/1"

#: Organ types a spec may contain (the paper's five classes less ``node``).
ORGAN_TYPES: tuple[str, ...] = ("main_cordon", "arm", "spur", "cane")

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
        # The scalar formula in the loop, run in order on the segments within rounding of the nearest
        # one, gives what it gives run on every segment (the first at the least distance wins): so the
        # results are bit for bit those of the plain loop, and a long polyline costs one numpy pass.
        starts, steps = self.points[:-1], np.diff(self.points, axis=0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            sq = np.einsum("ij,ij->i", steps, steps)
            ts = np.where(sq > 0, np.clip(np.einsum("ij,ij->i", p - starts, steps) / sq, 0.0, 1.0), 0.0)
            dists = np.linalg.norm(starts + ts[:, None] * steps - p, axis=1)
            near = np.flatnonzero(dists <= dists.min() * (1.0 + 1e-9) + 1e-12)
        cum = self.cumulative_length
        best = (0.0, math.inf)
        for i in near:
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


#: The optional top-level block of the wood's properties and its cutting-strength key.
WOOD_KEY = "wood"
WOOD_STRENGTH_KEY = "cutting_strength_n_per_mm2"
#: [N/mm^2] the cutting strength of a spec without a ``wood`` block: the middle of the cultivar range.
DEFAULT_CUTTING_STRENGTH = sum(CULTIVAR_STRENGTH_N_PER_MM2) / 2.0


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
    def cutting_strength_n_per_mm2(self) -> float:
        """The wood's cutting strength k [N per mm^2 of cross-section, flat blade]: ``wood.cutting_strength_n_per_mm2``,
        or :data:`DEFAULT_CUTTING_STRENGTH` for a spec without it."""
        return float(self.extra.get(WOOD_KEY, {}).get(WOOD_STRENGTH_KEY, DEFAULT_CUTTING_STRENGTH))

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
# Messages and number checks. A bad value is shown short and on one line: a huge integer's repr
# would itself fail (Python's int-str limit) and a long list would flood the line.
def show_value(x: Any) -> str:
    """A short one-line rendering of ``x`` for an error message."""
    if isinstance(x, bool) or x is None or isinstance(x, float):
        return repr(x)
    if isinstance(x, int):
        if abs(x) < 10**lim.MAX_INT_DIGITS:
            return repr(x)
        return f"an integer of about {int(x.bit_length() * 0.30103) + 1} digits"
    if isinstance(x, str):
        return repr(x) if len(x) <= 40 else repr(x[:40]) + "..."
    if isinstance(x, (list, tuple)):
        if len(x) <= 4 and not any(isinstance(v, (list, tuple, dict)) for v in x):
            return "[" + ", ".join(show_value(v) for v in x) + "]"
        return f"a list of {len(x)} items"
    if isinstance(x, dict):
        return f"an object with {len(x)} keys"
    return f"a {type(x).__name__}"


def _float(x: Any) -> float | None:
    """``x`` as a finite float, or None when it is not a finite JSON number (bools are not numbers)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    try:
        v = float(x)
    except OverflowError:  # an int beyond the float range
        return None
    return v if math.isfinite(v) else None


def _number(x: Any, organ_id: Any, field_name: str) -> float:
    v = _float(x)
    if v is None:
        raise _err(organ_id, field_name, f"expected a finite number, got {show_value(x)}")
    return v


def _real(x: Any, field_name: str, lo: float = -math.inf, hi: float = math.inf, unit: str = "") -> float:
    """A spec-level number within ``[lo, hi]`` (``unit`` for the message, e.g. " m")."""
    v = _float(x)
    if v is None or not lo <= v <= hi:
        where = "" if (lo, hi) == (-math.inf, math.inf) else f" in [{lo:g}, {hi:g}]{unit}"
        raise _err(None, field_name, f"expected a finite number{where}, got {show_value(x)}")
    return v


def _integer(x: Any, field_name: str, lo: int, hi: int) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or not lo <= x <= hi:
        raise _err(None, field_name, f"expected an integer in {lo}..{hi}, got {show_value(x)}")
    return x


def _reals(x: Any, field_name: str, n: int, lo: float, hi: float, what: str) -> list[float]:
    """A list of exactly ``n`` numbers in ``[lo, hi]``; ``what`` describes it (``[r, g, b] in 0..1``)."""
    if not isinstance(x, (list, tuple)) or len(x) != n:
        raise _err(None, field_name, f"expected {what}, got {show_value(x)}")
    out = [_float(v) for v in x]
    if any(v is None or not lo <= v <= hi for v in out):
        raise _err(None, field_name, f"expected {what}, got {show_value(x)}")
    return out  # type: ignore[return-value]


_BOX = (f"inside the world box |x| <= {lim.WORLD_ABS_X_M:g} m, |y| <= {lim.WORLD_ABS_Y_M:g} m, "
        f"{lim.WORLD_Z_M[0]:g} <= z <= {lim.WORLD_Z_M[1]:g} m")


def _in_box(p: np.ndarray) -> np.ndarray:
    """Which rows of ``p`` (N x 3, finite, m) lie in the world box."""
    return ((np.abs(p[:, 0]) <= lim.WORLD_ABS_X_M) & (np.abs(p[:, 1]) <= lim.WORLD_ABS_Y_M)
            & (p[:, 2] >= lim.WORLD_Z_M[0]) & (p[:, 2] <= lim.WORLD_Z_M[1]))


def _point(x: Any, field_name: str) -> np.ndarray:
    """An ``[x, y, z]`` (m, world) inside the world box."""
    v = np.asarray(_reals(x, field_name, 3, -math.inf, math.inf, "[x, y, z] in metres"))
    if not _in_box(v[None])[0]:
        raise _err(None, field_name, f"{show_value(list(x))} is not {_BOX}")
    return v


def _obj(x: Any, field_name: str) -> dict[str, Any]:
    if not isinstance(x, dict):
        raise _err(None, field_name, f"expected a JSON object, got {show_value(x)}")
    return x


def _at_most(n: int, limit: int, organ_id: Any, field_name: str, what: str) -> None:
    if n > limit:
        raise _err(organ_id, field_name, f"{n} {what}; at most {limit}")


def _check_id(oid: Any, label: str) -> int:
    if isinstance(oid, bool) or not isinstance(oid, int) or not 0 <= oid <= lim.MAX_ORGAN_ID:
        raise _err(label, "id", f"expected an integer id in 0..{lim.MAX_ORGAN_ID}, got {show_value(oid)}")
    return oid


def _check_json_tree(data: Any) -> None:
    """Refuse what no JSON file holds or what later code cannot take: nesting deeper than
    :data:`~sim.spec_limits.MAX_DEPTH` (without recursing, so a cyclic object is refused too),
    integers of more than :data:`~sim.spec_limits.MAX_INT_DIGITS` digits, NaN and infinities."""
    big = 10**lim.MAX_INT_DIGITS
    deepest: dict[int, int] = {}
    stack: list[tuple[Any, int, tuple]] = [(data, 1, ())]
    while stack:
        obj, depth, path = stack.pop()
        if depth > lim.MAX_DEPTH:
            raise _err(None, _path_name(path), f"lists and objects nested deeper than {lim.MAX_DEPTH} levels")
        if deepest.get(id(obj), 0) >= depth:
            continue  # an object shared by several parents, seen at least this deep already
        deepest[id(obj)] = depth
        items = obj.items() if isinstance(obj, dict) else enumerate(obj)
        for key, v in items:
            if isinstance(v, (list, tuple, dict)):
                stack.append((v, depth + 1, path + (key,)))
            elif isinstance(v, bool):
                continue
            elif isinstance(v, int) and abs(v) >= big:
                raise _err(None, _path_name(path + (key,)), f"{show_value(v)}; at most {lim.MAX_INT_DIGITS} digits")
            elif isinstance(v, float) and not math.isfinite(v):
                raise _err(None, _path_name(path + (key,)), f"{v!r} is not a JSON number")


def _path_name(path: tuple, most: int = 6) -> str:
    """``organs[2].points[0]`` for the path ("organs", 2, "points", 0); the first ``most`` keys, then ``...``."""
    out = ""
    for key in path[:most]:
        if not isinstance(key, str):
            out += f"[{show_value(key)}]"
        else:  # a key is the file's text: keep the message on one line
            key = key if key.isprintable() and len(key) <= 40 else show_value(key)
            out += f".{key}" if out else key
    return (out + ("..." if len(path) > most else "")) or "format"


def _parse(data: Any) -> VineSpec:
    if not isinstance(data, dict):
        raise _err(None, "format", "a vine spec is a JSON object")
    _check_json_tree(data)
    if data.get("format") != FORMAT:
        raise _err(None, "format", f"expected '{FORMAT}', got {show_value(data.get('format'))}")
    organs_raw = data.get("organs")
    if not isinstance(organs_raw, list) or not organs_raw:
        raise _err(None, "organs", "expected a non-empty list of organs")
    _at_most(len(organs_raw), lim.MAX_ORGANS, None, "organs", "organs")
    organs: list[Organ] = []
    known = {"id", "type", "parent", "points", "radius", "tip_radius", "nodes"}
    for k, raw in enumerate(organs_raw):
        if not isinstance(raw, dict):
            raise _err(None, f"organs[{k}]", "each organ is a JSON object")
        oid = _check_id(raw.get("id"), f"#{k}")
        otype = raw.get("type")
        if otype not in ORGAN_TYPES:
            raise _err(oid, "type", f"unknown type {show_value(otype)}; expected one of {', '.join(ORGAN_TYPES)}")
        parent = raw.get("parent")
        if parent is not None and (isinstance(parent, bool) or not isinstance(parent, int)
                                   or not 0 <= parent <= lim.MAX_ORGAN_ID):
            raise _err(oid, "parent", f"expected an organ id or null, got {show_value(parent)}")
        pts = raw.get("points")
        if not isinstance(pts, list) or len(pts) < 2:
            raise _err(oid, "points", "expected at least 2 points [x, y, z]")
        _at_most(len(pts), lim.MAX_POINTS_PER_ORGAN, oid, "points", "points")
        for p in pts:
            if not isinstance(p, list) or len(p) != 3:
                raise _err(oid, "points", f"each point is [x, y, z] in metres, got {show_value(p)}")
            for v in p:
                _number(v, oid, "points")
        points = np.asarray(pts, dtype=float)
        radius = _number(raw.get("radius"), oid, "radius")
        tip = raw.get("tip_radius")
        if tip is not None:
            tip = _number(tip, oid, "tip_radius")
        nodes_raw = raw.get("nodes", [])
        if not isinstance(nodes_raw, list):
            raise _err(oid, "nodes", "expected a list of arc lengths in metres")
        _at_most(len(nodes_raw), lim.MAX_NODES_PER_CANE, oid, "nodes", "nodes")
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
    """Raise :class:`SpecError` on the first rule the spec breaks (see docs/vine-spec.md).

    The ranges are :mod:`sim.spec_limits`. Values are range-checked before any arithmetic on
    them, so a refused spec prints nothing but the error (no overflow warnings).
    """
    _check_top_level(spec)
    total_length, total_nodes = 0.0, 0
    for k, o in enumerate(spec.organs):
        _check_organ_values(o, k)
        total_length += o.length
        total_nodes += len(o.nodes)
    if total_length > lim.MAX_TOTAL_LENGTH_M:
        raise _err(None, "organs", f"{total_length:.1f} m of wood in all; at most {lim.MAX_TOTAL_LENGTH_M:g} m")
    _at_most(total_nodes, lim.MAX_NODES, None, "organs", "nodes in all")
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
            raise _err(o.id, "parent", f"parent {show_value(o.parent)} does not exist")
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
    _check_trellis(spec.trellis)
    _check_wood(spec.extra.get(WOOD_KEY))
    _check_scene(spec.scene)
    _check_camera(spec.camera)


def _check_top_level(spec: VineSpec) -> None:
    if not isinstance(spec.name, str) or len(spec.name) > lim.MAX_NAME_CHARS or not spec.name.isprintable():
        raise _err(None, "name", f"expected a one-line string of at most {lim.MAX_NAME_CHARS} characters, got {show_value(spec.name)}")
    if not spec.organs:
        raise _err(None, "organs", "expected a non-empty list of organs")
    _at_most(len(spec.organs), lim.MAX_ORGANS, None, "organs", "organs")
    if "seed" in spec.extra:
        seed = spec.extra["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= lim.MAX_SEED:
            raise _err(None, "seed", f"expected an integer in 0..2**63-1 (the generator's seed), got {show_value(seed)}")


def _check_organ_values(o: Organ, k: int) -> None:
    """One organ's own numbers: id, counts, world box, segment and organ lengths, radii, nodes."""
    _check_id(o.id, f"#{k}")
    pts = np.asarray(o.points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise _err(o.id, "points", "expected at least 2 points [x, y, z]")
    _at_most(len(pts), lim.MAX_POINTS_PER_ORGAN, o.id, "points", "points")
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise _err(o.id, "points", f"point {i} is not finite: {pts[i].tolist()}")
    inside = _in_box(pts)
    if not inside.all():
        i = int(np.argmin(inside))
        raise _err(o.id, "points", f"point {i} {[float(f'{v:.6g}') for v in pts[i]]} is not {_BOX}")
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    i = int(np.argmin(seg))
    if seg[i] < lim.MIN_SEGMENT_M * (1.0 - 1e-9):  # a step written as 0.0005 m is 0.00049999... m in floats
        raise _err(o.id, "points", f"points {i} and {i + 1} lie {seg[i]:.3g} m apart; consecutive points must be at least "
                                   f"{lim.MIN_SEGMENT_M * 1000:g} mm apart")
    length = float(seg.sum())
    if length > lim.MAX_ORGAN_LENGTH_M:
        raise _err(o.id, "points", f"the organ is {length:.1f} m long; at most {lim.MAX_ORGAN_LENGTH_M:g} m")
    lo, hi = lim.RADIUS_M
    for name, r in (("radius", o.radius), ("tip_radius", o.tip_radius)):
        if r is None and name == "tip_radius":
            continue
        v = _number(r, o.id, name)
        if v <= 0:
            raise _err(o.id, name, f"must be positive, got {v}")
        if not lo <= v <= hi:
            raise _err(o.id, name, f"must be within {lo * 1000:g} mm .. {hi:g} m, got {v:g} m")
    _at_most(len(o.nodes), lim.MAX_NODES_PER_CANE, o.id, "nodes", "nodes")
    for s in o.nodes:
        _number(s, o.id, "nodes")


def _check_wood(w: Any) -> None:
    """The optional ``wood`` block: its cutting strength within :data:`sim.spec_limits.CUTTING_STRENGTH_N_PER_MM2`."""
    if w is None:
        return
    w = _obj(w, WOOD_KEY)
    if WOOD_STRENGTH_KEY in w:
        _real(w[WOOD_STRENGTH_KEY], f"{WOOD_KEY}.{WOOD_STRENGTH_KEY}", *lim.CUTTING_STRENGTH_N_PER_MM2, " N/mm^2")


def _check_trellis(t: Any) -> None:
    """The keys :func:`sim.arena.trellis_from_spec` reads; others are kept unread."""
    if t is None:
        return
    t = _obj(t, "trellis")
    X, Y = lim.WORLD_ABS_X_M, lim.WORLD_ABS_Y_M
    if "cordon_height" in t:
        _real(t["cordon_height"], "trellis.cordon_height", *lim.WORLD_Z_M, " m")
    if "catch_wire_heights" in t:
        v = t["catch_wire_heights"]
        if not isinstance(v, list):
            raise _err(None, "trellis.catch_wire_heights", f"expected a list of heights in metres, got {show_value(v)}")
        _at_most(len(v), lim.MAX_CATCH_WIRES, None, "trellis.catch_wire_heights", "catch wires")
        for z in v:
            _real(z, "trellis.catch_wire_heights", *lim.WORLD_Z_M, " m")
    if "post_x" in t:
        v = t["post_x"]
        if not isinstance(v, list) or len(v) < 2:
            raise _err(None, "trellis.post_x", f"expected a list of at least 2 post positions (m), got {show_value(v)}")
        _at_most(len(v), lim.MAX_POSTS, None, "trellis.post_x", "posts")
        xs = [_real(x, "trellis.post_x", -X, X, " m") for x in v]
        if max(xs) - min(xs) < lim.MIN_WIRE_SPAN_M:
            raise _err(None, "trellis.post_x", f"the outermost posts must stand at least {lim.MIN_WIRE_SPAN_M:g} m apart "
                                               "(the wires run between them)")
    for key, (lo, hi) in (("post_height", lim.POST_HEIGHT_M), ("post_radius", lim.POST_RADIUS_M),
                          ("wire_radius", lim.WIRE_RADIUS_M), ("trunk_radius", lim.TRUNK_RADIUS_M)):
        if key in t:
            _real(t[key], f"trellis.{key}", lo, hi, " m")
    if "wire_y" in t:
        _real(t["wire_y"], "trellis.wire_y", -Y, Y, " m")
    if "trunk_base" in t:
        v = t["trunk_base"]
        what = f"[x, y] in metres with |x| <= {X:g}, |y| <= {Y:g}"
        if not isinstance(v, list) or len(v) != 2:
            raise _err(None, "trellis.trunk_base", f"expected {what}, got {show_value(v)}")
        _real(v[0], "trellis.trunk_base", -X, X, " m")
        _real(v[1], "trellis.trunk_base", -Y, Y, " m")


def _check_scene(s: Any) -> None:
    """The keys :mod:`sim.arena` reads (materials, distractors, lights); others are kept unread."""
    if s is None:
        return
    s = _obj(s, "scene")
    unit = lim.UNIT_RANGE
    rgb = "[r, g, b] with each channel in 0..1"
    if "light" in s:
        light = _obj(s["light"], "scene.light")
        if "dir" in light:
            m = lim.LIGHT_DIR_MAX_ABS
            d = _reals(light["dir"], "scene.light.dir", 3, -m, m, f"[x, y, z] with each component within +-{m:g}")
            if math.hypot(*d) < lim.LIGHT_DIR_MIN_NORM:
                raise _err(None, "scene.light.dir", f"the direction must not be zero (length at least {lim.LIGHT_DIR_MIN_NORM:g})")
        for key in ("intensity", "ambient"):
            if key in light:
                _real(light[key], f"scene.light.{key}", *unit)
    if "bark" in s:
        bark = _obj(s["bark"], "scene.bark")
        for key in CATEGORIES:
            if key in bark:
                _reals(bark[key], f"scene.bark.{key}", 3, *unit, rgb)
    if "texture" in s:
        texture = _obj(s["texture"], "scene.texture")
        for key in ("random", "mark_scale"):
            if key in texture:
                _real(texture[key], f"scene.texture.{key}", *unit)
    for key in ("ground_rgb", "sky_rgb", "post_rgb"):
        if key in s:
            _reals(s[key], f"scene.{key}", 3, *unit, rgb)
    if "distractors" in s:
        d = _obj(s["distractors"], "scene.distractors")
        if "rows" in d:
            _integer(d["rows"], "scene.distractors.rows", *lim.DISTRACTOR_ROWS)
        if "vines_per_row" in d:
            _integer(d["vines_per_row"], "scene.distractors.vines_per_row", *lim.DISTRACTOR_VINES_PER_ROW)
        for key, (lo, hi) in (("row_spacing", lim.ROW_SPACING_M), ("plant_spacing", lim.PLANT_SPACING_M)):
            if key in d:
                _real(d[key], f"scene.distractors.{key}", lo, hi, " m")


def _check_camera(c: Any) -> None:
    """The keys :func:`sim.camera.camera_for_vine` reads; others are kept unread."""
    if c is None:
        return
    from sim.camera import DEFAULT_SIZE, check_size  # sim.camera imports this module

    c = _obj(c, "camera")
    if "position" in c or "look_at" in c:
        for key in ("position", "look_at"):
            if key not in c:
                raise _err(None, f"camera.{key}", "camera.position and camera.look_at come together")
        p, t = _point(c["position"], "camera.position"), _point(c["look_at"], "camera.look_at")
        if float(np.linalg.norm(t - p)) < lim.MIN_LOOK_DISTANCE_M:
            raise _err(None, "camera.look_at", f"must lie at least {lim.MIN_LOOK_DISTANCE_M * 1000:g} mm from camera.position")
    if "world_from_camera" in c:
        _check_rigid(c["world_from_camera"], "camera.world_from_camera")
    if "width" in c or "height" in c:
        try:
            check_size(c.get("width", DEFAULT_SIZE[0]), c.get("height", DEFAULT_SIZE[1]))
        except ValueError as exc:
            key = "width" if str(exc).startswith("width") else "height"
            raise _err(None, f"camera.{key}", str(exc)) from None
    if "jitter" in c and not isinstance(c["jitter"], bool):
        raise _err(None, "camera.jitter", f"expected true or false, got {show_value(c['jitter'])}")


def _check_rigid(v: Any, field_name: str) -> None:
    """A 4 x 4 rigid transform (rotation with det +1, last row 0 0 0 1) whose translation is in the world box."""
    what = "a 4 x 4 rigid transform [[R, t], [0, 0, 0, 1]] (OpenCV camera frame, m)"
    if not isinstance(v, list) or len(v) != 4 or not all(isinstance(row, list) and len(row) == 4 for row in v):
        raise _err(None, field_name, f"expected {what}, got {show_value(v)}")
    T = np.array([[_real(x, field_name) for x in row] for row in v])
    R, tol = T[:3, :3], lim.RIGID_TOLERANCE
    if (np.abs(R).max() > 1.0 + tol or not np.allclose(R @ R.T, np.eye(3), atol=tol) or np.linalg.det(R) <= 0
            or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol)):
        raise _err(None, field_name, f"expected {what}")
    _point(T[:3, 3].tolist(), field_name)


def _json_int(text: str) -> int:
    if len(text.lstrip("-")) > lim.MAX_INT_DIGITS:
        raise SpecError(f"an integer of {len(text.lstrip('-'))} digits; at most {lim.MAX_INT_DIGITS}")
    return int(text)


def _json_float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise SpecError(f"number {text[:40]} is out of range")
    return v


def _json_constant(text: str) -> Any:
    raise SpecError(f"{text} is not a JSON number")


def load_spec(path: str | os.PathLike) -> VineSpec:
    """Read and validate a spec file; :class:`SpecError` names what is wrong.

    The file is at most :data:`~sim.spec_limits.MAX_FILE_BYTES`, UTF-8, strict JSON (no NaN
    or Infinity, integers of at most :data:`~sim.spec_limits.MAX_INT_DIGITS` digits).
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(lim.MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise SpecError(f"{path}: cannot read: {exc.strerror}") from None
    if len(raw) > lim.MAX_FILE_BYTES:
        raise SpecError(f"{path}: larger than {lim.MAX_FILE_BYTES // 2**20} MiB; not a vine spec")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    try:
        data = json.loads(text, parse_int=_json_int, parse_float=_json_float, parse_constant=_json_constant)
    except json.JSONDecodeError as exc:
        raise SpecError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except RecursionError:
        raise SpecError(f"{path}: lists and objects nested deeper than {lim.MAX_DEPTH} levels") from None
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from None
    try:
        return VineSpec.from_dict(data)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}", exc.organ_id, exc.field_name) from None


def save_spec(spec: VineSpec, path: str | os.PathLike) -> None:
    from vbcommon.files import atomic_write_text

    atomic_write_text(path, spec.to_json())
