"""Contracts of the controller side (no MuJoCo): kinematic source, IK, trajectories, planner refusals."""

from __future__ import annotations

import numpy as np
import pytest

from control.description import SHEAR, robot_urdf
from control.ik import solve_cut_pose, solve_from, pose_error
from control.model import load_robot_model
from control.planner import (COLLISION, INSUFFICIENT_FORCE, UNREACHABLE, Planner, order_cuts, precedence_order,
                             target_from_axes)
from control.planner_params import PlannerParams
from control.robots import ROBOTS, RobotError, robot_info
from control.trajectory import Limits, line_path, point_to_point, time_line

ROBOT_NAMES = sorted(ROBOTS)


@pytest.fixture(scope="module", params=ROBOT_NAMES)
def robot(request):
    return load_robot_model(request.param)


def _box(robot):
    return np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)


def test_unknown_robot_names_the_known_ones():
    with pytest.raises(RobotError, match="panda"):
        robot_info("kuka")


def test_generated_urdf_has_shear_instead_of_gripper_and_absolute_meshes():
    text = robot_urdf("panda")
    assert "panda_hand" not in text and "leftfinger" not in text
    assert 'name="shear_joint"' in text and 'name="tool"' in text
    assert "package://" not in text and ".dae" not in text
    assert 'fusestatic="false"' in text


def test_the_default_shear_matches_the_issue():
    """A 25 mm bypass shear of about 0.4 kg that cuts 20 mm wood of typical strength (the middle of the
    cultivar range), as the fixed 20 mm capacity it replaces did, but not of the hardest."""
    from control.tool_spec import CULTIVAR_STRENGTH_N_PER_MM2

    lo, hi = CULTIVAR_STRENGTH_N_PER_MM2
    assert SHEAR.name == "bypass25" and SHEAR.kind == "bypass"
    assert SHEAR.jaw_opening_m == pytest.approx(0.025)
    assert SHEAR.can_cut(0.020, (lo + hi) / 2) and not SHEAR.can_cut(0.020, hi)
    assert 0.3 <= SHEAR.mass_kg <= 0.5


def test_ik_reaches_random_reachable_tool_poses_within_1mm_1deg(robot):
    rng = np.random.default_rng(7)
    lo, hi = _box(robot)
    starts = [robot.q_home] + [rng.uniform(lo, hi) for _ in range(10)]
    for _ in range(20):
        target = robot.tool_pose(rng.uniform(lo, hi))
        res = solve_from(robot, target, starts)
        dp, dr = pose_error(robot, res.q, target)
        assert res.success and dp <= 1e-3 and dr <= np.deg2rad(1.0), (dp, dr)
        assert robot.within_limits(res.q, -1e-9)


def test_the_ik_step_is_pink_solve_ik_value_for_value(robot):
    """control.ik hands pink's QP to DAQP itself (qp_velocity) and reads the pose error from the kinematics
    the step ran: the velocities are pink.solve_ik's exactly, and a solve's errors are pose_error's."""
    import pink
    import pinocchio as pin
    from pink.limits import ConfigurationLimit
    from pink.tasks import FrameTask, PostureTask

    from control.description import TOOL_LINK
    from control.ik import qp_velocity, solve_pose

    rng = np.random.default_rng(5)
    lo, hi = _box(robot)
    limit = ConfigurationLimit(robot.model, config_limit_gain=0.6)
    for _ in range(10):
        q, q0 = rng.uniform(lo, hi), rng.uniform(lo, hi)
        target = robot.tool_pose(rng.uniform(lo, hi))
        conf = pink.Configuration(robot.model, robot.model.createData(), q)
        task = FrameTask(TOOL_LINK, position_cost=1.0, orientation_cost=0.3)
        task.set_target(pin.SE3(target[:3, :3].copy(), target[:3, 3].copy()))
        posture = PostureTask(cost=1e-6)
        posture.set_target(q0)
        ours = qp_velocity(conf, (task, posture), limit, 0.05)
        theirs = pink.solve_ik(conf, [task, posture], 0.05, solver="daqp", limits=[limit], safety_break=False)
        assert np.array_equal(ours, theirs)
        res = solve_pose(robot, target, q0)
        assert (res.position_error, res.rotation_error) == pose_error(robot, res.q, target)


def test_cut_pose_uses_free_rotation_about_the_organ_axis(robot):
    mount = robot.info.mount
    T = target_from_axes("c", [0.1, 0.0, 1.1], [1, 0, 1], [0, 1, 0], 0.01).pose()
    base_T = np.linalg.inv(mount.world_from_base(0.0)) @ T
    sol = solve_cut_pose(robot, base_T, robot.q_home)
    assert sol is not None and sol.ik.success
    got = mount.world_from_base(0.0) @ robot.tool_pose(sol.ik.q)
    assert np.linalg.norm(got[:3, 3] - T[:3, 3]) < 1e-3
    # The blade-plane normal (tool x) stays on the organ axis (up to sign); z is free in that plane.
    assert abs(got[:3, 0] @ T[:3, 0]) > np.cos(np.deg2rad(1.0))


