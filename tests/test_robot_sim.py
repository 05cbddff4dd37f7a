"""Contracts between the controller's model and the simulated robot (MuJoCo side)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from control.executor import CutMotion, Executor, execute_plan
from control.interface import RobotInterface
from control.model import load_robot_model
from control.planner import COLLISION, PlannedCut, Planner, target_from_axes
from control.robots import ROBOTS
from control.tool_spec import load_tool, shipped_tools
from control.trajectory import Limits, point_to_point, time_line
from sim.robot import MujocoRobot, attach_robot, collision_checker

ROBOT_NAMES = sorted(ROBOTS)


def _bare_world(name: str, base_x: float = 0.0, tool=None):
    """Ground plane and the robot (carrying ``tool``, default the shear) only, on the scene's physics
    settings (2 ms Euler)."""
    from control.description import SHEAR
    from sim.scene import TIMESTEP_S

    tool = tool or SHEAR
    world = mujoco.MjSpec()
    world.option.timestep = TIMESTEP_S
    world.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    world.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5.0, 5.0, 0.1])
    attach_robot(world, name, base_x, tool=tool)
    model = world.compile()
    data = mujoco.MjData(model)
    robot = load_robot_model(name, tool)
    sim = MujocoRobot(model, data, robot)
    sim.reset(robot.q_home, base_x)
    return robot, sim


def _vine_world(name: str, seed: int = 0):
    """Generated vine ``seed`` in its scene, with the robot attached at x = 0 and at home."""
    from sim.generator import generate
    from sim.scene import build_world_spec

    vine = generate(seed)
    world = build_world_spec(vine, np.random.default_rng(seed))
    attach_robot(world, name, 0.0)
    model = world.compile()
    robot = load_robot_model(name)
    sim = MujocoRobot(model, mujoco.MjData(model), robot)
    sim.reset(robot.q_home, 0.0)
    return vine, robot, sim


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_tool_fk_and_mass_matrix_agree_between_pinocchio_and_mujoco(name):
    robot, sim = _bare_world(name, 0.2)
    m, d = sim.model, sim.data
    lo, hi = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
    rng = np.random.default_rng(11)
    M = np.zeros((m.nv, m.nv))
    for _ in range(20):
        q = rng.uniform(lo, hi)
        x = float(rng.uniform(-0.5, 0.5))
        sim.reset(q, x)
        T_pin = robot.info.mount.world_from_base(x) @ robot.tool_pose(q)
        assert np.max(np.abs(T_pin - sim.tool_pose())) <= 1e-6
        mujoco.mj_fullM(m, d, M)
        # The arm block: the platform slide and the blade are separate dofs of the simulator.
        assert np.max(np.abs(M[np.ix_(sim.vadr, sim.vadr)] - robot.mass_matrix(q))) <= 1e-6


@pytest.mark.parametrize("tool_name", shipped_tools())
def test_every_tools_urdf_and_its_mujoco_model_agree_on_forward_kinematics(tool_name):
    """The tool's URDF (Pinocchio: the tool frame; the moving part's link with it open and closed) and
    its MuJoCo model (the tool body, the moving part's body) put them in the same place."""
    import pinocchio as pin

    from control.description import robot_urdf_file

    tool = load_tool(tool_name)
    robot, sim = _bare_world("panda", 0.1, tool)
    full = pin.buildModelFromUrdf(str(robot_urdf_file("panda", tool)))
    fdata, blade_frame = full.createData(), full.getFrameId("shear_blade")
    blade_body = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "robot/shear_blade")
    lo, hi = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(lo, hi)
        sim.reset(q, 0.1)
        world_from_base = robot.info.mount.world_from_base(0.1)
        assert np.max(np.abs(world_from_base @ robot.tool_pose(q) - sim.tool_pose())) <= 1e-6
        for moving in (0.0, tool.moving.closed):
            sim.data.qpos[sim.blade_qadr] = moving
            mujoco.mj_kinematics(sim.model, sim.data)
            pin.framesForwardKinematics(full, fdata, np.append(q, moving))
            p_pin = (world_from_base @ fdata.oMf[blade_frame].homogeneous)[:3, 3]
            assert np.max(np.abs(p_pin - sim.data.xpos[blade_body])) <= 1e-6


@pytest.mark.parametrize("tool_name", shipped_tools())
def test_every_tools_moving_part_closes_and_opens_on_command(tool_name):
    robot, sim = _bare_world("panda", tool=load_tool(tool_name))
    ex = Executor(robot, sim)
    assert not sim.shear_closed()
    ex.shear(True, robot.q_home)
    assert sim.shear_closed()
    ex.shear(False, robot.q_home, timeout=0.5)
    assert not sim.shear_closed()


