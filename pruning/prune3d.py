"""Pruning on the 3D plant model: the paper's plant tree, assessments, rules and pruning points in 3D.

The fused organs (:mod:`pruning.fusion3d`) become the paper's plant tree (:class:`pruning.model.PlantModel`,
the relationships table of "Grapevine Plant Model Structure"), the way the exact model is made from a
vine spec: each organ's origin and endpoint are its centreline's ends, its vigor the mean 3D diameter
over ``Policy.vigor_length_m`` from the origin (:func:`vigor_3d`, from the taper of the whole organ), a region's location its origin's angle around the
cordon's 3D axis, a cane's distance to the cordon measured in metres, and its buds the fused 3D buds in
order along it. Parents were found by 3D distance. The rule engine (:func:`pruning.rules.plan_cuts`)
then decides the cuts as for one image, on 3D distances only, and each cut is placed along the 3D
centreline: the paper's pruning-point equation with the distance measured along the curve, the blade
square to the curve's tangent there, the approach from the arm's side of the row (+y, towards the
vine from y < 0), and the cut's room as the rules estimate it.

Nothing here needs a simulator.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from perception.base import Frame, Instance
from pruning.assessments import location_from_angle
from pruning.cut_request import CutRequest
from pruning.fusion3d import Fusion3DParams, class_map, fuse_views, instance_map
from pruning.model import GrapevineItem, PlantModel
from pruning.pipeline import PruningOutput
from pruning.plant3d import Organ3D, PlantModel3D, nearest_on_polyline, polyline_arc_m
from pruning.points import best_view, orientation_angle
from pruning.policy import Policy
from pruning.pose import quat_wxyz, tool_rotation
from pruning.rules import RuleCut, plan_cuts

#: The approach of a cut pose placed on the 3D model: towards +y, from the arm's side of the row.
ARM_APPROACH = np.array([0.0, 1.0, 0.0])
#: [m] half the stretch of centreline a cut's tangent is fitted over (about a cane's internode
#: near its base)
TANGENT_SPAN_M = 0.02
#: Node items get ids above every organ id (node j of organ o: NODE_ID_BASE * o + j + 1).
NODE_ID_BASE = 1000


@dataclass
class Pruning3DOutput:
    """The 3D pruning stage: the fused model, the plant tree built on it, and the pruning output (tree,
    cuts, region reports, issues, timings) in the same form as a view's."""

    model3d: PlantModel3D
    output: PruningOutput
    frames: list[Frame] = field(default_factory=list)

    @property
    def cuts(self) -> list[CutRequest]:
        return self.output.cuts


