"""The pruning robot in MuJoCo: the shared URDF (arm + shear) on a platform that
slides along the row, torque motors, the shear's blade servo, and
:class:`MujocoRobot`, the simulator's :class:`control.interface.RobotInterface`.

The arm comes from the same generated URDF that Pinocchio reads
(:func:`control.description.robot_urdf_file`), so link frames, inertias and
limits agree. MuJoCo-only additions, none of which enter the arm's mass matrix:

* ``{prefix}platform`` body with slide joint ``{prefix}platform_x`` (world x),
  mass :data:`PLATFORM_MASS`, position servo ``{prefix}platform``; its
  stiffness keeps the arm's reaction forces from moving it more than ~0.1 mm.
* ``{prefix}motor/{joint}`` torque motors with the URDF effort limits.
* ``{prefix}shear`` position servo on ``{prefix}shear_joint`` (the tool's moving part: a shear's blade
  on a revolute joint, a rotary cutter's bit on a prismatic one; constants per joint type below).

Names carry ``prefix`` (default ``robot/``): bodies are ``robot/panda_link3``,
``robot/tool``, ...; robot geoms use the ROBOT contact bits of :mod:`sim.arena`
(touch the world and the vine, not themselves).
"""

from __future__ import annotations

from typing import Callable, Iterator

import mujoco
import numpy as np

from control.description import SHEAR, SHEAR_JOINT, TOOL_LINK, robot_urdf_file
from control.model import RobotModel
from control.robots import BaseMount, robot_info
from control.tool_spec import ToolSpec
from sim.arena import CONTACT_ROBOT, CONTACT_VINE, CONTACT_WORLD

PLATFORM_MASS = 300.0  # [kg] platform carrying the arm
PLATFORM_KP = 2.0e6  # [N/m] platform position servo
PLATFORM_KV = 5.0e4  # [N s/m]
SHEAR_KP = 2.0  # [N m/rad] blade servo
SHEAR_ARMATURE = 1e-3  # [kg m^2] blade motor's reflected inertia (blade dof only)
SHEAR_DAMPING = 0.05  # [N m s/rad] blade joint (implicit in MuJoCo's Euler step)
SHEAR_TORQUE = 5.0  # [N m] blade servo torque limit, closing
#: [N m] torque that opens the blade (as a pneumatic or electric shear's return spring does): weak, so
#: that a kept cane in the opening blade's way is pushed aside at a few newtons, not struck at tens.
SHEAR_OPEN_TORQUE = 0.15
#: A prismatic moving part (a rotary cutter's bit swept across the cutting point): its carriage servo
#: [N/m], the carriage's reflected mass [kg], damping [N s/m], the closing force limit and the weak
#: return force [N], in the roles of the blade's constants above.
SWEEP_KP = 4000.0
SWEEP_ARMATURE = 0.05
SWEEP_DAMPING = 20.0
SWEEP_FORCE = 15.0
SWEEP_OPEN_FORCE = 1.5
#: joint type -> (kp, armature, damping, closing limit, opening limit) of the moving part's servo
MOVING_SERVO = {"revolute": (SHEAR_KP, SHEAR_ARMATURE, SHEAR_DAMPING, SHEAR_TORQUE, SHEAR_OPEN_TORQUE),
                "prismatic": (SWEEP_KP, SWEEP_ARMATURE, SWEEP_DAMPING, SWEEP_FORCE, SWEEP_OPEN_FORCE)}
#: joint type -> how near ``closed`` [rad or m] the moving part counts as closed
CLOSED_TOLERANCE = {"revolute": 0.03, "prismatic": 0.002}
DEFAULT_PREFIX = "robot/"


