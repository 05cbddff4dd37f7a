"""The grapevine plant model: a tree of grapevine items (seed paper, section
"Grapevine Plant Model Structure").

Each item holds organ type, instance id, bounding box, mask, origin and endpoint
(image pixels and world metres), parent, children sorted by distance from the
parent, and that distance. Allowed parent -> child types are the paper's table
"Relationships between the different types of organs".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Paper's relationship table: parent type -> child types.
CHILD_TYPES: dict[str, tuple[str, ...]] = {
    "main_cordon": ("arm", "spur", "cane"),
    "arm": ("spur", "cane"),
    "spur": ("cane",),
    "cane": ("node",),
    "node": (),
}
#: Child type -> parent types allowed (the same table read the other way).
PARENT_TYPES: dict[str, tuple[str, ...]] = {
    c: tuple(p for p, cs in CHILD_TYPES.items() if c in cs) for c in CHILD_TYPES
}
#: Types that can be a pruning region when their parent is the main cordon.
REGION_TYPES = ("arm", "spur", "cane")


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(u0, v0, u1, v1) [px], inclusive, of a non-empty mask."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])


@dataclass
class GrapevineItem:
    """One organ in the model.

    bbox: (u0, v0, u1, v1) [px], inclusive; origin_px/endpoint_px: (u, v) [px];
    origin_3d/endpoint_3d: world [m]; thickness_m: mean diameter [m] (vigor);
    distance_from_parent: world [m] from the parent's origin to this item's origin.
    """

    id: int
    organ_type: str
    mask: np.ndarray | None = None
    bbox: tuple[int, int, int, int] | None = None
    score: float = 1.0
    origin_px: np.ndarray | None = None
    endpoint_px: np.ndarray | None = None
    origin_3d: np.ndarray | None = None
    endpoint_3d: np.ndarray | None = None
    parent: int | None = None
    children: list[int] = field(default_factory=list)
    distance_from_parent: float | None = None
    thickness_m: float | None = None
    location: str | None = None
    #: Image scale [m/px] at the origin's depth (None without an image).
    m_per_px: float | None = None
    #: Distance [m] from the origin to the main cordon's surface (basal cane choice).
    cordon_distance_m: float | None = None
    #: Spec organ id / node index when the segmenter knows them (oracle), else None.
    organ_id: int | None = None
    node_index: int | None = None
    #: Node: distance [px] of its centre from its cane's main path less the cane's half-width there
    #: (pruning.cane_path.path_offsets; about 0 on the cane), None when not measured.
    path_offset_px: float | None = None
    #: Why a measurement is missing (empty depth, border, ...), for the report.
    issues: list[str] = field(default_factory=list)
    _pixels: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)

    def pixels(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of the mask's pixels, found once inside the bounding box."""
        if self._pixels is None:
            u0, v0, u1, v1 = self.bbox
            r, c = np.nonzero(self.mask[v0 : v1 + 1, u0 : u1 + 1])
            self._pixels = (r + v0, c + u0)
        return self._pixels

    def absorb(self, mask: np.ndarray) -> None:
        """Add ``mask``'s pixels (another piece of the same organ); the bounding box and the pixel
        cache (:meth:`pixels`) follow."""
        self.mask = self.mask | mask
        self.bbox = mask_bbox(self.mask)
        self._pixels = None

    def to_dict(self) -> dict[str, Any]:
        def arr(a: np.ndarray | None, nd: int) -> list[float] | None:
            return None if a is None else [round(float(x), nd) for x in a]

        return {
            "id": self.id,
            "type": self.organ_type,
            "bbox": None if self.bbox is None else [int(x) for x in self.bbox],
            "score": round(float(self.score), 4),
            "origin_px": arr(self.origin_px, 1),
            "endpoint_px": arr(self.endpoint_px, 1),
            "origin": arr(self.origin_3d, 5),
            "endpoint": arr(self.endpoint_3d, 5),
            "parent": self.parent,
            "children": list(self.children),
            "distance_from_parent": None if self.distance_from_parent is None else round(float(self.distance_from_parent), 5),
            "thickness_m": None if self.thickness_m is None else round(float(self.thickness_m), 5),
            "location": self.location,
            "m_per_px": None if self.m_per_px is None else round(float(self.m_per_px), 7),
            "cordon_distance_m": None if self.cordon_distance_m is None else round(float(self.cordon_distance_m), 5),
            "organ_id": self.organ_id,
            "node_index": self.node_index,
            "issues": list(self.issues),
        }


