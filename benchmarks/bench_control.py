"""Controller figures: IK solve time, ruckig plan time, computed-torque step time (controller
alone; controller + MuJoCo step in a bare world and in a vine scene) and the tracking error at the
cut over random cut poses. Plain script: ``python benchmarks/bench_control.py [--robot panda] [--cuts 8]``.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from control.computed_torque import ComputedTorque
from control.executor import ApproachGuard, Executor, StepInfo
from control.ik import solve_cut_pose, solve_pose
from control.model import load_robot_model
from control.planner import Planner, target_from_axes
from control.trajectory import Limits, point_to_point, time_line
from sim.robot import MujocoRobot, attach_robot


def _ms(f, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t) / n * 1e3


def _sim(name: str, vine_seed: int | None):
    if vine_seed is None:
        world = mujoco.MjSpec()
        world.option.timestep = 0.002
        world.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
        world.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5.0, 5.0, 0.1])
    else:
        from sim.generator import generate
        from sim.scene import build_world_spec

        world = build_world_spec(generate(vine_seed), np.random.default_rng(vine_seed))
    attach_robot(world, name, 0.0)
    model = world.compile()
    robot = load_robot_model(name)
    sim = MujocoRobot(model, mujoco.MjData(model), robot)
    sim.reset(robot.q_home, 0.0)
    return robot, sim


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--robot", default="panda")
    ap.add_argument("--cuts", type=int, default=8, help="random cut poses for the tracking error")
    args = ap.parse_args()
    robot = load_robot_model(args.robot)
    rng = np.random.default_rng(0)
    lo, hi = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)

    qs = [rng.uniform(lo, hi) for _ in range(50)]
    poses = [robot.tool_pose(q) for q in qs]
    near = [np.clip(q + rng.normal(0, 0.1, robot.nq), robot.q_lower, robot.q_upper) for q in qs]
    t = time.perf_counter()
    for T, q0 in zip(poses, near):
        solve_pose(robot, T, q0)
    print(f"{args.robot}: IK solve, warm start (0.1 rad away): {(time.perf_counter() - t) / len(poses) * 1e3:.2f} ms")
    mount = robot.info.mount
    cut_T = np.linalg.inv(mount.world_from_base(0.0)) @ target_from_axes("c", [0.1, 0.0, 1.1], [1, 0, 0.4], [0, 1, 0], 0.01).pose()
    print(f"{args.robot}: cut pose over the free rotation (14 candidates): "
          f"{_ms(lambda: solve_cut_pose(robot, cut_T, robot.q_home), 5):.1f} ms")

    limits = Limits.of(robot)
    pairs = [(rng.uniform(lo, hi), rng.uniform(lo, hi)) for _ in range(50)]
    t = time.perf_counter()
    durs = [point_to_point(a, b, limits, 0.002).duration for a, b in pairs]
    print(f"{args.robot}: ruckig point-to-point plan + 2 ms sampling: {(time.perf_counter() - t) / 50 * 1e3:.2f} ms "
          f"(mean motion {np.mean(durs):.2f} s)")

    law = ComputedTorque(robot)
    q, dq = robot.q_home, np.zeros(robot.nq)
    print(f"{args.robot}: computed-torque law (RNEA + PD): {_ms(lambda: law.torque(q, dq, q, dq, dq), 2000) * 1e3:.1f} us")
    guard = ApproachGuard()
    step_info = StepInfo(0.0, near[0], dq, qs[0], dq, "approach", dq)  # far from its reference: both checks run
    print(f"{args.robot}: collision reflex check per approach step (torque demand and tool deviation): "
          f"{_ms(lambda: guard.tripped(robot, step_info), 2000) * 1e3:.1f} us")

    for label, seed in (("bare world", None), ("vine scene seed 0", 0)):
        _, sim = _sim(args.robot, seed)

        def step():
            qm, dqm = sim.read()
            sim.command_torque(law.torque(qm, dqm, robot.q_home, dq, dq))
            sim.step()

        print(f"{args.robot}: control step + MuJoCo step ({label}): {_ms(step, 1000) * 1e3:.1f} us "
              f"(real-time factor at 500 Hz: {2.0 / _ms(step, 500):.1f}x)")

    _, sim = _sim(args.robot, None)
    ex = Executor(robot, sim)
    planner = Planner(robot, rng=np.random.default_rng(0))
    errs = []
    t_plan = 0.0
    for i in range(args.cuts):
        tgt = target_from_axes(f"c{i}", [rng.uniform(-0.4, 0.4), rng.uniform(-0.03, 0.03), rng.uniform(0.85, 1.35)],
                               rng.normal(size=3) * [1.0, 0.2, 1.0], [0.0, 1.0, 0.0], 0.01)
        t0 = time.perf_counter()
        cut = planner.plan_at(tgt, 0.0)
        t_plan += time.perf_counter() - t0
        if not hasattr(cut, "q_cut"):
            print(f"  cut {i}: refused ({cut.reason}: {cut.detail})")
            continue
        qm, _ = sim.read()
        ex.follow(point_to_point(qm, cut.q_pre, limits, sim.control_dt))
        ex.follow(time_line(cut.approach, limits, sim.control_dt))
        errs.append(float(np.linalg.norm(sim.tool_pose()[:3, 3] - tgt.position)))
        ex.follow(time_line(cut.approach, limits, sim.control_dt).reversed())
    e = np.array(errs) * 1e3
    print(f"{args.robot}: planning one cut (IK + pre-cut + approach line): {t_plan / args.cuts * 1e3:.0f} ms")
    print(f"{args.robot}: tracking error at the cut over {len(errs)} random cuts (MuJoCo tool body vs target): "
          f"mean {e.mean():.3f} mm, max {e.max():.3f} mm")


if __name__ == "__main__":
    main()