def test_the_planners_short_ik_stall_test_finds_the_same_cut_poses(robot):
    """The cut-pose search abandons a stalled IK after PlannerParams.cut_pose_stall_iter iterations, not STALL_ITER: on cut
    targets in front of the arm it finds the same rotations, with the same joint solutions except where the
    full test went on with a start the short one gave up (then the short one's next start solved the pose)."""
    from control.ik import cut_pose_candidates
    from control.planner_params import PlannerParams

    mount = robot.info.mount
    rng = np.random.default_rng(11)
    lo, hi = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
    seeds = [rng.uniform(lo, hi) for _ in range(4)]
    for point, axis in (([0.1, 0.0, 1.1], [1, 0, 1]), ([-0.2, 0.05, 1.0], [0, 0, 1]), ([0.3, -0.05, 1.2], [1, 0, 0.3])):
        T = np.linalg.inv(mount.world_from_base(0.0)) @ target_from_axes("c", point, axis, [0, 1, 0], 0.01).pose()
        full = cut_pose_candidates(robot, T, robot.q_home, seeds=seeds)  # solve_pose's own stall test
        short = cut_pose_candidates(robot, T, robot.q_home, seeds=seeds, stall_iter=PlannerParams.cut_pose_stall_iter)
        assert short, "the short stall test found no pose"
        assert {(c.angle, c.flip) for c in short} == {(c.angle, c.flip) for c in full}
        for c in short:
            twin = next(f for f in full if (f.angle, f.flip) == (c.angle, c.flip))
            assert c.ik.success
            if twin.ik.iterations <= PlannerParams.cut_pose_stall_iter:
                assert np.allclose(c.ik.q, twin.ik.q, atol=1e-9)


def count_ik_solves(monkeypatch) -> list[int]:
    """``[n]``: the control.ik.solve_from calls made from now on (cut_pose_candidates calls it by module name)."""
    import control.ik as ik

    calls = [0]
    solve_from = ik.solve_from

    def counted(*a, **kw):
        calls[0] += 1
        return solve_from(*a, **kw)

    monkeypatch.setattr(ik, "solve_from", counted)
    return calls


def test_the_cut_pose_memo_gives_the_same_candidates_without_solving_again(robot, monkeypatch):
    """A planner plans refused cuts a second time: with the memo, the same pose is answered from the first
    solve, with the same candidates as a fresh search, and a new pose is still solved."""
    import control.ik as ik

    T = np.linalg.inv(robot.info.mount.world_from_base(0.0)) @ target_from_axes(
        "c", [0.1, 0.0, 1.1], [1, 0, 1], [0, 1, 0], 0.01).pose()
    memo: dict = {}
    first = ik.cut_pose_candidates(robot, T, robot.q_home, memo=memo)
    assert first and len(memo) == 2 * 7  # both blade orientations at each default angle
    calls = count_ik_solves(monkeypatch)
    again = ik.cut_pose_candidates(robot, T, robot.q_home, memo=memo)
    assert calls[0] == 0
    fresh = ik.cut_pose_candidates(robot, T, robot.q_home)
    assert calls[0] == 14
    for a, b in zip(again, fresh, strict=True):
        assert (a.angle, a.flip) == (b.angle, b.flip) and np.array_equal(a.ik.q, b.ik.q)
    moved = T.copy()
    moved[:3, 3] += [0.0, 0.0, 0.01]
    ik.cut_pose_candidates(robot, moved, robot.q_home, memo=memo)
    assert calls[0] == 28 and len(memo) == 28


def test_ruckig_trajectories_stay_within_limits(robot):
    rng = np.random.default_rng(3)
    lo, hi = _box(robot)
    limits = Limits.of(robot, velocity_scale=1.0, acceleration_scale=1.0)
    for _ in range(5):
        q0, q1 = rng.uniform(lo, hi), rng.uniform(lo, hi)
        traj = point_to_point(q0, q1, limits, 0.002)
        assert limits.respected_by(traj)
        np.testing.assert_allclose(traj.q[0], q0, atol=1e-9)
        np.testing.assert_allclose(traj.q[-1], q1, atol=1e-9)
        # Jerk by finite differences of the sampled acceleration.
        jerk = np.diff(traj.ddq, axis=0) / 0.002
        assert np.all(np.abs(jerk) <= limits.j * 1.01 + 1e-6)


def test_straight_approach_keeps_the_tool_on_the_line_within_limits(robot):
    T1 = robot.tool_pose(robot.q_home)
    T0 = T1.copy()
    T0[:3, 3] -= 0.08 * T1[:3, 2]
    limits = Limits.of(robot)
    path = line_path(robot, robot.q_home, T0, T1)
    traj = time_line(path, limits, 0.002)
    assert limits.respected_by(traj)
    p0, d = T0[:3, 3], T1[:3, 2]
    for q in traj.q[:: 50]:
        p = robot.tool_pose(q)[:3, 3]
        off = (p - p0) - d * ((p - p0) @ d)
        assert np.linalg.norm(off) < 1e-3


def test_a_slow_stretch_caps_the_speed_next_to_the_cut_and_nowhere_else():
    """slowed_end_profile: rest to rest over the whole length, never backwards, within slow_speed over the
    last slow_length, at the fast profile's speed before it; no stretch gives scalar_profile exactly."""
    from control.trajectory import scalar_profile, slowed_end_profile

    dt, L = 0.002, 0.08
    fast = scalar_profile(L, 0.25, 2.0, 20.0, dt)
    for slow_length, slow_speed in ((0.02, 0.1), (0.03, 0.05), (0.079, 0.1)):
        prof = slowed_end_profile(L, 0.25, 2.0, 20.0, dt, slow_length, slow_speed)
        s, v = prof.q[:, 0], prof.dq[:, 0]
        assert s[0] == 0.0 and abs(s[-1] - L) < 1e-9 and v[0] == 0.0 and abs(v[-1]) < 1e-9
        assert np.all(np.diff(s) >= -1e-12) and np.all(v >= -1e-9)
        assert np.max(v[s >= L - slow_length + 1e-9]) <= slow_speed + 1e-9
        assert np.max(v) <= 0.25 + 1e-9 and prof.duration >= fast.duration
    longer = slowed_end_profile(L, 0.25, 2.0, 20.0, dt, 0.02, 0.1)
    assert np.max(longer.dq[:, 0]) > 0.2  # the free stretch still runs fast
    for none in ((0.0, 0.1), (0.02, 0.25), (0.02, 0.3)):
        same = slowed_end_profile(L, 0.25, 2.0, 20.0, dt, *none)
        assert np.array_equal(same.q, fast.q) and np.array_equal(same.t, fast.t)


