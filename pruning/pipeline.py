"""The pruning stage from a frame and instance masks: plant model -> rules -> placed cuts.

Frame + instances (any segmenter: oracle, learned, hand annotations) -> the plant
model (Algorithm 1 and the assessments), the rule engine's cuts, each placed by the
paper's pruning-point equation, moved onto its organ's mask and given a 3D pose
(:mod:`pruning.pose`). Nothing here needs a simulator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from perception.base import Frame, Instance
from pruning.assessments import region_location, vigor
from pruning.cane_path import path_offsets
from pruning.connections import connect_model, connect_one, label_image
from pruning.depth import axial_sigma_m, point_3d
from pruning.model import PARENT_TYPES, GrapevineItem, PlantModel, mask_bbox
from pruning.points import move_onto_mask, orientation_angle, pruning_point
from pruning.cut_request import CutRequest, cuts_to_json
from pruning.policy import Policy
from pruning.pose import cut_pose
from pruning.rules import RuleCut, RegionReport, plan_cuts

QUATERNION_ORDER = "wxyz"
TOOL_AXES = {"x": "organ axis (blade-plane normal)", "y": "z cross x", "z": "approach (camera optical axis)"}


@dataclass
class PruningOutput:
    """One view's pruning stage: its plant model, the cuts it requests, the region reports (the rules'
    decisions, with the reasons for cuts not placed), the model's issues and wall times [s] per stage."""

    model: PlantModel
    cuts: list[CutRequest]
    regions: list[RegionReport]
    issues: list[str] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)


def _extremes(it: GrapevineItem) -> tuple[np.ndarray, np.ndarray]:
    """The two mask pixels (u, v) farthest apart along the mask's principal axis, left one first."""
    rows, cols = it.pixels()
    pts = np.stack([cols, rows], axis=1).astype(float)
    c = pts.mean(axis=0)
    if len(pts) < 2:
        return pts[0], pts[0]
    _, vecs = np.linalg.eigh(np.cov((pts - c).T))
    t = (pts - c) @ vecs[:, -1]
    a, b = pts[int(np.argmin(t))], pts[int(np.argmax(t))]
    return (a, b) if a[0] <= b[0] else (b, a)


def _far_from(it: GrapevineItem, p: np.ndarray) -> np.ndarray:
    rows, cols = it.pixels()
    k = int(np.argmax((cols - p[0]) ** 2 + (rows - p[1]) ** 2))
    return np.array([cols[k], rows[k]], float)


def _near(it: GrapevineItem, p: np.ndarray) -> np.ndarray:
    rows, cols = it.pixels()
    k = int(np.argmin((cols - p[0]) ** 2 + (rows - p[1]) ** 2))
    return np.array([cols[k], rows[k]], float)


COS_45 = float(np.cos(np.radians(45.0)))  # a joined piece goes on within 45 deg of its organ's direction


#: Organ types a segmenter splits into pieces that :func:`_join_split_organs` joins again (each to its own type).
JOINED_TYPES: tuple[str, ...] = ("cane", "spur", "arm")


