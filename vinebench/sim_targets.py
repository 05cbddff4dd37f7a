"""From pruning cuts to the controller's targets, the part only a simulator can do.

Simulator-only: these read the vine spec (what a cut removes, by ``sim.cutting.removed_by_cut`` on
the cut's simulation-labelled organ; the exact ground-truth cuts) or the MuJoCo world (whether a jaw
is clear). A real robot would estimate the same from its plant model; the perception-only part of the
adapter is :mod:`vinebench.cut_targets`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from control.planner_params import PlannerParams
from pruning.cut_request import CutRequest
from vinebench.attempts import CutAttempt, TargetRecord
from sim.spec import VineSpec
from vinebench.cut_targets import cut_kind, facing_arm, jaw_shifts, on_cordon, slides, view_of


def ground_truth_targets(vine: VineSpec, gt: list[dict]) -> list[CutRequest]:
    """The ground-truth cuts as pruning cuts for ``--targets ground_truth``: the exact point, pose,
    diameter and organ direction, and as the cut's room (``room_m``, [back, on] [m] along the organ
    from the point) its exact window, so the fallback points spread over the window as a pipeline
    cut's spread over its estimated room (an empty window gives none)."""
    out = []
    for g in gt:
        organ = vine.organ(g["organ"])
        w, s = g.get("window"), float(g["s"])
        room = ([round(float(w["s_min"]) - s, 5), round(float(w["s_max"]) - s, 5)]
                if w is not None and w.get("organ", g["organ"]) == g["organ"] else None)
        out.append(dataclasses.replace(CutRequest.from_json(g), item=None, diameter_m=2 * organ.radius_at(s),
                                       along=tuple(organ.tangent_at(s).tolist()),
                                       room_m=None if room is None else tuple(room)))
    return out


def plan_removal(vine: VineSpec, cuts: list[CutRequest]) -> tuple[set[int], dict[int, float]]:
    """What the planned cuts remove: (organs removed whole, organ id -> arc length [m] beyond which it goes).

    Wood the plan removes anyway is no obstacle: the shear may touch and push it, and closing on it
    along with a target is what a pruner does. Each cut is placed on its (simulation-labelled)
    organ by projecting its point; :func:`sim.cutting.removed_by_cut` says what falls off.
    """
    from sim.cutting import removed_by_cut

    whole: set[int] = set()
    beyond: dict[int, float] = {}
    for c in cuts:
        if c.organ is None:
            continue
        organ_id = int(c.organ)
        s = float(vine.organ(organ_id).project(c.position)[0])
        organs, _ = removed_by_cut(vine, organ_id, s)
        whole |= organs
        if organ_id not in organs:
            beyond[organ_id] = min(s, beyond.get(organ_id, np.inf))
    return whole, {o: s for o, s in beyond.items() if o not in whole}


def removal_order(vine: VineSpec, cuts: list[CutRequest]):
    """A planner ``order_key``: cuts that take off more buds first (whole canes before spur cuts in
    their region), so later approaches do not push wood that is to go anyway. Target ids are ``cut{i}``."""
    from sim.cutting import removed_by_cut

    size: dict[str, int] = {}
    for i, c in enumerate(cuts):
        if c.organ is not None:
            organ = vine.organ(int(c.organ))
            size[f"cut{i}"] = len(removed_by_cut(vine, organ.id, float(organ.project(c.position)[0]))[1])
    return lambda target: -size.get(target.id, 0)


