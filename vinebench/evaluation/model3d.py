"""Scoring a fused 3D plant model (``vinebench.plant3d/1``) against the exact vine spec.

Every polyline, fused and spec, is resampled every ``SAMPLE_STEP_M`` along its arc length (end points
kept), so a long organ and a finely drawn one weigh by length, not by vertex count.

Match rule, per organ type. A fused organ and a spec organ of the same type are candidates when both
hold:

* (a) at least ``FUSED_SHARE_WITHIN`` of the fused organ's samples lie within ``tol_m`` of the spec
  centreline: the fused organ is mostly *on* that spec organ, so one polyline drawn across two spec
  organs (or mostly off the plant) is no candidate for either;
* (b) those fused samples cover at least ``SPEC_SHARE_COVERED`` of the spec organ's in-view samples (a
  spec sample is covered when a fused sample within ``tol_m`` of the centreline lies within ``tol_m`` of
  it): a short fragment of a long organ is no candidate, so an organ broken into pieces is matched at
  most once and the other pieces count against precision.

Candidates are matched one to one by the Hungarian algorithm on the mean distance of the fused samples
to the spec centreline. A spec point is in view when it projects inside at least one camera's image with
positive depth (no occlusion test); spec organs with no sample in view take no part in matching and
leave recall's denominator, since no camera could have reconstructed them. Nodes (buds) are matched the
same way, one to one within ``tol_m`` on their 3D distance, spec nodes in view only.

The errors are taken over the samples of matched fused organs: distance to their spec centreline, and
the radius difference at the arc length each sample projects to.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from perception.base import Frame
from pruning.plant3d import check_document, resample_polyline, sample_arcs_m
from sim.geometry import project_points
from sim.spec import ORGAN_TYPES, Organ, VineSpec

SAMPLE_STEP_M = 0.005
FUSED_SHARE_WITHIN = 0.5
SPEC_SHARE_COVERED = 0.5
_NO_MATCH_COST = 1e6  # larger than any distance in metres: the Hungarian algorithm fills candidates first


# -- sampling and view ----------------------------------------------------------------------------------

def _in_view(points_m: np.ndarray, cameras: list[dict] | None) -> np.ndarray:
    """Whether each point (N x 3, m) projects inside at least one camera's image at positive depth."""
    seen = np.zeros(len(points_m), bool)
    if cameras is None:
        return ~seen
    for cam in cameras:
        K = np.asarray(cam["K"], float).reshape(3, 3)
        T = np.asarray(cam["world_from_camera"], float).reshape(4, 4)
        # Frame.project needs only K and the pose: the images stay empty.
        uv, z = Frame(np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0), np.float32), K, T).project(points_m)
        with np.errstate(invalid="ignore"):
            seen |= (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < int(cam["width"])) & (uv[:, 1] >= 0) & (uv[:, 1] < int(cam["height"]))
    return seen


@dataclass
class _FusedOrgan:
    id: int
    type: str
    samples_m: np.ndarray  # (M, 3)
    radii_m: np.ndarray  # (M,)


@dataclass
class _SpecOrgan:
    organ: Organ
    samples_m: np.ndarray  # (N, 3), in view only
    n_in_view: int


@dataclass
class _Pair:
    """Fused samples against one spec centreline: distance (m) and projected arc length (m) per sample."""

    distance_m: np.ndarray
    arc_m: np.ndarray
    candidate: bool


def _pair(fused: _FusedOrgan, spec: _SpecOrgan, tol_m: float) -> _Pair:
    """Conditions (a) and (b) of the module docstring for one fused and one spec organ."""
    arc_m, dist_m = project_points(spec.organ, fused.samples_m)
    within = dist_m <= tol_m
    if within.mean() < FUSED_SHARE_WITHIN or spec.n_in_view == 0:
        return _Pair(dist_m, arc_m, False)
    near = fused.samples_m[within]
    gap_m = np.linalg.norm(spec.samples_m[:, None, :] - near[None, :, :], axis=2).min(axis=1)
    covered = float(np.mean(gap_m <= tol_m))
    return _Pair(dist_m, arc_m, covered >= SPEC_SHARE_COVERED)


def _assign(cost: np.ndarray, ok: np.ndarray) -> list[tuple[int, int]]:
    """One-to-one (row, col) matches among ``ok`` entries minimising total cost (Hungarian)."""
    if cost.size == 0:
        return []
    rows, cols = linear_sum_assignment(np.where(ok, cost, _NO_MATCH_COST))
    return [(int(r), int(c)) for r, c in zip(rows, cols) if ok[r, c]]


