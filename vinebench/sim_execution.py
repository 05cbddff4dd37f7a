"""Execute the controller's cut plan in MuJoCo: contacts watched every step, the shear cuts, the vine reacts.

One attempt per planned cut, run through :class:`control.executor.Executor` on
:class:`sim.robot.MujocoRobot`::

    [platform move] -> pre-cut pose (ruckig) -> straight approach -> close shear -> open -> retreat

Every control step :class:`ContactMonitor` records the robot's contacts with the
world and the vine (peak normal force per structure and organ), so a careless
approach that pushes a cane away or leans on a wire shows in the attempt's
record. While the shear closes, :class:`CutTrigger` cuts the vine (through
:class:`sim.cutting.ShearCutter`) at the first step the moving blade touches a
vine capsule, or when the blade reaches its closed angle: the cut is judged on
the vine as it is *then*, bent by the approach.

The attempt records are the input of :mod:`vinebench.scoring`.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Any, Callable

import mujoco
import numpy as np

from control.executor import tool_tracking_error_m
from control.planner_params import PlannerParams
from sim.cutting import CutEvent, ShearCutter, removed_by_cut
from vinebench.attempts import CutAttempt, TargetRecord

#: Structure names of static world geoms, from their ``arena/<kind>/...`` names (sim.arena).
ARENA_KINDS = ("post", "wire", "trunk", "ground")
_KIND_CODE = {"none": 0, "vine": 1, **{k: i + 2 for i, k in enumerate(ARENA_KINDS)}, "other": 2 + len(ARENA_KINDS)}
_CODE_KIND = {v: k for k, v in _KIND_CODE.items()}


def geom_kinds(model: mujoco.MjModel, geom_organ: np.ndarray) -> np.ndarray:
    """Per geom a code of :data:`_KIND_CODE`: vine, post, wire, trunk, ground, or other."""
    codes = np.zeros(model.ngeom, dtype=np.int64)
    for g in range(model.ngeom):
        if geom_organ[g] >= 0:
            codes[g] = _KIND_CODE["vine"]
            continue
        name = model.geom(g).name
        kind = "other"
        if name.startswith("arena/"):
            part = name.split("/")[1]
            kind = part if part in ARENA_KINDS else "other"
        codes[g] = _KIND_CODE[kind]
    return codes


@dataclass
class ContactPeak:
    """Largest contact normal force [N] between the robot and one structure (or one organ) in an attempt."""

    kind: str
    organ: int | None
    peak_force_n: float
    s: float | None  # arc length of the touched organ at the peak [m]
    robot_body: str
    time_s: float
    phase: str

    def to_dict(self) -> dict[str, Any]:
        return {"with": self.kind, "organ": self.organ, "peak_force_n": round(self.peak_force_n, 4),
                "s": None if self.s is None else round(self.s, 5), "robot_body": self.robot_body,
                "time_s": round(self.time_s, 4), "phase": self.phase}


class ContactMonitor:
    """Watches the robot's contacts each step; :meth:`take` returns and clears the peaks so far.
    ``vine_force_n`` [N]: the largest robot-vine contact normal force of the last :meth:`step`."""

    def __init__(self, model: mujoco.MjModel, robot_geoms: np.ndarray, geom_organ: np.ndarray, cutter: ShearCutter):
        self.model = model
        self.is_robot = np.zeros(model.ngeom, dtype=bool)
        self.is_robot[np.asarray(robot_geoms, dtype=int)] = True
        self.kinds = geom_kinds(model, geom_organ)
        self.geom_organ = geom_organ
        self.cutter = cutter
        self._force = np.zeros(6)
        self._bud_s = {g: float(cutter.vine.organ(o).nodes[j]) for o, geoms in cutter.node_geoms.items()
                       for j, g in enumerate(geoms)}
        self.peaks: dict[tuple[str, int | None], ContactPeak] = {}
        self.vine_force_n = 0.0

    def take(self) -> list[dict[str, Any]]:
        out = [p.to_dict() for _, p in sorted(self.peaks.items(), key=lambda kv: (kv[0][0], -1 if kv[0][1] is None else kv[0][1]))]
        self.peaks = {}
        return out

    def robot_vine_geoms(self, data: mujoco.MjData, robot_body: int) -> set[int]:
        """Vine geoms touching any geom of body ``robot_body`` now."""
        out = set()
        n = data.ncon
        if n == 0:
            return out
        geoms = data.contact.geom[:n]
        for g1, g2 in geoms:
            for mine, other in ((g1, g2), (g2, g1)):
                if self.model.geom_bodyid[mine] == robot_body and self.geom_organ[other] >= 0:
                    out.add(int(other))
        return out

    def step(self, data: mujoco.MjData, phase: str) -> None:
        self.vine_force_n = 0.0
        n = data.ncon
        if n == 0:
            return
        geoms = data.contact.geom[:n]
        r1, r2 = self.is_robot[geoms[:, 0]], self.is_robot[geoms[:, 1]]
        for i in np.flatnonzero(r1 ^ r2):
            mine, other = (geoms[i, 0], geoms[i, 1]) if r1[i] else (geoms[i, 1], geoms[i, 0])
            code = int(self.kinds[other])
            if code == 0:
                continue
            mujoco.mj_contactForce(self.model, data, int(i), self._force)
            f = abs(float(self._force[0]))
            kind = _CODE_KIND[code]
            organ = int(self.geom_organ[other]) if kind == "vine" else None
            if kind == "vine":
                self.vine_force_n = max(self.vine_force_n, f)
            key = (kind, organ)
            old = self.peaks.get(key)
            if old is not None and old.peak_force_n >= f:
                continue
            s = None
            if organ is not None:
                seg = self.cutter.segment_of(int(other))
                if seg is not None:
                    s = _arc_length_at(self.model, data, seg, data.contact.pos[i])
                else:
                    s = self._bud_s.get(int(other))  # a bud: its node's arc length
            body = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, int(self.model.geom_bodyid[mine])) or ""
            self.peaks[key] = ContactPeak(kind, organ, f, s, body, float(data.time), phase)


def _arc_length_at(model: mujoco.MjModel, data: mujoco.MjData, seg, point: np.ndarray) -> float:
    """Arc length [m] of the capsule-centreline point nearest ``point`` (world, m)."""
    centre = data.geom_xpos[seg.geom_id]
    axis = data.geom_xmat[seg.geom_id].reshape(3, 3)[:, 2]
    half = model.geom_size[seg.geom_id, 1]
    t = float(np.clip((np.asarray(point) - centre) @ axis / (2 * half) + 0.5, 0.0, 1.0)) if half > 0 else 0.0
    return seg.s0 + t * (seg.s1 - seg.s0)


@dataclass
class CutTrigger:
    """Cuts once per closing: at the first step the moving blade touches a vine part whose centreline
    crosses the blade plane within the jaw, or when the shear is closed (whatever lies in the jaw then).

    The blade's reaction: from the cut on, for as long as the blade takes through the wood
    (``ToolSpec.traverse_time_s``, times the feed's slowdown), each cut organ's stub is pushed at the cut
    point along the closing direction (tool -y), and the tool body by the opposite force (MuJoCo
    ``xfrc_applied``), so the compliant cane and the arm feel it. The force rises and falls as a half
    sine, as the length of wood the blade engages does across a round section, and peaks at
    ``ToolSpec.reaction_n`` (a share of the cutting force, by tool kind; ``ToolSpec.held_feed`` with a
    feed limit)."""

    cutter: ShearCutter
    monitor: ContactMonitor
    blade_body: int
    tool_body: int
    events: list[CutEvent] = field(default_factory=list)
    fired: bool = False
    #: the reaction being applied: (body, point [m, world], force [N, world]) per push, and until when [s]
    pushes: list[tuple[int, np.ndarray, np.ndarray]] = field(default_factory=list)
    push_from_s: float = -1.0
    push_until_s: float = -1.0

    def arm(self, model: mujoco.MjModel) -> None:
        self.cutter.release_kerf(model)  # the last cut's blades have left its kerf
        self.events, self.fired = [], False
        self.cutter.stalled = []

    def release(self, data: mujoco.MjData) -> None:
        """Stop the blade's reaction forces."""
        for body, _, _ in self.pushes:
            data.xfrc_applied[body] = 0.0
        self.pushes, self.push_from_s, self.push_until_s = [], -1.0, -1.0

    def apply_reaction(self, data: mujoco.MjData) -> None:
        """Apply (or, their time over, end) the reaction forces of the last cut."""
        if not self.pushes:
            return
        if data.time > self.push_until_s:
            self.release(data)
            return
        for body, _, _ in self.pushes:
            data.xfrc_applied[body] = 0.0
        span = self.push_until_s - self.push_from_s
        share = float(np.sin(np.pi * (data.time - self.push_from_s) / span)) if span > 0 else 1.0
        for body, point, force in self.pushes:
            data.xfrc_applied[body, :3] += share * force
            data.xfrc_applied[body, 3:] += np.cross(point - data.xipos[body], share * force)

    def start_reaction(self, data: mujoco.MjData, feed_limit_n: float | None = None) -> None:
        """Start the reaction forces of the cuts just made (:attr:`events`), each feed held to at most
        ``feed_limit_n`` [N] (:meth:`control.tool_spec.ToolSpec.held_feed`: slower, for longer)."""
        tool = self.cutter.tool
        k = self.cutter.vine.cutting_strength_n_per_mm2
        closing = -data.xmat[self.tool_body].reshape(3, 3)[:, 1]  # the moving part closes towards tool -y
        longest = 0.0
        for e in self.events:
            push_n, slow = tool.held_feed(2 * e.radius, k, feed_limit_n)
            if push_n <= 0.0:
                continue  # a bypass shear: the blades' forces cancel in the wood
            f = push_n * closing
            point = np.asarray(e.point, float)
            stub = self.cutter.stub_segment(e.organ, e.s)
            self.pushes += ([(stub.body_id, point, f)] if stub is not None else []) + [(self.tool_body, point, -f)]
            longest = max(longest, slow * tool.traverse_time_s(2 * e.radius))
        self.push_from_s = float(data.time)
        self.push_until_s = self.push_from_s + longest

    def stall_note(self) -> str | None:
        """Why the last closing cut nothing, when it stalled on wood the tool cannot cut."""
        from control.tool_spec import beyond_tool_note

        if not self.cutter.stalled:
            return None
        k = self.cutter.vine.cutting_strength_n_per_mm2
        what = "; ".join(f"organ {o} ({beyond_tool_note(self.cutter.tool, d, k)})" for o, _, d, _ in self.cutter.stalled)
        return f"stalled on {what}"

    def step(self, model: mujoco.MjModel, data: mujoco.MjData, closed: bool, feed_limit_n: float | None = None) -> None:
        """One control step of a closing shear: cut when the blade meets the wood (or is ``closed``), then
        apply the reaction (``feed_limit_n``: :meth:`start_reaction`)."""
        if self.fired:
            self.apply_reaction(data)
            return
        touching = self.monitor.robot_vine_geoms(data, self.blade_body)
        if not (closed or touching):
            return
        p = data.xpos[self.tool_body].copy()
        n = data.xmat[self.tool_body].reshape(3, 3)[:, 0].copy()  # tool x: the blade-plane normal (control.description)
        if closed or self.cutter.crossings(model, data, p, n):
            self.events = self.cutter.close(model, data, p, n)
            self.fired = True
            self.start_reaction(data, feed_limit_n)
            self.apply_reaction(data)


# -- the world the trial runs in ---------------------------------------------------
@dataclass
class SimWorld:
    """Compiled vine world with the robot attached, and everything that watches it."""

    scene: Any  # sim.scene.VineScene
    data: mujoco.MjData
    robot: Any  # control.model.RobotModel
    sim: Any  # sim.robot.MujocoRobot
    cutter: ShearCutter
    monitor: ContactMonitor
    trigger: CutTrigger
    robot_geoms: np.ndarray
    mount: Any  # control.robots.BaseMount: where the platform carries the arm

    @property
    def side(self) -> str:
        """The side of the row the arm works from (``"-y"`` or ``"+y"``)."""
        return self.mount.side

    @property
    def model(self) -> mujoco.MjModel:
        return self.scene.model

    @functools.cached_property
    def self_collision(self):
        """The planner's self-collision check of the arm (:class:`control.self_collision.SelfCollision`)."""
        from control.self_collision import SelfCollision

        return SelfCollision(self.robot)


def build_sim_world(vine, robot_name: str, rng: np.random.Generator, base_x: float, tool=None,
                    mount=None) -> SimWorld:
    """Vine world (arena + compliant vine + camera) with ``robot_name`` carrying ``tool`` (a
    :class:`control.tool_spec.ToolSpec`; None: the default shear) attached on its platform at ``base_x`` [m],
    the arm at rest in its home pose. The arena's random looks are drawn from ``rng``. ``mount``
    (:class:`control.robots.BaseMount`; default the robot's registry entry, on the y < 0 side) places the platform.
    """
    from control.description import SHEAR
    from control.model import load_robot_model
    from sim.robot import DEFAULT_PREFIX, MujocoRobot, attach_robot
    from sim.scene import build_world_spec, geom_maps, scene_from_model

    world = build_world_spec(vine, rng)
    tool = tool or SHEAR
    attach_robot(world, robot_name, base_x=base_x, tool=tool, mount=mount)
    model = world.compile()
    scene = scene_from_model(model, vine, world)
    data = mujoco.MjData(model)
    robot = load_robot_model(robot_name, tool)
    sim = MujocoRobot(model, data, robot)
    sim.reset(robot.q_home, base_x)
    cutter = ShearCutter.from_scene(scene, tool)
    geom_organ, _ = geom_maps(model)
    robot_geoms = sim.robot_geoms()
    monitor = ContactMonitor(model, robot_geoms, geom_organ, cutter)
    blade = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{DEFAULT_PREFIX}shear_blade")
    if blade < 0:
        raise ValueError(f"the robot has no body {DEFAULT_PREFIX}shear_blade (control.description names the moving blade so)")
    trigger = CutTrigger(cutter, monitor, blade, sim.tool_body)
    return SimWorld(scene, data, robot, sim, cutter, monitor, trigger, robot_geoms, mount or robot.info.mount)


def jaw_others(world: SimWorld, point: np.ndarray, normal: np.ndarray, own: set, beyond=(),
               margin_m: float = 0.0) -> list[int]:
    """Organs other than ``own`` whose centreline crosses the blade plane (unit ``normal``) between the
    blades around the cutting point ``point`` [m, world]: what closing there would cut too.
    A crossing beyond ``s`` of an ``(organ, s)`` in ``beyond`` does not count (wood the plan removes).
    ``margin_m`` [m]: the jaw taken that much wider (:meth:`sim.cutting.ShearCutter.crossings`), for a check
    made before the cut.

    Reads the simulated vine where it is now; on a robot the same test runs on the perceived
    plant model.
    """
    from sim.robot import beyond_ok

    found = world.cutter.crossings(world.model, world.data, np.asarray(point, float), np.asarray(normal, float),
                                   margin_m)
    return sorted({seg.organ_id for seg, s, _ in found if not beyond_ok(beyond, seg.organ_id, s)} - own)


#: jaw_clear_check's reports (read back by tool_pose_blocked): another organ between the blades, and a
#: collision of the closing blade (the collision checker's report after this prefix).
JAW_OTHERS = "closing would also cut"
#: an attempt whose approach the collision reflex stopped (control.executor.ApproachGuard)
STOPPED = ("not closed: the approach stopped, the tool held off its line or a joint's torque demand near its limit "
           "(the tool pressed on something)")
CLOSING = "closing: "


def jaw_organs(target) -> set[int | None]:
    """The organs that may lie between the blades when cutting ``target`` (a :class:`control.planner.CutTarget`):
    its own, those it may touch (``touch_ok``) and those the closing may cut along with it (``jaw_ok``)."""
    return {target.organ_id, *target.touch_ok, *target.jaw_ok}


def jaw_clear_check(world: SimWorld, base_check, soft_depth_m: float = 0.0, tol_m: float = 0.003,
                    soft_radius_m: float = 0.11, sweep: tuple[float, ...] = (), sweep_clearance_m: float = 0.0,
                    jaw_margin_m: float = 0.0):
    """Wrap a planner collision check (``check(q, base_x, target)``) for a compliant vine.

    * Near the target (cutting point within ``soft_radius_m`` [m] of it: the approach from the
      8 cm stand-off) the shear may press into canes, spurs and arms by up to ``soft_depth_m`` [m]:
      they bend away (a 6 mm cane, 10 cm long, takes about 0.6 N per mm); the trial's contact
      monitor and scoring judge the force. The cordon, wires, posts and trunk stay collisions,
      and so does everything on transfers between cuts.
    * A configuration that puts the cutting point on the target (within ``tol_m`` [m]) is refused
      when another organ lies between the blades (:func:`jaw_others`): closing would cut it too.
      The target's own organ and the others it may close on (:func:`jaw_organs`) do not count there; the
      jaw is taken ``jaw_margin_m`` [m] wider than the cut's (the vine moves before the blade meets it).
    * With ``sweep`` (moving-part positions [rad or m], e.g. :meth:`control.tool_spec.MovingPart.sweep`;
      ``base_check`` then takes ``blade=`` and ``blade_clearance_m=``, as :func:`sim.robot.collision_checker`
      does) the moving blade is also checked at each of them at the cut pose: its sweep must not strike kept
      wood beside the jaw, and must pass the cordon and the trellis ``sweep_clearance_m`` [m] away (the gap
      between two samples, and the arm giving a little while the blade goes through the wood).
    """
    model, sim = world.model, world.sim
    scratch = mujoco.MjData(model)
    is_robot = np.zeros(model.ngeom, dtype=bool)
    is_robot[world.robot_geoms] = True
    geom_organ = world.monitor.geom_organ
    canes = tuple(o.id for o in world.scene.vine.organs if o.type != "main_cordon")

    def pressed_too_deep(q: np.ndarray, base_x: float, own: set) -> str | None:
        scratch.qpos[:] = world.data.qpos
        scratch.qpos[sim.qadr] = q
        scratch.qpos[sim.blade_qadr] = 0.0
        scratch.qpos[sim.base_qadr] = base_x - sim.base_x0
        mujoco.mj_kinematics(model, scratch)
        mujoco.mj_collision(model, scratch)
        n = scratch.ncon
        for (g1, g2), dist in zip(scratch.contact.geom[:n], scratch.contact.dist[:n]):
            if is_robot[g1] == is_robot[g2] or dist >= -soft_depth_m:
                continue
            other = g2 if is_robot[g1] else g1
            if geom_organ[other] >= 0 and int(geom_organ[other]) not in own:
                return f"the shear would press {-dist * 1000:.0f} mm into {model.geom(other).name}"
        return None

    def check(q: np.ndarray, base_x: float, target) -> str | None:
        if target is None:
            return base_check(q, base_x, target)
        T = world.robot.info.mount.world_from_base(base_x) @ world.robot.tool_pose(q)
        dist = float(np.linalg.norm(T[:3, 3] - np.asarray(target.position)))
        own = {target.organ_id, *target.touch_ok}
        if dist > soft_radius_m:
            # transfers run at joint speed: wood the plan removes is pushed hard there, and it hits the rest
            target = dataclasses.replace(target, touch_beyond=())
        if soft_depth_m > 0 and dist <= soft_radius_m:
            msg = base_check(q, base_x, dataclasses.replace(target, touch_ok=tuple(sorted({*target.touch_ok, *canes}))))
            msg = msg or pressed_too_deep(q, base_x, own)
        else:
            msg = base_check(q, base_x, target)
        if msg is not None or dist > tol_m:
            return msg
        return _jaw_verdict(world, T, jaw_organs(target), sweep, lambda blade: base_check(
            q, base_x, target, blade=blade, blade_clearance_m=sweep_clearance_m), jaw_margin_m)

    return check


def _jaw_verdict(world: SimWorld, T: np.ndarray, own: set, sweep: tuple[float, ...], closing,
                 jaw_margin_m: float = 0.0) -> str | None:
    """At a cut pose ``T`` (world), why closing there is refused: another organ than ``own`` between the
    blades (the jaw taken ``jaw_margin_m`` [m] wider), else the first report of ``closing(blade)`` (the check
    with the moving blade at ``blade`` [rad or m], None when clear) at each position of ``sweep``; None when
    neither."""
    others = jaw_others(world, T[:3, 3], T[:3, 0], own, margin_m=jaw_margin_m)
    if others:
        return f"{JAW_OTHERS} organ(s) {others} (inside the jaw)"
    for blade in sweep:
        msg = closing(blade)
        if msg is not None:
            return f"{CLOSING}{msg}"
    return None


def transfer_clear_check(world: SimWorld, contacts, clearance_m: float, soft_depth_m: float = 0.0):
    """A planner ``transfer_check`` (``control.planner.Planner(transfer_check=...)``): :func:`jaw_clear_check`
    over ``contacts`` (a :func:`sim.robot.collision_checker` check) with the tool keeping ``clearance_m`` [m]
    from the cordon and the trellis; None when ``clearance_m`` is 0 (the transfers take the planner's own
    check)."""
    if clearance_m <= 0:
        return None
    return jaw_clear_check(world, functools.partial(contacts, clearance_m=clearance_m), soft_depth_m)


def tool_pose_check(world: SimWorld, base_tool_check, soft_depth_m: float = 0.0, sweep: tuple[float, ...] = (),
                    sweep_clearance_m: float = 0.0, jaw_margin_m: float = 0.0):
    """A planner ``tool_check(T, target)`` (``control.planner.Planner(tool_check=...)``): the verdict of
    :func:`jaw_clear_check` on a cut pose that needs the tool's world pose ``T`` (4x4) alone: the shear's
    housing or open blade touching something (``base_tool_check``, :func:`sim.robot.tool_checker`), another
    organ between the blades (the jaw ``jaw_margin_m`` wider), the closing blade's ``sweep`` with its
    ``sweep_clearance_m``. None when
    ``soft_depth_m`` > 0: pressing into canes is judged with the whole robot placed, so no pose is dropped early."""
    if soft_depth_m > 0:
        return None

    def check(T: np.ndarray, target) -> str | None:
        return base_tool_check(T, target) or _jaw_verdict(
            world, T, jaw_organs(target), sweep,
            lambda blade: base_tool_check(T, target, blade=blade, blade_clearance_m=sweep_clearance_m), jaw_margin_m)

    return check


def planner_checks(world: SimWorld, params: PlannerParams | None = None) -> dict[str, Any]:
    """The trial's collision checks on ``world`` as :class:`control.planner.Planner` keyword arguments
    (``params``: a :class:`control.planner_params.PlannerParams`, None: the defaults), so that a trial and
    an environment judge a cut pose alike.

    * ``collision_check``: :func:`jaw_clear_check` around :func:`sim.robot.collision_checker`, with
      ``soft_depth_m`` and, with ``close_sweep``, the closing blade at positions ``sweep_step_m`` apart
      keeping ``sweep_clearance_m`` from the cordon and the trellis, and another organ in the jaw counting
      within ``jaw_margin_m`` of it;
    * ``tool_check``: :func:`tool_pose_check` around :func:`sim.robot.tool_checker`, the same verdicts on
      the tool alone; ``tool_blocked``: :func:`tool_pose_blocked`;
    * ``transfer_check``: :func:`transfer_clear_check` with ``transfer_clearance_m``;
    * ``plough_check`` (with ``prefer_clean_approach``): the contacts with only the target's own organ
      excused, the wood the plan removes counting;
    * ``clearance``: :func:`sim.robot.clearance_meter`, the closing blade's gap to kept wood counting
      with ``sweep_room``;
    * ``precedes`` (with ``clear_the_way``): :func:`clears_the_way`."""
    from sim.robot import clearance_meter, collision_checker, tool_checker

    params = PlannerParams() if params is None else params
    contacts = collision_checker(world.sim, scene=world.scene)
    closing = world.robot.tool.moving.sweep(params.sweep_step_m) if params.close_sweep else ()
    plough = ((lambda q, x, t: contacts(q, x, dataclasses.replace(t, touch_ok=(), touch_beyond=())))
              if params.prefer_clean_approach else None)
    return {
        "collision_check": jaw_clear_check(world, contacts, params.soft_depth_m, sweep=closing,
                                           sweep_clearance_m=params.sweep_clearance_m,
                                           jaw_margin_m=params.jaw_margin_m),
        "tool_check": tool_pose_check(world, tool_checker(world.sim, scene=world.scene), params.soft_depth_m,
                                      sweep=closing, sweep_clearance_m=params.sweep_clearance_m,
                                      jaw_margin_m=params.jaw_margin_m),
        "tool_blocked": tool_pose_blocked,
        "transfer_check": transfer_clear_check(world, contacts, params.transfer_clearance_m, params.soft_depth_m),
        "plough_check": plough,
        "clearance": clearance_meter(world.sim, scene=world.scene, sweep=closing if params.sweep_room else ()),
        "precedes": clears_the_way(world) if params.clear_the_way else None,
    }


def clears_the_way(world: SimWorld) -> Callable[[Any, Any], bool]:
    """A planner ``precedes(b, a)`` (:func:`control.planner.precedence_order`): True when cut ``b`` (a
    :class:`control.planner.PlannedCut`) takes off wood that cut ``a``'s straight approach touches (its own
    organ aside), on the vine as it is now: :func:`sim.robot.vine_touches` at every other waypoint, and
    :func:`sim.cutting.removed_by_cut` of ``b``'s organ at its cut, its own organ beyond the cut included."""
    from sim.robot import vine_touches

    touches = vine_touches(world.sim, world.scene)
    vine = world.scene.vine
    seen: dict[int, tuple[Any, set[tuple[int, float]]]] = {}  # id(cut) -> (cut, what its approach touches)

    def touched(a) -> set[tuple[int, float]]:
        hit = seen.get(id(a))
        if hit is None or hit[0] is not a:
            found = {t for q in a.approach.q[::2] for t in touches(q, a.base_x) if t[0] != a.target.organ_id}
            hit = seen[id(a)] = (a, found)
        return hit[1]

    def precedes(b, a) -> bool:
        organ, s_cut = b.target.organ_id, b.target.cut_s
        if organ is None or s_cut is None:
            return False
        gone, _ = removed_by_cut(vine, int(organ), float(s_cut))
        return any(o in gone or (o == organ and s >= s_cut) for o, s in touched(a))

    return precedes


def tool_pose_blocked(msg: str) -> bool:
    """Whether a refusal of :func:`jaw_clear_check` (over :func:`sim.robot.collision_checker`) comes from a
    part rigid with the tool: the shear's housing or blade touching something (open or closing), or
    another organ in the jaw. Such a tool pose is blocked whatever the arm's joints and the platform's
    position (``control.planner.Planner(tool_blocked=...)``); a link of the arm, or the arm itself, is not."""
    from sim.robot import DEFAULT_PREFIX, touching_body

    msg = msg.removeprefix(CLOSING)
    return msg.startswith(JAW_OTHERS) or touching_body(msg) in (f"{DEFAULT_PREFIX}shear", f"{DEFAULT_PREFIX}shear_blade")


def jaw_clear_target(world: SimWorld, target, along: np.ndarray, shifts_m: tuple[float, ...],
                     margin_m: float = 0.0):
    """``target`` moved along the organ direction ``along`` (unit, world) by the first of ``shifts_m`` [m]
    that leaves no other organ between the blades, the jaw ``margin_m`` [m] wider (0 first: unmoved if
    already clear); None if none does.

    The blade plane's normal is the target's tool x axis (the organ's axis), so the move keeps the
    cut square to the organ."""
    R = target.pose()[:3, :3]
    own = jaw_organs(target)
    for d in (0.0, *shifts_m):
        p = np.asarray(target.position, float) + d * np.asarray(along, float)
        if not jaw_others(world, p, R[:, 0], own, margin_m=margin_m):
            return target if d == 0.0 else dataclasses.replace(target, position=p)
    return None


class hidden_robot:
    """Context manager: the robot's geoms invisible (alpha 0) for a render, restored afterwards."""

    def __init__(self, world: SimWorld):
        self.world = world
        self.geoms = np.concatenate([world.robot_geoms, [mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_GEOM,
                                                                            "robot/platform/deck")]]).astype(int)
        self.geoms = self.geoms[self.geoms >= 0]

    def __enter__(self) -> None:
        m = self.world.model
        self._rgba = m.geom_rgba[self.geoms].copy()
        self._mat = m.geom_matid[self.geoms].copy()
        m.geom_matid[self.geoms] = -1
        m.geom_rgba[self.geoms, 3] = 0.0

    def __exit__(self, *exc) -> None:
        m = self.world.model
        m.geom_rgba[self.geoms] = self._rgba
        m.geom_matid[self.geoms] = self._mat