def test_mujoco_robot_implements_the_robot_interface():
    _, sim = _bare_world("panda")
    assert isinstance(sim, RobotInterface)
    assert sim.control_dt == pytest.approx(0.002)  # 500 Hz control


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_computed_torque_tracking_error_at_the_cut_is_below_2mm(name):
    robot, sim = _bare_world(name)
    ex = Executor(robot, sim)
    limits = Limits.of(robot)
    rng = np.random.default_rng(2)
    planner = Planner(robot, rng=np.random.default_rng(0))
    for i in range(2):
        t = target_from_axes(f"c{i}", [rng.uniform(-0.3, 0.3), rng.uniform(-0.03, 0.03), rng.uniform(0.9, 1.3)],
                             rng.normal(size=3) * [1.0, 0.2, 1.0], [0.0, 1.0, 0.0], 0.01)
        cut = planner.plan_at(t, 0.0)
        q, _ = sim.read()
        ex.follow(point_to_point(q, cut.q_pre, limits, sim.control_dt))
        ex.follow(time_line(cut.approach, limits, sim.control_dt))
        err = np.linalg.norm(sim.tool_pose()[:3, 3] - t.position)
        assert err <= 2e-3, f"{name} cut {i}: {err * 1000:.2f} mm"


def test_the_blade_opens_on_a_weak_torque_and_is_open_within_half_a_second():
    """The shear closes hard (SHEAR_TORQUE) and opens as a return spring would (SHEAR_OPEN_TORQUE): the
    servo never pushes the opening blade harder, and the blade is open (< 0.02 rad) in 0.5 s."""
    from sim.robot import SHEAR_OPEN_TORQUE, SHEAR_TORQUE

    robot, sim = _bare_world("panda")
    ex = Executor(robot, sim)
    act = sim.shear_act
    ex.shear(True, robot.q_home)
    assert sim.shear_closed()
    sim.command_shear(False)
    forces, angles = [], []
    for _ in range(int(round(0.5 / sim.control_dt))):
        ex.hold(robot.q_home, sim.control_dt)
        forces.append(float(sim.data.actuator_force[act]))
        angles.append(float(sim.data.qpos[sim.blade_qadr]))
    assert min(forces) >= -SHEAR_OPEN_TORQUE - 1e-9  # opening: negative torque, limited
    assert min(forces) <= -0.9 * SHEAR_OPEN_TORQUE  # and used: the limit, not the servo's gain, sets the pace
    assert angles[-1] < 0.02
    assert SHEAR_OPEN_TORQUE < SHEAR_TORQUE / 10