def _join_split_organs(model: PlantModel, max_gap_px: float | None) -> list[str]:
    """Join each orphan cane, spur or arm to the connected organ of its type that it continues
    (:attr:`Policy.join_gap_px`): its origin within ``max_gap_px`` of that organ's endpoint, its
    origin-to-endpoint direction within 45 deg of the other's. The joined organ takes its mask and its
    children (buds, canes) and ends at its far end. Returns the notes.

    A learned segmenter splits a cane where a wire, a bud or another cane crosses it, and a spur or an
    arm where the network's class flips along it: the far piece cannot connect (an organ is never its
    own type's parent), so unjoined it is an orphan with its canes, and the near piece too short to cut."""
    notes: list[str] = []
    if max_gap_px is None:
        return notes
    joined = True
    while joined:
        joined = False
        pieces = [it for it in model.items.values() if it.organ_type in JOINED_TYPES and it.origin_px is not None
                  and it.endpoint_px is not None]
        for far in (c for c in pieces if c.parent is None):
            d_far = far.endpoint_px - far.origin_px
            n_far = float(np.linalg.norm(d_far))
            best: tuple[float, GrapevineItem] | None = None
            for near in pieces if n_far >= 1 else ():
                if near is far or near.parent is None or near.organ_type != far.organ_type:
                    continue
                gap = float(np.linalg.norm(near.endpoint_px - far.origin_px))
                d_near = near.endpoint_px - near.origin_px
                n_near = float(np.linalg.norm(d_near))
                if gap > max_gap_px or n_near < 1 or float(d_near @ d_far) < COS_45 * n_near * n_far:
                    continue
                if best is None or gap < best[0]:
                    best = (gap, near)
            if best is None:
                continue
            near = best[1]
            near.absorb(far.mask)
            for child in list(far.children):
                model.unlink(child)
                model.link(near.id, child)
            near.issues += [m for m in far.issues if "orphan" not in m]
            del model.items[far.id]
            near.endpoint_px = _far_from(near, near.origin_px)
            notes.append(f"{far.organ_type} {far.id} (no parent) continues {near.organ_type} {near.id} across "
                         f"{best[0]:.0f} px: joined to it")
            joined = True
            break
    return notes


def bud_depth_offsets(model: PlantModel, frame: Frame, radius_px: int) -> dict[int, tuple[int, float, float]]:
    """{node id: (cane id, dz [m], z [m])} for every bud attached to a cane: dz is the bud's median depth
    less z, its cane's around it (the cane's own pixels within ``radius_px`` of the bud's centre:
    :attr:`Policy.bud_depth_radius_px`), medians over valid pixels (> 0); positive = behind the cane.
    Buds with under 3 valid pixels of either are left out (too little depth to say)."""
    out: dict[int, tuple[int, float, float]] = {}
    R = int(radius_px)
    D = frame.depth_m
    for cane in list(model.items.values()):
        if cane.organ_type != "cane":
            continue
        for b in model.children(cane.id, "node"):
            rows, cols = b.pixels()
            z_bud = D[rows, cols]
            z_bud = z_bud[z_bud > 0]
            cy, cx = float(rows.mean()), float(cols.mean())
            r0, c0 = max(int(cy) - R, 0), max(int(cx) - R, 0)
            r1, c1 = int(cy) + R + 1, int(cx) + R + 1
            yy, xx = np.mgrid[r0 : min(r1, D.shape[0]), c0 : min(c1, D.shape[1])]
            near = cane.mask[yy, xx] & ~b.mask[yy, xx] & ((yy - cy) ** 2 + (xx - cx) ** 2 <= R**2)
            z_cane = D[yy[near], xx[near]]
            z_cane = z_cane[z_cane > 0]
            if z_bud.size < 3 or z_cane.size < 3:
                continue
            z = float(np.median(z_cane))
            out[b.id] = (cane.id, float(np.median(z_bud)) - z, z)
    return out


def _drop_buds_off_depth(model: PlantModel, frame: Frame, policy: Policy) -> dict[int, tuple[int, float]]:
    """Unlink the buds that lie farther than ``policy.bud_depth_tol_m`` behind their cane around them
    or farther than :meth:`Policy.bud_front_tol` in front of it (:func:`bud_depth_offsets`); {node id:
    (cane id, dz [m])}, dz positive behind.

    In front, the tolerance is at least 3 sigma of the depth noise at the cane's depth
    (:func:`pruning.depth.axial_sigma_m`: 6 mm up to 1 m, the row views): at a whole-vine view's 3 m
    the noise is ~2 cm, and a thin cane's pixels mixed with the background read deeper, so its own buds
    read 1-3 cm in front."""
    behind_tol, front_tol = policy.bud_depth_tol_m, policy.bud_front_tol()
    if behind_tol is None and front_tol is None:
        return {}
    off: dict[int, tuple[int, float]] = {}
    for k, (cane, dz, z) in bud_depth_offsets(model, frame, policy.bud_depth_radius_px).items():
        if (behind_tol is not None and dz > behind_tol) or (
                front_tol is not None and -dz > max(front_tol, 3.0 * axial_sigma_m(z))):
            model.unlink(k)
            off[k] = (cane, dz)
    return off