def test_a_cut_motions_near_wood_stretch_slows_the_end_of_the_approach_and_the_start_of_the_retreat(robot):
    """CutMotion.line: the tool's speed along the line stays within near_wood_speed over the near_wood_m
    next to the cut pose, on the way in and (run reversed) on the way out; the joints stay within limits."""
    from control.executor import CutMotion

    T1 = robot.tool_pose(robot.q_home)
    T0 = T1.copy()
    T0[:3, 3] -= 0.08 * T1[:3, 2]
    path = line_path(robot, robot.q_home, T0, T1)
    limits, dt = Limits.of(robot, 1.0, 1.0), 0.002
    motion = CutMotion(approach_speed=0.25, approach_accel=2.0, retreat_speed=0.5, retreat_accel=3.0,
                       near_wood_m=0.02, near_wood_speed=0.1)

    def tool_speed_and_distance(traj):
        p = np.array([robot.tool_pose(q)[:3, 3] for q in traj.q])
        speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
        return speed, np.linalg.norm(p[1:] - T1[:3, 3], axis=1)

    for traj in (motion.line(path, limits, dt), motion.line(path, limits, dt, retreat=True).reversed()):
        assert limits.respected_by(traj)
        speed, to_cut = tool_speed_and_distance(traj)
        assert np.max(speed[to_cut < 0.02 - 1e-3]) <= 0.1 * 1.03
        assert np.max(speed[to_cut > 0.03]) > 0.15
    plain = CutMotion(approach_speed=0.25, approach_accel=2.0).line(path, limits, dt)
    assert motion.line(path, limits, dt).duration > plain.duration


def test_the_time_optimal_bound_is_never_above_a_motion_and_equals_one_planned_at_full_limits(robot):
    """time_optimal_s (ruckig at the arm's full limits through the same waypoints) against the motion's
    own duration: below it for every scaled move, equal (to the control period's rounding) at full limits."""
    from control.trajectory import time_optimal_line, time_optimal_segment

    rng = np.random.default_rng(5)
    lo, hi = _box(robot)
    full, dt = Limits.full(robot), 0.002
    for scales in ((1.0, 1.0, 1.0), (0.8, 0.5, None), (0.3, 0.1, 0.05), (1.0, 0.2, 1.0)):
        limits = Limits.of(robot, *scales)
        for _ in range(4):
            q0, q1 = rng.uniform(lo, hi), rng.uniform(lo, hi)
            bound = time_optimal_segment(q0, q1, full)
            took = point_to_point(q0, q1, limits, dt).duration
            assert 0.0 < bound <= took + 1e-9
            if scales == (1.0, 1.0, 1.0):
                assert took - bound < dt
    assert time_optimal_segment(robot.q_home, robot.q_home, full) == 0.0
    T1 = robot.tool_pose(robot.q_home)
    T0 = T1.copy()
    T0[:3, 3] -= 0.08 * T1[:3, 2]
    path = line_path(robot, robot.q_home, T0, T1)
    bound = time_optimal_line(path, full)
    for speed in (0.05, 0.25, 2.0):  # the tool speed limits the line long before the joints do
        assert 0.0 < bound <= time_line(path, Limits.of(robot, 1.0, 1.0), dt, speed=speed, accel=5.0).duration


