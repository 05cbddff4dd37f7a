"""Several RGB-D views into one 3D plant model: labelled pixels back-projected, fused, and traced.

A segmenter's per-pixel classes are reliable where its instances are not (canes that touch or cross in
one image run into one instance), and with depth and the camera poses the pixels of one organ, seen
from anywhere, lie on one smooth 3D curve. So the fusion starts from the classes:

1. **Points.** Every labelled pixel with depth, of every view, back-projected into the world frame
   (``Frame.backproject``). A pixel reading more than the depth noise (4 sigma(z), at least
   :data:`pruning.depth.SIGMA_MIN_M`) behind the nearest of its own class around it is a flying pixel
   (stereo mixes the organ with what lies behind it) and is left out.
2. **Voxels.** The points fall into voxels of ``voxel_m``; each voxel takes the class most of its
   points vote for (a bud's pixels count for its cane) and remembers the views that saw it.
3. **Organs.** Per class, voxels closer than ``link_m`` are linked; each connected piece is traced
   from its root (the voxel nearest wood of a parent type, the paper's relationships table; the
   cordon from its -x end) by geodesic distance: the voxels of one slice (``slice_m`` of geodesic
   distance) that touch make one cross-section, and the cross-sections form a tree. Its longest
   branch is an organ; every other branch longer than the type's ``min_length_m`` is another organ
   (two sibling canes leaving a spur side by side share their first slices, and each keeps that
   common base as its own; a branch that leaves another further up than ``sibling_part_m`` at more
   than ``touch_deg``, or turns back from it, is an organ touching it there and starts where it
   leaves). Crossing canes that touch in an image lie centimetres apart in depth and never link.
4. **Centrelines and radii.** Each cross-section's points give a centreline point (their mean, moved
   along the viewing rays by pi/4 of the radius: the mean of the points a camera sees on a cylinder
   lies that far in front of its axis) and a radius: half the 5-95 % spread of the points across the
   organ and across the rays (each view's about its own middle, the slice's tilt taken out), over
   0.9, plus a fifth of a pixel's footprint for the silhouette's edge pixels lost as flying pixels.
5. **Pieces, buds and parents.** Pieces of one organ hidden in between in every view (by a post,
   the trunk, another organ) are joined where their ends lie within ``join_gap_m`` and each goes on
   in the other's direction (ends within ``join_near_m``, where a trace stopped at a touching organ
   and went on, overlap: their directions alone decide); the main cordon's pieces, in order along the
   row, are one cordon. Bud pixels cluster into buds (``node_link_m``), each moved onto the nearest
   cane within ``node_snap_m`` unless it sits on the cane's junction with its parent
   (``node_from_parent_m``); each organ's parent is the nearest organ of a parent type within
   ``parent_snap_m`` of its origin, in metres, or for a cane whose base is hidden in every view the
   wood its own line meets going back (:func:`_attach_parents`).

Nothing here needs a simulator: frames, camera poses and masks only, as on a robot.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from perception.base import CATEGORIES, Frame, Instance
from pruning.depth import SIGMA_MIN_M, axial_sigma_m
from pruning.model import PARENT_TYPES
from pruning.plant3d import (ORGAN_TYPES, Organ3D, PlantModel3D, distances_to_polyline, nearest_on_polyline,
                             polyline_arc_m, resample_polyline)

NODE = CATEGORIES.index("node")
CANE = CATEGORIES.index("cane")


@dataclass(frozen=True)
class Fusion3DParams:
    """Thresholds of the 3D fusion; lengths [m]."""

    voxel_m: float = 0.004
    link_m: float = 0.010
    slice_m: float = 0.015
    #: shortest organ kept, per type: a spur is a stub of a few cm, a cane piece shorter than 3 cm is a
    #: bud or noise
    min_length_m: dict[str, float] = field(default_factory=lambda: {
        "main_cordon": 0.05, "arm": 0.03, "spur": 0.01, "cane": 0.03})
    #: fewest voxels of a connected piece worth tracing
    min_voxels: int = 4
    #: voxels of one geodesic slice this close are one cross-section, per type: about an organ's
    #: diameter, so the visible half of a thick cordon is one section and two canes side by side two
    section_link_m: dict[str, float] = field(default_factory=lambda: {
        "main_cordon": 0.05, "arm": 0.03, "spur": 0.02, "cane": 0.010})
    #: an organ lying, over this share of its length, within ``duplicate_m`` of a longer one of its type is
    #: the same organ traced twice (a branch of the section tree that runs beside another)
    duplicate_share: float = 0.6
    duplicate_m: float = 0.006
    #: [m] of geodesic distance from the root within which sibling organs leaving one parent part; a
    #: branch of the trace that leaves another further up is an organ touching it there, not a sibling
    sibling_part_m: float = 0.06
    #: [deg] ... and leaves it at more than this angle (siblings that grow together part slowly)
    touch_deg: float = 30.0
    #: [deg] a traced organ ends where it turns more than this within a few cross-sections: a cane does
    #: not fold back, so the trace has passed over a point where two organs touch
    max_turn_deg: float = 60.0
    #: pieces of one type whose ends lie this close [m] (a trellis post is 7 cm wide), each going on in
    #: the other's direction (within ``join_deg``), are one organ that a post, the trunk, a wire or
    #: another organ hid in every view
    join_gap_m: float = 0.08
    join_deg: float = 30.0
    #: ends closer than this [m] (about a cross-section and a radius) overlap or nearly touch: the end
    #: sections sit off the axis and the gap has no direction of its own, so the two ends need only go
    #: on in each other's direction within ``join_near_deg``
    join_near_m: float = 0.025
    join_near_deg: float = 45.0
    node_link_m: float = 0.008
    #: fewest bud pixels per view that saw a bud: a dormant bud 3 mm across covers about 5 pixels at the
    #: row views' 0.7 m, so fewer are specks of the bud class along a cane
    node_min_px: int = 3
    #: a bud is kept when at least this share of the views that could see it saw it
    node_view_share: float = 0.5
    #: [m] bud pixels this close to the surface of a cane's parent lie on its junction with the parent (a
    #: cane's buds start 1.5 cm or more up it; the basal buds at the junction are not counted). Measured
    #: from the parent, not from the traced origin, which may lie a centimetre up the cane where the
    #: junction's pixels went to the parent's class. A cane with no parent measures from its origin.
    node_from_parent_m: float = 0.008
    #: [m] beyond the cane's surface a bud's centre may lie (a bud stands a few mm proud of its cane)
    node_snap_m: float = 0.008
    parent_snap_m: float = 0.04
    #: [m] how far an organ's origin is carried back along its direction to meet its parent's wood
    parent_reach_m: float = 0.12
    #: a view sees past a point when its depth there reads this far [m] behind it; a hidden base is
    #: seen past by no view over more than ``through_share`` of its length
    through_m: float = 0.03
    through_share: float = 0.25


def class_map(instances: Sequence[Instance], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) int8 class index per pixel (:data:`perception.base.CATEGORIES`; -1: none) from instance
    masks; buds are painted last, over their canes."""
    out = np.full(shape, -1, np.int8)
    for c in sorted({CATEGORIES.index(i.category) for i in instances}):
        for inst in instances:
            if CATEGORIES.index(inst.category) == c:
                out[inst.mask] = c
    return out