def test_platform_moves_along_the_row_and_the_plan_counts_its_time():
    robot, sim = _bare_world("panda")
    ex = Executor(robot, sim)
    targets = [target_from_axes(f"c{i}", [x, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01) for i, x in enumerate([-0.9, 0.7])]
    plan = Planner(robot).plan(targets, base_x0=0.0)
    report = execute_plan(ex, plan, Limits.of(robot))
    assert [c.id for c in report.cuts] == ["c0", "c1"]
    assert all(c.closed and c.position_error <= 2e-3 for c in report.cuts)
    assert sim.base_x() == pytest.approx(plan.stops[-1].x, abs=1e-3)
    # The platform moved >= 1.6 m at <= 0.3 m/s: at least that long, and counted in the cycle time.
    assert report.base_time >= plan.base_travel / robot.info.mount.speed
    assert report.cycle_time == pytest.approx(sim.time(), abs=1e-6)


def _one_cut(motion: CutMotion, limits=(0.5, 0.3)):
    """One cut on a bare world with ``motion``: the execution report and the time [s] spent per phase."""
    robot, sim = _bare_world("panda")
    target = target_from_axes("c", [0.1, 0.0, 1.0], [1, 0, 0], [0, 1, 0], 0.01)
    plan = Planner(robot, rng=np.random.default_rng(0)).plan([target], base_x0=0.0)
    phases = {}

    def on_step(info):
        phases[info.phase] = phases.get(info.phase, 0) + 1

    report = execute_plan(Executor(robot, sim), plan, Limits.of(robot, *limits), on_step, motion=motion)
    return report, {k: v * sim.control_dt for k, v in phases.items()}


def test_faster_retreat_takes_the_same_line_in_less_time():
    """retreat_speed 0.2 m/s against the approach's 0.05: the retreat phase is shorter and the arm ends
    at the pre-cut pose either way."""
    _, slow = _one_cut(CutMotion(retreat_speed=None))
    _, fast = _one_cut(CutMotion(retreat_speed=0.2))
    assert slow["retreat"] == pytest.approx(slow["approach"], abs=0.01)
    assert fast["retreat"] < 0.6 * slow["retreat"]


def test_every_arm_motion_is_recorded_with_its_time_optimal_bound_and_the_cut_motion_is_applied():
    """report.motions: each phase of the cut with motion_time_s >= time_optimal_s (ruckig at full limits);
    a dwell holds at the cut pose before closing, and a faster approach acceleration shortens the approach."""

    def run(motion):
        return _one_cut(motion, (0.8, 0.5))

    report, took = run(CutMotion(approach_speed=0.2))
    assert [m.phase for m in report.motions][-3:] == ["approach", "retreat", "home"]
    assert {m.phase for m in report.motions} >= {"to_pre", "approach", "retreat", "home"}
    assert all(m.cut == "c" for m in report.motions)
    for m in report.motions:
        assert 0.0 < m.time_optimal_s <= m.motion_time_s, m
    assert "dwell" not in took
    dwelt, took2 = run(CutMotion(approach_speed=0.2, close_dwell_s=0.2, approach_accel=2.0))
    assert took2["dwell"] == pytest.approx(0.2, abs=0.005)
    assert took2["approach"] < took["approach"] - 0.1
    assert dwelt.cuts[0].closed


def test_before_close_false_leaves_the_shear_open_and_retreats():
    robot, sim = _bare_world("panda")
    plan = Planner(robot, rng=np.random.default_rng(0)).plan(
        [target_from_axes("c", [0.1, 0.0, 1.0], [1, 0, 0], [0, 1, 0], 0.01)], base_x0=0.0)
    phases = set()
    report = execute_plan(Executor(robot, sim), plan, Limits.of(robot), lambda info: phases.add(info.phase),
                          before_close=lambda cut: False)
    assert [c.closed for c in report.cuts] == [False] and not report.aborted
    assert "close" not in phases and "retreat" in phases


def test_the_arm_holds_for_a_pushed_neighbour_to_settle_then_closes_or_gives_up():
    """settle_timeout_s: while before_close says False the arm holds at the cut pose (phase dwell), asking
    again every SETTLE_CHECK_S; it closes once the check clears, and withholds the cut after the timeout."""
    from control.executor import SETTLE_CHECK_S

    robot, sim = _bare_world("panda")
    plan = Planner(robot, rng=np.random.default_rng(0)).plan(
        [target_from_axes("c", [0.1, 0.0, 1.0], [1, 0, 0], [0, 1, 0], 0.01)], base_x0=0.0)

    def run(timeout, clear_after):
        asked, dwell = [], []

        def check(cut):
            asked.append(sim.data.time)
            return len(asked) > clear_after

        def on_step(info):
            if info.phase == "dwell":
                dwell.append(info)

        report = execute_plan(Executor(robot, sim), plan, Limits.of(robot), on_step,
                              motion=CutMotion(settle_timeout_s=timeout), before_close=check)
        return report, asked, len(dwell) * sim.control_dt

    report, asked, held = run(0.3, 3)  # clear at the fourth look
    assert report.cuts[0].closed and len(asked) == 4
    assert held == pytest.approx(3 * SETTLE_CHECK_S, abs=sim.control_dt + 1e-9)
    report, asked, held = run(0.1, 1000)  # never clear: five more looks, then the shear stays open
    assert not report.cuts[0].closed and len(asked) == 1 + round(0.1 / SETTLE_CHECK_S)
    assert held == pytest.approx(0.1, abs=sim.control_dt + 1e-9)
    report, asked, held = run(0.0, 1000)  # no settling: withheld at once, no hold
    assert not report.cuts[0].closed and len(asked) == 1 and held == 0.0


def test_simulated_cuts_are_deterministic():
    def run():
        robot, sim = _bare_world("ur5")
        ex = Executor(robot, sim)
        cut = Planner(robot, rng=np.random.default_rng(4)).plan_at(
            target_from_axes("c", [0.1, 0.0, 1.0], [1, 0, 0.5], [0, 1, 0], 0.01), 0.0)
        ex.follow(point_to_point(robot.q_home, cut.q_pre, Limits.of(robot), sim.control_dt))
        return sim.data.qpos.copy()

    assert np.array_equal(run(), run())


def test_collision_checker_in_the_vine_scene_clears_home_and_flags_a_post():
    from sim.arena import trellis_from_spec

    vine, robot, sim = _vine_world("panda")
    check = collision_checker(sim)
    assert check(robot.q_home, 0.0, None) is None
    trellis = trellis_from_spec(vine)
    post = min(trellis.post_x, key=abs)
    t = target_from_axes("post", [post, trellis.wire_y, 0.9], [0, 0, 1], [0, 1, 0], 0.01)
    result = Planner(robot, collision_check=check).plan_at(t, float(np.clip(post, -3, 3)))
    assert getattr(result, "reason", None) == COLLISION


def test_collision_checker_keeps_a_clearance_from_a_post_only_when_asked():
    """The shear brought towards a post 1 mm at a time: with ``clearance_m`` the poses that stop short of the
    post by less than that are reported, with the gap; without it only touching is."""
    from sim.arena import trellis_from_spec
    from sim.robot import NEAR, TOUCH

    vine, robot, sim = _vine_world("panda")
    check = collision_checker(sim)
    trellis = trellis_from_spec(vine)
    post = min(trellis.post_x, key=abs)
    x = float(np.clip(post, -3, 3))
    planner = Planner(robot, self_collision=False)
    seen = []
    for off_mm in range(40, 15, -1):
        t = target_from_axes("p", [post, trellis.wire_y - off_mm / 1000, 0.9], [0, 0, 1], [0, 1, 0], 0.01)
        cut = planner.plan_at(t, x, sides=False)
        assert isinstance(cut, PlannedCut)
        seen.append((off_mm, check(cut.q_cut, x, None), check(cut.q_cut, x, None, clearance_m=0.003)))
    near = [(off, gap) for off, plain, gap in seen if plain is None and gap is not None]
    assert near and all(NEAR in gap and "arena/post" in gap and float(gap.split(NEAR)[1].split()[0]) < 3.0
                        for _, gap in near)
    touching = [off for off, plain, _ in seen if plain is not None]
    assert touching and all(TOUCH in plain and gap == plain for _, plain, gap in seen if plain is not None)
    assert max(off for off, _ in near) < min(off for off, plain, gap in seen if plain is None and gap is None)
    assert min(off for off, _ in near) > max(touching)


def test_only_the_cordon_and_the_trellis_count_for_the_clearance():
    from sim.robot import unyielding_geoms
    from sim.scene import geom_maps, scene_from_model

    vine, robot, sim = _vine_world("panda")
    scene = scene_from_model(sim.model, vine)
    hard = set(unyielding_geoms(sim, scene).tolist())
    geom_organ, _ = geom_maps(sim.model)
    names = {sim.model.geom(g).name for g in hard}
    cordon = vine.main_cordon.id
    assert {g for g in range(sim.model.ngeom) if geom_organ[g] == cordon} <= hard
    assert not any(geom_organ[g] >= 0 and geom_organ[g] != cordon for g in hard)  # no cane, spur or arm
    assert any("arena/post" in n for n in names) and any("arena/wire" in n for n in names)
    assert not hard & set(sim.robot_geoms().tolist()) and "arena/ground" not in names


def test_planned_transfers_in_the_vine_scene_are_collision_free():
    vine, robot, sim = _vine_world("panda")
    planner = Planner(robot, collision_check=collision_checker(sim))
    targets = []
    for o in vine.organs:
        if o.type == "cane" and len(o.nodes) >= 3 and len(targets) < 6:
            s = 0.5 * (o.nodes[1] + o.nodes[2])
            targets.append(target_from_axes(f"o{o.id}", o.point_at(s), o.tangent_at(s), [0, 1, 0],
                                            2 * o.radius_at(s), organ_id=o.id))
    plan = planner.plan(targets, base_x0=0.0)
    assert len(plan.cuts) + len(plan.refusals) == len(targets)
    assert plan.cuts, "no cane of vine 0 was plannable"
    for stop, cut, pts in plan.routes(robot.q_home):
        target = cut.target if cut is not None else None
        assert all(planner.segment_collision(a, b, stop.x, target) is None for a, b in zip(pts, pts[1:]))
        if cut is not None:
            assert all(planner.check(qa, stop.x, cut.target) is None for qa in cut.approach.q)


def test_collision_checker_lets_the_shear_touch_only_wood_beyond_a_planned_cut():
    """A capsule that starts beyond a ``touch_beyond`` cut is no obstacle; the same capsule with the cut
    further out still is, and so is every other organ."""
    import dataclasses
    import re

    from control.ik import solve_cut_pose
    from sim.scene import scene_from_model

    vine, robot, sim = _vine_world("panda")
    scene = scene_from_model(sim.model, vine)
    check = collision_checker(sim, scene=scene)
    base = robot.info.mount.world_from_base(0.0)
    hit = None
    for o in vine.organs:  # a cane point whose cut pose (organ not excused) touches that cane
        if o.type != "cane" or abs(o.point_at(0.5 * o.length)[0]) > 0.4:
            continue
        p = o.point_at(0.5 * o.length)
        t = target_from_axes("t", p, o.tangent_at(0.5 * o.length), [0, 1, 0], 0.005)
        sol = solve_cut_pose(robot, np.linalg.inv(base) @ t.pose(), robot.q_home)
        msg = check(sol.ik.q, 0.0, t) if sol is not None else None
        m = re.search(r"vine/o(\d+)/s(\d+)", msg or "")
        if m:
            hit = (t, sol.ik.q, int(m.group(1)), int(m.group(2)))
            break
    assert hit is not None, "no cane of vine 0 touched by its own cut pose"
    t, q, organ, k = hit
    s0, s1 = scene.organ_segments[organ][k][2:]
    freed = check(q, 0.0, dataclasses.replace(t, touch_beyond=((organ, s0),)))
    assert f"vine/o{organ}/s{k}" not in (freed or "")
    assert f"vine/o{organ}/s{k}" in check(q, 0.0, dataclasses.replace(t, touch_beyond=((organ, s1),)))
    assert f"vine/o{organ}/s{k}" in check(q, 0.0, dataclasses.replace(t, touch_beyond=((organ + 1, -1.0),)))


def test_a_bud_just_past_a_planned_cut_stays_an_obstacle():
    """A bud counts as wood the plan removes only when it sits ``CUT_LANDING_M`` or more beyond the cut: a cut
    that lands a little past its point keeps a bud just beyond it. A capsule counts from where it starts."""
    from sim.robot import CUT_LANDING_M, _excused, geom_arc_lengths
    from sim.scene import geom_maps, scene_from_model

    vine, robot, sim = _vine_world("panda")
    scene = scene_from_model(sim.model, vine)
    geom_s = geom_arc_lengths(scene, sim.model.ngeom)
    geom_organ, _ = geom_maps(sim.model)
    organ_id, buds = next((o, g) for o, g in scene.node_geoms.items() if len([b for b in g if b >= 0]) > 1)
    j, bud = next((j, b) for j, b in enumerate(buds) if b >= 0)
    node = vine.organ(organ_id).nodes[j]
    assert geom_s[bud] == pytest.approx(node - CUT_LANDING_M)
    target = target_from_axes("t", [0.0, 0.0, 1.0], [1, 0, 0], [0, 1, 0], 0.005)
    just = dataclasses.replace(target, touch_beyond=((organ_id, node - 0.001),))
    well = dataclasses.replace(target, touch_beyond=((organ_id, node - CUT_LANDING_M - 0.001),))
    assert not _excused(just, geom_organ, geom_s)(bud)
    assert _excused(well, geom_organ, geom_s)(bud)
    _, g, s0, _ = scene.organ_segments[organ_id][-1]
    assert geom_s[g] == s0 and _excused(dataclasses.replace(target, touch_beyond=((organ_id, s0),)), geom_organ, geom_s)(g)


def test_touch_rule_frees_an_organ_beyond_its_nearest_cut_as_beyond_ok_does():
    """touch_rule looks each organ's nearest touch_beyond cut up once per target (sim.robot.nearest_cuts):
    beyond_ok's answer at every organ and arc length, with two cuts on one organ and a whole organ."""
    import dataclasses

    from sim.robot import beyond_ok, touch_rule

    t = target_from_axes("t", [0.0, 0.0, 1.0], [1, 0, 0], [0, 1, 0], 0.005)
    beyond = ((4, 0.05), (7, -1.0), (4, 0.02), (9, 0.1))
    may_touch = touch_rule(dataclasses.replace(t, organ_id=3, touch_ok=(5,), touch_beyond=beyond))
    for organ in range(11):
        for s in (-2.0, 0.0, 0.01, 0.02, 0.03, 0.05, 0.099, 0.1, 0.5):
            assert may_touch(organ, s) == (organ in (3, 5) or beyond_ok(beyond, organ, s)), (organ, s)
        assert may_touch(organ, None) == (organ in (3, 5))
    assert may_touch(4, 0.02) and not may_touch(4, 0.019) and may_touch(7, 0.0) and not may_touch(9, 0.05)


def _probe_world(name: str, along_m: float, across_m: float = 0.0, aside_m: float = 0.0):
    """(robot, sim, T): Panda at home and a 2 mm sphere geom ``name`` ``along_m`` [m] from the cutting point
    along the approach axis (negative: behind it, between the open blades), ``across_m`` [m] along the
    blade-plane normal (tool x: positive on the moving blade's side) and ``aside_m`` [m] along tool y (the
    open moving blade at +16.5 mm, the fixed one at -16.5 mm); T the tool's world pose."""
    from sim.scene import TIMESTEP_S

    robot = load_robot_model("panda")
    T = robot.info.mount.world_from_base(0.0) @ robot.tool_pose(robot.q_home)
    world = mujoco.MjSpec()
    world.option.timestep = TIMESTEP_S
    world.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.002, 0, 0],
                             pos=(T[:3, 3] + along_m * T[:3, 2] + across_m * T[:3, 0] + aside_m * T[:3, 1]).tolist())
    attach_robot(world, "panda", 0.0)
    model = world.compile()
    sim = MujocoRobot(model, mujoco.MjData(model), robot)
    sim.reset(robot.q_home, 0.0)
    return robot, sim, T


