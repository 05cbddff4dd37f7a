"""The pruning rule engine, shared by the estimate (from images) and the ground truth
(from the exact spec), so both answer the same question.

Rules (docs/pruning.md; seed paper, section "Pruning Points Detection" and its
Table "Types of pruning cuts"), for each pruning region in cordon order:

1. ventral region -> clean cut at the region's origin;
2. new region (a cane on the cordon) closer than ``min_region_distance_m`` to an
   adjacent region: of the pair, the one whose basal cane is thinner gets a clean
   cut; an old region (arm, spur) is never removed by this rule, so a new region
   too close to an old one is the one removed;
3. basal cane thinner than ``min_vigor_m``, thicker than ``max_vigor_m`` or not
   vertical -> base-bud cut just above its origin;
4. otherwise the basal cane is cut between node N and N+1 (N = ``keep_nodes``):
   ``spur`` cut in a new region or on a spur, ``replacement`` on an arm;
5. old region (basal cane on an arm or spur): that parent is cut just above the
   basal cane's origin (``spur`` / ``replacement``), removing what lies beyond;
6. every other cane of the region not removed by 5 gets a clean cut at its origin.

The main cordon is never cut. Each region gets a report with its assessments and
a reason whenever a rule could not be applied (missing depth, no canes, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pruning.assessments import adjacent_distances, basal_cane, canes_number, is_vertical, origin_kind, seen_length_m
from pruning.model import GrapevineItem, PlantModel
from pruning.points import pruning_point
from pruning.policy import Policy

@dataclass(frozen=True)
class CutWindows:
    """The extents [m] of a cut's acceptable window (docs/plant-model.md): a node cut stays
    ``node_margin_m`` from both nodes; an origin cut (base bud, clean) lies within ``origin_m`` of the
    origin; a parent cut within ``parent_m`` beyond the basal cane's surface.

    The definition of a correct cut, shared by the exact cuts' windows (vinebench.evaluation) and the
    room an estimated cut leaves the robot (:attr:`RuleCut.room`). It is not a :class:`Policy` key: a
    policy decides the cuts; it does not move what counts as a correct one."""

    node_margin_m: float = 0.005
    origin_m: float = 0.03
    parent_m: float = 0.04


#: The windows every score uses.
WINDOWS = CutWindows()


@dataclass
class RuleCut:
    """A cut before it is placed: on ``item`` between p1 and p2 (world, m) at distance d (m) from p1.

    anchor says what the cut is relative to, for ground-truth windows:
    {"kind": "node", "n": N} (above node N), {"kind": "origin"} (just above the
    item's origin), {"kind": "fallback"} (nodes missing: paper's user distance d from
    the origin), {"kind": "parent", "child": basal cane id} (parent cut).
    """

    item: int
    cut_type: str
    region: int
    rule: str
    p1: np.ndarray
    p2: np.ndarray
    d: float
    anchor: dict[str, Any]
    #: The same two points in the image [px] when the model comes from one: the cut is
    #: then placed in the image, where positions are far more precise than depth.
    p1_px: np.ndarray | None = None
    p2_px: np.ndarray | None = None
    #: If set, the cut is at this fraction of the segment (d = fraction x D, in the
    #: image or in 3D alike) instead of at distance d: "midway between two nodes".
    fraction: float | None = None
    #: Estimated acceptable range of d [m] from p1 along the segment (the same extents as the
    #: ground-truth window, from what the model sees), or None: where else the cut may go.
    room: tuple[float, float] | None = None

    @property
    def d_placed(self) -> float:
        """d [m] of the pruning point from p1, clamped to the segment (paper's equation)."""
        D = float(np.linalg.norm(self.p2 - self.p1))
        return self.fraction * D if self.fraction is not None else min(max(self.d, 0.0), D)

    @property
    def point(self) -> np.ndarray:
        return pruning_point(self.p1, self.p2, self.d_placed)

    @property
    def axis(self) -> np.ndarray:
        a = self.p2 - self.p1
        n = np.linalg.norm(a)
        return a / n if n > 0 else np.array([0.0, 0.0, 1.0])


@dataclass
class RegionReport:
    region: int
    organ_type: str
    location: str | None = None
    canes_number: int = 0
    basal_cane: int | None = None
    origin: str | None = None
    vertical: bool | None = None
    vigor_m: float | None = None
    adjacent_distance_m: float | None = None
    decision: str | None = None
    reasons: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "region": self.region, "type": self.organ_type, "location": self.location,
            "canes_number": self.canes_number, "basal_cane": self.basal_cane, "origin": self.origin,
            "vertical": self.vertical,
            "vigor_m": None if self.vigor_m is None else round(self.vigor_m, 5),
            "adjacent_distance_m": None if self.adjacent_distance_m is None or math.isinf(self.adjacent_distance_m) else round(self.adjacent_distance_m, 4),
            "decision": self.decision, "reasons": list(self.reasons),
        }