def instance_map(instances: Sequence[Instance], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) int32 index of the organ instance each pixel belongs to (-1: none), painted in the order of
    :func:`class_map`; buds are left out (a bud's pixels stay its cane's)."""
    out = np.full(shape, -1, np.int32)
    for c in sorted({CATEGORIES.index(i.category) for i in instances} - {NODE}):
        for k, inst in enumerate(instances):
            if CATEGORIES.index(inst.category) == c:
                out[inst.mask] = k
    return out


def _view_points(frame: Frame, classes: np.ndarray, instances: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(points N x 3 [m], class N, unit rays N x 3 from the camera, pixel footprint N [m], instance N (-1:
    none given)) of one view."""
    depth = frame.depth_m.astype(np.float32)
    keep = np.zeros(depth.shape, bool)
    sigma = np.maximum(axial_sigma_m(depth), SIGMA_MIN_M)
    for c in np.unique(classes[classes >= 0]):
        own = (classes == c) & (depth > 0)
        nearest = cv2.erode(np.where(own, depth, np.inf).astype(np.float32), np.ones((5, 5), np.uint8))
        keep |= own & (depth - nearest <= 4.0 * sigma)
    v, u = np.nonzero(keep)
    z = depth[v, u].astype(float)
    pts = frame.backproject(u.astype(float), v.astype(float), z)
    centre = frame.world_from_camera[:3, 3]
    rays = pts - centre
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    inst = instances[v, u].astype(int) if instances is not None else np.full(len(v), -1)
    return pts, classes[v, u].astype(int), rays, z / frame.K[0, 0], inst


def _apart(inst: np.ndarray | None, pairs: np.ndarray) -> np.ndarray:
    """Per voxel pair: whether some view puts the two voxels in different instances (two organs there)."""
    if inst is None or len(pairs) == 0:
        return np.zeros(len(pairs), bool)
    a, b = inst[pairs[:, 0]], inst[pairs[:, 1]]
    return ((a >= 0) & (b >= 0) & (a != b)).any(axis=1)


def _graph(points: np.ndarray, radius: float, inst: np.ndarray | None = None) -> coo_matrix:
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    pairs = pairs[~_apart(inst, pairs)] if len(pairs) else pairs
    w = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1) if len(pairs) else np.zeros(0)
    n = len(points)
    g = coo_matrix((np.r_[w, w] + 1e-9, (np.r_[pairs[:, 0], pairs[:, 1]], np.r_[pairs[:, 1], pairs[:, 0]])),
                   shape=(n, n))
    return g.tocsr()


@dataclass
class _Voxels:
    centre: np.ndarray  # (V, 3) mean point [m]
    label: np.ndarray  # (V,) class (buds folded into canes)
    purity: np.ndarray  # (V,) share of the voxel's votes for its class
    of_point: np.ndarray  # (N,) voxel of each point