def test_collision_checker_sees_the_closing_blade_sweep():
    """A 2 mm probe 1 cm behind the cutting point, between the open blades: clear with the shear open,
    struck by the moving blade when it closes (``blade=`` the closing angle)."""
    robot, sim, T = _probe_world("arena/post/probe", -0.01)
    check = collision_checker(sim)
    assert check(robot.q_home, 0.0, None) is None
    assert "shear_blade would touch arena/post/probe" in check(robot.q_home, 0.0, None, blade=robot.tool.moving.closed)


@pytest.mark.parametrize("gap_mm, near", [(1.0, True), (2.5, True), (4.0, False)])
def test_the_closing_blade_keeps_its_clearance_from_a_post_beside_its_plane(gap_mm, near):
    """A post probe ``gap_mm`` beside the moving blade's outer face (x 4.5 mm), 1 cm behind the cutting
    point: the closing blade passes it without touching. With ``blade_clearance_m`` 3 mm a gap under 3 mm is
    reported at some position of the sweep, with the gap there (no less than the gap beside the plane), by the
    collision checker and the tool checker alike."""
    from sim.robot import NEAR, tool_checker

    robot, sim, T = _probe_world("arena/post/probe", -0.01, 0.0045 + 0.002 + gap_mm / 1000)
    check, tool = collision_checker(sim), tool_checker(sim)
    sweep = robot.tool.moving.sweep(0.004)
    assert all(check(robot.q_home, 0.0, None, blade=b) is None for b in sweep)
    reports = [check(robot.q_home, 0.0, None, blade=b, blade_clearance_m=0.003) for b in sweep]
    assert reports == [tool(T, None, blade=b, blade_clearance_m=0.003) for b in sweep]
    found = [r for r in reports if r is not None]
    assert bool(found) == near
    assert all(r.startswith(f"robot/shear_blade{NEAR}") and r.endswith("arena/post/probe")
               and gap_mm - 0.05 <= float(r.split(NEAR)[1].split()[0]) < 3.0 for r in found)