def _yaw_quat(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def attach_robot(
    world: mujoco.MjSpec,
    robot_name: str = "panda",
    base_x: float = 0.0,
    mount: BaseMount | None = None,
    prefix: str = DEFAULT_PREFIX,
    tool: ToolSpec = SHEAR,
) -> mujoco.MjsBody:
    """Attach robot ``robot_name`` carrying ``tool`` to ``world`` on a platform at ``base_x`` [m].

    ``mount`` (default: the robot's registry entry) places the arm base at
    (x, mount.y, mount.z) with ``mount.yaw`` about z. Returns the platform body.
    """
    info = robot_info(robot_name)
    mount = mount or info.mount
    arm = mujoco.MjSpec.from_file(str(robot_urdf_file(robot_name, tool)))
    kp, armature, damping, close_limit, open_limit = MOVING_SERVO[tool.moving.joint]
    for g in arm.geoms:
        g.contype, g.conaffinity = CONTACT_ROBOT, CONTACT_WORLD | CONTACT_VINE
        g.group = 2
    for j in arm.joints:
        j.damping, j.armature, j.frictionloss = [0.0, 0.0, 0.0], 0.0, 0.0
    blade = arm.joint(SHEAR_JOINT)
    blade.armature, blade.damping = armature, [damping, 0.0, 0.0]

    platform = world.worldbody.add_body(name=f"{prefix}platform", pos=[base_x, mount.y, 0.0])
    lo, hi = mount.x_range
    platform.add_joint(
        name=f"{prefix}platform_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1.0, 0.0, 0.0], range=[lo - base_x, hi - base_x],
    )
    # The platform is a visual block (no contacts): its wheels are not modelled.
    platform.add_geom(
        name=f"{prefix}platform/deck", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.25, mount.z / 2],
        pos=[0.0, 0.0, mount.z / 2], contype=0, conaffinity=0, group=2, rgba=[0.35, 0.35, 0.38, 1.0],
        mass=PLATFORM_MASS,
    )
    # Read names before attaching: attaching renames the arm's elements in place.
    model_joints = [j.name for j in arm.joints if j.name != SHEAR_JOINT]
    efforts = {j.name: float(j.actfrcrange[1]) for j in arm.joints}
    frame = platform.add_frame(pos=[0.0, 0.0, mount.z], quat=_yaw_quat(mount.yaw))
    frame.attach_body(arm.worldbody.first_body(), prefix, "")

    for jn in model_joints:
        act = world.add_actuator(name=f"{prefix}motor/{jn}", target=f"{prefix}{jn}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.ctrlrange = [-efforts[jn], efforts[jn]]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    shear = world.add_actuator(name=f"{prefix}shear", target=f"{prefix}{SHEAR_JOINT}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    shear.set_to_position(kp=kp)
    shear.forcerange = [-open_limit, close_limit]  # + closes
    shear.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    drive = world.add_actuator(name=f"{prefix}platform", target=f"{prefix}platform_x", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    drive.set_to_position(kp=PLATFORM_KP, kv=PLATFORM_KV)
    return platform


class MujocoRobot:
    """:class:`control.interface.RobotInterface` on a compiled model that holds an attached robot.

    Each :meth:`step` runs ``control_dt / model.opt.timestep`` physics steps
    (the controller runs at 1 / control_dt, 500 Hz with the default 2 ms).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, robot: RobotModel,
                 prefix: str = DEFAULT_PREFIX, control_dt: float = 0.002) -> None:
        self.model, self.data, self.robot, self.prefix = model, data, robot, prefix
        ts = float(model.opt.timestep)
        self.substeps = int(round(control_dt / ts))
        if self.substeps < 1 or abs(self.substeps * ts - control_dt) > 1e-9:
            raise ValueError(f"control_dt {control_dt} s is not a multiple of the model timestep {ts} s")
        self._dt = control_dt
        jid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + n) for n in robot.joint_names]
        if min(jid) < 0:
            raise ValueError(f"model has no robot joints named {prefix}<joint>: attach_robot first")
        self.qadr = np.array([model.jnt_qposadr[j] for j in jid])
        self.vadr = np.array([model.jnt_dofadr[j] for j in jid])
        self.motor = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{prefix}motor/{n}") for n in robot.joint_names])
        self.shear_act = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{prefix}shear")
        self.base_act = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{prefix}platform")
        blade = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + SHEAR_JOINT)
        self.blade_qadr = model.jnt_qposadr[blade]
        base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{prefix}platform_x")
        self.base_qadr, self.base_vadr = model.jnt_qposadr[base], model.jnt_dofadr[base]
        self.platform_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{prefix}platform")
        self.base_x0 = float(model.body_pos[self.platform_body][0])
        self.tool_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + TOOL_LINK)
        self.stalled = False  # the closing blade stopped on wood it cannot cut (shear_stalled)
        self.feed_limit_n: float | None = None  # the last close's feed limit (command_shear)
        #: [s] the cut in the jaw is through at this time: set by whoever cuts (the trial's
        #: :class:`vinebench.sim_execution.CutTrigger`); the shear does not read closed before it
        self.cutting_until_s = -1.0

    # --- RobotInterface -------------------------------------------------------------
    @property
    def control_dt(self) -> float:
        return self._dt

    def time(self) -> float:
        return float(self.data.time)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos[self.qadr].copy(), self.data.qvel[self.vadr].copy()

    def command_torque(self, tau: np.ndarray) -> None:
        self.data.ctrl[self.motor] = tau

    def command_shear(self, closed: bool, feed_limit_n: float | None = None) -> None:
        self.data.ctrl[self.shear_act] = self.robot.tool.moving.closed if closed else 0.0
        self.stalled = False
        self.feed_limit_n = feed_limit_n if closed else None
        self.cutting_until_s = -1.0

    def shear_stalled(self) -> bool:
        """The simulation's stall detection: set by whoever judges the cut (``stalled``; the trial's
        :class:`vinebench.sim_execution.CutTrigger`, when the wood between the blades is beyond the tool)."""
        return self.stalled

    def shear_closed(self) -> bool:
        return self.blade_closed() and self.data.time >= self.cutting_until_s

    def blade_closed(self) -> bool:
        """Whether the moving part has reached its closed position (the cut may still be going through)."""
        return bool(self.data.qpos[self.blade_qadr] >= self.robot.tool.moving.closed - CLOSED_TOLERANCE[self.robot.tool.moving.joint])

    def base_x(self) -> float:
        return self.base_x0 + float(self.data.qpos[self.base_qadr])

    def command_base(self, x: float) -> None:
        self.data.ctrl[self.base_act] = x - self.base_x0

    def step(self) -> None:
        for _ in range(self.substeps):
            mujoco.mj_step(self.model, self.data)

    # --- simulation helpers ---------------------------------------------------------
    def reset(self, q: np.ndarray, base_x: float | None = None) -> None:
        """Place the arm at ``q`` [rad] at rest, the shear open and the platform at ``base_x`` [m]."""
        self.data.qpos[self.qadr] = q
        self.data.qvel[self.vadr] = 0.0
        self.data.qpos[self.blade_qadr] = 0.0
        x = self.base_x0 if base_x is None else base_x
        self.data.qpos[self.base_qadr] = x - self.base_x0
        self.data.qvel[self.base_vadr] = 0.0
        self.command_base(x)
        self.command_shear(False)
        self.data.ctrl[self.motor] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def tool_pose(self) -> np.ndarray:
        """4x4 world pose of the tool frame (cutting point) as MuJoCo has it now."""
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[self.tool_body].reshape(3, 3)
        T[:3, 3] = self.data.xpos[self.tool_body]
        return T

    def robot_geoms(self) -> np.ndarray:
        """Ids of the geoms on the arm and shear (the platform deck excluded)."""
        root = self.model.body_rootid
        ids = [g for g in range(self.model.ngeom)
               if root[self.model.geom_bodyid[g]] == root[self.platform_body]
               and self.model.geom_bodyid[g] != self.platform_body]
        return np.array(ids, int)


def _place(robot_sim: MujocoRobot, scratch: mujoco.MjData, q: np.ndarray, base_x: float, blade: float = 0.0) -> None:
    """Put the arm at ``q`` [rad], the moving part at ``blade`` [rad or m: the tool's joint] and the platform at ``base_x`` [m] in
    ``scratch`` (the rest of the scene as it is now) and run the kinematics."""
    scratch.qpos[:] = robot_sim.data.qpos
    scratch.qpos[robot_sim.qadr] = q
    scratch.qpos[robot_sim.blade_qadr] = blade
    scratch.qpos[robot_sim.base_qadr] = base_x - robot_sim.base_x0
    mujoco.mj_kinematics(robot_sim.model, scratch)


def touch_rule(target) -> Callable[[int, float | None], bool]:
    """``may_touch(organ_id, s)``: True when the robot may touch organ ``organ_id`` at arc length ``s``
    [m] (None: unknown) while cutting ``target``: the organ is the target's or in ``touch_ok``, or
    (``s`` known) the point lies beyond one of the ``touch_beyond`` cuts: wood the plan removes."""
    allowed = set(getattr(target, "touch_ok", ()) or ())
    if getattr(target, "organ_id", None) is not None:
        allowed.add(int(target.organ_id))
    nearest = nearest_cuts(getattr(target, "touch_beyond", ()) or ())  # once per target, not per contact

    def may_touch(organ_id: int, s: float | None) -> bool:
        return organ_id in allowed or (s is not None and _beyond(nearest, organ_id, s))

    return may_touch


def _excused(target, geom_organ: np.ndarray, geom_s: np.ndarray | None) -> Callable[[int], bool]:
    """``excused(geom)``: True when the robot may touch that geom at ``target`` (:func:`touch_rule`;
    without arc lengths ``geom_s``, only the target's and the ``touch_ok`` organs)."""
    may_touch = touch_rule(target)

    def excused(g: int) -> bool:
        o = int(geom_organ[g])
        return o >= 0 and may_touch(o, None if geom_s is None else geom_s[g])

    return excused


TOUCH = " would touch "  # collision_checker's report: "<robot body> would touch <geom>"
NEAR = " would pass within "  # ... and of a clearance it does not keep: "<robot body> would pass within 1.2 mm of <geom>"


def _touch_report(model: mujoco.MjModel, robot_geom: int, other: int, gap_m: float | None = None) -> str:
    """The checkers' report of a contact: "<robot body> would touch <geom>"; with ``gap_m`` [m], of a pass
    that close: "<robot body> would pass within 1.2 mm of <geom>"."""
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, other) or f"geom {other}"
    body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[robot_geom])
    return f"{body}{TOUCH}{name}" if gap_m is None else f"{body}{NEAR}{gap_m * 1000:.1f} mm of {name}"


def tool_geoms(robot_sim: MujocoRobot) -> np.ndarray:
    """The robot's geoms rigid with the tool: the shear's housing and its fixed and moving blades (every
    body under the ``shear`` body)."""
    model = robot_sim.model
    shear_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{robot_sim.prefix}shear")
    rigid = {shear_body}
    for b in range(model.nbody):  # bodies are numbered parents first
        if model.body_parentid[b] in rigid:
            rigid.add(b)
    return np.array([g for g in robot_sim.robot_geoms() if model.geom_bodyid[g] in rigid], int)


def moving_geoms(robot_sim: MujocoRobot) -> np.ndarray:
    """The robot's geoms on the tool's moving part (the ``shear_blade`` body: a shear's moving blade, a
    rotary cutter's bit)."""
    model = robot_sim.model
    blade = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{robot_sim.prefix}shear_blade")
    return np.array([g for g in robot_sim.robot_geoms() if model.geom_bodyid[g] == blade], int)


def unyielding_geoms(robot_sim: MujocoRobot, scene) -> np.ndarray:
    """The geoms that do not give way when the tool strikes them: the main cordon (with ``scene``, which
    names it) and the arena's solid geoms (posts, wires, trunk, distractors; the ground plane aside), off
    the robot's platform."""
    from sim.scene import geom_maps

    model = robot_sim.model
    geom_organ, _ = geom_maps(model)
    on_platform = model.body_rootid[model.geom_bodyid] == model.body_rootid[robot_sim.platform_body]
    solid = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    arena = (geom_organ < 0) & (model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE)
    cordon = geom_organ == (scene.vine.main_cordon.id if scene is not None else -2)
    keep = ~on_platform & solid & (arena | cordon)
    keep[robot_sim.robot_geoms()] = False
    return np.flatnonzero(keep)


def _robot_contacts(scratch: mujoco.MjData, is_robot: np.ndarray) -> Iterator[tuple[int, int, float]]:
    """``(robot geom, other geom, distance [m])`` of each contact in ``scratch`` between a robot geom
    (``is_robot``) and anything else, in MuJoCo's order."""
    n = scratch.ncon
    g1, g2, dist = scratch.contact.geom1[:n], scratch.contact.geom2[:n], scratch.contact.dist[:n]
    for k in np.flatnonzero(is_robot[g1] != is_robot[g2]):
        mine, other = (int(g1[k]), int(g2[k])) if is_robot[g1[k]] else (int(g2[k]), int(g1[k]))
        yield mine, other, float(dist[k])


def collision_checker(robot_sim: MujocoRobot, scene=None) -> Callable[[np.ndarray, float, object], str | None]:
    """A planner ``collision_check(q, base_x, target)`` that places the robot in a scratch copy of the
    scene and reports the first robot contact with anything but the target's organ (vine geoms named
    ``vine/o{id}/...``, :func:`sim.scene.geom_maps`); ``target.organ_id`` None ignores no organ.

    Also ignored: organs in ``target.touch_ok``, and with ``scene`` (the :class:`sim.scene.VineScene`,
    for the arc lengths of the geoms) the capsules and buds beyond ``s`` of each ``(organ, s)`` in
    ``target.touch_beyond``: wood the plan removes anyway. ``blade`` [rad or m]: the moving part's
    position, a blade's angle or a bit's travel (0 = open, the default; the closing sweep is checked at the cut pose).
    ``clearance_m`` [m]: the tool (:func:`tool_geoms`) must also keep this far from what does not give way
    (:func:`unyielding_geoms`), else the report says how near it passes ("robot/shear_blade would pass
    within 1.2 mm of vine/o1/s6"); 0 (the default): touching is all that counts. ``blade_clearance_m``
    [m]: the same for the moving part alone (:func:`moving_geoms`; the larger of the two holds for it)."""
    from sim.scene import geom_maps

    model = robot_sim.model
    scratch = mujoco.MjData(model)
    geom_organ, _ = geom_maps(model)
    is_robot = np.zeros(model.ngeom, bool)
    is_robot[robot_sim.robot_geoms()] = True
    geom_s = geom_arc_lengths(scene, model.ngeom) if scene is not None else None
    tool, moving = tool_geoms(robot_sim), moving_geoms(robot_sim)
    hard = np.zeros(model.ngeom, bool)
    hard[unyielding_geoms(robot_sim, scene)] = True
    keep = np.zeros(model.ngeom)  # [m] per robot geom, the gap it keeps from hard geoms in this call

    def check(q: np.ndarray, base_x: float, target, blade: float = 0.0, clearance_m: float = 0.0,
              blade_clearance_m: float = 0.0) -> str | None:
        _place(robot_sim, scratch, q, base_x, blade)
        keep[tool] = clearance_m
        keep[moving] = max(clearance_m, blade_clearance_m)
        if clearance_m > 0 or blade_clearance_m > 0:
            # MuJoCo reports a pair as a contact while its distance is under the larger of the two geoms'
            # margins: with the tool's set to the clearance for this one call, its near passes come too
            margin = model.geom_margin[tool].copy()
            model.geom_margin[tool] = keep[tool]
            try:
                mujoco.mj_collision(model, scratch)
            finally:
                model.geom_margin[tool] = margin
        else:
            mujoco.mj_collision(model, scratch)
        excused = _excused(target, geom_organ, geom_s)
        # the contacts between the robot and the rest, in MuJoCo's order (the first unexcused one is reported)
        near = None
        for mine, other, dist in _robot_contacts(scratch, is_robot):
            if excused(other):
                continue
            if dist < 0.0 or keep[mine] <= 0:
                return _touch_report(model, mine, other)
            if near is None and hard[other] and dist < keep[mine]:
                near = (mine, other, dist)
        return _touch_report(model, *near) if near is not None else None

    return check


def vine_touches(robot_sim: MujocoRobot, scene) -> Callable[[np.ndarray, float], set[tuple[int, float]]]:
    """``touches(q, base_x)``: the vine geoms the robot at arm joints ``q`` [rad] with the platform at ``base_x``
    [m] and the moving part open would touch, as ``(organ id, s)`` with ``s`` [m] the arc length from which each
    counts as beyond a cut (:func:`geom_arc_lengths`), in a scratch copy of the scene as it is now."""
    from sim.scene import geom_maps

    model = robot_sim.model
    scratch = mujoco.MjData(model)
    geom_organ, _ = geom_maps(model)
    is_robot = np.zeros(model.ngeom, bool)
    is_robot[robot_sim.robot_geoms()] = True
    geom_s = geom_arc_lengths(scene, model.ngeom)

    def touches(q: np.ndarray, base_x: float) -> set[tuple[int, float]]:
        _place(robot_sim, scratch, q, base_x)
        mujoco.mj_collision(model, scratch)
        return {(int(geom_organ[other]), float(geom_s[other])) for _, other, dist in _robot_contacts(scratch, is_robot)
                if dist < 0.0 and geom_organ[other] >= 0}

    return touches


def tool_checker(robot_sim: MujocoRobot, scene=None) -> Callable[..., str | None]:
    """``check(T, target, blade=0.0)``: what :func:`collision_checker` would report for the parts rigid
    with the tool (the shear's housing, its fixed and moving blades) with the tool frame at world pose
    ``T`` (4x4) and the moving part at ``blade`` [rad or m], whatever the arm's joints and the platform's
    position: a cut pose it refuses is refused from every configuration, so a planner may drop it
    before solving the arm's IK (``control.planner.Planner(tool_check=...)``). The same contact bits,
    excuses (``target.organ_id``, ``touch_ok``, ``touch_beyond`` with ``scene``) and report text
    ("robot/shear would touch vine/o3/s0") as :func:`collision_checker`; the scene (vine, cut-away wood)
    is read as it is now. ``blade_clearance_m`` [m]: the moving part (:func:`moving_geoms`) must also keep
    this far from what does not give way (:func:`unyielding_geoms`), as in :func:`collision_checker`.
    Geometry: MuJoCo's signed distance between each tool geom and each geom whose bounding sphere it may
    reach (contact iff below 0: the scene's geoms have no margin)."""
    from sim.scene import geom_maps

    model = robot_sim.model
    scratch = mujoco.MjData(model)
    geom_organ, _ = geom_maps(model)
    mine = tool_geoms(robot_sim)
    on_platform = model.body_rootid[model.geom_bodyid] == model.body_rootid[robot_sim.platform_body]
    others = np.flatnonzero(~on_platform)
    plane = model.geom_type[others] == mujoco.mjtGeom.mjGEOM_PLANE
    geom_s = geom_arc_lengths(scene, model.ngeom) if scene is not None else None
    on_blade = np.isin(mine, moving_geoms(robot_sim))
    hard = np.zeros(model.ngeom, bool)
    hard[unyielding_geoms(robot_sim, scene)] = True
    # blade angle -> tool-frame positions and rotations of the tool geoms, and the radius [m] about the
    # tool frame's origin of a sphere holding all their bounding spheres
    in_tool: dict[float, tuple[np.ndarray, np.ndarray, float]] = {}
    state = {"qpos": None}

    def tool_frame_geoms(blade: float) -> tuple[np.ndarray, np.ndarray, float]:
        if blade not in in_tool:
            _place(robot_sim, scratch, robot_sim.robot.q_home, robot_sim.base_x(), blade)
            R0 = scratch.xmat[robot_sim.tool_body].reshape(3, 3)
            p0 = scratch.xpos[robot_sim.tool_body]
            pos = (scratch.geom_xpos[mine] - p0) @ R0
            rot = np.einsum("ji,njk->nik", R0, scratch.geom_xmat[mine].reshape(-1, 3, 3))
            in_tool[blade] = (pos, rot, float(np.max(np.linalg.norm(pos, axis=1) + model.geom_rbound[mine])))
            state["qpos"] = None  # the scratch now holds the arm at home
        return in_tool[blade]

    def check(T: np.ndarray, target, blade: float = 0.0, blade_clearance_m: float = 0.0) -> str | None:
        pos, rot, reach = tool_frame_geoms(float(blade))
        reach += blade_clearance_m
        if state["qpos"] is None or not np.array_equal(state["qpos"], robot_sim.data.qpos):
            scratch.qpos[:] = robot_sim.data.qpos  # the vine as it is now
            mujoco.mj_kinematics(model, scratch)
            state["qpos"] = robot_sim.data.qpos.copy()
        R, p = np.asarray(T[:3, :3], float), np.asarray(T[:3, 3], float)
        scratch.geom_xpos[mine] = pos @ R.T + p
        scratch.geom_xmat[mine] = np.einsum("ij,njk->nik", R, rot).reshape(-1, 9)
        excused = _excused(target, geom_organ, geom_s)
        # Broad phase in two steps: the geoms whose bounding sphere meets the sphere holding the whole
        # tool (a superset of those meeting one tool geom's; in the same order), then per tool geom.
        keep = plane | (np.linalg.norm(scratch.geom_xpos[others] - p, axis=1) - model.geom_rbound[others]
                        < reach + 1e-6)
        near = others[keep]
        gap = (np.linalg.norm(scratch.geom_xpos[mine][:, None] - scratch.geom_xpos[near][None], axis=2)
               - model.geom_rbound[mine][:, None] - model.geom_rbound[near][None])
        gap[:, plane[keep]] = -np.inf  # a plane's bounding radius is 0: it reaches everywhere
        # MuJoCo's contact bits, read now: cutting clears them on the wood it removes and the kerf
        contype, conaffinity = model.geom_contype, model.geom_conaffinity
        pairs = (contype[mine][:, None] & conaffinity[near][None]) | (contype[near][None] & conaffinity[mine][:, None])
        keep = np.where(on_blade[:, None] & hard[near][None], blade_clearance_m, 0.0)
        first_near = None
        for i, j in zip(*np.nonzero((gap < keep) & (pairs != 0))):
            g, h = int(mine[i]), int(near[j])
            if excused(h):
                continue
            d = mujoco.mj_geomDistance(model, scratch, g, h, keep[i, j], None)
            if d < 0.0:
                return _touch_report(model, g, h)
            if first_near is None and d < keep[i, j]:
                first_near = (g, h, float(d))
        return _touch_report(model, *first_near) if first_near is not None else None

    return check


def touching_body(msg: str) -> str | None:
    """The robot body a :func:`collision_checker` report of a touch or of a clearance not kept names
    (``"robot/shear"``), or None for any other message."""
    for word in (TOUCH, NEAR):
        body, sep, _ = msg.partition(word)
        if sep:
            return body
    return None


def clearance_meter(robot_sim: MujocoRobot, scene=None, reach_m: float = 0.02, sweep: tuple[float, ...] = (),
                    at_target_m: float = 0.005) -> Callable[[np.ndarray, float, object], float]:
    """A planner ``clearance(q, base_x, target)``: the smallest distance [m] between the robot and
    anything :func:`collision_checker` would report (the target's organ, its ``touch_ok`` organs and
    the wood beyond its ``touch_beyond`` cuts do not count), capped at ``reach_m``; negative when
    they overlap. Canes sway and tracking errs by a few mm, so of two clear poses the planner
    prefers the roomier one.

    ``sweep`` [rad or m]: moving-part positions at which the gap is measured too when the tool point lies within
    ``at_target_m`` [m] of ``target.position`` (a cut pose, IK's error and a shallower pose's 3 mm,
    ``control.planner.Planner(shallow_m=...)``, included): the closing blade passes nearer the wood
    beside the jaw than the open one, and the organ it cuts drags it there."""
    from sim.scene import geom_maps

    model = robot_sim.model
    scratch = mujoco.MjData(model)
    geom_organ, _ = geom_maps(model)
    robot_geoms = robot_sim.robot_geoms()
    on_platform = model.body_rootid[model.geom_bodyid] == model.body_rootid[robot_sim.platform_body]
    others = np.flatnonzero(~on_platform & (model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE))
    geom_s = geom_arc_lengths(scene, model.ngeom) if scene is not None else None

    def gap_at(q: np.ndarray, base_x: float, excused, blade: float) -> float:
        _place(robot_sim, scratch, q, base_x, blade)
        # Broad phase by bounding spheres, then exact distances for the few pairs within reach.
        pa, ra = scratch.geom_xpos[robot_geoms], model.geom_rbound[robot_geoms]
        pb, rb = scratch.geom_xpos[others], model.geom_rbound[others]
        gap = np.linalg.norm(pa[:, None] - pb[None], axis=2) - ra[:, None] - rb[None]
        best = reach_m
        for i, j in zip(*np.nonzero(gap < reach_m)):
            g = int(others[j])
            if not excused(g):
                best = min(best, mujoco.mj_geomDistance(model, scratch, int(robot_geoms[i]), g, reach_m, None))
        return float(best)

    def clearance(q: np.ndarray, base_x: float, target) -> float:
        excused = _excused(target, geom_organ, geom_s)
        best = gap_at(q, base_x, excused, 0.0)
        position = getattr(target, "position", None)
        if sweep and position is not None and np.linalg.norm(scratch.xpos[robot_sim.tool_body] - np.asarray(position)) <= at_target_m:
            best = min([best] + [gap_at(q, base_x, excused, b) for b in sweep])
        return best

    return clearance


#: [m] how far past its planned point a cut may land on its organ: the approach bends the cane, and the
#: blade crosses it a little further along (benchmarks/RESULTS.md gives the measured spread).
CUT_LANDING_M = 0.003


def geom_arc_lengths(scene, ngeom: int) -> np.ndarray:
    """Per geom the arc length [m] on its organ from which it counts as beyond a cut: where it starts
    (capsule), or :data:`CUT_LANDING_M` before where it sits (bud); NaN if not vine.

    A capsule counts as beyond a cut only when it starts there: its part below the cut is the kept stub.
    A bud counts so only when it sits :data:`CUT_LANDING_M` or more beyond: a cut that lands a little past
    its point keeps a bud just beyond it, and an approach planned as if it went presses into it."""
    out = np.full(ngeom, np.nan)
    for segs in scene.organ_segments.values():
        for _, g, s0, _ in segs:
            out[g] = s0
    for organ_id, geoms in scene.node_geoms.items():
        nodes = scene.vine.organ(organ_id).nodes
        for j, g in enumerate(geoms):
            out[g] = nodes[j] - CUT_LANDING_M
    return out


def beyond_ok(beyond, organ_id: int, s: float) -> bool:
    """True when arc length ``s`` [m] of ``organ_id`` lies at or beyond the cut of an ``(organ, s_cut)`` in
    ``beyond`` (s_cut < 0: the whole organ)."""
    return _beyond(nearest_cuts(beyond), organ_id, s)


def nearest_cuts(beyond) -> dict[int, float]:
    """Each organ's nearest cut [m] of the ``(organ, s_cut)`` in ``beyond``: beyond any of its cuts is beyond that one."""
    out: dict[int, float] = {}
    for o, s_cut in beyond:
        out[o] = min(s_cut, out.get(o, np.inf))
    return out


def _beyond(nearest: dict[int, float], organ_id: int, s: float) -> bool:
    """:func:`beyond_ok` from :func:`nearest_cuts`."""
    return organ_id in nearest and s >= nearest[organ_id]


__all__ = ["DEFAULT_PREFIX", "MujocoRobot", "PLATFORM_MASS", "attach_robot", "beyond_ok", "moving_geoms", "clearance_meter", "nearest_cuts", "collision_checker", "tool_checker", "touching_body",
           "geom_arc_lengths", "touch_rule", "vine_touches"]