# -- executing the plan --------------------------------------------------------------
@dataclass(frozen=True)
class MotionParams:
    """How the arm moves in a trial.

    velocity_scale / acceleration_scale / jerk_scale: fractions of the arm's limits for joint moves [-]
    (jerk_scale None: jerk scaled like acceleration); approach_speed [m/s] / approach_accel [m/s^2]: the
    straight approach's tool profile; retreat_speed [m/s] (None: approach_speed) / retreat_accel [m/s^2]:
    the retreat along the same line; close_dwell_s [s]: hold at the cut pose before closing;
    close_timeout_s [s]: longest the shear may take to close; open_time_s [s]: hold while it opens;
    near_wood_m [m] / near_wood_speed [m/s]: the stretch of the approach and the retreat next to the cut
    pose runs at no more than near_wood_speed (0 m: none; :class:`control.executor.CutMotion`);
    settle_timeout_s [s]: longest hold at the cut pose for a neighbour pushed into the jaw to swing out;
    close_jaw_margin_m [m]: at the check before closing, another organ counts as in the jaw within this of it
    (the blade's push and the arm's give move the vine a little more before the blade meets it);
    approach_driver: a :class:`control.executor.ApproachDriver` that drives each approach instead of the
    straight line (None: the line; e.g. :class:`vinebench.policy_driver.PolicyApproach`)."""

    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    approach_speed: float = 0.25
    retreat_speed: float | None = 0.50
    approach_accel: float = 2.0
    retreat_accel: float = 3.0
    jerk_scale: float | None = 1.0
    close_dwell_s: float = 0.0
    close_timeout_s: float = 0.5
    open_time_s: float = 0.0
    near_wood_m: float = 0.02
    near_wood_speed: float = 0.15
    settle_timeout_s: float = 0.3
    close_jaw_margin_m: float = 0.001
    approach_driver: Any = None

    def limits(self, robot):
        """The joint limits of the arm's moves (:class:`control.trajectory.Limits`)."""
        from control.trajectory import Limits

        return Limits.of(robot, self.velocity_scale, self.acceleration_scale, self.jerk_scale)

    def cut_motion(self):
        """The tool's motion at each cut (:class:`control.executor.CutMotion`: the fields of the same names)."""
        from control.executor import CutMotion

        return CutMotion(**{f.name: getattr(self, f.name) for f in dataclasses.fields(CutMotion)})