def test_the_blade_clearance_holds_for_the_moving_part_alone():
    """A post probe 1 mm beside the fixed blade's outer face, where the moving blade never passes: the blade
    clearance does not report it; the whole tool's ``clearance_m`` does, and so does a probe of kept wood the
    closing blade passes 1 mm from (only what does not give way keeps the clearance)."""
    from sim.robot import NEAR

    robot, sim, _ = _probe_world("arena/post/probe", -0.01, -(0.0045 + 0.002 + 0.001), -0.0165)
    check = collision_checker(sim)
    closed = robot.tool.moving.closed
    assert check(robot.q_home, 0.0, None, blade=closed, blade_clearance_m=0.003) is None
    assert NEAR in check(robot.q_home, 0.0, None, blade=closed, clearance_m=0.003)
    robot, sim, _ = _probe_world("vine/o7/s0", -0.01, 0.0045 + 0.002 + 0.001)
    check = collision_checker(sim)
    assert all(check(robot.q_home, 0.0, None, blade=b, blade_clearance_m=0.003) is None
               for b in robot.tool.moving.sweep(0.004))


def test_clearance_meter_measures_the_gap_to_what_the_shear_must_not_touch():
    """A 2 mm probe 3 cm past the cutting point on the approach axis, between the blade planes:
    the blade tips reach 15 mm past it, their inner edges 12.5 mm either side, so the gap is
    sqrt(15^2 + 12.5^2) - 2 = 17.5 mm. Capped at ``reach_m``; nothing when the probe is the
    target's own organ."""
    from control.planner import target_from_axes
    from sim.robot import clearance_meter

    robot, sim, T = _probe_world("vine/o7/s0", 0.03)
    other = target_from_axes("t", T[:3, 3], T[:3, 0], T[:3, 2], 0.01, organ_id=3)
    own = target_from_axes("t", T[:3, 3], T[:3, 0], T[:3, 2], 0.01, organ_id=7)
    assert clearance_meter(sim, reach_m=0.05)(robot.q_home, 0.0, other) == pytest.approx(0.0175, abs=1e-3)
    assert clearance_meter(sim, reach_m=0.01)(robot.q_home, 0.0, other) == 0.01
    assert clearance_meter(sim, reach_m=0.05)(robot.q_home, 0.0, own) == 0.05