def _voxelize(points: np.ndarray, classes: np.ndarray, voxel_m: float) -> _Voxels:
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, of_point = np.unique(keys, axis=0, return_inverse=True)
    of_point = of_point.ravel()
    n = int(of_point.max()) + 1
    counts = np.zeros((n, len(CATEGORIES)), int)
    np.add.at(counts, (of_point, classes), 1)
    counts[:, CANE] += counts[:, NODE]
    counts[:, NODE] = 0
    centre = np.zeros((n, 3))
    np.add.at(centre, of_point, points)
    centre /= np.bincount(of_point, minlength=n)[:, None]
    label = counts.argmax(axis=1)
    return _Voxels(centre, label, counts.max(axis=1) / np.maximum(counts.sum(axis=1), 1), of_point)


def _turn_deg(mean: dict[int, np.ndarray], path: list[int], key: int) -> float:
    """[deg] how far the step from the path's last section to ``key`` turns from the path's direction over
    its last few sections."""
    d = mean[path[-1]] - mean[path[max(0, len(path) - 4)]]
    e = mean[key] - mean[path[-1]]
    c = float(d @ e) / max(float(np.linalg.norm(d) * np.linalg.norm(e)), 1e-12)
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _trace(centres: np.ndarray, root: int, params: Fusion3DParams, section_link_m: float,
           inst: np.ndarray | None = None) -> list[tuple[list[np.ndarray], int]]:
    """The organs of one connected piece of voxels, each as its cross-sections from the root (lists of
    voxel indices) and how many of them it shares with the branch it leaves; longest first."""
    g = _graph(centres, params.link_m, inst)
    geo, pred = dijkstra(g, indices=root, return_predecessors=True)
    ok = np.isfinite(geo)
    bins = np.where(ok, np.floor(geo / params.slice_m), -1).astype(int)
    # cross-sections: voxels of one bin within section_link_m of each other
    pairs = cKDTree(centres).query_pairs(max(section_link_m, params.link_m), output_type="ndarray")
    pairs = pairs[~_apart(inst, pairs)] if len(pairs) else pairs
    rows, cols = (pairs[:, 0], pairs[:, 1]) if len(pairs) else (np.zeros(0, int), np.zeros(0, int))
    same = (bins[rows] == bins[cols]) & (bins[rows] >= 0)
    n = len(centres)
    sub = coo_matrix((np.ones(int(same.sum())), (rows[same], cols[same])), shape=(n, n))
    _, comp = connected_components(sub, directed=False)
    # voxels by cross-section, sections in the order of their first voxel, voxels in index order
    idx = np.flatnonzero(ok)
    by = np.argsort(comp[idx], kind="stable")
    labels, starts = np.unique(comp[idx][by], return_index=True)
    groups = np.split(idx[by], starts[1:])
    sections = {int(labels[g]): groups[g] for g in np.argsort([grp[0] for grp in groups], kind="stable")}
    parent: dict[int, int | None] = {}
    for key, members in sections.items():
        first = members[int(np.argmin(geo[members]))]
        p = pred[first]
        parent[key] = None if p < 0 else int(comp[p])
    children: dict[int | None, list[int]] = {}
    for key, p in parent.items():
        children.setdefault(p, []).append(key)
    height: dict[int, int] = {}

    def depth_of(key: int) -> int:
        stack, order = [key], []
        while stack:
            k = stack.pop()
            order.append(k)
            stack += children.get(k, [])
        for k in reversed(order):
            height[k] = 1 + max((height[c] for c in children.get(k, [])), default=0)
        return height[key]

    top = children.get(None, [])
    if not top:
        return []
    start = top[0]
    depth_of(start)
    mean = {k: centres[v].mean(axis=0) for k, v in sections.items()}
    min_sections = max(2, int(math.ceil(params.min_length_m.get("cane", 0.03) / params.slice_m)))

    def next_section(path: list[int], kids: list[int]) -> int:
        """The child that goes on in the branch's direction (over the last few sections), of those that
        lead on far enough; where two organs touch, the highest subtree would switch organs."""
        long = [k for k in kids if height[k] >= min_sections] or kids
        if len(long) == 1 or len(path) < 2:
            return max(long, key=lambda k: height[k])
        d = mean[path[-1]] - mean[path[max(0, len(path) - 4)]]
        d /= max(np.linalg.norm(d), 1e-9)

        def turn(k: int) -> float:
            e = mean[k] - mean[path[-1]]
            return -float(e @ d) / max(float(np.linalg.norm(e)), 1e-9)

        return min(long, key=turn)

    branches: list[tuple[list[int], int]] = []
    todo = [(start, [])]  # (first section of a branch, the sections before it from the root)
    while todo:
        key, before = todo.pop()
        path = []
        while True:
            path.append(key)
            kids = children.get(key, [])
            if not kids:
                break
            key = next_section(path, kids)
            # a side branch that turns back from the path, or leaves it at an angle further from the
            # root than siblings part, leaves it over a point where two organs touch: it starts anew
            # there rather than carry the path's sections as its own base
            far = len(before) + len(path) > params.sibling_part_m / params.slice_m
            for k in kids:
                if k != key:
                    turn = _turn_deg(mean, path, k) if len(path) >= 3 else 0.0
                    anew = turn > params.max_turn_deg or (far and turn > params.touch_deg)
                    todo.append((k, [] if anew else before + path))
            if len(path) >= 3 and _turn_deg(mean, path, key) > params.max_turn_deg:
                todo.append((key, []))  # over a touching point onto another organ: that one starts anew
                break
        branches.append((before + path, len(before)))
    branches.sort(key=lambda b: -len(b[0]))
    split = _split_shared(centres, sections, mean, [path for path, _ in branches])
    return [([split.get((k, i), np.asarray(sections[k])) for k in path], n) for i, (path, n) in enumerate(branches)]