def _junction_depths(child: GrapevineItem, parent: GrapevineItem, overlap: np.ndarray,
                     depth: np.ndarray, radius_px: int) -> tuple[float, float] | None:
    """Median depths [m] of ``child``'s and ``parent``'s pixels within ``radius_px``
    (:attr:`Policy.junction_depth_radius_px`) of the child's pixel nearest the overlap's centre (its
    image origin); None with under 3 valid pixels of either."""
    u, v = _near(child, np.array([overlap[:, 1].mean(), overlap[:, 0].mean()]))
    R = int(radius_px)
    box = np.s_[max(int(v) - R, 0) : int(v) + R + 1, max(int(u) - R, 0) : int(u) + R + 1]
    win = depth[box]
    z_child = win[child.mask[box] & (win > 0)]
    z_parent = win[parent.mask[box] & (win > 0)]
    if z_child.size < 3 or z_parent.size < 3:
        return None
    return float(np.median(z_child)), float(np.median(z_parent))


def _reconnect_hidden_junctions(model: PlantModel, frame: Frame, policy: Policy,
                                overlaps: dict[int, np.ndarray]) -> tuple[list[str], set[int]]:
    """Canes whose base, where Algorithm 1 met their parent, reads more than
    :meth:`Policy.junction_depth` parent thicknesses behind that parent pass behind it: their junction is
    hidden, and the parent is an organ in front (an arm crossing the next region's canes in the image).
    Each such cane is connected again by Algorithm 1, with twice the dilations, without the parents it
    passes behind; a parent found that way is taken if the cane's base does not pass behind it too, else
    the cane stays an orphan (not pruned). The margin is at least 3 sigma of the depth noise at the
    parent. Updates ``overlaps``; returns the issues and the canes left unconnected."""
    ratio = policy.junction_depth()
    issues: list[str] = []
    alone: set[int] = set()
    if ratio is None or model.root is None:
        return issues, alone
    thick: dict[int, float | None] = {}

    def behind(child: GrapevineItem, parent: GrapevineItem, overlap: np.ndarray) -> float | None:
        """[m] how far the child's base reads behind ``parent`` when over the limit, else None."""
        z = _junction_depths(child, parent, overlap, frame.depth_m, policy.junction_depth_radius_px)
        if z is None:
            return None
        dz = z[0] - z[1]
        # at least 3 sigma of the depth noise (0.002 z^2, ~2 cm at a whole-vine view's 3 m), as for buds;
        # within it (nearly every cane) the parent's thickness is not needed
        if dz <= 3.0 * axial_sigma_m(z[1]):
            return None
        if parent.id not in thick:
            thick[parent.id] = vigor(parent.mask, frame, edge_px=policy.mask_edge_px or 0.0)
        return dz if thick[parent.id] and dz > ratio * thick[parent.id] else None

    ptypes = PARENT_TYPES["cane"]
    parents = [it for it in model.items.values() if it.organ_type in ptypes]
    # The parent behind is met past the first one, up to twice as far: the junction is hidden, so the
    # parent's visible pixels can lie farther from the cane's base than the first search reaches
    far = replace(policy.organ_connections, max_iter=2 * policy.organ_connections.max_iter)
    for child in [it for it in model.items.values() if it.organ_type == "cane" and it.parent is not None]:
        parent = model.item(child.parent)
        dz = behind(child, parent, overlaps[child.id])
        if dz is None:
            continue
        passed = {parent.id}
        model.unlink(child.id)
        del overlaps[child.id]
        found = None
        while found is None:
            res = connect_one(child, label_image([p for p in parents if p.id not in passed], child.mask.shape),
                              far, pick=policy.organ_connections.pick)
            if res is None:
                break
            q = model.item(res[0])
            if behind(child, q, res[1]) is None:
                found = res
            else:
                passed.add(q.id)
        what = f"cane {child.id}: its base reads {dz * 1000:.0f} mm behind {parent.organ_type} {parent.id} (it passes behind it)"
        if found is None:
            issues.append(f"{what}: left unconnected, not pruned")
            alone.add(child.id)
            continue
        model.link(found[0], child.id)
        overlaps[child.id] = found[1]
        issues.append(f"{what}: connected to {model.item(found[0]).organ_type} {found[0]} instead")
    return issues, alone