def test_clearance_meter_counts_the_closing_blade_at_a_cut_pose():
    """A 2 mm probe of kept wood 1 cm behind the cutting point, inside the jaw, where the closing blade
    passes but the open one does not: with ``sweep`` the gap at the cut pose is the blade's (it strikes
    the probe: <= 0); with the target elsewhere (a pose on the way in) only the open shear counts."""
    from control.planner import target_from_axes
    from sim.robot import clearance_meter

    robot, sim, T = _probe_world("vine/o7/s0", -0.01)
    here = target_from_axes("t", T[:3, 3], T[:3, 0], T[:3, 2], 0.01, organ_id=3)
    away = target_from_axes("t", T[:3, 3] + 0.05 * T[:3, 2], T[:3, 0], T[:3, 2], 0.01, organ_id=3)
    sweep = tuple(f * robot.tool.moving.closed for f in (0.25, 0.5, 0.75, 1.0))
    open_gap = clearance_meter(sim, reach_m=0.05)(robot.q_home, 0.0, here)
    assert open_gap > 0.002
    assert clearance_meter(sim, reach_m=0.05, sweep=sweep)(robot.q_home, 0.0, here) <= 0.0
    assert clearance_meter(sim, reach_m=0.05, sweep=sweep)(robot.q_home, 0.0, away) == pytest.approx(open_gap)