def _split_shared(centres: np.ndarray, sections: dict[int, list[int]], mean: dict[int, np.ndarray],
                  paths: list[list[int]], own_span: int = 3) -> dict[tuple[int, int], np.ndarray]:
    """The voxels of each cross-section that several branches pass through, shared out among them:
    siblings that leave a spur touching run as one section until they part, so each voxel goes to the
    branch whose own axis, carried back from where the branches part (a line through its first
    ``own_span`` own sections), passes nearest. {(section, branch): voxels}; the other sections are
    whole."""
    users: dict[int, list[int]] = {}
    for i, path in enumerate(paths):
        for k in path:
            users.setdefault(k, []).append(i)
    lines: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for i, path in enumerate(paths):
        own = [k for k in path if len(users[k]) == 1][:own_span]
        if not own:
            continue
        first = mean[own[0]]
        shared_before = [k for k in path if len(users[k]) > 1]
        back = (first - mean[own[-1]]) if len(own) > 1 else (
            (mean[shared_before[-1]] - first) if shared_before else np.zeros(3))
        n = float(np.linalg.norm(back))
        if n > 1e-9:
            lines[i] = (first, back / n)
    out: dict[tuple[int, int], np.ndarray] = {}
    for k, who in users.items():
        who = [i for i in who if i in lines]
        if len(who) < 2:
            continue
        vox = np.asarray(sections[k])
        pts = centres[vox]
        dist = []
        for i in who:
            a, u = lines[i]
            rel = pts - a
            along = np.maximum(rel @ u, 0.0)  # the axis carried back only: beyond its first own section, the point itself
            dist.append(np.linalg.norm(rel - along[:, None] * u, axis=1))
        nearest = np.argmin(np.stack(dist), axis=0)
        for j, i in enumerate(who):
            part = vox[nearest == j]
            out[(k, i)] = part if len(part) else vox[np.argsort(dist[j])[:1]]
    return out


