"""From pruning cuts to the controller's targets, with what a robot can know from its images alone.

Nothing here reads the vine spec or the simulator: the same functions serve a real robot. The kinds of
cut and their fallback moves along the organ (``PlannerParams.slides_m``, ``jaw_shifts_m``), the test
that a cut lies on the perceived main cordon, the view that sees a point best, and the choice and
merging of a second approach. What needs the simulator is :mod:`vinebench.sim_targets`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from control.planner_params import PlannerParams
from pruning.points import best_view
from vinebench.attempts import CutAttempt


def facing_arm(quaternion_wxyz, arm_side_y: float = -1.0) -> np.ndarray:
    """A cut pose's orientation (w, x, y, z; tool x the organ axis, z the approach) with its approach
    turned towards the arm's side of the row: a cut placed in a view from the other side approaches
    from there, and is turned 180 deg about the organ axis (z and y reversed, the blade plane kept).
    ``arm_side_y``: the side of the row (sign of y) the arm stands on."""
    w, x, y, z = (float(v) for v in quaternion_wxyz)
    approach_y = 2.0 * (y * z - w * x)  # the rotation matrix's (y, z) entry: the approach's y component
    if approach_y * -arm_side_y >= 0.0:
        return np.array([w, x, y, z])
    return np.array([-x, w, z, -y])  # q * (0, 1, 0, 0): 180 deg about the tool's own x axis


def cut_kind(rule: str) -> str:
    """``parent``, ``node`` or ``origin``: how a pruning cut moves along its organ (its rule's suffix)."""
    return "parent" if rule.endswith(":parent") else "node" if rule.endswith(":node") else "origin"


def on_cordon(frame, instances, position: np.ndarray, margin_m: float = 0.01) -> bool:
    """True when ``position`` (m, world) lies on the perceived main cordon: its pixel is in a cordon mask
    and its depth is within the cordon's thickness (+ ``margin_m``) of the depth measured there.

    Perception-only (no simulator knowledge): the same check guards a real robot."""
    (uv,), (z,) = frame.project(np.asarray(position, float)[None])
    if not np.isfinite(uv).all() or z <= 0:
        return False
    u, v = int(round(uv[0])), int(round(uv[1]))
    if not (0 <= v < frame.height and 0 <= u < frame.width):
        return False
    for inst in instances:
        if inst.category == "main_cordon" and inst.mask[v, u]:
            ys, xs = np.nonzero(inst.mask[:, max(0, u - 1): u + 2])
            thick_m = (ys.max() - ys.min() + 1) * z / frame.K[1, 1] if len(ys) else 0.0
            d = frame.depth_m[v, u]
            return d <= 0 or abs(float(d) - float(z)) <= thick_m + margin_m
    return False


def _inside(room_m: list[float], margin_m: float) -> tuple[float, float]:
    """The cut's room ``[back, on]`` [m], ``margin_m`` inside each end."""
    return float(room_m[0]) + margin_m, float(room_m[1]) - margin_m


def slides(kind: str, room_m: list[float] | None, params: PlannerParams = PlannerParams()) -> tuple[float, ...]:
    """Moves [m] along the organ of a cut's fallback points, nearest first.

    With the cut's estimated room (``[back, on]`` [m] from the pruning point, the pruning stage's
    ``room_m``), three moves spread over the room ahead and two over the room behind, each
    ``params.room_margin_m`` inside it: a parent cut just above a basal cane that fans out of its
    spur is clear of that cane only near the far end of its window. Node cuts move back (towards
    the kept bud) at most as far as ``params.slides_m`` lets them (with learned perception, whose bud
    positions are the least sure, a 15 mm move back can take a kept bud) and on over their whole room:
    a move past the next bud keeps one bud too many, a move past the kept one takes it (a damaging cut).
    Without a room, ``params.slides_m``."""
    if room_m is None:
        return params.slides_m[kind]
    back, on = _inside(room_m, params.room_margin_m)
    if kind == "node":  # bud positions are the least sure part of the model: back only within slides_m's reach
        back = max(back, -max(abs(d) for d in params.slides_m["node"]))
    moves = [on * f for f in (1 / 3, 2 / 3, 1.0)] if on > 0.003 else []
    moves += [back * f for f in (0.5, 1.0)] if back < -0.003 else []
    return tuple(sorted(moves, key=abs))


def jaw_shifts(kind: str, room_m: list[float] | None, params: PlannerParams = PlannerParams()) -> tuple[float, ...]:
    """``params.jaw_shifts_m`` of ``kind``, without the moves that leave the cut's estimated room."""
    if room_m is None:
        return params.jaw_shifts_m[kind]
    back, on = _inside(room_m, params.room_margin_m)
    return tuple(d for d in params.jaw_shifts_m[kind] if back <= d <= on)


def view_of(position: np.ndarray, frames: list) -> int:
    """Index of the view that sees world ``position`` farthest inside its image (for targets with no view;
    0 when none sees it)."""
    k = best_view(position, frames)
    return 0 if k is None else k


def replan_targets(plan) -> list:
    """Targets refused as ``collision`` in ``plan`` (a :class:`control.planner.Plan`) that made at least
    one cut: worth planning again once those cuts have removed wood. Not those blocked by a post, wire or
    the trunk (``arena/...`` geoms): no cut moves them."""
    from control.planner import COLLISION

    return [r.target for r in plan.refusals if r.reason == COLLISION and "arena/" not in r.detail] if plan.cuts else []


def merge_retry(first: CutAttempt, again: CutAttempt) -> CutAttempt:
    """One attempt record for a target tried twice: the second approach's record with the first one's
    contacts, time and limits (peak torque ratios, smallest margin, self-collision steps) added (the
    scoring judges both approaches), or the first one with the reason the
    second was refused."""
    if not again.executed:
        return dataclasses.replace(first, retry=f"refused: {again.reason}: {again.detail or ''}")
    phases = dict(first.phase_time_s or {})
    for k, v in (again.phase_time_s or {}).items():
        phases[k] = round(phases.get(k, 0.0) + v, 3)
    ratios = [r for r in (first.peak_torque_ratio, again.peak_torque_ratio) if r is not None]
    margins = [m for m in (first.min_joint_margin_rad, again.min_joint_margin_rad) if m is not None]
    touches = [n for n in (first.self_collisions, again.self_collisions) if n is not None]
    return dataclasses.replace(again, contacts=first.contacts + again.contacts, phase_time_s=dict(sorted(phases.items())),
                               sim_time_s=round(first.sim_time_s + again.sim_time_s, 4),
                               peak_torque_ratio=[max(r) for r in zip(*ratios)] if ratios else None,
                               min_joint_margin_rad=min(margins, default=None),
                               self_collisions=sum(touches) if touches else None,
                               retry=f"first approach {first.withheld or 'closed without cutting'}")