def _toward(model: PlantModel, it: GrapevineItem) -> tuple[np.ndarray, np.ndarray | None]:
    """Second point (3D, px) of an origin cut: the first node if it is at least 2 cm out, else the endpoint."""
    for n in model.nodes(it.id):
        if n.origin_3d is not None and np.linalg.norm(n.origin_3d - it.origin_3d) >= 0.02:
            return n.origin_3d, n.origin_px
    return it.endpoint_3d, it.endpoint_px


def _origin_cut(model: PlantModel, it: GrapevineItem, cut_type: str, region: int, rule: str, d: float) -> RuleCut | None:
    """A cut ``d`` [m] beyond ``it``'s origin, its room the origin's window."""
    if it.origin_3d is None or it.endpoint_3d is None:
        return None
    p2, p2_px = _toward(model, it)
    room = (0.0, min(WINDOWS.origin_m, float(np.linalg.norm(p2 - it.origin_3d))))
    return RuleCut(it.id, cut_type, region, rule, it.origin_3d, p2, d, {"kind": "origin"}, it.origin_px, p2_px, room=room)


def _along(P: GrapevineItem, X: GrapevineItem) -> float:
    """Distance [m] along P's origin -> endpoint axis of X's origin (image-based when P was seen)."""
    if P.m_per_px is not None and P.origin_px is not None and X.origin_px is not None:
        return _segment_param(P.origin_px, P.endpoint_px, X.origin_px) * P.m_per_px
    return _segment_param(P.origin_3d, P.endpoint_3d, X.origin_3d)


