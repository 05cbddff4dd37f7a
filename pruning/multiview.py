"""Pruning from several views along the row: the single-view pipeline on each, then fusion.

A pruning robot's camera rides on its platform and images the row a pruning region
or two at a time (seed paper; Botterill et al. 2017), so a region near one view's
border is whole in the next. :func:`run_multiview` runs
:func:`pruning.pipeline.run_pruning` on every view, then :func:`fuse` keeps each
region once:

* the regions of all views are grouped by their 3D origins (world frame): two
  regions of different views whose origins are within ``Policy.fuse_distance_m``
  (3 cm) are one region; two regions of one view never
  are (regions may grow 2 cm apart);
* each group keeps the decision (report and cuts) of the view where it is seen
  best (:func:`view_quality`): its origin at least ``Policy.border_margin_px`` inside
  the image, then canes found on it (a learned segmenter loses a region's canes in one view
  and not in the next), then fewest of its organs touching the image's side borders, then its origin
  farther from the border (up to ``Policy.far_from_border_px``), then the most organ
  pixels; the other views' cuts of that region are dropped;
* with several views, a group whose best view still has the origin within
  ``Policy.border_margin_px`` of the border is dropped: it is a fragment of a region
  cut by the border (overlapping views see every region whole somewhere).

Nothing here needs a simulator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np

from perception.base import Frame, Instance
from pruning.assessments import canes_number
from pruning.cut_request import CutRequest
from pruning.pipeline import PruningOutput, pruning_document, run_pruning, view_record
from pruning.policy import Policy
from pruning.rules import RegionReport

@dataclass
class MultiViewResult:
    """Fused cuts and region reports; ``views[k]`` is view k's own :class:`PruningOutput`.

    ``region_views[i]`` is the view ``regions[i]`` comes from, ``region_origins[i]`` its
    origin (world, m). Every cut carries ``view``. Timings in seconds.
    """

    frames: list[Frame]
    views: list[PruningOutput]
    cuts: list[CutRequest]
    regions: list[RegionReport]
    region_views: list[int]
    region_origins: list[np.ndarray]
    issues: list[str] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)


def _border_distance_px(frame: Frame, uv: np.ndarray) -> float:
    return float(min(uv[0], uv[1], frame.width - 1 - uv[0], frame.height - 1 - uv[1]))


def _touches_side(frame: Frame, bbox: tuple[int, int, int, int]) -> bool:
    """Whether a bounding box reaches the left or right image border.

    Row views step along x at one height, so an organ leaving the top or bottom of one
    view (a cane taller than the pruning band) leaves it in every view: only the side
    borders tell views apart.
    """
    u0, _, u1, _ = bbox
    return u0 == 0 or u1 == frame.width - 1


def view_quality(frame: Frame, result: PruningOutput, region_item: int,
                 policy: Policy | None = None) -> tuple[bool, bool, int, float, int]:
    """How well a view sees a region (larger is better): (origin at least ``policy.border_margin_px``
    from the border, any cane found on the region, -organs touching the side borders, origin's
    distance from the border capped at ``policy.far_from_border_px`` (px), organ pixels).

    Organs are the region item and the arms, spurs and canes below it (nodes excluded). A region
    with no canes in a view has nothing to prune there: a learned mask can leave its canes orphans
    (an arm in front of the junction, a spur split in two) where the next view connects them. With
    exact masks a region can show no cane in one view too: the key then takes the region's cuts (a
    ventral spur's clean cut, say) from the view whose model holds its cane.
    """
    policy = policy or Policy()
    model = result.model
    organs = [model.item(region_item)] + [it for it in model.subtree(region_item) if it.organ_type != "node"]
    touching = sum(_touches_side(frame, it.bbox) for it in organs if it.bbox is not None)
    origin = model.item(region_item).origin_px
    border = _border_distance_px(frame, origin) if origin is not None else -1.0
    pixels = sum(len(it.pixels()[0]) for it in organs if it.mask is not None)
    has_canes = canes_number(model, region_item) > 0
    return (border >= policy.border_margin_px, has_canes, -touching, min(border, float(policy.far_from_border_px)),
            pixels)


def fuse(frames: Sequence[Frame], results: Sequence[PruningOutput], policy: Policy | None = None) -> MultiViewResult:
    """One decision per region over all views (module docstring); cuts in cordon (x) order.

    With a single view nothing is dropped: the fused cuts are that view's cuts plus ``view`` = 0.
    """
    policy = policy or Policy()
    distance_m, border_margin_px = policy.fuse_distance_m, policy.border_margin_px
    t0 = time.perf_counter()
    issues: list[str] = []
    candidates = []  # (quality, view, report)
    for k, (frame, res) in enumerate(zip(frames, results)):
        issues += [f"view {k}: {msg}" for msg in res.issues]
        for rep in res.regions:
            origin = res.model.item(rep.region).origin_3d
            if origin is None:
                if len(frames) == 1:
                    candidates.append(((False, False, 0, 0.0, 0), k, rep, None))
                else:
                    issues.append(f"view {k}: region item {rep.region} has no 3D origin (no valid depth): not fused")
                continue
            candidates.append((view_quality(frame, res, rep.region, policy), k, rep, np.asarray(origin, float)))
    # Best first, so each group is founded by (and keeps) its best view; ties by view order.
    candidates.sort(key=lambda c: (tuple(-x for x in c[0]), c[1], c[2].region))
    groups: list[dict[str, Any]] = []
    for quality, k, rep, origin in candidates:
        best, best_d = None, distance_m
        for g in groups if origin is not None else []:
            if k in g["views"] or g["origin"] is None:
                continue
            d = float(np.linalg.norm(g["origin"] - origin))
            if d <= best_d:
                best, best_d = g, d
        if best is None:
            groups.append({"view": k, "report": rep, "origin": origin, "quality": quality, "views": {k}})
        else:
            best["views"].add(k)
    cuts: list[CutRequest] = []
    regions: list[RegionReport] = []
    region_views: list[int] = []
    region_origins: list[np.ndarray] = []
    groups.sort(key=lambda g: (np.inf if g["origin"] is None else float(g["origin"][0]), g["view"], g["report"].region))
    for g in groups:
        k, rep = g["view"], g["report"]
        origin_px = results[k].model.item(rep.region).origin_px
        if len(frames) > 1 and (origin_px is None or _border_distance_px(frames[k], origin_px) < border_margin_px):
            issues.append(f"view {k}: region item {rep.region} at the image border in every view that sees it "
                          f"(views {sorted(g['views'])}): a fragment, not pruned")
            continue
        regions.append(rep)
        region_views.append(k)
        region_origins.append(g["origin"])
        cuts += [replace(c, view=k) for c in results[k].cuts if c.region_item == rep.region]
    timings = {}
    for k, res in enumerate(results):
        for name, v in res.timings_s.items():
            timings[f"view{k}_{name}"] = v
            timings[name] = timings.get(name, 0.0) + v
    timings["fusion_s"] = time.perf_counter() - t0
    return MultiViewResult(list(frames), list(results), cuts, regions, region_views, region_origins, issues, timings)


def run_multiview(views: Sequence[tuple[Frame, list[Instance]]], policy: Policy | None = None) -> MultiViewResult:
    """The single-view pipeline on each (frame, instances) pair, then :func:`fuse`."""
    if not views:
        raise ValueError("run_multiview: no views")
    policy = policy or Policy()
    frames = [f for f, _ in views]
    return fuse(frames, [run_pruning(f, inst, policy) for f, inst in views], policy)


def multiview_document(result: MultiViewResult, policy: Policy, source: dict[str, Any],
                       gt_cuts: list[dict[str, Any]] | None = None, gt_regions: list[RegionReport] | None = None,
                       metrics: dict[str, Any] | None = None, timings_s: dict[str, float] | None = None) -> dict[str, Any]:
    """The ``vinebench.pruning/1`` document of the fused result (:func:`pruning.pipeline.pruning_document`)
    plus ``view`` on each region and a ``views`` list (each view's camera, OpenCV frame, and counts)."""
    fused = PruningOutput(result.views[0].model, result.cuts, result.regions, result.issues, result.timings_s)
    doc = pruning_document(fused, policy, source, gt_cuts, gt_regions, metrics, timings_s)
    for r, k in zip(doc["regions"], result.region_views):
        r["view"] = k
    doc["views"] = [{
        **view_record(k, f), "regions_seen": len(res.regions), "regions_kept": result.region_views.count(k),
        "cuts_kept": sum(c.view == k for c in result.cuts),
    } for k, (f, res) in enumerate(zip(result.frames, result.views))]
    return doc