def _branch_organ(sections: list[np.ndarray], vox: _Voxels, points: np.ndarray, rays: np.ndarray,
                  footprint: np.ndarray, views: np.ndarray, point_sets: dict[int, np.ndarray]
                  ) -> tuple[np.ndarray, np.ndarray, tuple[int, ...], float] | None:
    """Centreline [m], radii [m], views and class purity of a branch's cross-sections."""
    cents, radii, seen, purity = [], [], set(), []
    for members in sections:
        idx = np.concatenate([point_sets[int(m)] for m in members])
        if len(idx) == 0:
            continue
        cents.append(points[idx].mean(axis=0))
        radii.append(idx)
        seen.update(int(v) for v in np.unique(views[idx]))
        purity.append(float(vox.purity[members].mean()))
    if len(cents) < 2:
        return None
    C = np.asarray(cents)
    tangent = np.gradient(C, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    out_pts, out_r = [], []
    for k, idx in enumerate(radii):
        t = tangent[k]
        # across the organ and each point's own ray: views from both sides of the row see its two sides
        across = np.cross(t, rays[idx])
        across /= np.maximum(np.linalg.norm(across, axis=1, keepdims=True), 1e-9)
        d = np.einsum("ij,ij->i", points[idx] - C[k], across)
        if len(d) >= 8:  # a tangent a few degrees off tilts the slice: its length leaks into the spread
            along = (points[idx] - C[k]) @ t
            if np.ptp(along) > 1e-6:
                d = d - np.polyval(np.polyfit(along, d, 1), along)
        # each view's silhouette about its own middle: the views' points of one section sit apart by
        # their depth noise and by the near surface each sees, which is no width of the organ
        vk = views[idx]
        for v in np.unique(vk):
            d[vk == v] -= float(np.median(d[vk == v]))
        lo, hi = np.percentile(d, [5, 95]) if len(d) >= 5 else (d.min(), d.max())
        # a silhouette's pixels sample the organ's width evenly (a slanted organ meets the pixel grid at
        # every offset): the 5-95 % range spans 0.9 of it; the outermost pixels, which mix the organ
        # with what lies behind it, are lost to the flying-pixel test: a fifth of a pixel each side
        r = 0.5 * (hi - lo) / 0.9 + 0.2 * float(np.median(footprint[idx]))
        # the points a camera sees on a cylinder average pi/4 r in front of its axis, along each ray
        out_pts.append((points[idx] + rays[idx] * (math.pi / 4) * r).mean(axis=0))
        out_r.append(r)
    P = np.asarray(out_pts)
    if len(P) >= 3:  # light smoothing: slice means jitter by a voxel
        P[1:-1] = 0.25 * P[:-2] + 0.5 * P[1:-1] + 0.25 * P[2:]
    return P, np.asarray(out_r), tuple(sorted(seen)), float(np.mean(purity))


def fuse_views(views: Sequence[tuple[Frame, np.ndarray]], params: Fusion3DParams | None = None,
               instances: Sequence[np.ndarray] | None = None) -> PlantModel3D:
    """The 3D plant model of (frame, per-pixel class map) pairs (:func:`class_map`); module docstring.

    ``instances``: per view an instance map (:func:`instance_map`) from a segmenter whose instances can be
    trusted (exact masks: the renderer's or a person's): two voxels that one view puts in different
    instances of a class are then never linked, so canes that touch in 3D but are told apart in some
    image stay apart. A network's instances are what fails, so leave it None for one."""
    params = params or Fusion3DParams()
    t0 = time.perf_counter()
    parts = [_view_points(f, c, None if instances is None else instances[k]) for k, (f, c) in enumerate(views)]
    points = np.vstack([p[0] for p in parts]) if parts else np.zeros((0, 3))
    classes = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, int)
    rays = np.vstack([p[2] for p in parts]) if parts else np.zeros((0, 3))
    footprint = np.concatenate([p[3] for p in parts]) if parts else np.zeros(0)
    view_of = np.concatenate([np.full(len(p[0]), k) for k, p in enumerate(parts)]) if parts else np.zeros(0, int)
    t1 = time.perf_counter()
    if len(points) == 0:
        return PlantModel3D([], points, classes, {"points_s": t1 - t0})
    vox = _voxelize(points, classes, params.voxel_m)
    inst_vox = None
    if instances is not None:  # per voxel and view, the instance most of its points there belong to
        inst_pt = np.concatenate([p[4] for p in parts])
        inst_vox = np.full((len(vox.centre), len(parts)), -1)
        has = inst_pt >= 0
        key = (vox.of_point[has] * len(parts) + view_of[has]) * (int(inst_pt.max()) + 1) + inst_pt[has]
        uniq, counts = np.unique(key, return_counts=True)
        order_k = np.lexsort((-counts, uniq // (int(inst_pt.max()) + 1)))
        seen_cell: set[int] = set()
        for k in order_k:
            cell = int(uniq[k] // (int(inst_pt.max()) + 1))
            if cell in seen_cell:
                continue
            seen_cell.add(cell)
            inst_vox[cell // len(parts), cell % len(parts)] = int(uniq[k] % (int(inst_pt.max()) + 1))
    order = np.argsort(vox.of_point, kind="stable")
    splits = np.cumsum(np.bincount(vox.of_point, minlength=len(vox.centre)))[:-1]
    point_sets = dict(enumerate(np.split(order, splits)))
    organs: list[Organ3D] = []
    own_from: dict[int, int] = {}  # organ id -> its first point past the branch it leaves
    by_type: dict[str, np.ndarray] = {}
    for name in ORGAN_TYPES:  # parents before children: a root is the voxel nearest wood of a parent type
        c = CATEGORIES.index(name)
        ids = np.flatnonzero(vox.label == c)
        by_type[name] = ids
        if len(ids) < params.min_voxels:
            continue
        g = _graph(vox.centre[ids], params.link_m, None if inst_vox is None else inst_vox[ids])
        n_comp, comp = connected_components(g, directed=False)
        parents = np.concatenate([by_type[p] for p in PARENT_TYPES[name] if p in by_type] or [np.zeros(0, int)])
        tree = cKDTree(vox.centre[parents]) if len(parents) else None
        for k in range(n_comp):
            members = ids[comp == k]
            if len(members) < params.min_voxels:
                continue
            cen = vox.centre[members]
            if tree is not None:
                root = int(np.argmin(tree.query(cen)[0]))
            else:
                root = int(np.argmin(cen[:, 0]))
            for sections, shared in _trace(cen, root, params, params.section_link_m[name],
                                           None if inst_vox is None else inst_vox[members]):
                made = _branch_organ([members[s] for s in sections], vox, points, rays, footprint, view_of,
                                     point_sets)
                if made is None:
                    continue
                P, R, seen, purity = made
                if np.linalg.norm(np.diff(P[max(shared - 1, 0):], axis=0), axis=1).sum() < params.min_length_m[name]:
                    continue  # its own part (past the branch it leaves) too short
                organs.append(Organ3D(len(organs) + 1, name, P, R, views=seen, confidence=purity))
                own_from[organs[-1].id] = max(shared - 1, 0)
    organs = _drop_duplicates(_one_cordon(_join_pieces(organs, params)), own_from, params)
    t2 = time.perf_counter()
    _attach_parents(organs, params, [f for f, _ in views])
    _attach_nodes(organs, points[classes == NODE], view_of[classes == NODE], [f for f, _ in views], params)
    keep = vox.label[vox.of_point] >= 0
    return PlantModel3D(organs, points[keep], np.where(classes == NODE, NODE, vox.label[vox.of_point])[keep],
                        {"points_s": t1 - t0, "organs_s": t2 - t1, "relations_s": time.perf_counter() - t2})


def _end_direction(points: np.ndarray, at_start: bool, span_m: float = 0.03) -> np.ndarray:
    """Unit direction of a polyline at one end, out of it, over about ``span_m`` (an end's last
    cross-section sits off the axis of a thick organ: the caller passes a span of a few radii)."""
    pts = points if not at_start else points[::-1]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts[::-1], axis=0), axis=1))])
    k = int(np.searchsorted(s, span_m))
    d = pts[-1] - pts[::-1][min(k, len(pts) - 1)]
    return d / max(float(np.linalg.norm(d)), 1e-12)


