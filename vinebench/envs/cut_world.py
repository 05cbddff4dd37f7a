"""The shared part of the environments: a vine, its ground-truth cuts as planner targets, the MuJoCo world.

Targets are the exact ground truth (:func:`vinebench.evaluation.ground_truth.gt_cuts`: position,
orientation wxyz with x = organ axis and z = approach toward +y, window), not perception's
output: the environments score the approach, not the pruning decision.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from control.planner_params import PlannerParams
from sim.spec import VineSpec

#: Generator overrides of the environments' default vine: one pruning region per side (2-3 cuts).
SMALL_VINE = {"regions_per_side": "1,1"}


def resolve_vine(vine: VineSpec | str | Path | None, vine_seed: int | None) -> VineSpec:
    """``vine`` (a spec or a ``vinebench.vine/1`` file) or, when None, the small generated vine of ``vine_seed`` (0)."""
    from sim.generator import generate
    from sim.spec import load_spec

    if isinstance(vine, VineSpec):
        return vine
    if vine is not None:
        return load_spec(vine)
    seed = 0 if vine_seed is None else int(vine_seed)
    if seed < 0:
        raise ValueError(f"vine_seed {seed}: seeds are non-negative")
    return generate(seed, overrides=SMALL_VINE)


def cut_targets(vine: VineSpec) -> tuple[list[dict[str, Any]], list]:
    """(ground-truth cuts sorted along the row, one :class:`control.planner.CutTarget` each, id ``gt{k}``)."""
    from control.planner import CutTarget
    from vinebench.evaluation.ground_truth import gt_cuts

    gt = sorted(gt_cuts(vine), key=lambda g: (float(g["position"][0]), int(g["organ"])))
    targets = []
    for k, g in enumerate(gt):
        organ = vine.organ(int(g["organ"]))
        d = 2.0 * organ.radius_at(float(g["s"]))
        targets.append(CutTarget(f"gt{k}", np.asarray(g["position"], float), np.asarray(g["orientation"], float), d,
                                 organ_id=organ.id, cut_s=float(g["s"])))
    return gt, targets


def vine_key(vine: VineSpec) -> str:
    """A text identifying the vine's content (for caches keyed by vine)."""
    return json.dumps(vine.to_dict(), sort_keys=True)


@dataclass
class CutWorld:
    """A vine's MuJoCo world with the robot and the trial's collision checks (``checks``:
    :func:`vinebench.sim_execution.planner_checks` with the default :class:`control.planner_params.PlannerParams`:
    no other organ in the jaw, the closing blade's sweep clear of kept wood and keeping its clearance from the
    cordon and the trellis, the shear's clearance off the approach); ``base_x``: platform start [m].

    Built once per environment; :meth:`restore` brings it back to its first state between episodes.
    """

    vine: VineSpec
    sim_world: Any  # vinebench.sim_execution.SimWorld
    #: :class:`control.planner.Planner` keyword arguments: the collision, tool-pose and transfer checks
    checks: dict[str, Any]
    base_x: float
    geom_rest: tuple[np.ndarray, ...] = ()  # the geom fields a cut changes (sim.cutting._make_inert), as built

    @classmethod
    def build(cls, vine: VineSpec, robot: str, rng: np.random.Generator, tool=None) -> "CutWorld":
        """Arena looks from ``rng``; the arm carrying ``tool`` (:class:`control.tool_spec.ToolSpec`, None: the
        default shear) at home, the platform at the cordon's centre (as in a trial)."""
        from vinebench.sim_execution import build_sim_world, planner_checks

        x = float(np.mean(vine.main_cordon.points[:, 0]))
        world = build_sim_world(vine, robot, rng, x, tool)
        m = world.model
        rest = (m.geom_contype.copy(), m.geom_conaffinity.copy(), m.geom_matid.copy(), m.geom_rgba.copy())
        return cls(vine, world, planner_checks(world, PlannerParams()), x, rest)

    def restore(self) -> None:
        """Cut parts back, physics reset, the arm at home and the platform at :attr:`base_x`."""
        import mujoco

        from sim.cutting import ShearCutter

        w = self.sim_world
        m = w.model
        m.geom_contype[:], m.geom_conaffinity[:], m.geom_matid[:], m.geom_rgba[:] = self.geom_rest
        w.cutter = w.monitor.cutter = w.trigger.cutter = ShearCutter.from_scene(w.scene, w.robot.tool)
        mujoco.mj_resetData(m, w.data)
        w.sim.reset(w.robot.q_home, self.base_x)
        w.monitor.take()