def plan_targets(cuts: list[CutRequest], models: list, frames: list, instances: list[list], world,
             params: PlannerParams = PlannerParams()) -> tuple[list, list[CutAttempt], dict[str, float]]:
    """Planner targets for the pruning cuts: (targets, refusals as attempt records, moves [m] by target id).

    ``models``, ``frames``, ``instances``: per pruning view; a cut's ``view`` says which one it came from.

    Targets on the perceived main cordon are refused as damaging. Wood the other cuts remove
    (:func:`plan_removal`, from each cut's farthest fallback point: :func:`farthest_removal`) may be
    touched and may be in the jaw (``touch_ok``, ``touch_beyond``); organs cut clean at their base may be in
    the jaw (``jaw_ok``) but are touched only beyond their cut. A target with another organ between the blades
    is moved along its organ to the first clear spot (``params.jaw_shifts_m``); if none is clear it
    stays, and the planner's jaw check refuses it.
    """
    from control.planner import CutTarget
    from vinebench.sim_execution import jaw_clear_target

    view = [int(c.view) if c.view is not None else view_of(c.position, frames) for c in cuts]
    on_main = [(c.item is not None and models[k].item(c.item).organ_type == "main_cordon")
               or on_cordon(frames[k], instances[k], c.position) for c, k in zip(cuts, view)]
    near, clean = _removed_wood_of(world.scene.vine, [c for c, bad in zip(cuts, on_main) if not bad])
    targets, refused, moved = [], [], {}
    for i, c in enumerate(cuts):
        item = models[view[i]].item(c.item) if c.item is not None else None
        diameter = float(item.thickness_m) if item is not None and item.thickness_m else float(c.diameter_m or 0.0)
        pos = c.position
        tid = f"cut{i}"
        own = c.organ
        kind = cut_kind(c.rule or "")
        touch_ok, jaw_ok, touch_beyond = _touch_sets(world.scene.vine, c, pos, near, clean)
        target = CutTarget(tid, pos, facing_arm(c.orientation_wxyz), diameter, organ_id=own,
                           touch_ok=touch_ok, jaw_ok=jaw_ok, touch_beyond=touch_beyond)
        if on_main[i]:
            refused.append(CutAttempt.refused(i, TargetRecord.of(target), "damaging", "the target lies on the main cordon"))
            continue
        # the organ's direction at the cut (pruning's "along"); a cut without one: its item's chord, which
        # on a curving cane can miss the direction at its base by as much as 40 deg
        along = np.asarray(c.along if c.along is not None else (0.0, 0.0, 0.0), float)
        if c.along is None and item is not None and item.origin_3d is not None and item.endpoint_3d is not None:
            along = np.asarray(item.endpoint_3d, float) - np.asarray(item.origin_3d, float)
        if np.linalg.norm(along) > 1e-6:
            unit = along / np.linalg.norm(along)
            room = c.room_m
            clear = jaw_clear_target(world, target, unit, jaw_shifts(kind, room, params), params.jaw_margin_m)
            shift = 0.0
            if clear is not None and clear is not target:
                shift = float(np.dot(clear.position - target.position, unit))
                moved[tid] = round(abs(shift), 4)
                target = clear
            room = None if room is None else [room[0] - shift, room[1] - shift]
            target = dataclasses.replace(target, alternatives=tuple(
                tuple(float(v) for v in target.position + d * unit) for d in slides(kind, room, params)))
        if own is not None:  # the wood the cut keeps at least: the moves to and from it keep off it
            organ = world.scene.vine.organ(int(own))
            target = dataclasses.replace(target, cut_s=round(min(float(organ.project(np.asarray(p, float))[0])
                                                                 for p in (target.position, *target.alternatives)), 6))
        targets.append(target)
    return farthest_removal(world.scene.vine, cuts, targets), refused, moved


def _removed_wood_of(vine: VineSpec, cuts: list[CutRequest]) -> tuple[list[tuple[int, float]], set[int]]:
    """What ``cuts`` (none on the cordon, each at the point to count from) remove, as ``touch_beyond``
    pairs for every target (``(organ, -1)``: the whole organ), and the organs they cut clean at their base."""
    removed, beyond = plan_removal(vine, cuts)
    # In the jaw only organs cut at their own base: an organ the plan removes by cutting its parent is
    # kept when that cut is refused, and a wrong plan must not turn into a cut of wood the vine keeps
    # (allowing all removed wood in the jaw made more damaging cuts on development vines).
    clean = {int(c.organ) for c in cuts if c.cut_type == "clean" and c.organ is not None}
    return sorted([(o, -1.0) for o in removed] + list(beyond.items())), clean


def _touch_sets(vine: VineSpec, cut: CutRequest, position: np.ndarray, near: list[tuple[int, float]],
                clean: set[int]) -> tuple[tuple[int, ...], tuple[int, ...], tuple[tuple[int, float], ...]]:
    """(``touch_ok``, ``jaw_ok``, ``touch_beyond``) of ``cut`` made at ``position`` [m, world], from
    :func:`_removed_wood_of`. The organs cut clean at their base may lie in the jaw (``jaw_ok``), but are
    touched only beyond their cut (``near``): their stub stays, and the scoring counts pressing it as
    pressing a kept cane."""
    from sim.cutting import removed_by_cut

    own = cut.organ
    ok: set[int] = set()
    if (cut.rule or "").endswith(":parent") and own is not None:
        # what this very cut takes off (the organs beyond it on the parent) goes with it: in its jaw and touched
        organ = vine.organ(int(own))
        ok |= removed_by_cut(vine, organ.id, float(organ.project(np.asarray(position, float))[0]))[0] - {organ.id}
    jaw = {o for o in clean if o != own} - ok
    return tuple(sorted(ok)), tuple(sorted(jaw)), tuple((o, s) for o, s in near if o != own)