def _join_pieces(organs: list[Organ3D], params: Fusion3DParams) -> list[Organ3D]:
    """Pieces of one organ, hidden in between in every view, joined: where one piece's end lies within
    ``join_gap_m`` of another's end of its type, each going on in the other's direction within
    ``join_deg``. The pairs are taken best first (the shortest gap, the straightest), each end once, so a
    bundle of canes above a wire joins its pieces below one to one."""
    cos_max = math.cos(math.radians(params.join_deg))
    cos_near = math.cos(math.radians(params.join_near_deg))
    ends: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # (organ index, end 0/1, point, outward direction)
    for i, o in enumerate(organs):
        span = max(0.03, 3.0 * float(np.max(o.radii_m)))
        ends.append((i, 0, o.points_m[0], _end_direction(o.points_m, at_start=True, span_m=span)))
        ends.append((i, 1, o.points_m[-1], _end_direction(o.points_m, at_start=False, span_m=span)))
    pairs = []
    for x in range(len(ends)):
        i, ei, p, u = ends[x]
        for y in range(x + 1, len(ends)):
            j, ej, q, v = ends[y]
            if i == j or organs[i].type != organs[j].type:
                continue
            gap = q - p
            dist = float(np.linalg.norm(gap))
            if dist <= params.join_near_m:
                if float(u @ -v) < cos_near:
                    continue
            elif dist > params.join_gap_m or float(u @ -v) < cos_max:
                continue  # the two ends face each other, each going on in the other's direction
            elif float(u @ gap) / dist < cos_max or float(-v @ gap) / dist < cos_max:
                continue
            pairs.append((dist + params.join_gap_m * (1.0 - float(u @ -v)), x, y))
    link: dict[int, int] = {}  # end index -> the end it is joined to
    group = list(range(len(organs)))

    def root(i: int) -> int:
        while group[i] != i:
            group[i] = group[group[i]]
            i = group[i]
        return i

    for _, x, y in sorted(pairs):
        i, j = ends[x][0], ends[y][0]
        if x in link or y in link or root(i) == root(j):
            continue
        link[x], link[y] = y, x
        group[root(i)] = root(j)
    out: list[Organ3D] = []
    done: set[int] = set()
    for start in range(len(organs)):
        if start in done or (2 * start in link and 2 * start + 1 in link):
            continue  # a chain is built from one of its free ends
        forward = 2 * start not in link  # leave the first piece by its other end
        k, pts, radii, views, conf = start, [], [], set(), 0.0
        while True:
            piece = organs[k]
            P, R = (piece.points_m, piece.radii_m) if forward else (piece.points_m[::-1], piece.radii_m[::-1])
            pts.append(P)
            radii.append(R)
            views |= set(piece.views)
            conf += piece.confidence * len(P)
            done.add(k)
            leave = 2 * k + 1 if forward else 2 * k
            if leave not in link:
                break
            k, forward = link[leave] // 2, link[leave] % 2 == 0
        P = np.vstack(pts)
        out.append(Organ3D(organs[start].id, organs[start].type, P, np.concatenate(radii),
                           views=tuple(sorted(views)), confidence=conf / len(P)))
    out += [organs[i] for i in range(len(organs)) if i not in done]  # closed loops: left as they were
    return out


def _one_cordon(organs: list[Organ3D]) -> list[Organ3D]:
    """A vine has one main cordon: its pieces (what posts, the trunk or a misread class cut it into), in
    order along the row (x), each running towards +x, make one organ."""
    pieces = sorted((o for o in organs if o.type == "main_cordon"), key=lambda o: float(o.points_m[:, 0].mean()))
    if len(pieces) < 2:
        return organs
    pts, radii = [], []
    for o in pieces:
        flip = o.points_m[-1, 0] < o.points_m[0, 0]
        pts.append(o.points_m[::-1] if flip else o.points_m)
        radii.append(o.radii_m[::-1] if flip else o.radii_m)
    n = sum(len(p) for p in pts)
    cordon = Organ3D(pieces[0].id, "main_cordon", np.vstack(pts), np.concatenate(radii),
                     views=tuple(sorted(set().union(*(o.views for o in pieces)))),
                     confidence=sum(o.confidence * len(o.points_m) for o in pieces) / n)
    return [cordon] + [o for o in organs if o.type != "main_cordon"]


def _drop_duplicates(organs: list[Organ3D], own_from: dict[int, int], params: Fusion3DParams) -> list[Organ3D]:
    """``organs`` without those traced twice: longest first, an organ whose own part (past the branch it
    leaves, ``own_from``) lies over ``duplicate_share`` of its length within ``duplicate_m`` (or its
    radius) of a kept organ of its type is dropped. Ids are numbered again in the order kept."""
    kept: list[Organ3D] = []
    for o in sorted(organs, key=lambda o: -o.length_m):
        k0 = own_from.get(o.id, 0)
        if len(o.points_m) - k0 < 2:
            continue
        samples, radii = resample_polyline(o.points_m[k0:], o.radii_m[k0:], 0.005)
        near = np.zeros(len(samples), bool)
        for k in kept:
            if k.type == o.type:
                d = distances_to_polyline(samples, k.points_m)
                near |= d <= np.maximum(params.duplicate_m, radii)
        if near.mean() <= params.duplicate_share:
            kept.append(o)
    kept.sort(key=lambda o: (ORGAN_TYPES.index(o.type), o.id))
    for i, o in enumerate(kept):
        o.id = i + 1
    return kept