def _drop_off_path_buds(model: PlantModel, policy: Policy) -> dict[int, int]:
    """Unlink the buds that lie off their cane's main path (pruning.cane_path); {node id: cane id}."""
    off: dict[int, int] = {}
    if policy.bud_path_tol_px is None:
        return off
    for it in list(model.items.values()):
        buds = model.children(it.id, "node")
        if it.organ_type != "cane" or len(buds) < 2 or it.origin_px is None:
            continue
        mask = it.mask.copy()
        for b in buds:
            mask |= b.mask
        for b, offset in zip(buds, path_offsets(mask, it.origin_px, [b.origin_px for b in buds])):
            b.path_offset_px = offset
            if offset is not None and offset > policy.bud_path_tol_px:
                model.unlink(b.id)
                off[b.id] = it.id
    return off


def build_model(frame: Frame, instances: list[Instance], policy: Policy) -> tuple[PlantModel, list[str]]:
    """The plant model of one view (seed paper, section "Grapevine Plant Modeling Algorithm")."""
    issues: list[str] = []
    items: dict[int, GrapevineItem] = {}
    H, W = frame.depth_m.shape
    unsure = 0
    for k, inst in enumerate(instances):
        if inst.category == "node" and inst.score < policy.min_node_score:
            unsure += 1
            continue
        if inst.mask is None or inst.mask.shape != (H, W):
            issues.append(f"instance {k} ({inst.category}): mask missing or not {W}x{H}: ignored")
            continue
        if not inst.mask.any():
            issues.append(f"instance {k} ({inst.category}): empty mask: ignored")
            continue
        it = GrapevineItem(id=k, organ_type=inst.category, mask=inst.mask, bbox=mask_bbox(inst.mask), score=inst.score,
                           organ_id=inst.organ_id, node_index=inst.node_index)
        u0, v0, u1, v1 = it.bbox
        if it.organ_type != "node" and (u0 == 0 or v0 == 0 or u1 == W - 1 or v1 == H - 1):
            it.issues.append(f"{it.organ_type} {k} touches the image border: it may continue out of view")
        items[k] = it
    if unsure:
        issues.append(f"{unsure} detected node(s) scored below min_node_score {policy.min_node_score}: not used")
    cordons = [it for it in items.values() if it.organ_type == "main_cordon"]
    if not cordons:
        issues.append("no main cordon detected: no pruning regions")
    elif len(cordons) > 1:
        keep = max(cordons, key=lambda it: int(it.mask.sum()))
        issues.append(f"{len(cordons)} main cordons detected: kept the largest ({keep.id}); the others are orphans")
    root = max(cordons, key=lambda it: int(it.mask.sum())).id if cordons else None
    model = PlantModel(items, root)
    overlaps = connect_model(model, policy.organ_connections, policy.node_connections)
    hidden_issues, hidden = _reconnect_hidden_junctions(model, frame, policy, overlaps)
    issues += hidden_issues
    # Origins and endpoints in the image: a connected organ starts where it meets its parent.
    for it in items.values():
        if it.organ_type == "node":
            rows, cols = it.pixels()
            it.origin_px = it.endpoint_px = _near(it, np.array([cols.mean(), rows.mean()]))
        elif it.id == root or (it.parent is None and it.organ_type == "main_cordon"):
            it.origin_px, it.endpoint_px = _extremes(it)
        else:
            if it.id in overlaps:
                o = overlaps[it.id]
                it.origin_px = _near(it, np.array([o[:, 1].mean(), o[:, 0].mean()]))
            else:
                rows, cols = it.pixels()
                k = int(np.argmax(rows))
                it.origin_px = np.array([cols[k], rows[k]], float)
                it.issues.append(f"{it.organ_type} {it.id}: no parent found (orphan)")
            it.endpoint_px = _far_from(it, it.origin_px)
    issues += _join_split_organs(model, policy.join_gap_px)
    behind = _drop_buds_off_depth(model, frame, policy)
    off = {k: cane for k, (cane, _) in behind.items()}
    off.update(_drop_off_path_buds(model, policy))
    off_by_cane: dict[int, list[GrapevineItem]] = {}
    for k, cane in off.items():
        off_by_cane.setdefault(cane, []).append(items[k])
    # Vigor (all organs: it also gives the centreline offset for depth) and 3D points.
    seen = np.zeros_like(next(iter(items.values())).mask) if items else None
    edge_px = policy.mask_edge_px or 0.0
    for it in items.values():
        seen |= it.mask
    for it in items.values():
        if it.organ_type == "node":
            continue
        if it.organ_type == "main_cordon":
            it.thickness_m = vigor(it.mask, frame, edge_px=edge_px)
        else:
            # A cane's buds are instances of their own and occlude it: rows through them are left out.
            buds = np.zeros_like(it.mask)
            for c in model.children(it.id, "node") + off_by_cane.get(it.id, []):
                buds |= c.mask
            it.thickness_m = vigor(it.mask, frame, it.origin_px, policy.vigor_length_m / 2, occluders=buds,
                                   others=seen & ~it.mask, edge_px=edge_px, behind_m=policy.occluder_behind_m)
        half = (it.thickness_m or 0.0) / 2
        it.origin_3d = point_3d(frame, it.mask, it.origin_px, half, policy.depth_window_px)
        it.endpoint_3d = point_3d(frame, it.mask, it.endpoint_px, half, policy.depth_window_px)
        if it.origin_3d is None or it.endpoint_3d is None:
            it.issues.append(f"{it.organ_type} {it.id}: no valid depth at its origin or endpoint")
        else:
            z = float((np.linalg.inv(frame.world_from_camera) @ np.r_[it.origin_3d, 1.0])[2])
            it.m_per_px = z / frame.K[0, 0]
    for it in items.values():
        if it.organ_type == "node":
            parent = items.get(it.parent) if it.parent is not None else None
            half = (parent.thickness_m or 0.0) / 2 if parent is not None else 0.0
            # A bud is a few pixels: its cane's pixels around it give a far steadier depth.
            m = parent.mask if parent is not None else it.mask
            it.origin_3d = it.endpoint_3d = point_3d(frame, m, it.origin_px, half, policy.depth_window_px)
    if root is not None:
        # Distance to the cordon's surface in the image, scaled to metres at the origin's depth.
        to_cordon = cv2.distanceTransform((~items[root].mask).astype(np.uint8), cv2.DIST_L2, 5)
        for it in items.values():
            if it.organ_type == "cane" and it.m_per_px is not None:
                it.cordon_distance_m = float(to_cordon[int(it.origin_px[1]), int(it.origin_px[0])]) * it.m_per_px
        for r in model.children(root):
            r.location = region_location(r.origin_px, items[root].mask, policy.alpha_dorsal_deg, policy.alpha_ventral_deg)
    model.sort_children()
    for k, cane in off.items():
        if k in behind and behind[k][1] > 0:
            issues.append(f"node {k}: {behind[k][1] * 1000:.0f} mm behind cane {cane} around it (a bud of a cane passing "
                          f"behind?): not counted")
        elif k in behind:
            issues.append(f"node {k}: {-behind[k][1] * 1000:.0f} mm in front of cane {cane} around it (a bud of a cane "
                          f"crossing in front?): not counted")
        else:
            issues.append(f"node {k}: off the main path of cane {cane} (a second cane merged into its mask?): not counted")
    for it in model.orphans():
        if it.id in off or it.id in hidden:  # their own issue says why
            continue
        issues.append(f"{it.organ_type} {it.id}: orphan (no parent within {policy.organ_connections.max_iter} dilations): not pruned")
    return model, issues


