"""The 3D plant model fused from several RGB-D views: organs as centrelines in metres, and its files.

A :class:`PlantModel3D` holds one :class:`Organ3D` per organ found (main cordon, arm, spur, cane): a
centreline polyline [m, world frame] with a radius [m] at each point, its parent organ, its buds as 3D
points, the views it was seen in and a confidence. ``model3d.json`` (``vinebench.plant3d/1``) is its
JSON form (:meth:`PlantModel3D.to_json`, :meth:`PlantModel3D.from_json`); ``model3d.ply``
(:func:`write_ply`) is the fused point cloud coloured by organ class, with the centrelines as edges,
for MeshLab, CloudCompare or Open3D. Nothing here needs a simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from perception.base import CATEGORIES
from pruning.model import PARENT_TYPES
from pruning.overlay import COLOURS

FORMAT = "vinebench.plant3d/1"
#: The organ types a 3D model holds (nodes are points on their canes).
ORGAN_TYPES = ("main_cordon", "arm", "spur", "cane")


@dataclass
class Organ3D:
    """One organ of the fused model."""

    id: int
    type: str  # one of ORGAN_TYPES
    points_m: np.ndarray  # (N, 3) [m] centreline from the organ's origin (its parent end) to its tip
    radii_m: np.ndarray  # (N,) [m] radius at each centreline point
    parent: int | None = None  # the parent organ's id (None: the main cordon, or none found)
    nodes_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (K, 3) [m] buds, from the origin
    views: tuple[int, ...] = ()  # the views whose pixels made the organ
    confidence: float = 1.0  # share of the organ's points whose fused class is the organ's type

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.points_m, axis=0), axis=1).sum())

    @property
    def origin_m(self) -> np.ndarray:
        return self.points_m[0]

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "type": self.type, "parent": self.parent,
                "points": [[round(float(v), 5) for v in p] for p in self.points_m],
                "radii": [round(float(r), 5) for r in self.radii_m],
                "nodes": [[round(float(v), 5) for v in p] for p in self.nodes_m],
                "views": list(self.views), "confidence": round(float(self.confidence), 4)}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "Organ3D":
        return cls(int(d["id"]), str(d["type"]), np.asarray(d["points"], float).reshape(-1, 3),
                   np.asarray(d["radii"], float), None if d.get("parent") is None else int(d["parent"]),
                   np.asarray(d.get("nodes", []), float).reshape(-1, 3), tuple(int(v) for v in d.get("views", [])),
                   float(d.get("confidence", 1.0)))


@dataclass
class PlantModel3D:
    """The fused organs, and the fused points they were made from (world frame, m; the point's class
    index into :data:`perception.base.CATEGORIES`), for the PLY file."""

    organs: list[Organ3D]
    cloud_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cloud_class: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    timings_s: dict[str, float] = field(default_factory=dict)

    def organ(self, organ_id: int) -> Organ3D:
        return next(o for o in self.organs if o.id == organ_id)

    def children(self, organ_id: int) -> list[Organ3D]:
        return [o for o in self.organs if o.parent == organ_id]

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "frame": "world (m; z up, x along the row)",
                "organs": [o.to_json() for o in self.organs]}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "PlantModel3D":
        check_document(d)
        return cls([Organ3D.from_json(o) for o in d["organs"]])


#: The keys every organ of a document has.
REQUIRED_KEYS = ("id", "type", "parent", "points", "radii")


def _organ_name(organ: Any, index: int) -> str:
    oid = organ.get("id") if isinstance(organ, dict) else None
    return f"organ {oid}" if isinstance(oid, int) and not isinstance(oid, bool) else f"organ #{index} (no valid id)"


def _float_array(value: Any, where: str, field: str) -> np.ndarray:
    """``value`` as a float array, or a ValueError naming the organ and the field."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"model3d: {where}: '{field}' must be numbers in a regular array") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"model3d: {where}: '{field}' has a non-finite number")
    return arr


def check_document(model: Any) -> None:
    """Raise ValueError (one line naming the organ and the problem) unless ``model`` is a valid
    ``vinebench.plant3d/1`` document (``vinebench.evaluation.model3d`` relies on every check made here)."""
    if not isinstance(model, dict):
        raise ValueError(f"model3d: expected a JSON object, got {type(model).__name__}")
    if model.get("format") != FORMAT:
        raise ValueError(f"model3d: 'format' must be {FORMAT!r}, got {model.get('format')!r}")
    organs = model.get("organs")
    if not isinstance(organs, list):
        raise ValueError("model3d: 'organs' must be a list")
    ids: set[int] = set()
    for k, o in enumerate(organs):
        where = _organ_name(o, k)
        if not isinstance(o, dict):
            raise ValueError(f"model3d: {where}: expected an object")
        missing = [key for key in REQUIRED_KEYS if key not in o]
        if missing:
            raise ValueError(f"model3d: {where}: missing key(s) {', '.join(missing)}")
        if isinstance(o["id"], bool) or not isinstance(o["id"], int):
            raise ValueError(f"model3d: {where}: 'id' must be an integer, got {o['id']!r}")
        if o["id"] in ids:
            raise ValueError(f"model3d: {where}: duplicate id")
        ids.add(o["id"])
        if o["type"] not in ORGAN_TYPES:
            raise ValueError(f"model3d: {where}: unknown type {o['type']!r} (one of {', '.join(ORGAN_TYPES)})")
        points = _float_array(o["points"], where, "points")
        if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 2:
            raise ValueError(f"model3d: {where}: 'points' must be N x 3 with N >= 2, got shape {points.shape}")
        radii = _float_array(o["radii"], where, "radii")
        if radii.shape != (points.shape[0],):
            raise ValueError(f"model3d: {where}: 'radii' must hold one radius per point ({points.shape[0]}), "
                             f"got shape {radii.shape}")
        if np.any(radii < 0):
            raise ValueError(f"model3d: {where}: 'radii' has a negative radius")
        nodes = _float_array(o.get("nodes", []), where, "nodes")
        if nodes.size and (nodes.ndim != 2 or nodes.shape[1] != 3):
            raise ValueError(f"model3d: {where}: 'nodes' must be K x 3, got shape {nodes.shape}")
        if "confidence" in o:
            _float_array(o["confidence"], where, "confidence")
        views = o.get("views", [])
        if not isinstance(views, list) or any(isinstance(v, bool) or not isinstance(v, int) for v in views):
            raise ValueError(f"model3d: {where}: 'views' must be a list of view indices")
    for k, o in enumerate(organs):
        parent = o["parent"]
        if parent is not None and (isinstance(parent, bool) or parent not in ids or parent == o["id"]):
            raise ValueError(f"model3d: {_organ_name(o, k)}: parent {parent!r} is not the id of another organ")