def _attach_parents(organs: list[Organ3D], params: Fusion3DParams, frames: Sequence[Frame] = ()) -> None:
    """Each organ's parent: the nearest organ of a parent type within ``parent_snap_m`` (plus both radii)
    of its origin. An organ whose far end lies nearer such an organ than its origin does (a piece
    joined, or traced, from its tip) is turned round first. A cane with none so near has a base hidden
    in every view (behind the organ it grows from, or another): its origin is carried back along its
    own direction, up to ``parent_reach_m``, to the first wood of a parent type that line enters, which
    becomes its parent, and its centreline goes back to there as a straight stub, unless some view
    sees through that line to what lies behind it (then nothing is there: the cane is a piece past a
    crossing, or its base went another way)."""
    for o in organs:
        parents = [p for p in organs if p.type in PARENT_TYPES[o.type]]
        if parents:
            near = [min(nearest_on_polyline(end, p.points_m)[0] for p in parents) for end in (o.points_m[0], o.points_m[-1])]
            if near[1] < near[0]:
                o.points_m, o.radii_m = o.points_m[::-1].copy(), o.radii_m[::-1].copy()
    for o in organs:
        parents = [p for p in organs if p.type in PARENT_TYPES[o.type]]
        if not parents:
            o.parent = None
            continue
        best, best_d = None, math.inf
        for p in parents:
            d, _, _ = nearest_on_polyline(o.origin_m, p.points_m)
            d -= float(np.max(p.radii_m)) + float(o.radii_m[0])
            if d <= params.parent_snap_m and d < best_d:
                best, best_d = p, d
        o.parent = None if best is None else best.id
        if best is not None or o.type != "cane":
            continue
        entry = _parent_along(o, parents, params)
        if entry is None or _seen_through(o.points_m[0], entry[2], frames, params):
            continue
        parent, gap_m, at = entry
        o.parent = parent.id
        n = math.ceil(gap_m / params.slice_m)
        back = (o.points_m[0] - at) / max(gap_m, 1e-12)
        o.points_m = np.vstack([at + back[None] * (gap_m * np.arange(n)[:, None] / n), o.points_m])
        o.radii_m = np.r_[np.full(n, o.radii_m[0]), o.radii_m]


def _seen_through(a: np.ndarray, b: np.ndarray, frames: Sequence[Frame], params: Fusion3DParams) -> bool:
    """Whether some view that holds over half of the segment from ``a`` to ``b`` [m] in its image sees
    past it (its depth reads more than ``through_m`` behind it) over more than ``through_share`` of the
    segment's inner part in that image."""
    gap = float(np.linalg.norm(b - a))
    if gap <= 2 * params.slice_m or not frames:
        return False
    t = np.arange(params.slice_m, gap - params.slice_m, params.voxel_m) / gap
    pts = a + t[:, None] * (b - a)
    for f in frames:
        uv, z = f.project(pts)
        inside = (z > 0) & np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < f.width - 0.5) \
            & (uv[:, 1] >= 0) & (uv[:, 1] < f.height - 0.5)
        if not inside.any():
            continue
        u, v = np.rint(uv[inside]).astype(int).T
        d = f.depth_m[v, u]
        past = (d > 0) & (d > z[inside] + params.through_m)
        if inside.mean() > 0.5 and past.mean() > params.through_share:
            return True
    return False


def _parent_along(o: Organ3D, parents: list[Organ3D], params: Fusion3DParams
                  ) -> tuple[Organ3D, float, np.ndarray] | None:
    """(parent, distance back [m], the point where the line enters its wood) of the first parent-type
    organ whose wood the line from ``o``'s origin, back along ``o``'s direction there, enters within
    ``parent_reach_m``; None where it enters none."""
    span = max(0.03, 3.0 * float(np.max(o.radii_m)))
    back = _end_direction(o.points_m, at_start=True, span_m=span)
    steps = np.arange(0.0, params.parent_reach_m + 1e-9, 0.5 * params.voxel_m)
    line = o.points_m[0] + steps[:, None] * back
    best: tuple[Organ3D, float, np.ndarray] | None = None
    for p in parents:
        arc = polyline_arc_m(p.points_m)
        for k, q in enumerate(line):
            if best is not None and steps[k] >= best[1]:
                break
            d, _, s = nearest_on_polyline(q, p.points_m)
            if d <= float(np.interp(s, arc, p.radii_m)) + params.voxel_m:
                best = (p, float(steps[k]), q)
                break
    return best


