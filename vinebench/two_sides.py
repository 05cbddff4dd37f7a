"""The arm from both sides of the row (``--sides both``): which side makes each cut, and one record per cut.

The platform passes on the y < 0 side first (the robot's registry mount), then on the y > 0 side with the
arm facing -y (:meth:`control.robots.BaseMount.other_side`). Before any cut, every target is planned from
both sides on the untouched vine; each goes to the side that plans it (reachable, with no collision), and of
two that do, to the one with the least travel (:func:`assign_sides`). What a side then refuses, or closes on without cutting, is tried from the other
side on the vine as the first side left it (:func:`left_over`), and the records of both tries become one
(:func:`combine`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence

import numpy as np

from control.planner import COLLISION, UNREACHABLE, CutTarget, Plan, PlannedCut
from control.robots import ARM_SIDES
from vinebench.attempts import CutAttempt
from vinebench.cut_targets import facing_arm, merge_retry
from vinebench.sim_targets import cut_nothing_harmlessly

#: Refusal reasons another side of the row may get past: the arm there stands elsewhere.
ACCESS_REASONS = (COLLISION, UNREACHABLE)


def facing_side(target: CutTarget, side: str) -> CutTarget:
    """``target`` with its approach turned towards the arm on ``side`` (the blade plane kept)."""
    if side not in ARM_SIDES:
        raise ValueError(f"side {side!r}: one of {', '.join(ARM_SIDES)}")
    return dataclasses.replace(target, quaternion=facing_arm(target.quaternion, -1.0 if side == "-y" else 1.0))


def joint_travel(cut: PlannedCut, home: np.ndarray) -> float:
    """[rad] the arm's joint-space path from ``home`` through the cut's via poses to its pre-cut pose."""
    pts = [np.asarray(home, float), *(np.asarray(q, float) for q in cut.via), np.asarray(cut.q_pre, float)]
    return float(sum(np.linalg.norm(b - a) for a, b in zip(pts, pts[1:])))


def assign_sides(plans: dict[str, Plan], targets: Iterable[CutTarget], home: np.ndarray) -> dict[str, str]:
    """Target id -> the side (a key of ``plans``, :data:`control.robots.ARM_SIDES`, the first side first)
    that makes it. Reachable with no collision first: a target only one side's plan makes goes to that
    side, one that no side makes to the first (its refusal stands, and the other side tries it once wood
    is cut away). Then the least travel: the first side's pass is made anyway, and the other side's only
    for what the first cannot make, so a target both sides make stays with the first side unless the
    other side stops at the same platform position anyway and its arm travels less there
    (:func:`joint_travel`)."""
    planned = {side: {c.target.id: c for c in plan.cuts} for side, plan in plans.items()}
    first, *rest = plans
    targets = list(targets)
    out = {t.id: next((side for side in plans if t.id in planned[side]), first) for t in targets}
    for side in rest:
        stops = {planned[side][i].base_x for i, s in out.items() if s == side}
        for t in targets:
            a, b = planned[first].get(t.id), planned[side].get(t.id)
            if (out[t.id] == first and a is not None and b is not None and b.base_x in stops
                    and joint_travel(b, home) < joint_travel(a, home)):
                out[t.id] = side
    return out


def left_over(attempts: Sequence[CutAttempt], targets: dict[str, CutTarget], force_limit_n: float) -> list[str]:
    """Ids of the targets one side could not cut and another side may: refused for access
    (:data:`ACCESS_REASONS`), or executed without cutting and without pressing kept wood or the trellis
    harder than ``force_limit_n`` [N] (:func:`vinebench.sim_targets.cut_nothing_harmlessly`)."""
    out = []
    for a in attempts:
        t = targets.get(a.target.id)
        if t is None:
            continue
        if (not a.executed and a.reason in ACCESS_REASONS) or cut_nothing_harmlessly(a, t, force_limit_n):
            out.append(a.target.id)
    return out


def combine(first: CutAttempt, again: CutAttempt) -> CutAttempt:
    """One record for a target tried from one side and then the other: an executed first try merges with
    the second (:func:`vinebench.cut_targets.merge_retry`: both approaches are judged); a refused one gives
    way to an executed second; two refusals keep the first, with the second side's reason."""
    if first.executed:
        return merge_retry(first, again)
    if again.executed:
        return dataclasses.replace(again, retry=f"refused from {first.side or ARM_SIDES[0]}: {first.reason}: "
                                               f"{first.detail or ''}")
    return dataclasses.replace(first, retry=f"refused from {again.side}: {again.reason}: {again.detail or ''}")
