"""Score a cut trial per ground-truth cut; the output is a :class:`TrialScore`.

Inputs, all in their JSON form (as results.json holds them, so a file can be scored again):

* ground-truth cuts (:func:`vinebench.evaluation.ground_truth.gt_cuts`), each with
  ``window: {organ, s_min, s_max, below, above}`` (arc length on that organ, m;
  ``below`` / ``above`` say in words what a cut before ``s_min`` / after
  ``s_max`` does, see :func:`window_side`);
* attempts, one per planned cut, as :mod:`vinebench.sim_execution` writes them::

    {"index": k, "target": {"organ": id | None, "point": [x, y, z]},
     "status": "executed" | "refused", "reason": None | "unreachable" | "insufficient_force" | "collision" | "damaging",
     "cuts": [CutEvent.to_dict(), ...],
     "contacts": [{"with": "post" | "wire" | "trunk" | "ground" | "vine", "organ": id | None,
                   "s": m | None, "peak_force_n": N}, ...]}

A ground-truth cut succeeds iff a cut was made on its organ inside its window,
with the blade plane within ``angle_limit_deg`` of perpendicular to the organ's
axis, by an attempt that touched no protected structure with more than
``force_limit_n`` and whose torque demand stayed within every joint's effort limit
(``peak_torque_ratio`` at most 1). A cut made so but with a torque over a limit fails as
``torque_limit``: the arm could not have made it as commanded. Protected: posts, wires, the trunk, the main cordon, and
every vine part the ground truth keeps other than the attempt's own organ.

A *damaging cut* is any cut on the main cordon or one that removes a bud the
ground truth keeps; damaging cuts are counted on their own.

With the trial's tool (a :class:`control.tool_spec.ToolSpec`; with a tool set, every tool on the robot),
a ground-truth cut that no tool on the robot can make (wood thicker than its opening, or needing more force than its ``max_force_n`` with the vine's
true cutting strength) fails as ``beyond_tool`` and is listed in ``left_for_hand_cuts``: work left for
a hand pruner, not hidden. ``cut_success_rate`` stays over all ground-truth cuts;
``cut_success_rate_within_tool`` is over the others (None when there are none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.cutting import removed_by_cut
from sim.spec import VineSpec
from vinebench.attempts import over_torque

#: Failure reasons, in the issue's words.
FAILURE_REASONS = ("missed", "outside_window", "wrong_organ", "collision", "unreachable", "insufficient_force",
                   "blade_angle", "damaging", "beyond_tool", "torque_limit")


@dataclass(frozen=True)
class ScoringParams:
    """angle_limit_deg: largest angle between blade-plane normal and organ axis [deg];
    force_limit_n: largest contact force on a protected structure [N];
    match_radius_m: an attempt whose target lies this close to a window aims at it [m]."""

    angle_limit_deg: float = 30.0
    force_limit_n: float = 5.0
    match_radius_m: float = 0.03


def kept_parts(vine: VineSpec, gt_cuts: list[dict]) -> tuple[set[int], set[tuple[int, int]], dict[int, float]]:
    """What the ground truth keeps: (organs kept, buds kept, organ id -> arc length kept up to [m]).

    Each ground-truth cut is taken at its window's ``s_min`` (the most the window
    ever keeps), so a bud inside a window does not count as kept.
    """
    removed_organs: set[int] = set()
    removed_buds: set[tuple[int, int]] = set()
    kept_to: dict[int, float] = {}
    for g in gt_cuts:
        w = g["window"]
        organs, buds = removed_by_cut(vine, int(w["organ"]), float(w["s_min"]))
        removed_organs |= organs
        removed_buds |= buds
        kept_to[int(w["organ"])] = min(float(w["s_max"]), kept_to.get(int(w["organ"]), math.inf))
    kept = {o.id for o in vine.organs} - removed_organs
    buds = {(o.id, j) for o in vine.organs for j in range(len(o.nodes))} - removed_buds
    return kept, buds, kept_to


def contact_label(vine: VineSpec, contact: dict, own_organ: int | None, kept: set[int],
                  kept_to: dict[int, float]) -> str | None:
    """Which protected structure a contact touched (post, wire, trunk, cordon, kept_cane), or None."""
    what = contact.get("with")
    if what in ("post", "wire", "trunk"):
        return what
    if what != "vine" or contact.get("organ") is None:
        return None
    organ_id = int(contact["organ"])
    if organ_id == own_organ:
        return None
    organ = vine.organ(organ_id)
    if organ.type == "main_cordon":
        return "cordon"
    if organ_id not in kept:
        return None
    s = contact.get("s")
    if s is not None and organ_id in kept_to and float(s) > kept_to[organ_id]:
        return None  # the part of a cane the pruning removes anyway
    return "kept_cane"


#: Canonical names of the sides of a window (issue 4: "bud damaged or extra bud left or stub too long").
SIDES = ("bud_damaged", "extra_bud_left", "stub_too_long", "parent_wounded")


def window_side(g: dict, below: bool) -> tuple[str, str]:
    """(canonical side, the ground truth's own words) for a cut before (``below``) or after a window.

    The ground truth (:func:`vinebench.evaluation.ground_truth.gt_cuts`) describes each side in
    words (``window.below`` / ``window.above``, e.g. "damages bud 2", "keeps bud 3",
    "leaves a long stub"); windows between two buds name a bud on both sides.
    """
    w = g["window"]
    key = "below" if below else "above"
    text = str(w.get(key, g.get(key, "")))
    if text in SIDES:
        return text, text.replace("_", " ")
    if below:
        return ("bud_damaged" if "bud" in text else "parent_wounded"), text or "bud damaged"
    return ("extra_bud_left" if "bud" in text else "stub_too_long"), text or "extra bud left"


def _aims_at(vine: VineSpec, attempt: dict, w: dict, params: ScoringParams) -> bool:
    target = attempt.get("target") or {}
    if target.get("organ") is not None and int(target["organ"]) == int(w["organ"]):
        return True
    point = target.get("point")
    if point is None:
        return False
    organ = vine.organ(int(w["organ"]))
    s, d = organ.project(np.asarray(point, dtype=float))
    return d <= params.match_radius_m and float(w["s_min"]) - params.match_radius_m <= s <= float(w["s_max"]) + params.match_radius_m


def _collisions(vine: VineSpec, attempt: dict, own: int | None, kept: set[int], kept_to: dict[int, float],
                params: ScoringParams) -> list[dict]:
    hits: dict[str, float] = {}
    for c in attempt.get("contacts", []):
        label = contact_label(vine, c, own, kept, kept_to)
        if label is not None and float(c.get("peak_force_n", 0.0)) > params.force_limit_n:
            hits[label] = max(hits.get(label, 0.0), float(c["peak_force_n"]))
    return [{"with": k, "peak_force_n": round(v, 3)} for k, v in sorted(hits.items())]


def damaging_cuts(vine: VineSpec, attempts: list[dict], kept_buds: set[tuple[int, int]]) -> list[dict]:
    """Cuts on the main cordon or that remove a bud the ground truth keeps."""
    out = []
    for a in attempts:
        for cut in a.get("cuts", []):
            organ = vine.organ(int(cut["organ"]))
            if organ.type == "main_cordon":
                out.append({"attempt": a["index"], "organ": organ.id, "s": cut["s"], "why": "cut on the main cordon"})
                continue
            _, buds = removed_by_cut(vine, organ.id, float(cut["s"]))
            lost = sorted(buds & kept_buds)
            if lost:
                out.append({"attempt": a["index"], "organ": organ.id, "s": cut["s"],
                            "why": f"removes {len(lost)} kept bud(s)", "buds": [list(b) for b in lost]})
    return out


def score_gt_cut(vine: VineSpec, g: dict, attempts: list[dict], kept: set[int], kept_to: dict[int, float],
                 params: ScoringParams) -> dict[str, Any]:
    """Success or the failure reason for one ground-truth cut ``g``."""
    w = g["window"]
    organ_id, s_min, s_max = int(w["organ"]), float(w["s_min"]), float(w["s_max"])
    on_organ = [(a, c) for a in attempts for c in a.get("cuts", []) if int(c["organ"]) == organ_id]
    inside = [(a, c) for a, c in on_organ if s_min <= float(c["s"]) <= s_max]
    result: dict[str, Any] = {"organ": organ_id, "window": {"s_min": s_min, "s_max": s_max}}
    if inside:
        square = [(a, c) for a, c in inside if float(c["blade_angle_deg"]) <= params.angle_limit_deg]
        if not square:
            a, c = min(inside, key=lambda ac: float(ac[1]["blade_angle_deg"]))
            return {**result, "success": False, "reason": "blade_angle", "attempt": a["index"], "cut": c,
                    "detail": f"blade plane {c['blade_angle_deg']:.1f} deg from square (limit {params.angle_limit_deg:.0f})"}
        clear = [(a, c) for a, c in square if not _collisions(vine, a, organ_id, kept, kept_to, params)]
        for a, c in clear:
            if not over_torque(a):
                return {**result, "success": True, "reason": None, "attempt": a["index"], "cut": c}
        if clear:
            a, c = clear[0]
            worst = max(range(len(a["peak_torque_ratio"])), key=lambda j: a["peak_torque_ratio"][j])
            return {**result, "success": False, "reason": "torque_limit", "attempt": a["index"], "cut": c,
                    "detail": f"joint {worst + 1} asked for {a['peak_torque_ratio'][worst]:.2f} x its torque limit"}
        a, c = square[0]
        hits = _collisions(vine, a, organ_id, kept, kept_to, params)
        return {**result, "success": False, "reason": "collision", "attempt": a["index"], "cut": c,
                "collided_with": hits, "detail": "touched " + ", ".join(f"{h['with']} ({h['peak_force_n']:.1f} N)" for h in hits)}
    if on_organ:
        a, c = min(on_organ, key=lambda ac: min(abs(float(ac[1]["s"]) - s_min), abs(float(ac[1]["s"]) - s_max)))
        below = float(c["s"]) < s_min
        side, note = window_side(g, below)
        gap = (s_min - float(c["s"])) if below else (float(c["s"]) - s_max)
        return {**result, "success": False, "reason": "outside_window", "side": side, "attempt": a["index"], "cut": c,
                "detail": f"{gap * 1000:.1f} mm {'before' if below else 'after'} the window: {note}"}
    # Attempts labelled with this organ come first; only without one does a nearby target count as aimed here.
    aimed = [a for a in attempts if (a.get("target") or {}).get("organ") == organ_id] or \
        [a for a in attempts if _aims_at(vine, a, w, params)]
    refused = [a for a in aimed if a.get("status") == "refused"]
    executed = [a for a in aimed if a.get("status") == "executed"]
    for a in executed:
        if a.get("cuts"):
            organs = sorted({int(c["organ"]) for c in a["cuts"]})
            return {**result, "success": False, "reason": "wrong_organ", "attempt": a["index"],
                    "detail": f"cut organ(s) {organs} instead of {organ_id}"}
    if refused:
        a = refused[0]
        return {**result, "success": False, "reason": a.get("reason") or "unreachable", "attempt": a["index"],
                "detail": a.get("detail", "")}
    if executed:
        a = executed[0]
        if a.get("stalled"):
            return {**result, "success": False, "reason": "insufficient_force", "attempt": a["index"],
                    "detail": f"the shear {a['stalled']}"}
        return {**result, "success": False, "reason": "missed", "attempt": a["index"],
                "detail": f"the shear was {a['withheld']}" if a.get("withheld") else "the shear closed without cutting"}
    return {**result, "success": False, "reason": "missed", "attempt": None, "detail": "no cut was planned here"}


@dataclass(frozen=True)
class ScoreMetrics:
    """The trial's cut metrics (``results.json["metrics"]``'s scoring part): counts of ground-truth cuts,
    attempts and outcomes; ``cut_success_rate`` is over all ground-truth cuts (1.0 with none);
    ``failures`` counts each reason of :data:`FAILURE_REASONS` that occurred."""

    gt_cuts: int
    cut_success_rate: float
    cuts_attempted: int
    cuts_succeeded: int
    damaging_cuts: int
    collisions: int
    unreachable: int
    refused: int
    failures: dict[str, int]
    #: the ground-truth cuts beyond the tool (organ, s [m], diameter_mm, force_needed_n): left for a hand pruner
    left_for_hand_cuts: tuple[dict[str, Any], ...] = ()
    #: cut_success_rate over the ground-truth cuts the tool could make; None when there are none
    cut_success_rate_within_tool: float | None = None

    @property
    def left_for_hand(self) -> int:
        """How many ground-truth cuts are beyond the tool."""
        return len(self.left_for_hand_cuts)

    def to_json(self) -> dict[str, Any]:
        return {"gt_cuts": self.gt_cuts, "cut_success_rate": self.cut_success_rate,
                "cut_success_rate_within_tool": self.cut_success_rate_within_tool,
                "cuts_attempted": self.cuts_attempted, "cuts_succeeded": self.cuts_succeeded,
                "damaging_cuts": self.damaging_cuts, "collisions": self.collisions, "unreachable": self.unreachable,
                "refused": self.refused, "failures": dict(self.failures), "left_for_hand": self.left_for_hand,
                "left_for_hand_cuts": [dict(c) for c in self.left_for_hand_cuts]}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "ScoreMetrics":
        within = d.get("cut_success_rate_within_tool", d["cut_success_rate"])
        return cls(int(d["gt_cuts"]), float(d["cut_success_rate"]), int(d["cuts_attempted"]),
                   int(d["cuts_succeeded"]), int(d["damaging_cuts"]), int(d["collisions"]), int(d["unreachable"]),
                   int(d["refused"]), {str(k): int(v) for k, v in d.get("failures", {}).items()},
                   tuple(d.get("left_for_hand_cuts", ())), None if within is None else float(within))


@dataclass(frozen=True)
class TrialScore:
    """The scoring stage's output: per ground-truth cut its outcome (``success``, ``reason``, ``attempt``,
    the ``cut`` that decided it, ``detail``; in ground-truth order), the damaging cuts, and the metrics.

    JSON: ``results.json["scoring"]`` holds ``gt`` and ``damaging``; the metrics are merged into
    ``results.json["metrics"]``. :meth:`to_json` gives all three keys, :meth:`from_json` reads them back."""

    gt: list[dict[str, Any]]
    damaging: list[dict[str, Any]]
    metrics: ScoreMetrics

    def to_json(self) -> dict[str, Any]:
        return {"gt": self.gt, "damaging": self.damaging, "metrics": self.metrics.to_json()}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "TrialScore":
        return cls(list(d["gt"]), list(d["damaging"]), ScoreMetrics.from_json(d["metrics"]))


def beyond_tool(vine: VineSpec, g: dict, tool) -> dict[str, Any] | None:
    """The record of ground-truth cut ``g`` when ``tool`` (a ToolSpec, or a tool set: a sequence of them)
    cannot make it with the vine's true cutting strength (organ, s [m], diameter_mm, force_needed_n: the
    first tool's, detail: each tool's reason); None when it (some tool of the set) can."""
    from control.tool_spec import beyond_tool_note, can_any_cut

    tools = tuple(tool) if isinstance(tool, (list, tuple)) else (tool,)
    organ = int(g["window"]["organ"])
    s = float(g.get("s", g["window"]["s_min"]))
    d, k = 2.0 * vine.organ(organ).radius_at(s), vine.cutting_strength_n_per_mm2
    if can_any_cut(tools, d, k):
        return None
    return {"organ": organ, "s": round(s, 5), "diameter_mm": round(d * 1000, 2),
            "force_needed_n": round(tools[0].force_needed_n(d, k), 1),
            "detail": "; ".join(beyond_tool_note(t, d, k) for t in tools)}


def score_trial(vine: VineSpec, gt_cuts: list[dict], attempts: list[dict],
                params: ScoringParams = ScoringParams(), tool=None) -> TrialScore:
    """Per ground-truth cut results, damaging cuts, and the trial's cut metrics. ``attempts`` in their JSON
    form (:meth:`vinebench.attempts.CutAttempt.to_json`, results.json's ``execution``), so a trial's file
    can be scored again. ``tool`` (:class:`control.tool_spec.ToolSpec` or a tool set, a sequence of them;
    None: none judged): the ground-truth cuts it (no tool of the set) can make fail as ``beyond_tool``."""
    kept, kept_buds, kept_to = kept_parts(vine, gt_cuts)
    per_gt = [score_gt_cut(vine, g, attempts, kept, kept_to, params) for g in gt_cuts]
    hand = []
    for i, g in enumerate(gt_cuts):
        left = None if tool is None or per_gt[i]["success"] else beyond_tool(vine, g, tool)
        if left is not None:
            hand.append({k: v for k, v in left.items() if k != "detail"})
            per_gt[i] = {**per_gt[i], "reason": "beyond_tool", "detail": left["detail"],
                         "attempt_reason": per_gt[i]["reason"]}
    damaging = damaging_cuts(vine, attempts, kept_buds)
    succeeded = sum(1 for r in per_gt if r["success"])
    within = len(gt_cuts) - len(hand)
    reasons = {r: sum(1 for x in per_gt if x["reason"] == r) for r in FAILURE_REASONS}
    collisions = sum(1 for a in attempts if _collisions(vine, a, (a.get("target") or {}).get("organ"), kept, kept_to, params))
    return TrialScore(per_gt, damaging, ScoreMetrics(
        gt_cuts=len(gt_cuts),
        cut_success_rate=succeeded / len(gt_cuts) if gt_cuts else 1.0,
        cuts_attempted=sum(1 for a in attempts if a.get("status") == "executed"),
        cuts_succeeded=succeeded,
        damaging_cuts=len(damaging),
        collisions=collisions,
        unreachable=sum(1 for a in attempts if a.get("status") == "refused" and a.get("reason") == "unreachable"),
        refused=sum(1 for a in attempts if a.get("status") == "refused"),
        failures={k: v for k, v in reasons.items() if v},
        left_for_hand_cuts=tuple(hand),
        cut_success_rate_within_tool=succeeded / within if within else None,
    ))