def _attach_nodes(organs: list[Organ3D], node_points: np.ndarray, node_views: np.ndarray, frames: Sequence[Frame],
                  params: Fusion3DParams) -> None:
    """Buds: bud points linked within ``node_link_m`` make one bud, kept when at least
    ``node_view_share`` of the views that could see it (it lies in their image, nothing reads nearer
    in front of it) did: a bud seen by one of two views that face it is a detection error more often
    than a bud hidden from the other. Each goes onto the nearest cane within ``node_snap_m`` (its 3D
    point there) at least ``node_from_parent_m`` off its parent, ordered along the cane from its origin."""
    canes = [o for o in organs if o.type == "cane"]
    if len(node_points) == 0 or not canes:
        return
    by_id = {o.id: o for o in organs}
    n, comp = connected_components(_graph(node_points, params.node_link_m), directed=False)
    found: dict[int, list[tuple[float, np.ndarray]]] = {}
    by = np.argsort(comp, kind="stable")
    groups = np.split(by, np.cumsum(np.bincount(comp, minlength=n))[:-1])
    buds = []
    for members in groups:
        p = node_points[members].mean(axis=0)
        seen = len(set(node_views[members].tolist()))
        if len(members) < params.node_min_px * seen:
            continue  # a speck of bud class, not a bud
        if seen < params.node_view_share * _views_facing(p, frames, params.node_link_m):
            continue
        buds.append(p)
    if not buds:
        return
    buds = np.asarray(buds)
    nearest = np.argmin(np.stack([distances_to_polyline(buds, c.points_m) for c in canes], axis=1), axis=1)
    for p, j in zip(buds, nearest):
        cane = canes[int(j)]
        d, q, s = nearest_on_polyline(p, cane.points_m)
        radius = float(np.interp(s, polyline_arc_m(cane.points_m), cane.radii_m))
        if d <= params.node_snap_m + radius and _off_junction(p, cane, by_id, params.node_from_parent_m):
            found.setdefault(cane.id, []).append((s, q))
    for c in canes:
        on_cane = sorted(found.get(c.id, []), key=lambda x: x[0])
        c.nodes_m = np.asarray([q for _, q in on_cane]).reshape(-1, 3)


def _off_junction(p: np.ndarray, cane: Organ3D, by_id: dict[int, Organ3D], min_m: float) -> bool:
    """Whether bud point ``p`` lies at least ``min_m`` off the surface of ``cane``'s parent (off its
    origin, for a cane with no parent)."""
    parent = by_id.get(cane.parent) if cane.parent is not None else None
    if parent is None:
        return nearest_on_polyline(p, cane.points_m)[2] >= min_m
    d, _, s = nearest_on_polyline(p, parent.points_m)
    return d - float(np.interp(s, polyline_arc_m(parent.points_m), parent.radii_m)) >= min_m


def _views_facing(p: np.ndarray, frames: Sequence[Frame], margin_m: float) -> int:
    """How many frames could see world point ``p`` [m]: it projects inside the image, in front of the
    camera, and the depth there reads no nearer than ``margin_m`` in front of it (or is missing)."""
    count = 0
    for f in frames:
        (uv,), (z,) = f.project(p[None])
        if not (z > 0 and np.isfinite(uv).all()):
            continue
        u, v = int(round(uv[0])), int(round(uv[1]))
        if not (0 <= u < f.width and 0 <= v < f.height):
            continue
        d = float(f.depth_m[v, u])
        if d <= 0 or d >= z - margin_m:
            count += 1
    return count


def view_agreement(views: Sequence[tuple[Frame, np.ndarray]], min_points: int = 200,
                   max_points: int = 4000) -> list[tuple[float | None, float | None]]:
    """Per view: (agreement, median offset [m]) with the view it overlaps best, or (None, None) when it
    overlaps none. A view's labelled points with depth, back-projected with its pose, lie on the same
    organs as the other views' points where their images overlap: agreement is the share of its points
    inside another view's image that have a point of that view of the same class within 4 sigma(z) of
    the depth noise plus 5 mm (parts hidden in the other view have none); the offset is the median
    distance to the nearest such point. Overlaps of fewer than ``min_points`` points are not judged. A
    view with a wrong pose (its ``camera.json``) lands beside the organs, near 0; consistent ones lie
    near 1."""
    clouds = []
    for frame, classes in views:
        pts, cls, *_ = _view_points(frame, classes)
        step = max(1, len(pts) // max_points)
        clouds.append((pts[::step], cls[::step]))
    trees = {}
    out = []
    for k, (pts, cls) in enumerate(clouds):
        best: tuple[float | None, float | None] = (None, None)
        for j, (frame, _) in enumerate(views):
            if j == k or len(pts) == 0 or len(clouds[j][0]) == 0:
                continue
            uv, z = frame.project(pts)
            inside = (z > 0) & np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < frame.width) \
                & (uv[:, 1] >= 0) & (uv[:, 1] < frame.height)
            if inside.sum() < min_points:
                continue
            near = np.full(int(inside.sum()), np.inf)
            for c in np.unique(cls[inside]):
                key = (j, int(c))
                if key not in trees:
                    own = clouds[j][0][clouds[j][1] == c]
                    trees[key] = cKDTree(own) if len(own) else None
                if trees[key] is not None:
                    sel = cls[inside] == c
                    near[sel] = trees[key].query(pts[inside][sel])[0]
            tol = 4.0 * np.maximum(axial_sigma_m(z[inside]), SIGMA_MIN_M) + 0.005
            share = float(np.mean(near <= tol))
            if best[0] is None or share > best[0]:
                best = (share, float(np.median(near)))
        out.append(best)
    return out