def test_unreachable_target_is_reported_unreachable(robot):
    far = target_from_axes("far", [0.0, 1.2, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    plan = Planner(robot, rng=np.random.default_rng(0)).plan([far])
    assert not plan.cuts
    assert [(r.target.id, r.reason) for r in plan.refusals] == [("far", UNREACHABLE)]


def test_a_target_beyond_the_tool_even_in_the_softest_wood_is_refused_as_insufficient_force(robot):
    """The planner refuses only what is certain to fail: wood thicker than the opening, or needing more
    than the tool's force at the low end of the cultivar range; a 22 mm cane that soft wood allows is tried."""
    thick = target_from_axes("thick", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.026)
    hard = target_from_axes("hard", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.024)
    plan = Planner(robot).plan([thick, hard])
    assert [(r.target.id, r.reason) for r in plan.refusals] == [("thick", INSUFFICIENT_FORCE), ("hard", INSUFFICIENT_FORCE)]
    assert "25 mm opening" in plan.refusals[0].detail and "4500 N" in plan.refusals[1].detail
    tried = Planner(robot).plan([target_from_axes("soft", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.022)])
    assert all(r.reason != INSUFFICIENT_FORCE for r in tried.refusals)


def test_colliding_target_is_refused_as_collision():
    robot = load_robot_model("panda")
    t = target_from_axes("c", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    plan = Planner(robot, collision_check=lambda q, x, tgt: "shear would touch post 3").plan([t])
    assert [r.reason for r in plan.refusals] == [COLLISION]
    assert "post 3" in plan.refusals[0].detail


def test_the_transfer_check_rules_the_moves_off_the_approach_and_only_those():
    """``Planner(transfer_check=...)`` checks the transfers, draw-backs and the way home; the cut pose and
    the straight approach keep ``collision_check``. A transfer check that refuses every move refuses the
    cut for want of a way from home, though its pose and approach are clear."""
    robot = load_robot_model("panda")
    t = target_from_axes("c", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01, organ_id=3)
    asked: dict[str, int] = {"cut": 0, "transfer": 0}

    def counting(kind):
        def check(q, x, tgt):
            asked[kind] += 1
            return None
        return check

    plan = Planner(robot, collision_check=counting("cut"), transfer_check=counting("transfer")).plan([t])
    assert len(plan.cuts) == 1 and asked["cut"] > 0 and asked["transfer"] > 0
    near = "robot/shear would pass within 1.0 mm of arena/post/0"
    plan = Planner(robot, transfer_check=lambda q, x, tgt: near).plan([t])
    assert [(r.reason, r.detail) for r in plan.refusals] == [(COLLISION, "no collision-free transfer from home to the pre-cut pose")]


def test_transfers_keep_off_the_wood_the_target_keeps_and_the_cut_does_not():
    """On the way to a pre-cut pose (and off it) the target's organ is wood like any other: only its part
    beyond ``cut_s`` may be touched. The approach and the cut pose still excuse the organ whole."""
    import dataclasses

    from sim.robot import touch_rule

    robot = load_robot_model("panda")
    t = target_from_axes("c", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01, organ_id=3, touch_beyond=((4, 0.05),),
                         cut_s=0.02)
    moving = t.in_transfer()
    assert moving.organ_id is None and (3, 0.02) in moving.touch_beyond and (4, 0.05) in moving.touch_beyond
    may = touch_rule(moving)
    assert not may(3, 0.0) and not may(3, 0.0199) and may(3, 0.02) and may(3, 0.3) and not may(3, None)
    assert touch_rule(t)(3, 0.0) and touch_rule(t)(3, None)
    assert dataclasses.replace(t, cut_s=None).in_transfer() == dataclasses.replace(t, cut_s=None)

    stub = "robot/shear would touch vine/o3/s0"

    def kept_stub(q, x, tgt):  # the organ's first capsule (arc length 0) lies across every transfer
        return stub if tgt is not None and not touch_rule(tgt)(3, 0.0) and q[0] != robot.q_home[0] else None

    planner = Planner(robot, collision_check=kept_stub, self_collision=False)
    free = Planner(robot).plan([t]).cuts[0]
    assert planner.connect(robot.q_home, (), free.q_pre, (), 0.0, dataclasses.replace(t, cut_s=None)) == ()
    assert planner.connect(robot.q_home, (), free.q_pre, (), 0.0, t) is None
    plan = planner.plan([t])
    assert [(r.reason, r.detail) for r in plan.refusals] == [(COLLISION, "no collision-free transfer from home to the pre-cut pose")]


def test_the_routes_the_arm_takes_are_checked_finely_enough_to_meet_a_thin_obstacle():
    # A wire-thin slab across the joint that moves most on the way home -> pre-cut, lying midway
    # between two of the coarse search's samples: that search steps over it, the routes taken may not.
    robot = load_robot_model("panda")
    t = target_from_axes("c", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    free = Planner(robot).plan([t]).cuts[0]
    assert free.via == ()
    qa, qb = robot.q_home, free.q_pre
    j = int(np.argmax(np.abs(qb - qa)))
    n = int(np.ceil(abs(qb[j] - qa[j]) / PlannerParams.transfer_step_rad))
    assert n >= 4
    c = qa[j] + (qb[j] - qa[j]) * (n // 2 + 0.5) / n
    # Half-width 0.003 rad: more than half a fine step, so a fine sample lands in the slab; less than
    # half the coarse spacing in joint j (at least 0.01 rad), so the coarse samples straddle it.
    half = 0.6 * PlannerParams.executed_step_rad

    def wire(q, x, tgt):
        return "robot/shear_blade would touch arena/wire/cordon" if abs(q[j] - c) < half else None

    planner = Planner(robot, collision_check=wire)
    assert planner.segment_collision(qa, qb, 0.0, t) is None
    assert planner.segment_collision(qa, qb, 0.0, t, PlannerParams.executed_step_rad) is not None
    plan = planner.plan([t])
    for _, _, pts in plan.routes(robot.q_home):
        assert all(planner.segment_collision(a, b, 0.0, t, 1e-4) is None for a, b in zip(pts, pts[1:]))
    # Home lies on one side of the slab and every pose of the cut on the other: the cut is refused (with
    # the coarse check alone it was planned through the slab).
    assert [(r.reason, r.detail) for r in plan.refusals] == [(COLLISION, "no collision-free transfer to the pre-cut pose")]


def test_refused_square_cut_is_planned_with_the_blade_plane_tilted_within_the_limit():
    """A world where only blade planes more than 10 deg from square are clear: no plan square-only;
    with tilt_deg=(15,) a cut whose blade normal is 15 deg from the organ axis, approach line included."""
    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    base = robot.info.mount.world_from_base(0.0)

    def square_blocked(q, base_x, target):
        x = (base @ robot.tool_pose(q))[:3, 0]
        return "square cut blocked" if target is not None and abs(x[0]) > np.cos(np.deg2rad(10.0)) else None

    assert Planner(robot, collision_check=square_blocked).plan_at(t, 0.0).reason == COLLISION
    cut = Planner(robot, collision_check=square_blocked, tilt_deg=(15.0,)).plan_at(t, 0.0)
    tilt = np.rad2deg(np.arccos(abs(cut.tool_pose[:3, 0] @ np.array([1.0, 0.0, 0.0]))))
    assert tilt == pytest.approx(15.0, abs=0.2)
    assert np.linalg.norm(cut.tool_pose[:3, 3] - t.position) < 1e-3


def _cut_from_above():
    """A level cane at 1.2 m whose unweighted plan comes from above: (robot, target, the approach axis in
    the world of a configuration, that plan)."""
    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.2], [1, 0, 0], [0, 1, 0], 0.01)
    base = robot.info.mount.world_from_base(0.0)
    plain = Planner(robot).plan_at(t, 0.0)
    assert plain.tool_pose[2, 2] < 0.0, "the test needs the unweighted choice to come from above"
    return robot, t, (lambda q: (base @ robot.tool_pose(q))[:3, 2]), plain


def test_the_planner_prefers_a_roomy_cut_pose_and_falls_back_on_a_tight_one():
    """``clearance`` [m] below ``roomy_m`` wherever the approach axis points down (the shear coming
    from above): the planner takes a level or rising approach instead; when every pose is tight it
    still plans the cut."""
    robot, t, z_of, _ = _cut_from_above()
    down_is_tight = Planner(robot, clearance=lambda q, x, tg: 0.002 if z_of(q)[2] < 0.0 else 0.02)
    cut = down_is_tight.plan_at(t, 0.0)
    assert cut.tool_pose[2, 2] >= 0.0
    assert all(z_of(q)[2] >= 0.0 for q in cut.approach.q)
    all_tight = Planner(robot, clearance=lambda q, x, tg: 0.002).plan_at(t, 0.0)
    assert np.linalg.norm(all_tight.tool_pose[:3, 3] - t.position) < 1e-3


def test_the_planner_prefers_an_approach_that_pushes_no_removed_wood():
    """``plough_check`` reports removed wood wherever the approach axis points down: of the clear
    approaches the planner takes a level or rising one; when every approach would push removed wood it
    still plans the cut (that wood goes anyway), the same one as without the check."""
    robot, t, z_of, plain = _cut_from_above()
    from_above = Planner(robot, plough_check=lambda q, x, tg: "vine/o9/s0" if z_of(q)[2] < 0.0 else None)
    cut = from_above.plan_at(t, 0.0)
    assert cut.tool_pose[2, 2] >= 0.0
    assert all(z_of(q)[2] >= 0.0 for q in cut.approach.q)
    everywhere = Planner(robot, plough_check=lambda q, x, tg: "vine/o9/s0").plan_at(t, 0.0)
    assert np.allclose(everywhere.tool_pose, plain.tool_pose)


def test_a_cut_blocked_from_the_front_is_planned_from_the_side_with_side_deg():
    """Every approach within 70 deg of the requested one (+y) collides near the cut: refused with the
    default +-60 deg of rotation about the organ; planned with ``side_deg=(90,)``, square, at the point,
    unless another platform position has a way in from the front."""
    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)

    def front_blocked(q, base_x, target):
        T = robot.info.mount.world_from_base(base_x) @ robot.tool_pose(q)
        near = np.linalg.norm(T[:3, 3] - t.position) < 0.15
        return "shear would touch vine/o9/s0" if near and T[1, 2] > np.cos(np.deg2rad(70.0)) else None

    assert Planner(robot, collision_check=front_blocked).plan_at(t, 0.0).reason == COLLISION
    assert Planner(robot, collision_check=front_blocked, side_deg=(90.0,)).plan_at(t, 0.0, sides=False).reason == COLLISION
    cut = Planner(robot, collision_check=front_blocked, side_deg=(90.0,)).plan_at(t, 0.0)
    assert abs(cut.tool_pose[1, 2]) < 1e-3  # the approach lies across the requested one
    assert abs(cut.tool_pose[:3, 0] @ np.array([1.0, 0.0, 0.0])) > 1.0 - 1e-6  # still a square cut
    assert np.linalg.norm(cut.tool_pose[:3, 3] - t.position) < 1e-3
    planned = Planner(robot, collision_check=front_blocked, side_deg=(90.0,)).plan([t], 0.0)
    assert [c.target.id for c in planned.cuts] == ["t"] and not planned.refusals
    first_pass = Planner(robot, collision_check=front_blocked, side_deg=(90.0,)).plan([t], 0.0, sides=False)
    assert not first_pass.cuts and [r.reason for r in first_pass.refusals] == [COLLISION]

    def front_blocked_away_from_the_cut(q, base_x, target):
        return front_blocked(q, base_x, target) if abs(base_x - t.position[0]) > 1e-6 else None

    # plan() tries the platform's stop first and the target's own x second: a way in from the front
    # there beats a side approach from the stop
    cut = Planner(robot, collision_check=front_blocked_away_from_the_cut, side_deg=(90.0,)).plan([t], 0.0).cuts[0]
    assert cut.base_x == pytest.approx(t.position[0]) and cut.tool_pose[1, 2] > np.cos(np.deg2rad(70.0))


def test_a_fallback_cut_is_moved_back_towards_the_blocked_point_as_far_as_it_is_clear():
    """Fallback points 5 and 10 mm along the organ; every pose short of 7 mm collides. The first clear
    fallback is 10 mm; two halvings (``refine_steps``) find 7.5 mm. With clearance tight (2 mm, below
    ``roomy_m``) short of 9 mm, the 7.5 mm point has less room than the 10 mm one and is not taken."""
    import dataclasses

    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    t = dataclasses.replace(t, alternatives=((0.005, 0.0, 1.1), (0.010, 0.0, 1.1)))

    def tool_x(q, base_x):
        return (robot.info.mount.world_from_base(base_x) @ robot.tool_pose(q))[0, 3]

    def short_blocked(q, base_x, target):
        p = (robot.info.mount.world_from_base(base_x) @ robot.tool_pose(q))[:3, 3]
        near = np.linalg.norm(p - t.position) < 0.15
        return "shear would touch vine/o1/s3" if near and target is not None and p[0] < 0.007 else None

    def moved(planner: Planner) -> float:
        return float(planner.plan_at(t, 0.0).tool_pose[0, 3])

    assert moved(Planner(robot, collision_check=short_blocked)) == pytest.approx(0.010, abs=1e-4)
    assert moved(Planner(robot, collision_check=short_blocked, refine_steps=2)) == pytest.approx(0.0075, abs=1e-4)
    tight = Planner(robot, collision_check=short_blocked, refine_steps=2,
                    clearance=lambda q, x, tg: 0.002 if tool_x(q, x) < 0.009 else 0.02)
    assert moved(tight) == pytest.approx(0.010, abs=1e-4)


def test_avoided_rotations_about_the_organ_are_not_planned():
    import dataclasses

    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    first = Planner(robot).plan_at(t, 0.0)
    second = Planner(robot).plan_at(dataclasses.replace(t, avoid_angles=(first.angle + 2 * np.pi,)), 0.0)
    assert abs(np.angle(np.exp(1j * (second.angle - first.angle)))) > 0.1
    assert np.linalg.norm(second.tool_pose[:3, 3] - t.position) < 1e-3


def test_the_way_home_from_the_last_cut_may_touch_that_cuts_organ_as_the_way_in_may():
    """Wood of the target's organ within 12 cm of the cut (the pre-cut pose stands 8 cm back): an
    obstacle unless the check is for that target. The stop's last cut is planned, not refused for
    want of a way home."""
    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01, organ_id=5)

    def organ_near_the_cut(q, base_x, target):
        p = (robot.info.mount.world_from_base(base_x) @ robot.tool_pose(q))[:3, 3]
        near = np.linalg.norm(p - t.position) < 0.12
        return "shear would touch vine/o5/s0" if near and getattr(target, "organ_id", None) != 5 else None

    plan = Planner(robot, collision_check=organ_near_the_cut).plan([t], base_x0=0.0)
    assert [c.target.id for c in plan.cuts] == ["t"] and not plan.refusals


def test_a_target_blocked_where_asked_is_cut_at_its_first_clear_alternative():
    """Wood around the requested point (x < 5 mm here): the planner falls back on the points
    the pruning side accepts along the organ, in order, and keeps the orientation."""
    import dataclasses

    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    base = robot.info.mount.world_from_base(0.0)

    def blocked_near_origin(q, base_x, target):
        # wood at x < 5 mm within 3 cm of the requested point (transfers from home stay clear of it)
        p = (base @ robot.tool_pose(q))[:3, 3]
        near = np.linalg.norm(p - t.position) < 0.03
        return "shear would touch vine/o3/s0" if target is not None and near and p[0] < 0.005 else None

    assert Planner(robot, collision_check=blocked_near_origin).plan_at(t, 0.0).reason == COLLISION
    alt = dataclasses.replace(t, alternatives=((0.004, 0.0, 1.1), (0.008, 0.0, 1.1), (0.012, 0.0, 1.1)))
    cut = Planner(robot, collision_check=blocked_near_origin).plan_at(alt, 0.0)
    assert np.linalg.norm(cut.tool_pose[:3, 3] - [0.008, 0.0, 1.1]) < 1e-3
    assert abs(cut.tool_pose[:3, 0] @ np.array([1.0, 0.0, 0.0])) > np.cos(np.deg2rad(1.0))
    # Blocked at every point: refused as a collision, reported at the requested point.
    none_clear = dataclasses.replace(t, alternatives=((0.002, 0.0, 1.1), (0.004, 0.0, 1.1)))
    refusal = Planner(robot, collision_check=blocked_near_origin).plan_at(none_clear, 0.0)
    assert refusal.reason == COLLISION and np.allclose(refusal.target.position, t.position)


def test_a_blocked_target_is_cut_tilted_at_an_alternative_when_square_ones_collide_there():
    """Blocked at the requested point at every angle, and square at the alternatives: the planner
    tilts the blade plane at an alternative (a parent cut beside a fanning cane needs both)."""
    import dataclasses

    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    base = robot.info.mount.world_from_base(0.0)

    def blocked(q, base_x, target):
        T = base @ robot.tool_pose(q)
        near = np.linalg.norm(T[:3, 3] - t.position) < 0.03
        square = abs(T[0, 0]) > np.cos(np.deg2rad(10.0))
        if target is not None and near and (T[0, 3] < 0.005 or square):
            return "shear would touch vine/o3/s0"
        return None

    alt = dataclasses.replace(t, alternatives=((0.008, 0.0, 1.1),))
    assert Planner(robot, collision_check=blocked, tilt_deg=(15.0,)).plan_at(t, 0.0).reason == COLLISION
    cut = Planner(robot, collision_check=blocked, tilt_deg=(15.0,)).plan_at(alt, 0.0)
    assert np.linalg.norm(cut.tool_pose[:3, 3] - [0.008, 0.0, 1.1]) < 1e-3
    tilt = np.rad2deg(np.arccos(abs(cut.tool_pose[:3, 0] @ np.array([1.0, 0.0, 0.0]))))
    assert tilt == pytest.approx(15.0, abs=0.2)


def test_steep_tilts_come_last_after_every_fallback_point():
    """Only blade planes more than 20 deg from square are clear at the requested point: with
    ``steep_tilt_deg=(25,)`` it is cut there 25 deg from square; when a fallback point is clear square,
    that is cut instead (a square cut a little further along beats a steep one)."""
    import dataclasses

    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    base = robot.info.mount.world_from_base(0.0)

    def steep_only(q, base_x, target):
        T = base @ robot.tool_pose(q)
        at_point = np.linalg.norm(T[:3, 3] - t.position) < 0.03 and T[0, 3] < 0.005
        if target is not None and at_point and abs(T[0, 0]) > np.cos(np.deg2rad(20.0)):
            return "shear would touch vine/o3/s0"
        return None

    assert Planner(robot, collision_check=steep_only, tilt_deg=(15.0,)).plan_at(t, 0.0).reason == COLLISION
    cut = Planner(robot, collision_check=steep_only, tilt_deg=(15.0,), steep_tilt_deg=(25.0,)).plan_at(t, 0.0)
    tilt = np.rad2deg(np.arccos(abs(cut.tool_pose[:3, 0] @ np.array([1.0, 0.0, 0.0]))))
    assert tilt == pytest.approx(25.0, abs=0.2)
    assert np.linalg.norm(cut.tool_pose[:3, 3] - t.position) < 1e-3
    alt = dataclasses.replace(t, alternatives=((0.008, 0.0, 1.1),))
    cut = Planner(robot, collision_check=steep_only, tilt_deg=(15.0,), steep_tilt_deg=(25.0,)).plan_at(alt, 0.0)
    assert np.linalg.norm(cut.tool_pose[:3, 3] - [0.008, 0.0, 1.1]) < 1e-3
    assert abs(cut.tool_pose[0, 0]) > np.cos(np.deg2rad(1.0))


def test_a_tool_pose_the_shear_blocks_is_not_solved_again_from_another_platform_position(monkeypatch):
    """The shear touches wood at every pose of the target: from the second platform position plan() tries,
    the poses already found blocked are not solved again, and the refusal is the same. A block by an arm
    link (which moves with the platform) is solved again."""

    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)

    def blocked_by(body):
        def check(q, base_x, target):
            T = robot.info.mount.world_from_base(base_x) @ robot.tool_pose(q)
            near = target is not None and np.linalg.norm(T[:3, 3] - t.position) < 0.03
            return f"robot/{body} would touch vine/o3/s0" if near else None
        return check

    calls = count_ik_solves(monkeypatch)

    def solves(body, tool_blocked):
        calls[0] = 0
        plan = Planner(robot, collision_check=blocked_by(body), tool_blocked=tool_blocked).plan([t], 0.0)
        assert [r.reason for r in plan.refusals] == [COLLISION] and not plan.cuts
        return calls[0], plan.refusals[0].detail

    def shear_part(msg):
        return msg.startswith("robot/shear")

    plain, detail = solves("shear", None)
    memo, memo_detail = solves("shear", shear_part)
    assert memo < 0.75 * plain and memo_detail == detail
    assert solves("panda_link5", shear_part)[0] == solves("panda_link5", None)[0]