def local_axis(frame: Frame, it: GrapevineItem, uv: np.ndarray, radius_px: float, chord: np.ndarray) -> np.ndarray | None:
    """World direction of the organ's image axis at ``uv``: the principal axis of its mask pixels
    within ``radius_px``, as a vector in the image plane (perpendicular to the optical axis),
    signed like ``chord``. None when those pixels show no clear direction (fewer than 10, or the
    principal axis under twice as spread as the other: a blob, a junction)."""
    rows, cols = it.pixels()
    d2 = (cols - uv[0]) ** 2 + (rows - uv[1]) ** 2
    near = d2 <= radius_px ** 2
    if near.sum() < 10:
        return None
    pts = np.stack([cols[near], rows[near]], axis=1).astype(float)
    w, vecs = np.linalg.eigh(np.cov((pts - pts.mean(axis=0)).T))
    if w[1] < 4.0 * max(w[0], 1e-9):  # spread (std) ratio under 2
        return None
    du, dv = vecs[:, 1]
    a = frame.world_from_camera[:3, :3] @ np.array([du, dv, 0.0])  # OpenCV camera: x right, y down
    return a if float(a @ chord) >= 0 else -a


def centreline_axis(frame: Frame, mask: np.ndarray, uv: np.ndarray, half_px: float, direction: np.ndarray,
                    occluders: np.ndarray, policy: Policy | None = None) -> np.ndarray | None:
    """World direction of the organ's centreline at ``uv`` [px], in the image plane, signed like
    ``direction`` (world): a straight line fitted to the midpoints of the mask's cross-sections within
    ``half_px`` [px] of ``uv`` along ``direction``. A straight band's cross-sections (image rows, or
    columns for an organ nearer horizontal) have their midpoints on its axis whatever its angle;
    a bud or another organ in front takes pixels off one side of the mask and shifts the midpoint,
    so sections within :attr:`Policy.centreline_pad_px` of ``occluders`` (a mask) are left out. The
    principal axis of the pixels (:func:`local_axis`) keeps those notches, and the chord between two
    buds runs from one side of the cane to the other (buds alternate sides): both miss a node cut's
    axis by a few degrees, the midpoints by about one. None with fewer than
    :attr:`Policy.centreline_min_lines` clear sections, or when ``direction`` lies along the optical axis."""
    policy = policy or Policy()
    pad, min_lines = policy.centreline_pad_px, policy.centreline_min_lines
    R = frame.world_from_camera[:3, :3]
    d_img = (R.T @ np.asarray(direction, float))[:2]  # OpenCV camera: x right (u), y down (v)
    if np.linalg.norm(d_img) < 1e-9:
        return None
    du, dv = d_img / np.linalg.norm(d_img)
    horizontal = abs(du) > abs(dv)
    m, occ = (mask.T, occluders.T) if horizontal else (mask, occluders)
    # in m's terms: scan lines are its rows; (c0, r0) the point, slope = d col / d row of the axis
    c0, r0 = (float(uv[1]), float(uv[0])) if horizontal else (float(uv[0]), float(uv[1]))
    slope = dv / du if horizontal else du / dv
    span = half_px * (abs(du) if horizontal else abs(dv))
    rows, mids = [], []
    for r in range(max(int(np.floor(r0 - span)), 0), min(int(np.ceil(r0 + span)), m.shape[0] - 1) + 1):
        line = np.flatnonzero(m[r])
        if line.size == 0:
            continue
        pred = c0 + slope * (r - r0)
        runs = np.split(line, np.flatnonzero(np.diff(line) > 3) + 1)  # a wire in front leaves gaps up to 3 px
        run = min(runs, key=lambda x: abs(0.5 * (x[0] + x[-1]) - pred))
        first, last = int(run[0]), int(run[-1])
        if abs(0.5 * (first + last) - pred) > 0.5 * (last - first + 1) + 3:  # another part of the mask
            continue
        lo, hi = first - pad, last + pad
        if lo < 0 or hi > m.shape[1] - 1 or occ[max(r - 1, 0): r + 2, lo: hi + 1].any():
            continue
        rows.append(r)
        mids.append(0.5 * (first + last))
    if len(rows) < min_lines:
        return None
    r_, c_ = np.asarray(rows, float), np.asarray(mids, float)
    keep = np.ones(r_.size, bool)
    for _ in range(2):  # trimmed least squares: a section the mask's edge frays still slips through
        A = np.stack([np.ones(int(keep.sum())), r_[keep]], axis=1)
        (_, b), *_ = np.linalg.lstsq(A, c_[keep], rcond=None)
        res = c_ - (c_[keep].mean() + b * (r_ - r_[keep].mean()))
        mad = max(float(np.median(np.abs(res[keep]))), 0.5)  # half a pixel: midpoints are on a 0.5 px grid
        new = np.abs(res) <= 3 * 1.4826 * mad
        if new.sum() < min_lines:
            break
        keep = new
    A = np.stack([np.ones(int(keep.sum())), r_[keep]], axis=1)
    (_, b), *_ = np.linalg.lstsq(A, c_[keep], rcond=None)
    img = np.array([1.0, b]) if horizontal else np.array([b, 1.0])  # (du, dv)
    a3 = R @ np.array([img[0], img[1], 0.0])
    a3 /= np.linalg.norm(a3)
    return a3 if float(a3 @ direction) >= 0 else -a3


