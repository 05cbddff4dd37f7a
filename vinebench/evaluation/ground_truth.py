"""Exact ground truth from a vine spec: the plant model without perception and the
cuts the rule engine asks for on it, each with its acceptable window.

The exact model mirrors what a camera sees: an organ's origin is where its
centreline leaves the parent's surface (the visible origin), its vigor the mean
diameter over the policy's basal length, its location the angle of that exit point
around the cordon (the image formula of the paper read in the cordon's own frame,
see :func:`pruning.assessments.location_from_angle`).

Acceptable windows are arc-length intervals [s_min, s_max] (m, from the organ's
first spec point) on the organ to cut:

* above node N (``spur``/``replacement`` on the basal cane): from 5 mm above node
  N to 5 mm below node N+1; below the window the kept bud N is damaged, above it an
  extra bud (N+1) is kept;
* clean and base-bud cuts: from the parent's surface to 3 cm beyond it; below the
  window the parent is wounded, above it the stub is too long;
* parent cut: from the basal cane's surface to 4 cm beyond; below the window the
  basal cane is damaged, above it the parent's stub is too long.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from perception.base import Frame
from pruning.assessments import location_from_angle
from pruning.model import GrapevineItem, PlantModel
from pruning.multiview import MultiViewResult
from pruning.policy import Policy
from pruning.points import best_view
from pruning.pose import quat_wxyz, tool_rotation
from pruning.rules import WINDOWS, RuleCut, RegionReport, plan_cuts
from sim.geometry import exit_arc_length, project_points
from sim.spec import VineSpec

#: Approach used for ground-truth orientations when no camera is given: toward +y
#: (camera and robot stand on the y < 0 side).
DEFAULT_APPROACH = np.array([0.0, 1.0, 0.0])
#: Node items get ids above every organ id (node j of cane c: NODE_ID_BASE * c + j + 1).
NODE_ID_BASE = 1000


def _exit_s(vine: VineSpec, organ_id: int) -> float:
    o = vine.organ(organ_id)
    return 0.0 if o.parent is None else exit_arc_length(o, vine.organ(o.parent))


def plant_model_from_spec(vine: VineSpec, policy: Policy | None = None) -> PlantModel:
    """The exact plant model (3D only: no masks, no pixels) of a spec; item ids = organ ids."""
    policy = policy or Policy()
    cordon = vine.main_cordon
    items: dict[int, GrapevineItem] = {}
    for o in vine.organs:
        s0 = _exit_s(vine, o.id)
        s_vig = min(s0 + policy.vigor_length_m / 2, o.length)
        items[o.id] = GrapevineItem(
            id=o.id, organ_type=o.type, origin_3d=o.point_at(s0), endpoint_3d=o.endpoint.copy(),
            thickness_m=2 * o.radius_at(s_vig), organ_id=o.id,
        )
        if o.type == "cane":
            # From the attachment point: the exit point of a cane running along its
            # parent for a while would rank it after canes attached further out.
            sc, dc = project_points(cordon, o.origin)
            items[o.id].cordon_distance_m = max(float(dc[0]) - cordon.radius_at(float(sc[0])), 0.0)
        if o.parent == cordon.id:
            sc, _ = project_points(cordon, items[o.id].origin_3d)
            c = cordon.point_at(float(sc[0]))
            t = cordon.tangent_at(float(sc[0]))
            v = items[o.id].origin_3d - c
            v = v - (v @ t) * t
            theta = math.degrees(math.acos(float(np.clip(v[2] / max(np.linalg.norm(v), 1e-12), -1, 1))))
            items[o.id].location = location_from_angle(theta, policy.alpha_dorsal_deg, policy.alpha_ventral_deg)
        for j, p in enumerate(o.node_positions()):
            nid = NODE_ID_BASE * o.id + j + 1
            items[nid] = GrapevineItem(id=nid, organ_type="node", origin_3d=p, endpoint_3d=p, organ_id=o.id, node_index=j)
    model = PlantModel(items, cordon.id)
    for o in vine.organs:
        if o.parent is not None:
            model.link(o.parent, o.id)
        for j in range(len(o.nodes)):
            model.link(o.id, NODE_ID_BASE * o.id + j + 1)
    model.sort_children()
    return model


def _window(vine: VineSpec, plan: RuleCut, model: PlantModel) -> tuple[float, float, str, str]:
    """(s_min, s_max, below, above) for a plan on the exact model (see module docstring)."""
    organ = vine.organ(model.item(plan.item).organ_id)
    kind = plan.anchor["kind"]
    if kind == "node":
        n = plan.anchor["n"]
        return organ.nodes[n - 1] + WINDOWS.node_margin_m, organ.nodes[n] - WINDOWS.node_margin_m, f"damages bud {n}", f"keeps bud {n + 1}"
    if kind == "parent":
        child = vine.organ(plan.anchor["child"])
        s_attach = float(project_points(organ, child.point_at(_exit_s(vine, child.id)))[0][0])
        s_min = s_attach + child.radius
        s_max = min(s_min + WINDOWS.parent_m, organ.length)
        for other in vine.children(organ.id):
            s_o = float(project_points(organ, other.point_at(_exit_s(vine, other.id)))[0][0])
            if other.id != child.id and s_o > s_attach:
                s_max = min(s_max, s_o - other.radius)
        return s_min, s_max, "damages the basal cane", "leaves a long stub or the next organ"
    s0 = _exit_s(vine, organ.id)
    return s0, min(s0 + WINDOWS.origin_m, organ.length), "wounds the parent", "leaves a long stub"


def _project_px(frame: Frame | None, p: np.ndarray) -> list[float] | None:
    if frame is None:
        return None
    uv, z = frame.project(p[None])
    if not np.isfinite(uv).all() or z[0] <= 0:
        return None
    return [round(float(uv[0, 0]), 1), round(float(uv[0, 1]), 1)]


def gt_cuts(vine: VineSpec, policy: Policy | None = None, frame: Frame | None = None) -> list[dict[str, Any]]:
    """The cuts the policy asks for on the exact vine, each with its window.

    ``frame`` (optional, only K and world_from_camera are used) gives ``image_xy`` and
    the approach direction; without it image_xy is null and the approach is +y.
    """
    return gt_cuts_and_regions(vine, policy, frame)[0]


def gt_cuts_and_regions(vine: VineSpec, policy: Policy | None = None, frame: Frame | None = None) -> tuple[list[dict[str, Any]], list[RegionReport]]:
    policy = policy or Policy()
    model = plant_model_from_spec(vine, policy)
    plans, reports = plan_cuts(model, policy, nodes_complete=True)
    approach = DEFAULT_APPROACH if frame is None else frame.world_from_camera[:3, 2]
    out = []
    for plan in plans:
        organ = vine.organ(plan.item)
        s_min, s_max, below, above = _window(vine, plan, model)
        s = float(project_points(organ, plan.point)[0][0])
        s = min(max(s, s_min), s_max) if s_min <= s_max else s
        p = organ.point_at(s)
        q = quat_wxyz(tool_rotation(organ.tangent_at(s), approach))
        out.append({
            "organ": organ.id, "cut_type": plan.cut_type,
            "position": [round(float(x), 5) for x in p],
            "orientation": [round(float(x), 6) for x in q],
            "image_xy": _project_px(frame, p),
            "region": plan.region, "rule": plan.rule, "s": round(s, 5),
            "window": {"organ": organ.id, "s_min": round(s_min, 5), "s_max": round(s_max, 5), "below": below, "above": above},
        })
    return out, reports


def ground_truth_in_views(vine: VineSpec, policy: Policy, frames: list[Frame]) -> tuple[list[dict[str, Any]], list[RegionReport]]:
    """Exact cuts and region reports for a model built from all the views at once (the 3D model): each
    cut approaches from the arm's side (+y) and carries ``view``, the view that sees it farthest inside
    its image, and ``image_xy`` in it."""
    out, reports = gt_cuts_and_regions(vine, policy, None)
    for g in out:
        best = best_view(g["position"], frames) or 0
        g["view"] = best
        g["image_xy"] = _project_px(frames[best], np.asarray(g["position"], float)) if frames else None
    return out, reports


def multiview_ground_truth(vine: VineSpec, policy: Policy, result: MultiViewResult) -> tuple[list[dict[str, Any]], list[RegionReport]]:
    """Exact cuts and region reports (view-independent), each cut with ``view`` and ``image_xy``
    in the view its region was fused from (the fused region nearest the exact region
    origin, within 2 x ``policy.fuse_distance_m``), else in view 0; the approach is that view's axis.
    """
    exact = plant_model_from_spec(vine, policy)
    per_view: dict[int, tuple[list[dict[str, Any]], list[RegionReport]]] = {}

    def gt_in(k: int) -> tuple[list[dict[str, Any]], list[RegionReport]]:
        if k not in per_view:
            per_view[k] = gt_cuts_and_regions(vine, policy, result.frames[k])
        return per_view[k]

    base, reports = gt_in(0)
    out = []
    for j, g in enumerate(base):
        view = 0
        if result.region_origins:
            origin = exact.item(g["region"]).origin_3d
            d = [np.inf if o is None else float(np.linalg.norm(o - origin)) for o in result.region_origins]
            i = int(np.argmin(d))
            if d[i] <= 2 * policy.fuse_distance_m:
                view = result.region_views[i]
        out.append({**gt_in(view)[0][j], "view": view})
    return out, reports


def vigor_errors(vine: VineSpec, policy: Policy, result: MultiViewResult,
                 gt_regions: list[RegionReport] | None = None) -> list[dict[str, Any]]:
    """Each fused region's measured vigor against the exact one, for calibrating a segmenter's masks.

    A fused region is paired with the exact region whose origin (world) lies nearest its own, within
    ``policy.fuse_distance_m``; regions with no vigor on either side are left out. Each dict: ``region``
    (exact organ id), ``view``, ``measured_m`` and ``true_m`` (diameter [m], ``Policy.vigor_length_m``
    basal mean), ``m_per_px`` (one pixel [m] at the origin's depth in that view: z / f), so
    ``(measured_m - true_m) / m_per_px`` is how many pixels wider than the organ the masks read
    (``Policy.mask_edge_px`` is that excess, both edges together). ``gt_regions``: the exact region
    reports of :func:`multiview_ground_truth`, when already at hand.
    """
    if gt_regions is None:
        _, gt_regions = multiview_ground_truth(vine, policy, result)
    exact = plant_model_from_spec(vine, policy)
    truth = [(g, exact.item(g.region).origin_3d) for g in gt_regions if g.vigor_m is not None]
    truth = [(g, np.asarray(o, float)) for g, o in truth if o is not None]
    out = []
    for rep, origin, k in zip(result.regions, result.region_origins, result.region_views):
        if rep.vigor_m is None or origin is None or not truth:
            continue
        d = [float(np.linalg.norm(o - origin)) for _, o in truth]
        i = int(np.argmin(d))
        if d[i] > policy.fuse_distance_m:
            continue
        frame = result.frames[k]
        z = float(frame.project(origin[None])[1][0])
        out.append({"region": truth[i][0].region, "view": k, "measured_m": float(rep.vigor_m),
                    "true_m": float(truth[i][0].vigor_m), "m_per_px": z / float(frame.K[0, 0])})
    return out