def _segment_param(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    """Arc length [m] along a -> b of p's projection (not clamped)."""
    ab = b - a
    L = float(np.linalg.norm(ab))
    return 0.0 if L <= 0 else float((p - a) @ ab / L)


def _close_losers(regions: list[GrapevineItem], policy: Policy) -> set[int]:
    """Regions removed by rule 2, scanning adjacent pairs along the cordon."""
    losers: set[int] = set()
    for i in range(len(regions) - 1):
        a, b = regions[i], regions[i + 1]
        if a.id in losers or b.id in losers or a.origin_3d is None or b.origin_3d is None:
            continue
        new_a, new_b = a.organ_type == "cane", b.organ_type == "cane"
        if not (new_a or new_b) or np.linalg.norm(a.origin_3d - b.origin_3d) >= policy.min_region_distance_m:
            continue
        if new_a and new_b:
            ta = a.thickness_m if a.thickness_m is not None else math.inf
            tb = b.thickness_m if b.thickness_m is not None else math.inf
            losers.add(a.id if (ta, -a.id) < (tb, -b.id) else b.id)
        else:
            losers.add(a.id if new_a else b.id)
    return losers


def plan_cuts(model: PlantModel, policy: Policy, nodes_complete: bool = False) -> tuple[list[RuleCut], list[RegionReport]]:
    """Apply the rules to every pruning region.

    ``nodes_complete``: the model knows every node (ground truth); a basal cane with
    at most N nodes then needs no cut. From images, missing nodes may be undetected,
    so the cut falls back on the origin and the paper's user distance d.
    """
    regions = model.regions()
    dists = adjacent_distances([r.origin_3d for r in regions])
    losers = _close_losers(regions, policy)
    plans: list[RuleCut] = []
    reports: list[RegionReport] = []
    for r, dist in zip(regions, dists):
        rep = RegionReport(r.id, r.organ_type, location=r.location, adjacent_distance_m=dist)
        reports.append(rep)
        rep.reasons.extend(r.issues)
        if r.origin_3d is None:
            rep.decision = "skipped"
            rep.reasons.append("region origin has no valid depth: no 3D position")
            continue
        if r.location is None:
            rep.reasons.append("location unknown (no main cordon mask at the origin): treated as not ventral")
        rep.canes_number = canes_number(model, r.id)
        if r.location == "ventral":
            rep.decision = "ventral: clean cut"
            _add(plans, rep, _origin_cut(model, r, "clean", r.id, "ventral", policy.clean_cut_distance_m))
            continue
        short = None if nodes_complete else policy.min_basal_seen_m
        B = basal_cane(model, r.id, short)
        if B is None:
            rep.decision = "no canes: nothing to cut"
            continue
        rep.basal_cane = B.id
        rep.origin = origin_kind(model.item(B.parent).organ_type if B.parent is not None else None)
        rep.vigor_m = B.thickness_m
        if r.id in losers:
            rep.decision = "too close to an adjacent region: clean cut"
            _add(plans, rep, _origin_cut(model, r, "clean", r.id, "too_close", policy.clean_cut_distance_m))
            continue
        if B.origin_3d is None or B.endpoint_3d is None:
            rep.decision = "skipped"
            rep.reasons.append(f"basal cane {B.id} has no 3D origin/endpoint (no valid depth)")
            continue
        rep.vertical = is_vertical(B.origin_3d, B.endpoint_3d, policy.alpha_lateral_deg, policy.alpha_cross_deg)
        removed: set[int] = set()
        if B.thickness_m is None:
            rep.reasons.append(f"basal cane {B.id}: vigor unknown (no valid depth): treated as in range")
        # A measured vigor just under the minimum keeps the cane as a spur: a base-bud cut on a cane
        # the rule keeps takes its kept buds, a spur left on a thin one takes nothing (exact model: 0).
        doubt = 0.0 if nodes_complete else policy.vigor_doubt()
        low = policy.min_vigor_m - doubt
        weak = B.thickness_m is not None and not (low <= B.thickness_m <= policy.max_vigor_m)
        if B.thickness_m is not None and low <= B.thickness_m < policy.min_vigor_m:
            rep.reasons.append(f"basal cane {B.id}: vigor {B.thickness_m * 1000:.2f} mm, within {doubt * 1000:.1f} mm "
                               f"under the minimum: kept as a spur (benefit of the doubt)")
        if weak or not rep.vertical:
            why = "too thin" if weak and B.thickness_m < low else "too thick" if weak else "not vertical"
            rep.decision = f"basal cane {why}: base-bud cut"
            _add(plans, rep, _origin_cut(model, B, "base_bud", r.id, f"base_bud:{why.replace(' ', '_')}", policy.base_bud_distance_m))
        else:
            cut_type = "replacement" if rep.origin == "replacement" else "spur"
            n_nodes = sum(1 for n in model.nodes(B.id) if n.origin_3d is not None)
            if nodes_complete and n_nodes <= policy.keep_nodes:
                rep.decision = f"basal cane has only {n_nodes} nodes: kept whole"
            else:
                rep.decision = f"{cut_type} cut above node {policy.keep_nodes}"
                plan = _node_cut(model, B, cut_type, r.id, policy, rep, nodes_complete)
                if plan is None:
                    rep.decision = f"{cut_type} cut dropped: the cane is not seen far enough"
                else:
                    plans.append(plan)
        if rep.origin in ("spur", "replacement"):
            removed = _parent_cut(model, B, r.id, policy, plans, rep)
        for c in [r] + model.subtree(r.id):
            if c.organ_type == "cane" and c.id != B.id and c.id not in removed:
                if short is not None and seen_length_m(c) < short:
                    # a piece that short is more likely part of a cane already judged (often the
                    # basal one, split where it leaves its spur) than a cane of its own to remove
                    rep.reasons.append(f"cane {c.id} seen for {seen_length_m(c):.3f} m only (min_basal_seen_m): not cut")
                    continue
                _add(plans, rep, _origin_cut(model, c, "clean", r.id, "other_cane", policy.other_cane_distance_m))
    return plans, reports


def _add(plans: list[RuleCut], rep: RegionReport, plan: RuleCut | None) -> None:
    if plan is None:
        rep.reasons.append("an organ to cut has no 3D origin/endpoint (no valid depth): cut dropped")
    else:
        plans.append(plan)


def _dist(a: GrapevineItem, b: GrapevineItem, m_per_px: float | None) -> float:
    """Distance [m] between two items' origins, from the image when it is known."""
    if m_per_px is not None and a.origin_px is not None and b.origin_px is not None:
        return float(np.linalg.norm(a.origin_px - b.origin_px)) * m_per_px
    return float(np.linalg.norm(a.origin_3d - b.origin_3d))


def _count_nodes(B: GrapevineItem, nodes: list[GrapevineItem], policy: Policy) -> tuple[list[GrapevineItem], bool]:
    """Detected nodes of a cane with duplicates dropped, and whether the first bud is hidden."""
    kept: list[GrapevineItem] = []
    for n in nodes:
        prev = kept[-1] if kept else B
        if prev is B or _dist(prev, n, B.m_per_px) >= policy.min_internode_m:
            kept.append(n)
        elif _nearer_path(n, prev) and (len(kept) < 2 or _dist(kept[-2], n, B.m_per_px) >= policy.min_internode_m):
            # Of two buds too close to both be the cane's, the one nearer its middle is: the
            # other is a sibling's bud where two canes overlap (or a duplicate detection).
            kept[-1] = n
    ratio = policy.hidden_node_ratio
    hidden = ratio is not None and len(kept) >= 2 and _dist(B, kept[0], B.m_per_px) > ratio * _dist(kept[0], kept[1], B.m_per_px)
    return _fill_missing(kept, B.m_per_px, policy), hidden


def _nearer_path(a: GrapevineItem, b: GrapevineItem, margin_px: float = 1.0) -> bool:
    """Whether bud ``a`` lies nearer its cane's main path than bud ``b`` by more than ``margin_px``."""
    return a.path_offset_px is not None and b.path_offset_px is not None and a.path_offset_px < b.path_offset_px - margin_px


def _fill_missing(nodes: list[GrapevineItem], m_per_px: float | None, policy: Policy) -> list[GrapevineItem]:
    """Nodes with a virtual one (id -1, at the middle) in each of the first ``keep_nodes``
    internodes longer than ``missing_node_ratio`` times the next internode, where the halves keep the
    internodes growing from the base within ``missing_node_slack``."""
    ratio, slack = policy.missing_node_ratio, policy.missing_node_slack
    if ratio is None:
        return nodes
    out = list(nodes)
    k = 0
    while k + 2 < len(out) and k < policy.keep_nodes:
        a, b, c = out[k], out[k + 1], out[k + 2]
        ab, bc = _dist(a, b, m_per_px), _dist(b, c, m_per_px)
        # the internode before a (none for the first node: the origin's distance is not an internode)
        before = _dist(out[k - 1], a, m_per_px) if k > 0 else 0.0
        growing = slack is None or (ab / 2 <= slack * bc and before <= slack * ab / 2)
        if ab > ratio * bc and growing:
            mid = GrapevineItem(id=-1, organ_type="node", origin_3d=(a.origin_3d + b.origin_3d) / 2,
                                endpoint_3d=(a.origin_3d + b.origin_3d) / 2,
                                origin_px=None if a.origin_px is None or b.origin_px is None else (a.origin_px + b.origin_px) / 2)
            out.insert(k + 1, mid)
        k += 1
    return out


def _node_cut(model: PlantModel, B: GrapevineItem, cut_type: str, region: int, policy: Policy, rep: RegionReport,
              nodes_complete: bool = False) -> RuleCut | None:
    """The cut above node N of basal cane B; None (reason in ``rep``) when too few nodes are seen
    and the cane is seen for less than the fallback distance."""
    N = policy.keep_nodes
    nodes = [n for n in model.nodes(B.id) if n.origin_3d is not None]
    if not nodes_complete and nodes:
        nodes, hidden = _count_nodes(B, nodes, policy)
        if any(n.id == -1 for n in nodes):
            rep.reasons.append(f"basal cane {B.id}: an internode about twice the next one: a hidden bud counted in it")
        if hidden:
            rep.reasons.append(f"basal cane {B.id}: first bud taken as hidden (first detected node far from the origin)")
            N -= 1
    if N == 0 and nodes:
        # The hidden first bud is node N: cut between the origin side and the first seen node.
        D = float(np.linalg.norm(nodes[0].origin_3d - B.origin_3d))
        # The hidden bud lies somewhere below the midpoint: the room reaches only forwards.
        return RuleCut(B.id, cut_type, region, f"{cut_type}:node", B.origin_3d, nodes[0].origin_3d,
                       D / 2, {"kind": "node", "n": policy.keep_nodes},
                       B.origin_px, nodes[0].origin_px, 0.5, room=(D / 2, max(D - WINDOWS.node_margin_m, D / 2)))
    if len(nodes) >= N + 1:
        p1, p2 = nodes[N - 1].origin_3d, nodes[N].origin_3d
        mid = policy.node_cut_distance_m is None
        D = float(np.linalg.norm(p2 - p1))
        d = D / 2 if mid else policy.node_cut_distance_m
        room = (min(WINDOWS.node_margin_m, D / 2), max(D - WINDOWS.node_margin_m, D / 2))
        return RuleCut(B.id, cut_type, region, f"{cut_type}:node", p1, p2, d, {"kind": "node", "n": policy.keep_nodes},
                       nodes[N - 1].origin_px, nodes[N].origin_px, 0.5 if mid else None, room=room)
    d = policy.fallback_distance_m
    if nodes:
        # Never below a bud that is seen: cutting short of it would take a bud the rule keeps,
        # one bud too many is the lesser error.
        d = max(d, max(float(np.linalg.norm(n.origin_3d - B.origin_3d)) for n in nodes) + policy.fallback_past_node_m)
    seen = seen_length_m(B)
    if d > seen:
        # The pruning point would be clamped to the end of what is seen, short of d: on a cane
        # whose mask stops early (occluded, or split by perception) that cut takes the buds the
        # rule keeps, a damaging cut. Leaving the cane uncut is the lesser error.
        rep.reasons.append(f"basal cane {B.id}: {len(nodes)} nodes detected, fewer than {N + 1}, and seen for "
                           f"{seen:.3f} m, short of the cut distance d = {d:.3f} m: cut dropped")
        return None
    rep.reasons.append(f"basal cane {B.id}: {len(nodes)} nodes detected, fewer than {N + 1}: cut at d = {d:.3f} m from its origin")
    return RuleCut(B.id, cut_type, region, f"{cut_type}:fallback", B.origin_3d, B.endpoint_3d, d,
                   {"kind": "fallback"}, B.origin_px, B.endpoint_px)


def _parent_cut(model: PlantModel, B: GrapevineItem, region: int, policy: Policy, plans: list[RuleCut], rep: RegionReport) -> set[int]:
    """Rule 5: cut the basal cane's parent just above it; return the ids removed by that cut."""
    P = model.item(B.parent)
    if P.origin_3d is None or P.endpoint_3d is None:
        rep.reasons.append(f"parent {P.id} has no 3D origin/endpoint: parent cut dropped")
        return set()
    s_b = _along(P, B)
    L = seen_length_m(P)
    half = (B.thickness_m or 0.0) / 2
    beyond = [c for c in model.children(P.id) if c.id != B.id and c.origin_3d is not None and _along(P, c) > s_b]
    # Needed when organs grow beyond the basal cane, or the parent runs on past it.
    if not beyond and L - (s_b + half) < policy.min_parent_stub_m:
        rep.reasons.append(f"parent {P.id} ends at the basal cane: no parent cut needed")
        return set()
    t = max(s_b, 0.0) / L if L > 0 else 0.0
    attach = P.origin_3d + (P.endpoint_3d - P.origin_3d) * t
    attach_px = None if P.origin_px is None else P.origin_px + (P.endpoint_px - P.origin_px) * t
    # Beyond the basal cane, but before the next organ on the parent (else it would be kept on a stub).
    d = half + policy.parent_cut_distance_m
    top = min(half + WINDOWS.parent_m, L - max(s_b, 0.0))  # [m] from the basal cane's axis, along the parent
    if beyond:
        nxt = min(beyond, key=lambda c: _along(P, c))
        gap = _along(P, nxt) - max(s_b, 0.0)
        d = min(d, max(gap / 2, half))
        top = min(top, gap - (nxt.thickness_m or 0.0) / 2 - policy.next_organ_bias_m)
    cut_type = "spur" if P.organ_type == "spur" else "replacement"
    plans.append(RuleCut(P.id, cut_type, region, f"{cut_type}:parent", attach, P.endpoint_3d, d, {"kind": "parent", "child": B.id},
                         attach_px, P.endpoint_px, room=(half, max(top, half))))
    removed: set[int] = set()
    for c in beyond:
        removed.add(c.id)
        removed.update(x.id for x in model.subtree(c.id))
    return removed