def parent_types(organ_type: str) -> tuple[str, ...]:
    """The paper's relationships table ("Grapevine Plant Model Structure"): what an organ may grow from."""
    return PARENT_TYPES[organ_type]


def write_ply(path: str | Path, model: PlantModel3D) -> None:
    """``model3d.ply``: binary little-endian PLY with the fused points (x, y, z [m], red, green, blue by
    organ class, as the overlays colour them) and, after them, the centreline points in white joined by
    ``edge`` elements (each organ's polyline), so a viewer shows the cloud with the model inside it."""
    cloud = np.asarray(model.cloud_m, float).reshape(-1, 3)
    colours = np.array([COLOURS[c] for c in CATEGORIES], np.uint8)
    rgb = colours[np.asarray(model.cloud_class, int)] if len(cloud) else np.zeros((0, 3), np.uint8)
    line_pts, edges = [], []
    base = len(cloud)
    for o in model.organs:
        k = base + sum(len(p) for p in line_pts)
        line_pts.append(np.asarray(o.points_m, float))
        edges += [(k + i, k + i + 1) for i in range(len(o.points_m) - 1)]
    pts = np.vstack([cloud, *line_pts]) if line_pts else cloud
    rgb = np.vstack([rgb, np.full((len(pts) - len(cloud), 3), 255, np.uint8)])
    vertex = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                       ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    vertex["red"], vertex["green"], vertex["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    edge = np.array(edges, dtype=[("vertex1", "<i4"), ("vertex2", "<i4")]) if edges else \
        np.zeros(0, dtype=[("vertex1", "<i4"), ("vertex2", "<i4")])
    header = "\n".join([
        "ply", "format binary_little_endian 1.0", f"comment {FORMAT}: fused points by organ class, centrelines as edges",
        f"element vertex {len(vertex)}", "property float x", "property float y", "property float z",
        "property uchar red", "property uchar green", "property uchar blue",
        f"element edge {len(edge)}", "property int vertex1", "property int vertex2", "end_header", ""])
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(vertex.tobytes())
        f.write(edge.tobytes())


def sample_arcs_m(length_m: float, step_m: float) -> np.ndarray:
    """Arc lengths (m) every ``step_m`` from 0, with ``length_m`` itself as the last one."""
    n = int(math.floor(length_m / step_m + 1e-9))
    s = step_m * np.arange(n + 1)
    return np.append(s, length_m) if length_m - s[-1] > 1e-9 else s


def resample_polyline(points_m: np.ndarray, radii_m: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(samples M x 3 [m], radii M [m]) every ``step_m`` of arc, both linear along the arc."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_m, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(cum) > 0])  # np.interp wants strictly rising arc lengths
    cum, values = cum[keep], np.column_stack([points_m, radii_m])[keep]
    s = sample_arcs_m(float(cum[-1]), step_m)
    out = np.column_stack([np.interp(s, cum, col) for col in values.T])
    return out[:, :3], out[:, 3]


def polyline_arc_m(points_m: np.ndarray) -> np.ndarray:
    """[m] arc length at each point of a polyline."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_m, axis=0), axis=1))])


def _onto_segments(ps: np.ndarray, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point of ``ps`` (M x 3) projected onto each segment of a polyline (N >= 2 points): (t, M x
    N-1, the clamped fraction along the segment; q, M x N-1 x 3, the projected points; ab, the segments)."""
    a, ab = points_m[:-1], points_m[1:] - points_m[:-1]
    rel = ps[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("mij,ij->mi", rel, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    return t, a[None, :, :] + t[:, :, None] * ab[None, :, :], ab


def nearest_on_polyline(p: np.ndarray, points_m: np.ndarray) -> tuple[float, np.ndarray, float]:
    """(distance [m], nearest point [m], its arc length [m] from the first point) from ``p`` to a polyline."""
    (t,), (q,), ab = _onto_segments(np.asarray(p, float).reshape(1, 3), points_m)
    d = np.linalg.norm(q - p, axis=1)
    k = int(np.argmin(d))
    return float(d[k]), q[k], float(polyline_arc_m(points_m)[k] + t[k] * np.linalg.norm(ab[k]))


def distances_to_polyline(ps: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """[m] distance from each point of ``ps`` (M x 3) to a polyline (as :func:`nearest_on_polyline`, for
    many points at once)."""
    ps = np.asarray(ps, float).reshape(-1, 3)
    if len(points_m) < 2:
        return np.linalg.norm(ps - points_m[:1], axis=1)
    _, q, _ = _onto_segments(ps, points_m)
    return np.linalg.norm(q - ps[:, None, :], axis=2).min(axis=1)