def test_a_refusal_explains_the_requested_pose_only(monkeypatch):
    """The shear's own check refuses every pose of a target, tilted and at its fallback points: the refusal
    is the one a planner without that check gives (the requested pose's first collision), and only the
    requested pose's rotations are solved to find it (two blade orientations at seven angles at most),
    not those of the tilted and fallback poses, whose refusals plan_at drops."""
    import dataclasses

    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    p = np.asarray(t.position, float)
    t = dataclasses.replace(t, alternatives=(tuple(p + [0.0, 0.0, 0.01]), tuple(p - [0.0, 0.0, 0.01])))
    msg = "robot/shear would touch vine/o3/s0"

    def near(T):
        return np.linalg.norm(T[:3, 3] - t.position) < 0.03

    def check(q, base_x, target):
        return msg if target is not None and near(robot.info.mount.world_from_base(base_x) @ robot.tool_pose(q)) else None

    def tool_check(T, target):
        return msg if near(T) else None

    calls = count_ik_solves(monkeypatch)
    plain = Planner(robot, collision_check=check, tilt_deg=(15.0,)).plan_at(t, 0.0)
    calls[0] = 0
    alone = Planner(robot, collision_check=check, tool_check=tool_check).plan_at(dataclasses.replace(t, alternatives=()), 0.0)
    solves_alone, calls[0] = calls[0], 0
    checked = Planner(robot, collision_check=check, tilt_deg=(15.0,), tool_check=tool_check).plan_at(t, 0.0)
    assert (checked.reason, checked.detail) == (plain.reason, plain.detail) == (alone.reason, alone.detail)
    assert checked.reason == COLLISION and msg in checked.detail
    assert 0 < calls[0] == solves_alone <= 2 * 7  # the four tilts and two fallback points cost no solve