class _AttemptLog:
    """Splits what the robot touched, cut and spent per cut attempt, from the control steps' phases.

    :func:`control.executor.execute_plan` runs, per cut, ``to_pre`` moves, ``approach``,
    ``close``, ``open``, ``retreat``; ``base`` (platform) moves come before a stop's first cut and
    ``home`` after its last. Platform moves count to the next attempt, the way home to the last.
    The same split holds for the limits (:class:`control.limits.LimitWatch`, one per attempt) and,
    with ``telemetry`` (:class:`vinebench.telemetry.Telemetry`), every step is sampled for the plots.
    """

    ARM_PHASES = ("to_pre", "approach")

    def __init__(self, world: SimWorld, dt: float, telemetry=None):
        from control.limits import JointLimits

        self.world, self.dt, self.telemetry = world, dt, telemetry
        self.limits = JointLimits.of(world.robot)
        self.phase: str | None = None
        self.attempts: list[dict[str, Any]] = []
        self.pending: dict[str, Any] = self._empty()

    def _empty(self) -> dict[str, Any]:
        from control.limits import LimitWatch

        return {"contacts": [], "cuts": [], "phase_time": {},
                "limits": LimitWatch(self.limits, self.world.self_collision.check)}

    def on_step(self, info) -> None:
        w = self.world
        if info.phase in self.ARM_PHASES and self.phase not in self.ARM_PHASES:
            if self.phase in ("retreat", "open", "home") and self.attempts:
                self.attempts[-1]["contacts"] += w.monitor.take()
            else:
                self.pending["contacts"] += w.monitor.take()
            self.attempts.append(self.pending)
            self.pending = self._empty()
            w.cutter.release_kerf(w.model)  # the last cut's blades have left its kerf
        elif info.phase == "base" and self.phase != "base" and self.attempts:
            self.attempts[-1]["contacts"] += w.monitor.take()  # the way home belongs to the last cut
        current = self.attempts[-1] if self.attempts and info.phase != "base" else self.pending
        current["phase_time"][info.phase] = current["phase_time"].get(info.phase, 0.0) + self.dt
        ratio = current["limits"].step(info.q, info.demand)
        w.monitor.step(w.data, info.phase)
        if self.telemetry is not None:
            self.telemetry.step(info.t, info.phase, lambda: tool_tracking_error_m(w.robot, info), w.monitor.vine_force_n, ratio)
        if info.phase == "close":
            if self.phase != "close":
                w.trigger.arm(w.model)
            w.trigger.step(w.model, w.data, w.sim.blade_closed(), w.sim.feed_limit_n)
            w.sim.stalled = w.trigger.fired and bool(w.cutter.stalled)  # the drive stops and the shear opens
            w.sim.cutting_until_s = w.trigger.push_until_s  # the shear reads closed once the cut is through
        elif self.phase == "close" and self.attempts:
            w.trigger.release(w.data)
            self.attempts[-1]["cuts"] = [e.to_dict() for e in w.trigger.events]
            if note := w.trigger.stall_note():
                self.attempts[-1]["stalled"] = note
        self.phase = info.phase

    def finish(self) -> None:
        if self.attempts:
            self.attempts[-1]["contacts"] += self.world.monitor.take()
        self.world.cutter.release_kerf(self.world.model)  # a second plan sees the last stub whole