def _point_at(o: Organ3D, s_m: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(point [m], unit tangent, radius [m]) at arc length ``s_m`` along an organ's centreline (clamped).
    The tangent is the principal direction of the centreline within :data:`TANGENT_SPAN_M` either way
    (the whole organ for one shorter than twice that), oriented from origin to tip: one segment of a
    traced centreline jitters by a voxel, most of it across the row where the depth noise is, and
    the blade is set square to this tangent."""
    arc = polyline_arc_m(o.points_m)
    s = min(max(s_m, 0.0), float(arc[-1]))
    point = np.array([np.interp(s, arc, o.points_m[:, k]) for k in range(3)])
    if arc[-1] < 2 * TANGENT_SPAN_M:
        near = o.points_m
    else:
        lo = min(max(s - TANGENT_SPAN_M, 0.0), float(arc[-1]) - 2 * TANGENT_SPAN_M)
        near = o.points_m[(arc >= lo - 1e-9) & (arc <= lo + 2 * TANGENT_SPAN_M + 1e-9)]
    chord = o.points_m[-1] - o.points_m[0]
    if len(near) >= 2:
        centred = near - near.mean(axis=0)
        tangent = np.linalg.svd(centred, full_matrices=False)[2][0]
        ref = near[-1] - near[0]
        if float(tangent @ (ref if np.linalg.norm(ref) > 0 else chord)) < 0:
            tangent = -tangent
    else:
        tangent = chord / max(float(np.linalg.norm(chord)), 1e-12)
    return point, tangent, float(np.interp(s, arc, o.radii_m))


def _arc_of(o: Organ3D, p: np.ndarray) -> float:
    """[m] arc length of the point of ``o``'s centreline nearest ``p``."""
    return nearest_on_polyline(p, o.points_m)[2]


def vigor_3d(o: Organ3D, length_m: float) -> float:
    """[m] the organ's mean diameter over its first ``length_m`` (the paper's vigor), from a straight
    taper r(s) = a + b s fitted to the radii along the whole organ (trimmed least squares). The cross-
    sections near the base are the least sure (the parent's surface, a sibling still touching), and a
    cane tapers smoothly; a fit that widens with s, or an organ under 3 cm, takes the median radius."""
    arc = polyline_arc_m(o.points_m)
    r = np.asarray(o.radii_m, float)
    if arc[-1] < 0.03 or len(r) < 4:
        return 2.0 * float(np.median(r))
    keep = np.ones(len(r), bool)
    for _ in range(3):
        b, a = np.polyfit(arc[keep], r[keep], 1)
        res = r - (a + b * arc)
        mad = max(float(np.median(np.abs(res[keep]))), 1e-4)
        new = np.abs(res) <= 2.5 * 1.4826 * mad
        if new.sum() < 4 or (new == keep).all():
            break
        keep = new
    if b > 0:
        return 2.0 * float(np.median(r))
    return 2.0 * float(a + b * min(length_m, float(arc[-1])) / 2.0)


def plant_model_from_3d(model3d: PlantModel3D, policy: Policy | None = None) -> tuple[PlantModel, list[str]]:
    """The paper's plant tree of the fused organs (module docstring); item ids are organ ids, node j of
    organ o is ``NODE_ID_BASE * o + j + 1``. Returns the tree and its issues (orphans, a second cordon)."""
    policy = policy or Policy()
    issues: list[str] = []
    cordons = sorted((o for o in model3d.organs if o.type == "main_cordon"), key=lambda o: -o.length_m)
    cordon = cordons[0] if cordons else None
    for extra in cordons[1:]:
        issues.append(f"3D organ {extra.id}: a second piece of main cordon, not joined to the first: left out")
    items: dict[int, GrapevineItem] = {}
    for o in model3d.organs:
        if o.type == "main_cordon" and o is not cordon:
            continue
        it = GrapevineItem(id=o.id, organ_type=o.type, origin_3d=o.points_m[0].copy(),
                           endpoint_3d=o.points_m[-1].copy(), thickness_m=vigor_3d(o, policy.vigor_length_m),
                           score=o.confidence)
        if cordon is not None and o.type != "main_cordon":
            s = _arc_of(cordon, it.origin_3d)
            c, t, r = _point_at(cordon, s)
            if o.type == "cane":
                it.cordon_distance_m = max(float(np.linalg.norm(it.origin_3d - c)) - r, 0.0)
            if o.parent == cordon.id:
                v = it.origin_3d - c
                v = v - (v @ t) * t
                theta = math.degrees(math.acos(float(np.clip(v[2] / max(np.linalg.norm(v), 1e-12), -1, 1))))
                it.location = location_from_angle(theta, policy.alpha_dorsal_deg, policy.alpha_ventral_deg)
        items[o.id] = it
        for j, p in enumerate(o.nodes_m):
            nid = NODE_ID_BASE * o.id + j + 1
            items[nid] = GrapevineItem(id=nid, organ_type="node", origin_3d=np.asarray(p, float).copy(),
                                       endpoint_3d=np.asarray(p, float).copy())
    model = PlantModel(items, None if cordon is None else cordon.id)
    for o in model3d.organs:
        if o.id not in items:
            continue
        if o.parent is not None and o.parent in items:
            model.link(o.parent, o.id)
        elif o.type != "main_cordon":
            issues.append(f"3D organ {o.id} ({o.type}): no parent within reach: an orphan, not pruned")
        for j in range(len(o.nodes_m)):
            model.link(o.id, NODE_ID_BASE * o.id + j + 1)
    model.sort_children()
    return model, issues


def place_cut_3d(model3d: PlantModel3D, plan: RuleCut, frames: Sequence[Frame]) -> CutRequest:
    """A rule's cut placed along the 3D centreline of its organ (module docstring)."""
    o = model3d.organ(plan.item)
    s1 = _arc_of(o, plan.p1)
    if plan.fraction is not None:
        s = s1 + plan.fraction * (_arc_of(o, plan.p2) - s1)
    else:
        s = s1 + min(max(plan.d, 0.0), max(_arc_of(o, plan.p2) - s1, 0.0))
    point, tangent, radius = _point_at(o, s)
    q = quat_wxyz(tool_rotation(tangent, ARM_APPROACH))
    room = None
    if plan.room is not None:
        room = (round(plan.room[0] - plan.d_placed, 4), round(plan.room[1] - plan.d_placed, 4))
    view, uv, alpha = _best_view(point, tangent, frames)
    return CutRequest(
        cut_type=plan.cut_type, position_m=tuple(round(float(x), 5) for x in point),
        orientation_wxyz=tuple(round(float(x), 6) for x in q), rule=plan.rule,
        image_xy_px=None if uv is None else (round(float(uv[0]), 1), round(float(uv[1]), 1)),
        region=plan.region, item=None, item_type=o.type, region_item=plan.region,
        alpha_rad=None if alpha is None else round(alpha, 5), moved_px=0,
        along=tuple(round(float(x), 5) for x in tangent), room_m=room, view=view,
        diameter_m=round(2.0 * radius, 5))


def _best_view(point: np.ndarray, tangent: np.ndarray, frames: Sequence[Frame]
               ) -> tuple[int | None, np.ndarray | None, float | None]:
    """(view, pixel, image angle of the organ) in the view that sees ``point`` best (:func:`best_view`)."""
    k = best_view(point, frames)
    if k is None:
        return None, None, None
    (uv, uv2), _ = frames[k].project(np.stack([point, point + 0.01 * tangent]))
    return k, uv, orientation_angle(uv, uv2)


def run_pruning_3d(views: Sequence[tuple[Frame, list[Instance]]], policy: Policy | None = None,
                   params: Fusion3DParams | None = None, exact_instances: bool = False) -> Pruning3DOutput:
    """Fuse the views into 3D organs, build the plant tree on them, decide and place the cuts in 3D.
    ``exact_instances``: the instances are exact (the renderer's masks, hand annotations), so the fusion
    may keep organs apart that some view tells apart (:func:`pruning.fusion3d.fuse_views`)."""
    policy = policy or Policy()
    t0 = time.perf_counter()
    frames = [f for f, _ in views]
    model3d = fuse_views([(f, class_map(inst, f.depth_m.shape)) for f, inst in views], params,
                         [instance_map(inst, f.depth_m.shape) for f, inst in views] if exact_instances else None)
    t1 = time.perf_counter()
    tree, issues = plant_model_from_3d(model3d, policy)
    plans, reports = plan_cuts(tree, policy)
    cuts = [place_cut_3d(model3d, p, frames) for p in plans]
    t2 = time.perf_counter()
    return Pruning3DOutput(model3d, PruningOutput(tree, cuts, reports, issues,
                                                  {"fusion3d_s": t1 - t0, "cuts_s": t2 - t1}), frames)


def pruning3d_document(result: Pruning3DOutput, policy: Policy, source: dict, gt_cuts: list | None = None,
                       gt_regions: list | None = None, metrics: dict | None = None,
                       timings_s: dict[str, float] | None = None) -> dict:
    """The ``vinebench.pruning/1`` document of a 3D pruning (:func:`pruning.pipeline.pruning_document`),
    with ``model: "3d"`` and the views' cameras under ``views`` (each cut's ``view`` is the view that sees
    it best, its ``image_xy`` there)."""
    from pruning.pipeline import pruning_document, view_record

    doc = pruning_document(result.output, policy, source, gt_cuts, gt_regions, metrics, timings_s)
    doc["model"] = "3d"
    doc["views"] = [{**view_record(k, f), "cuts_kept": sum(c.view == k for c in result.cuts)}
                    for k, f in enumerate(result.frames)]
    return doc