@dataclass
class PlantModel:
    """The tree: items by id, the main cordon's id (None when none was detected)."""

    items: dict[int, GrapevineItem]
    root: int | None

    def item(self, item_id: int) -> GrapevineItem:
        return self.items[item_id]

    def children(self, item_id: int, organ_type: str | None = None) -> list[GrapevineItem]:
        out = [self.items[c] for c in self.items[item_id].children]
        return [c for c in out if organ_type is None or c.organ_type == organ_type]

    def nodes(self, cane_id: int) -> list[GrapevineItem]:
        """A cane's nodes, nearest to its origin first (node 1 is the first bud)."""
        return self.children(cane_id, "node")

    def subtree(self, item_id: int) -> list[GrapevineItem]:
        """Depth-first pre-order below ``item_id`` (the item itself excluded)."""
        out: list[GrapevineItem] = []
        stack = list(reversed(self.items[item_id].children))
        while stack:
            it = self.items[stack.pop()]
            out.append(it)
            stack.extend(reversed(it.children))
        return out

    def regions(self) -> list[GrapevineItem]:
        """Pruning regions: arms, spurs and canes whose parent is the main cordon."""
        if self.root is None:
            return []
        return [c for c in self.children(self.root) if c.organ_type in REGION_TYPES]

    def orphans(self) -> list[GrapevineItem]:
        """Items other than the main cordon left without a parent."""
        return [it for it in self.items.values() if it.parent is None and it.id != self.root]

    def link(self, parent_id: int, child_id: int) -> None:
        """Connect child to parent and keep the parent's children sorted by distance (paper)."""
        child, parent = self.items[child_id], self.items[parent_id]
        child.parent = parent_id
        if child_id not in parent.children:
            parent.children.append(child_id)

    def unlink(self, child_id: int) -> None:
        """Disconnect a child from its parent (it becomes an orphan)."""
        child = self.items[child_id]
        if child.parent is not None:
            self.items[child.parent].children.remove(child_id)
            child.parent = None

    def sort_children(self) -> None:
        """Set distance_from_parent and sort every child list by it (paper, section "Plant Model Structure")."""
        for it in self.items.values():
            if it.parent is None:
                continue
            p = self.items[it.parent]
            it.distance_from_parent = _distance(p, it)
        for it in self.items.values():
            it.children.sort(key=lambda c: (self.items[c].distance_from_parent if self.items[c].distance_from_parent is not None else np.inf, c))

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": "vinebench.plant_model/1",
            "units": {"origin": "m, world frame", "origin_px": "px (u, v)", "thickness_m": "m",
                      "distance_from_parent": "m (px for nodes seen in an image)", "m_per_px": "m/px at the origin's depth"},
            "root": self.root,
            "items": [self.items[k].to_dict() for k in sorted(self.items)],
        }


def _distance(parent: GrapevineItem, child: GrapevineItem) -> float | None:
    """World distance [m] from the parent's origin to the child's origin; pixels if no 3D.

    Nodes on a cane seen in an image are ordered by their image distance [px]: their
    depth is far noisier than their pixels, and the order must not swap neighbours.
    """
    if child.organ_type == "node" and parent.origin_px is not None and child.origin_px is not None:
        return float(np.linalg.norm(child.origin_px - parent.origin_px))
    if parent.origin_3d is not None and child.origin_3d is not None:
        return float(np.linalg.norm(child.origin_3d - parent.origin_3d))
    if parent.origin_px is not None and child.origin_px is not None:
        return float(np.linalg.norm(child.origin_px - parent.origin_px))
    return None