def execute_in_sim(world: SimWorld, plan, *, params: MotionParams = MotionParams(),
                 on_frame=None, index_of: dict[str, int] | None = None, verify_jaw: bool = True,
                 telemetry=None) -> list[CutAttempt]:
    """Run ``plan`` (a :class:`control.planner.Plan`) with :func:`control.executor.execute_plan`
    in the simulation, watching contacts and cutting when the shear closes.

    Returns one attempt record per target (executed or refused; see :mod:`vinebench.scoring`),
    in execution order, refusals last. ``on_frame(data)`` is called every control step
    (the video writer subsamples). ``index_of`` maps target ids to attempt indices. ``verify_jaw``: at
    the end of each approach the shear closes only if no organ but the target's (and its
    :func:`jaw_organs`) lies between the blades (:func:`jaw_others` on the vine as the approach left it); otherwise the
    attempt is executed without a cut and says why in ``withheld``. ``telemetry``: a
    :class:`vinebench.telemetry.Telemetry` that samples the steps (None: none kept).
    """
    from control.executor import Executor, execute_plan as run_plan

    sim, robot = world.sim, world.robot
    log = _AttemptLog(world, sim.control_dt, telemetry)

    def on_step(info) -> None:
        log.on_step(info)
        if on_frame is not None:
            on_frame(world.data)

    withheld: dict[str, list[int]] = {}

    def before_close(cut) -> bool:
        # The approach may have pushed a neighbour between the blades: closing would cut it too.
        # (A real robot would look again; here the simulated vine is read where it now is.)
        if not verify_jaw:
            return True
        T = sim.tool_pose()
        others = jaw_others(world, T[:3, 3], T[:3, 0], jaw_organs(cut.target), margin_m=params.close_jaw_margin_m)
        if others:
            withheld[cut.target.id] = others
        else:  # clear now (it may have settled while the arm held)
            withheld.pop(cut.target.id, None)
        return not others

    report = run_plan(Executor(robot, sim), plan, params.limits(robot), on_step, motion=params.cut_motion(),
                      before_close=before_close, approach_driver=params.approach_driver)
    stop_notes = getattr(params.approach_driver, "notes", {})
    log.finish()
    index_of = index_of or {}
    planned = {c.target.id: c for c in plan.cuts}
    attempts: list[CutAttempt] = []
    motions: dict[str | None, list[dict[str, Any]]] = {}
    for m in report.motions:  # homing before the first cut counts to it, as its time does (_AttemptLog)
        key = m.cut if m.cut is not None or not report.cuts else report.cuts[0].id
        motions.setdefault(key, []).append(m.to_json())
    for rec, part in zip(report.cuts, log.attempts):
        cut = planned[rec.id]
        limits = part["limits"].take()
        attempts.append(CutAttempt(
            index_of.get(rec.id, len(attempts)), TargetRecord.of(cut.target), "executed",
            base_x_m=round(float(rec.base_x), 5), angle_about_axis_rad=round(float(cut.angle), 5),
            tracking_error_m=round(float(rec.position_error), 6), cuts=part["cuts"], contacts=part["contacts"],
            phase_time_s={k: round(v, 3) for k, v in sorted(part["phase_time"].items())},
            sim_time_s=round(sum(part["phase_time"].values()), 4),
            withheld=(f"not closed: organ(s) {withheld[rec.id]} pushed into the jaw" if rec.id in withheld
                      else stop_notes.get(rec.id, STOPPED) if rec.stopped else None),
            stalled=part.get("stalled") or None, peak_torque_ratio=list(limits.peak_torque_ratio),
            min_joint_margin_rad=limits.min_joint_margin_rad, self_collisions=limits.self_collisions,
            motions=motions.get(rec.id, [])))
    for r in plan.refusals:
        attempts.append(CutAttempt.refused(index_of.get(r.target.id, len(attempts)), TargetRecord.of(r.target),
                                           r.reason, r.detail))
    return attempts