def _rates(n_spec: int, n_fused: int, n_matched: int) -> dict[str, Any]:
    """Counts with recall and precision; empty sets score as pruning_score's do."""
    return {
        "spec": n_spec, "fused": n_fused, "matched": n_matched,
        "recall": round(n_matched / n_spec, 4) if n_spec else 1.0,
        "precision": round(n_matched / n_fused, 4) if n_fused else (1.0 if not n_spec else 0.0),
    }


def _fused_organs(model: dict, step_m: float) -> list[_FusedOrgan]:
    out = []
    for o in model["organs"]:
        samples, radii = resample_polyline(np.asarray(o["points"], float), np.asarray(o["radii"], float), step_m)
        out.append(_FusedOrgan(int(o["id"]), str(o["type"]), samples, radii))
    return out


def _spec_organs(vine: VineSpec, cameras: list[dict] | None, step_m: float) -> list[_SpecOrgan]:
    out = []
    for o in vine.organs:
        samples = o.points_at(sample_arcs_m(o.length, step_m))
        seen = _in_view(samples, cameras)
        out.append(_SpecOrgan(o, samples[seen], int(seen.sum())))
    return out


def _match_organs(fused: list[_FusedOrgan], spec: list[_SpecOrgan], tol_m: float
                  ) -> tuple[dict[str, dict[str, Any]], list[tuple[_FusedOrgan, _SpecOrgan, _Pair]]]:
    """Per-type counts and rates, and the matched (fused, spec, pair) triples."""
    per_type: dict[str, dict[str, Any]] = {}
    matched: list[tuple[_FusedOrgan, _SpecOrgan, _Pair]] = []
    for t in ORGAN_TYPES:
        F = [f for f in fused if f.type == t]
        S = [s for s in spec if s.organ.type == t and s.n_in_view > 0]
        pairs = [[_pair(f, s, tol_m) for s in S] for f in F]
        cost = np.array([[p.distance_m.mean() for p in row] for row in pairs]).reshape(len(F), len(S))
        ok = np.array([[p.candidate for p in row] for row in pairs], bool).reshape(len(F), len(S))
        found = _assign(cost, ok)
        matched += [(F[i], S[j], pairs[i][j]) for i, j in found]
        per_type[t] = _rates(len(S), len(F), len(found))
    return per_type, matched


def _match_nodes(model: dict, vine: VineSpec, cameras: list[dict] | None, tol_m: float) -> dict[str, Any]:
    spec_m = np.array([o.point_at(s) for o in vine.organs for s in o.nodes]).reshape(-1, 3)
    spec_m = spec_m[_in_view(spec_m, cameras)]
    fused_m = np.array([p for o in model["organs"] for p in o.get("nodes", [])], float).reshape(-1, 3)
    dist_m = np.linalg.norm(fused_m[:, None, :] - spec_m[None, :, :], axis=2)
    return _rates(len(spec_m), len(fused_m), len(_assign(dist_m, dist_m <= tol_m)))


def _median_mm(values_m: list[np.ndarray]) -> float | None:
    return round(float(np.median(np.concatenate(values_m)) * 1000.0), 4) if values_m else None


def score_model3d(model: dict, vine: VineSpec, cameras: list[dict] | None = None, tol_m: float = 0.010) -> dict:
    """Organ and node recall and precision per type, and the centreline and radius errors (mm) of the
    matched organs, of a ``vinebench.plant3d/1`` document against ``vine`` (rule: module docstring).

    ``cameras`` (dicts with K, world_from_camera, width, height, OpenCV frame) restrict the spec to what
    they see; None counts the whole spec as in view. Raises ValueError for a malformed document.
    """
    check_document(model)
    fused = _fused_organs(model, SAMPLE_STEP_M)
    spec = _spec_organs(vine, cameras, SAMPLE_STEP_M)
    per_type, matched = _match_organs(fused, spec, tol_m)
    centreline_m = [p.distance_m for _, _, p in matched]
    radius_m = [np.abs(f.radii_m - s.organ.radii_at(p.arc_m)) for f, s, p in matched]
    return {
        "organs": per_type,
        "nodes": _match_nodes(model, vine, cameras, tol_m),
        "median_centreline_error_mm": _median_mm(centreline_m),
        "median_radius_error_mm": _median_mm(radius_m),
        "match_rule": {
            "max_distance_mm": round(tol_m * 1000.0, 4),
            "fused_share_within": FUSED_SHARE_WITHIN,
            "spec_share_covered": SPEC_SHARE_COVERED,
            "sample_step_mm": round(SAMPLE_STEP_M * 1000.0, 4),
            "assignment": "hungarian",
        },
    }