def test_tool_checker_agrees_with_the_collision_checker_on_the_shear():
    """With the tool frame where the arm puts it, the tool checker refuses exactly the configurations
    in which the shear (housing, fixed or moving blade, open or part closed) touches something: near
    cut poses on the canes, spurs and arms of vine 0, jittered by 0.01 rad a joint."""
    from control.ik import solve_cut_pose
    from sim.robot import _place, tool_checker

    vine, robot, sim = _vine_world("panda")
    tool = tool_checker(sim)
    m = sim.model
    scratch = mujoco.MjData(m)
    rigid = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"robot/{n}") for n in ("shear", "shear_blade", "tool")}
    robot_geoms = set(sim.robot_geoms().tolist())
    shear = {g for g in robot_geoms if m.geom_bodyid[g] in rigid}
    base = robot.info.mount.world_from_base(0.0)
    rng = np.random.default_rng(0)
    verdicts = []
    organs = [o for o in vine.organs if o.type in ("cane", "spur", "arm") and abs(o.point_at(0.5 * o.length)[0]) < 0.4]
    for o in organs[:8]:
        s = 0.3 * o.length
        t = target_from_axes("t", o.point_at(s), o.tangent_at(s), [0, 1, 0], 0.005)
        sol = solve_cut_pose(robot, np.linalg.inv(base) @ t.pose(), robot.q_home)
        if sol is None:
            continue
        for blade in (0.0, 0.3, 0.0, 0.3):
            _place(sim, scratch, sol.ik.q + rng.normal(0.0, 0.01, robot.nq), 0.0, blade)
            mujoco.mj_collision(m, scratch)
            touched = any((c.geom1 in shear and c.geom2 not in robot_geoms) or (c.geom2 in shear and c.geom1 not in robot_geoms)
                          for c in scratch.contact[: scratch.ncon])
            T = np.eye(4)
            T[:3, :3] = scratch.xmat[sim.tool_body].reshape(3, 3)
            T[:3, 3] = scratch.xpos[sim.tool_body]
            verdicts.append((touched, tool(T, None, blade=blade) is not None))
    assert len(verdicts) >= 20
    assert all(a == b for a, b in verdicts)
    assert 0 < sum(a for a, _ in verdicts) < len(verdicts), "the sample should hold both clear and touching poses"