def farthest_removal(vine: VineSpec, cuts: list[CutRequest], targets: list) -> list:
    """``targets`` whose ``touch_beyond`` (and a parent cut's ``touch_ok``) count as removed only the wood
    beyond the farthest point each cut may be made at: its point or a fallback point (``alternatives``).

    The plan is made once, before any cut, so an approach planned past a neighbour's stub cannot know
    where on its window that neighbour's cut will land; wood up to the farthest fallback point may stay
    (a base-bud cut made a cm up its window keeps the first bud, and the next cut's approach, planned as
    if that bud went, presses into it at tens of N). The scoring counts all of a window as kept."""
    far: list[CutRequest | None] = []  # per target its cut at its farthest point (None: no organ)
    for t in targets:
        c = cuts[int(t.id[3:])]
        if c.organ is None:
            far.append(None)
            continue
        organ = vine.organ(int(c.organ))
        points = [np.asarray(t.position, float), *(np.asarray(a, float) for a in t.alternatives)]
        farthest = max(points, key=lambda p: float(organ.project(p)[0]))
        far.append(dataclasses.replace(c, position_m=tuple(float(v) for v in farthest)))
    near, clean = _removed_wood_of(vine, [c for c in far if c is not None])
    out = []
    for t, c in zip(targets, far):
        if c is None:
            out.append(t)
            continue
        touch_ok, jaw_ok, touch_beyond = _touch_sets(vine, c, c.position, near, clean)
        out.append(dataclasses.replace(t, touch_ok=touch_ok, jaw_ok=jaw_ok, touch_beyond=touch_beyond))
    return out


def withheld_targets(targets: list, plan, attempts: list[CutAttempt], force_limit_n: float) -> list:
    """Of the requested ``targets``, those whose attempt in ``plan`` cut nothing, withheld (a neighbour
    pushed into the jaw, the shear left open) or closed on no wood (the arm pushed off its line, the
    target off its organ's axis), without pressing kept wood or the trellis harder than
    ``force_limit_n`` [N]: worth a second approach from another rotation about the organ
    (``CutTarget.avoid_angles``), with their fallback points. One that pressed harder has failed
    already (vinebench.scoring), and coming back would only hide that; pressing the target's own
    organ or wood the plan removes anyway (``touch_ok``, ``touch_beyond``) harms nothing."""
    planned = {c.target.id: c for c in plan.cuts}
    by_id = {t.id: t for t in targets}
    out = []
    for a in attempts:
        cut = planned.get(a.target.id)
        if cut is None or not cut_nothing_harmlessly(a, by_id[cut.target.id], force_limit_n):
            continue
        t = by_id[cut.target.id]
        out.append(dataclasses.replace(t, avoid_angles=(*t.avoid_angles, cut.angle)))
    return out


def cut_nothing_harmlessly(attempt: CutAttempt, target, force_limit_n: float) -> bool:
    """Whether an executed ``attempt`` at ``target`` cut nothing (withheld, or closed on no wood) without
    pressing kept wood or the trellis harder than ``force_limit_n`` [N]: another approach may still make it.
    Not one that stalled: that wood is beyond the tool from any approach."""
    if not attempt.executed or (attempt.withheld is None and attempt.cuts) or attempt.stalled:
        return False
    return not any(c["peak_force_n"] > force_limit_n and not _removed_wood(target, c) for c in attempt.contacts)


def _removed_wood(target, contact: dict) -> bool:
    """Whether a contact of an attempt at ``target`` was with its own organ or wood the plan removes
    (the planner's rule, :func:`sim.robot.touch_rule`)."""
    if contact.get("with") != "vine" or contact.get("organ") is None:
        return False
    from sim.robot import touch_rule

    s = contact.get("s")  # [m] along the organ; unknown: taken at its base (excused only if all of it goes)
    return touch_rule(target)(int(contact["organ"]), 0.0 if s is None else float(s))
