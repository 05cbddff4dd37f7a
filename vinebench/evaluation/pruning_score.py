"""Scoring estimated cuts against the exact ground truth.

Each estimated cut is labelled with the spec organ it lies on (nearest centreline
in 3D, null beyond ``LABEL_MAX_M``), then estimated and ground-truth cuts are matched
one to one (same organ, at most ``MATCH_MAX_M`` apart) by the Hungarian algorithm on
their 3D distance.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from pruning.cut_request import CutMatch, CutRequest
from sim.geometry import project_points
from sim.spec import VineSpec

LABEL_MAX_M = 0.02
MATCH_MAX_M = 0.02
CUT_TYPES = ("clean", "base_bud", "spur", "replacement")


def label_cuts(cuts: list[CutRequest], vine: VineSpec) -> None:
    """Set each cut's ``organ`` (spec id or None), ``s_m`` (arc length, m) and ``label_distance_m`` in place.

    The organ is the one whose centreline passes nearest the cut, within LABEL_MAX_M.
    At a junction a cut lies within millimetres of two organs (a parent cut on a spur
    is next to the base of the cane it keeps), so organs of the type the cut was made
    on (``item_type``, known from perception) are preferred when one is in reach.
    """
    if not cuts:
        return
    P = np.array([c.position_m for c in cuts], float)
    dist = np.full((len(cuts), len(vine.organs)), np.inf)
    arc = np.zeros_like(dist)
    for k, o in enumerate(vine.organs):
        arc[:, k], dist[:, k] = project_points(o, P)
    types = np.array([o.type for o in vine.organs])
    for i, c in enumerate(cuts):
        d = dist[i].copy()
        same = types == c.item_type
        if (same & (d <= LABEL_MAX_M)).any():
            d[~same] = np.inf
        k = int(np.argmin(d))
        ok = d[k] <= LABEL_MAX_M
        c.organ = vine.organs[k].id if ok else None
        c.s_m = round(float(arc[i, k]), 5) if ok else None
        c.label_distance_m = round(float(dist[i].min()), 5)


def match_cuts(cuts: list[CutRequest], gt: list[dict[str, Any]], max_m: float = MATCH_MAX_M) -> list[tuple[int, int, float]]:
    """One-to-one matches (estimate index, gt index, distance m): same organ, <= max_m, Hungarian."""
    if not cuts or not gt:
        return []
    A = np.array([c.position_m for c in cuts], float)
    B = np.array([g["position"] for g in gt], float)
    D = np.linalg.norm(A[:, None] - B[None], axis=2)
    same = np.array([[c.organ is not None and c.organ == g["organ"] for g in gt] for c in cuts])
    ok = same & (D <= max_m)
    cost = np.where(ok, D, 1e6)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c), float(D[r, c])) for r, c in zip(rows, cols) if ok[r, c]]


def score(cuts: list[CutRequest], gt: list[dict[str, Any]]) -> dict[str, Any]:
    """pp_precision, pp_recall, pp_median_error_mm, counts per cut type, window hits; sets each cut's ``match``."""
    matches = match_cuts(cuts, gt)
    for c in cuts:
        c.match = CutMatch(None)
    for i, j, d in matches:
        cuts[i].match = CutMatch(j, round(d * 1000, 2))
    errors = [d * 1000 for _, _, d in matches]
    in_window = 0
    for i, j, _ in matches:
        w, s = gt[j]["window"], cuts[i].s_m
        if s is not None and cuts[i].organ == w["organ"] and w["s_min"] <= s <= w["s_max"]:
            in_window += 1
    per_type = {}
    for t in CUT_TYPES:
        per_type[t] = {
            "estimated": sum(c.cut_type == t for c in cuts),
            "ground_truth": sum(g["cut_type"] == t for g in gt),
            "matched": sum(gt[j]["cut_type"] == t for _, j, _ in matches),
            "matched_same_type": sum(gt[j]["cut_type"] == t and cuts[i].cut_type == t for i, j, _ in matches),
        }
    return {
        "pp_precision": round(len(matches) / len(cuts), 4) if cuts else (1.0 if not gt else 0.0),
        "pp_recall": round(len(matches) / len(gt), 4) if gt else 1.0,
        "pp_median_error_mm": round(float(np.median(errors)), 2) if errors else None,
        "n_cuts": len(cuts), "n_gt_cuts": len(gt), "n_matched": len(matches),
        "matched_in_window": in_window,
        "matched_same_type": sum(cuts[i].cut_type == gt[j]["cut_type"] for i, j, _ in matches),
        "per_cut_type": per_type,
        "match_rule": {"same_organ": True, "max_distance_mm": MATCH_MAX_M * 1000, "label_max_distance_mm": LABEL_MAX_M * 1000, "assignment": "hungarian"},
    }