def lift_axis(frame: Frame, image_axis: np.ndarray, chord: np.ndarray) -> np.ndarray:
    """Unit world direction with ``image_axis``'s direction across the optical axis and ``chord``'s
    slope along it: a local image axis (in the image plane, :func:`local_axis`) given back the depth
    component that the mask cannot show. The in-plane part keeps the chord's length, so the slope
    (depth change per metre of travel) is the chord's."""
    z = frame.world_from_camera[:3, 2]
    c = np.asarray(chord, float) / max(float(np.linalg.norm(chord)), 1e-12)
    a = np.asarray(image_axis, float)
    a = a - (a @ z) * z
    if np.linalg.norm(a) < 1e-9:
        return c
    v = a / np.linalg.norm(a) * np.linalg.norm(c - (c @ z) * z) + (c @ z) * z
    return v / max(float(np.linalg.norm(v)), 1e-12)


def _occluders(model: PlantModel, it: GrapevineItem) -> np.ndarray:
    """Every other item's pixels (its buds among them): where they border ``it``'s mask, they may hide part of it."""
    occ = np.zeros_like(it.mask)
    for other in model.items.values():
        if other.id != it.id and other.mask is not None:
            occ |= other.mask
    return occ


def place_cut(frame: Frame, model: PlantModel, plan: RuleCut, policy: Policy) -> tuple[CutRequest | None, str | None]:
    """Place one planned cut: pruning point, move onto the mask, 3D pose. (cut, None) or (None, reason)."""
    it = model.item(plan.item)
    if plan.p1_px is not None and plan.p2_px is not None and it.m_per_px:
        uv1, uv2 = plan.p1_px, plan.p2_px
        d_px = plan.fraction * float(np.linalg.norm(uv2 - uv1)) if plan.fraction is not None else plan.d / it.m_per_px
        uv = pruning_point(uv1, uv2, d_px)
    else:
        (uv,), _ = frame.project(plan.point[None])
        (uv1, uv2), _ = frame.project(np.stack([plan.p1, plan.p2]))
    if not np.isfinite(uv).all():
        return None, f"cut on {it.organ_type} {it.id}: pruning point behind the camera"
    moved = move_onto_mask(uv, it.mask, frame.depth_m, policy.max_move_px)
    if moved is None:
        return None, f"cut on {it.organ_type} {it.id}: no mask pixel with valid depth"
    uv_m, n_moved = moved
    chord = plan.axis
    axis = along = chord
    if policy.local_axis_m is not None and plan.anchor.get("kind") in ("origin", "node") and it.m_per_px:
        # the blade is square to the organ where it cuts (the scoring allows 30 deg): a cane leaving its
        # parent curves, and the chord to its first node or endpoint can miss its base by 15-20 deg; the
        # chord between a node cut's two buds runs across the cane (buds alternate sides), up to 13 deg off,
        # and 70 deg where a learned mask misplaces a bud. The pixels' principal axis sets the direction the
        # centreline is followed in, and stands in for it where too few cross-sections are clear.
        radius = max(policy.local_axis_m, 2.0 * (it.thickness_m or 0.0)) / it.m_per_px
        local = local_axis(frame, it, uv_m, radius, chord)
        line = centreline_axis(frame, it.mask, uv_m, radius, local if local is not None else chord,
                               _occluders(model, it), policy)
        local = line if line is not None else local
        if local is not None:
            axis, along = local, lift_axis(frame, local, chord)
    pose = cut_pose(frame, it.mask, uv_m, (it.thickness_m or 0.0) / 2, axis, policy.depth_window_px)
    if pose is None:
        return None, f"cut on {it.organ_type} {it.id}: no valid depth near the pruning point"
    pos, q = pose
    room = None
    if plan.room is not None:
        room = (round(plan.room[0] - plan.d_placed, 4), round(plan.room[1] - plan.d_placed, 4))
    # ``along``: for an origin or node cut the image axis its blade is squared to, given the chord's depth
    # slope, else the chord p1 -> p2
    cut = CutRequest(
        cut_type=plan.cut_type, position_m=tuple(round(float(x), 5) for x in pos),
        orientation_wxyz=tuple(round(float(x), 6) for x in q), rule=plan.rule,
        image_xy_px=(round(float(uv_m[0]), 1), round(float(uv_m[1]), 1)),
        region=model.item(plan.region).organ_id, item=it.id, item_type=it.organ_type, region_item=plan.region,
        alpha_rad=round(orientation_angle(uv1, uv2), 5), moved_px=int(n_moved),
        along=tuple(round(float(x), 5) for x in along), room_m=room)
    return cut, None