def test_base_moves_along_the_row_between_groups_of_cuts():
    robot = load_robot_model("panda")
    xs = [-1.0, -0.9, 0.6, 0.7]
    targets = [target_from_axes(f"c{i}", [x, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01) for i, x in enumerate(xs)]
    plan = Planner(robot).plan(targets, base_x0=0.0)
    assert not plan.refusals
    assert len(plan.stops) == 2
    for stop in plan.stops:
        assert all(abs(c.target.position[0] - stop.x) <= robot.info.reach + 1e-9 for c in stop.cuts)
    assert plan.base_travel == pytest.approx(abs(plan.stops[0].x) + abs(plan.stops[1].x - plan.stops[0].x))


def test_cut_order_is_no_longer_than_the_given_order():
    robot = load_robot_model("panda")
    rng = np.random.default_rng(5)
    targets = [target_from_axes(f"c{i}", [rng.uniform(-0.3, 0.3), 0.0, rng.uniform(0.9, 1.3)], [1, 0, 0], [0, 1, 0], 0.01)
               for i in range(5)]
    cuts = [Planner(robot).plan_at(t, 0.0) for t in targets]

    def length(seq):
        qs = [robot.q_home] + [c.q_pre for c in seq]
        return sum(np.max(np.abs(b - a) / robot.v_max) for a, b in zip(qs, qs[1:]))

    ordered = order_cuts(robot, cuts, robot.q_home)
    assert sorted(c.target.id for c in ordered) == sorted(t.id for t in targets)
    assert length(ordered) <= length(cuts) + 1e-12


def test_precedence_order_places_a_cut_after_those_it_waits_for_and_keeps_the_order_otherwise():
    a, b, c, d = (object() for _ in range(4))
    names = {id(a): "a", id(b): "b", id(c): "c", id(d): "d"}

    def order(cuts, pairs):
        return "".join(names[id(x)] for x in precedence_order(cuts, lambda p, q: (names[id(p)], names[id(q)]) in pairs))

    assert order([a, b, c, d], set()) == "abcd"
    assert order([a, b, c, d], {("c", "a")}) == "bcad"  # a waits for c; b, free, is not held back
    assert order([a, b, c, d], {("d", "c"), ("c", "b")}) == "adcb"
    assert order([a, b], {("a", "b"), ("b", "a")}) == "ab"  # a cycle keeps the given order


def test_planning_is_deterministic():
    robot = load_robot_model("ur5")
    targets = [target_from_axes(f"c{i}", [x, 0.0, 1.0], [1, 0, 0.3], [0, 1, 0], 0.01) for i, x in enumerate([-0.2, 0.3])]
    a = Planner(robot, rng=np.random.default_rng(1)).plan(targets)
    b = Planner(robot, rng=np.random.default_rng(1)).plan(targets)
    assert a.summary() == b.summary()
    for ca, cb in zip(a.cuts, b.cuts):
        assert np.array_equal(ca.q_cut, cb.q_cut)


def test_camera_extrinsics_bring_camera_points_into_the_base_frame():
    mount = robot_info("panda").mount  # base at y = -0.55 m, z = 0.75 m, arm +x towards the row
    world_from_camera = np.eye(4)
    world_from_camera[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # OpenCV: x right, y down, z forward = world +y
    world_from_camera[:3, 3] = [0.2, -0.9, 1.1]
    on_axis = np.array([0.0, 0.0, 0.9, 1.0])  # 0.9 m ahead of the camera: the row plane y = 0
    p = mount.base_from_camera(0.2, world_from_camera) @ on_axis
    np.testing.assert_allclose(p[:3], [-mount.y, 0.0, 1.1 - mount.z], atol=1e-12)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_target_inside_the_robot_base_is_refused_as_self_collision(name):
    robot = load_robot_model(name)
    m = robot.info.mount
    centre = m.world_from_base(0.0) @ np.r_[robot.reach_centre, 1.0]  # first joint's origin, inside link 1
    inside = target_from_axes("base", centre[:3], [1, 0, 0], [0, 1, 0], 0.01)
    refusal = Planner(robot).plan_at(inside, 0.0)  # platform at x = 0: the target is in the arm's base
    assert refusal.reason == COLLISION
    assert "self-collision" in refusal.detail


def test_home_pose_is_free_of_self_collision(robot):
    from control.self_collision import SelfCollision

    sc = SelfCollision(robot)
    assert sc.n_pairs > 0
    assert sc.check(robot.q_home) is None


def test_a_cut_whose_blade_tips_would_touch_is_planned_shallower_with_shallow_m():
    """Every pose whose tool point lies less than 2 mm back from the cut point along its approach is refused
    (the blade tips would touch something behind the organ): refused without ``shallow_m``; with 3 mm, planned
    with the tool point 3 mm back along its own approach and the blade plane, so the cut, where it was."""
    robot = load_robot_model("panda")
    t = target_from_axes("t", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)

    def tips_touch(q, base_x, target):
        T = robot.info.mount.world_from_base(base_x) @ robot.tool_pose(q)
        behind = float((t.position - T[:3, 3]) @ T[:3, 2])  # [m] the cut point ahead of the tool point
        near = np.linalg.norm(T[:3, 3] - t.position) < 0.05
        return "shear_blade would touch vine/o9/s0" if near and behind < 0.002 else None

    assert Planner(robot, collision_check=tips_touch).plan_at(t, 0.0).reason == COLLISION
    cut = Planner(robot, collision_check=tips_touch, shallow_m=0.003).plan_at(t, 0.0)
    assert abs(cut.tool_pose[:3, 0] @ np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0, abs=1e-6)  # still square
    back = t.position - cut.tool_pose[:3, 3]
    assert back @ cut.tool_pose[:3, 2] == pytest.approx(0.003, abs=1e-4)  # 3 mm back along its approach
    assert abs(back @ cut.tool_pose[:3, 0]) < 1e-4  # the blade plane through the cut point


def test_the_reflex_trips_on_the_tools_deviation_from_its_line_before_any_torque_does():
    """ApproachGuard stops an approach whose tool sits ``tracking_error_m`` or more from where the reference
    puts it, whatever the torque demand; below that, or with ``tracking_error_m`` None, only the demand
    counts; off the approach it never trips."""
    from control.executor import ApproachGuard, StepInfo

    robot = load_robot_model("panda")
    q_ref = robot.q_home.copy()
    guard = ApproachGuard()
    quiet = np.zeros(robot.nq)  # no torque demand at all

    def off_by(dq: float) -> tuple[np.ndarray, float]:
        q = q_ref.copy()
        q[0] += dq
        return q, float(np.linalg.norm(robot.tool_pose(q)[:3, 3] - robot.tool_pose(q_ref)[:3, 3]))

    step = 1e-4
    dq = step
    while off_by(dq)[1] < guard.tracking_error_m:
        dq += step
    q_over, err_over = off_by(dq)
    q_under, err_under = off_by(dq - 2 * step)
    assert err_under < guard.tracking_error_m <= err_over
    info = lambda q, phase="approach", demand=quiet: StepInfo(0.0, q, quiet, q_ref, quiet, phase, demand)  # noqa: E731
    assert guard.tripped(robot, info(q_over))
    assert not guard.tripped(robot, info(q_under))
    assert not ApproachGuard(tracking_error_m=None).tripped(robot, info(q_over))
    assert not guard.tripped(robot, info(q_over, phase="to_pre"))
    assert guard.tripped(robot, info(q_under, demand=0.95 * robot.tau_max))  # the torque demand still counts