def test_a_tool_check_before_ik_leaves_the_plan_as_it_was(monkeypatch):
    """Cut poses the tool check drops are those the full check would refuse: the same cuts, angles and
    refusal reasons for cane cuts of vine 0 near the wood, with and without it, and fewer IK solves with it."""
    from sim.robot import tool_checker
    from test_control import count_ik_solves

    solves = count_ik_solves(monkeypatch)

    vine, robot, sim = _vine_world("panda")
    check = collision_checker(sim)
    tool = tool_checker(sim)
    targets = []
    for o in vine.organs:
        if o.type == "cane" and len(o.nodes) >= 2 and abs(o.point_at(0.0)[0]) < 0.5 and len(targets) < 6:
            s = 0.5 * o.nodes[0]  # below the first bud: close to the parent
            targets.append(target_from_axes(f"o{o.id}", o.point_at(s), o.tangent_at(s), [0, 1, 0],
                                            2 * o.radius_at(s), organ_id=o.id))

    def plan(tool_check):
        solves[0] = 0
        p = Planner(robot, collision_check=check, rng=np.random.default_rng(3), tool_check=tool_check).plan(targets, 0.0)
        return ([(c.target.id, round(c.angle, 6)) for c in p.cuts], sorted((r.target.id, r.reason) for r in p.refusals)), solves[0]

    (with_check, n_with), (without, n_without) = plan(tool), plan(None)
    assert with_check == without
    assert any(reason == COLLISION for _, reason in with_check[1]), "the sample should hold a refused cut"
    assert n_with < n_without


def _blocked_approach(guard, phase="approach"):
    """A cut whose straight approach runs into a fixed block 3 cm before the cutting point; returns the cut's
    record and the largest torque demand over the URDF limit [-] during ``phase``."""
    from control.description import SHEAR
    from sim.scene import TIMESTEP_S

    world = mujoco.MjSpec()
    world.option.timestep = TIMESTEP_S
    world.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    world.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5.0, 5.0, 0.1])
    world.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.01, 0.1], pos=[0.0, -0.04, 1.1])
    attach_robot(world, "panda", 0.0, tool=SHEAR)
    model = world.compile()
    data = mujoco.MjData(model)
    robot = load_robot_model("panda", SHEAR)
    sim = MujocoRobot(model, data, robot)
    sim.reset(robot.q_home, 0.0)
    target = target_from_axes("c0", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01)
    plan = Planner(robot).plan([target], base_x0=0.0)
    peak = [0.0]

    def on_step(info):
        if info.phase == phase:
            peak[0] = max(peak[0], float(np.max(np.abs(info.tau_demand) / robot.tau_max)))

    kw = {} if guard == "default" else {"guard": guard}
    report = execute_plan(Executor(robot, sim), plan, Limits.of(robot), on_step, **kw)
    return report.cuts[0], peak[0]


def test_the_collision_reflex_stops_an_approach_that_presses_before_a_joint_is_over_its_limit():
    """Without the reflex the arm drives the shear into the block and asks a joint for more than its
    effort limit; with it (the default) the approach stops, the shear stays open, and the arm backs out
    with every joint's demand under its limit."""
    pressed, peak_without = _blocked_approach(None)
    assert peak_without > 1.0 and not pressed.stopped
    stopped, peak_with = _blocked_approach("default")
    assert stopped.stopped and not stopped.closed and not stopped.aborted
    assert peak_with < 1.0



def test_the_reflex_stops_on_the_tools_deviation_before_the_torque_demand_climbs():
    """Against the block, the tool is held off its line before any joint's demand nears its limit: the
    default guard (which also trips on the tool's deviation) stops the approach with a lower peak demand
    than the torque alone would."""
    from control.executor import ApproachGuard

    early, peak_early = _blocked_approach("default", "approach")
    late, peak_late = _blocked_approach(ApproachGuard(tracking_error_m=None), "approach")
    assert early.stopped and late.stopped
    assert peak_late >= ApproachGuard().torque_ratio > peak_early


def test_the_reflex_backs_out_with_softer_gains_than_it_tracks_with():
    """After the reflex stops the approach against the block, the arm holds and backs out with the guard's
    softer gains: it asks its joints for less than with the tracking gains, and still gets back out."""
    from control.computed_torque import Gains
    from control.executor import ApproachGuard

    soft = ApproachGuard()
    assert soft.back_out_gains.kp < Gains().kp and soft.back_out_gains.kd < Gains().kd
    stopped, peak_soft = _blocked_approach(soft, "retreat")
    stiff_cut, peak_stiff = _blocked_approach(ApproachGuard(back_out_gains=Gains()), "retreat")
    assert stopped.stopped and stiff_cut.stopped and not stopped.aborted
    assert peak_soft < peak_stiff and peak_soft < 1.0