def run_pruning(frame: Frame, instances: list[Instance], policy: Policy | None = None) -> PruningOutput:
    """Model, rules and placed cuts for one view; timings per stage in seconds."""
    policy = policy or Policy()
    t0 = time.perf_counter()
    model, issues = build_model(frame, instances, policy)
    t1 = time.perf_counter()
    plans, reports = plan_cuts(model, policy)
    by_region = {r.region: r for r in reports}
    cuts = []
    for plan in plans:
        cut, why = place_cut(frame, model, plan, policy)
        if cut is None:
            by_region[plan.region].reasons.append(why)
        else:
            cuts.append(cut)
    t2 = time.perf_counter()
    return PruningOutput(model, cuts, reports, issues, {"model_s": t1 - t0, "cuts_s": t2 - t1})


def view_record(k: int, frame: Frame) -> dict[str, Any]:
    """A view's camera as ``pruning.json``'s ``views`` records it: index, image size, K and world_from_camera."""
    return {"view": k, "width": frame.width, "height": frame.height,
            "K": [[round(float(v), 6) for v in row] for row in frame.K],
            "world_from_camera": [[round(float(v), 9) for v in row] for row in frame.world_from_camera]}


def pruning_document(
    result: PruningOutput,
    policy: Policy,
    source: dict[str, Any],
    gt_cuts: list[dict[str, Any]] | None = None,
    gt_regions: list[RegionReport] | None = None,
    metrics: dict[str, Any] | None = None,
    timings_s: dict[str, float] | None = None,
) -> dict[str, Any]:
    """The ``vinebench.pruning/1`` document (pruning.json); see docs/pruning.md.

    Without ground truth (a real capture) ``gt_cuts``, ``gt_regions`` and ``metrics`` are absent.
    ``timings_s`` is the only key that differs between two runs of the same input.
    """
    doc: dict[str, Any] = {
        "format": "vinebench.pruning/1",
        "source": source,
        "frame": "world (m; z up, x along the row, camera on the y < 0 side)",
        "quaternion_order": QUATERNION_ORDER,
        "tool_axes": TOOL_AXES,
        "cut_types": ["clean", "base_bud", "spur", "replacement"],
        "policy": policy.to_dict(),
        "cuts": cuts_to_json(result.cuts),
        "regions": [r.to_dict() for r in result.regions],
        "issues": result.issues,
    }
    if gt_cuts is not None:
        doc["gt_cuts"] = gt_cuts
        doc["gt_regions"] = [r.to_dict() for r in gt_regions or []]
    if metrics is not None:
        doc["metrics"] = metrics
    doc["timings_s"] = {k: round(v, 4) for k, v in (timings_s or result.timings_s).items()}
    return doc
