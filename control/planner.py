"""Cut-sequence planning: where the platform stops, which cuts each stop serves, in
which order, and the joint configurations of every cut; targets that cannot be
cut safely are refused with a reason, never forced.

A cut is: pre-cut pose (``standoff`` back along the approach axis, default 8 cm)
-> straight-line approach to the cut pose -> close the shear -> retreat along
the same line. Targets arrive in the world frame (m, z up, row along x) with a
quaternion (w, x, y, z) whose x axis is the organ's axis and z axis the
approach direction; the rotation about x is free (:func:`control.ik.solve_cut_pose`).
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator, Sequence

import numpy as np
import pinocchio as pin

from control.ik import cut_pose_candidates, solve_cached, solve_pose
from control.limits import holding_force_n
from control.model import RobotModel
from control.planner_params import PlannerParams
from control.robots import BaseMount
from control.self_collision import SelfCollision
from control.tool_spec import CULTIVAR_STRENGTH_N_PER_MM2, beyond_tool_note
from control.trajectory import LinePath, TrajectoryError, line_path

UNREACHABLE = "unreachable"
INSUFFICIENT_FORCE = "insufficient_force"
COLLISION = "collision"
REFUSAL_REASONS = (UNREACHABLE, INSUFFICIENT_FORCE, COLLISION)


@dataclass(frozen=True)
class CutTarget:
    """One cut requested by the pruning side (world frame)."""

    id: str
    position: np.ndarray  # [m] cutting point
    quaternion: np.ndarray  # (w, x, y, z): x = organ axis, z = approach direction
    diameter: float  # [m] organ diameter at the cut
    organ_id: int | None = None  # the organ the shear may touch (MuJoCo geoms vine/o{id}/...)
    touch_ok: tuple[int, ...] = ()  # other organs the shear may brush (e.g. the parent at a spur cut)
    #: other organs that may lie between the blades, closing on them too (siblings the plan cuts at their
    #: base): only in the jaw; elsewhere the shear keeps off their wood up to their cut (``touch_beyond``)
    jaw_ok: tuple[int, ...] = ()
    #: (organ id, s [m]): that organ's part beyond arc length s may be touched (the plan removes it anyway)
    touch_beyond: tuple[tuple[int, float], ...] = ()
    #: Other cutting points [m, world] on the same organ that the pruning side accepts, in order of
    #: preference: tried (same orientation) when every pose at ``position`` collides.
    alternatives: tuple[tuple[float, float, float], ...] = ()
    #: Rotations about the organ axis [rad] (as :attr:`PlannedCut.angle`, ``CutPoseSolution.turn``) not to use: an approach
    #: there pushed a neighbour into the jaw (a second attempt comes in another way).
    avoid_angles: tuple[float, ...] = ()
    #: [m] the least arc length on ``organ_id`` the cut may be made at (its point or a fallback point): off
    #: the cut, on the way to and from it, only the organ's wood beyond it may be touched
    #: (:meth:`in_transfer`); None: the whole organ, as at the cut
    cut_s: float | None = None

    def in_transfer(self) -> "CutTarget":
        """This target as the arm's moves to and from its pre-cut pose see it: the organ's wood that the
        cut keeps (before :attr:`cut_s`) is an obstacle there, as any kept wood is; only the jaw at the cut
        closes on it. Itself when :attr:`cut_s` or :attr:`organ_id` is unknown."""
        if self.organ_id is None or self.cut_s is None:
            return self
        return dataclasses.replace(self, organ_id=None, touch_beyond=(*self.touch_beyond, (int(self.organ_id), float(self.cut_s))))

    def pose(self) -> np.ndarray:
        """4x4 world pose of the requested tool frame."""
        w, x, y, z = (float(v) for v in self.quaternion)
        T = np.eye(4)
        T[:3, :3] = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
        T[:3, 3] = self.position
        return T


def _with_self_collision(world_check: CollisionCheck, own: SelfCollision | None) -> CollisionCheck:
    """``world_check`` preceded by the arm's own self-collision check ``own`` (None: ``world_check`` alone)."""
    if own is None:
        return world_check

    def check(q: np.ndarray, base_x: float, target: CutTarget | None) -> str | None:
        return own.check(q) or world_check(q, base_x, target)

    return check


def target_from_axes(id: str, position, organ_axis, approach, diameter: float, **kw) -> CutTarget:
    """A :class:`CutTarget` from an organ axis and a rough approach direction (made orthogonal to it)."""
    x = np.asarray(organ_axis, float)
    x = x / np.linalg.norm(x)
    z = np.asarray(approach, float)
    z = z - x * (z @ x)
    if np.linalg.norm(z) < 1e-9:
        raise ValueError(f"cut {id}: approach direction is parallel to the organ axis")
    z = z / np.linalg.norm(z)
    R = np.column_stack([x, np.cross(z, x), z])
    q = pin.Quaternion(R)
    return CutTarget(id, np.asarray(position, float), np.array([q.w, q.x, q.y, q.z]), float(diameter), **kw)


@dataclass(frozen=True)
class PlannedCut:
    """A cut the robot will make from platform position ``base_x`` [m]."""

    target: CutTarget
    base_x: float
    tool_pose: np.ndarray  # 4x4 world pose used (the requested one turned about its x axis)
    angle: float  # [rad] chosen rotation about the organ axis
    q_pre: np.ndarray  # [rad] pre-cut configuration
    q_cut: np.ndarray  # [rad] cut configuration
    approach: LinePath  # joint waypoints from pre-cut to cut
    q_back: tuple[np.ndarray, ...] = ()  # [rad] pre-cut pose drawn back further (``Planner.clear_back``), near to far
    via: tuple[np.ndarray, ...] = ()  # [rad] configurations passed on the way in from the previous pose
    #: [N] the most the tool's feed may press with at ``q_cut``: what the arm holds there
    #: (:func:`control.limits.holding_force_n`); None for a tool whose blades' forces cancel in the wood
    feed_limit_n: float | None = None
    #: [-] how much slower than its own the feed may run for that, at the top of the cultivars' range
    #: (:meth:`control.tool_spec.ToolSpec.held_feed`): the close may take this many times its timeout
    feed_slowdown: float = 1.0


@dataclass(frozen=True)
class Refusal:
    """A target skipped, with ``reason`` in :data:`REFUSAL_REASONS` and a one-line ``detail``."""

    target: CutTarget
    reason: str
    detail: str


@dataclass
class BaseStop:
    """A platform position [m] and the cuts made from it, in execution order."""

    x: float
    cuts: list[PlannedCut] = field(default_factory=list)
    exit_via: tuple[np.ndarray, ...] = ()  # [rad] configurations passed on the way home after the last cut


@dataclass
class Plan:
    """Ordered platform stops with their cuts, and the refused targets."""

    stops: list[BaseStop]
    refusals: list[Refusal]
    base_start: float  # [m]
    mount: BaseMount | None = None  # where the platform carries the arm (None: the robot's registry entry)
    tool: str | None = None  # the name of the tool it was planned for (None: not said)

    @property
    def cuts(self) -> list[PlannedCut]:
        return [c for s in self.stops for c in s.cuts]

    def routes(self, home: np.ndarray) -> Iterator[tuple[BaseStop, PlannedCut | None, list[np.ndarray]]]:
        """Each transfer the arm makes, as (stop, cut, joint-space polyline [rad]): from home or the last
        pre-cut pose into ``cut``'s pre-cut pose, then (cut None) from a stop's last pre-cut pose home."""
        for stop in self.stops:
            q = home
            for cut in stop.cuts:
                yield stop, cut, [q, *cut.via, cut.q_pre]
                q = cut.q_pre
            yield stop, None, [q, *stop.exit_via, home]

    @property
    def base_travel(self) -> float:
        """[m] total platform travel along the row."""
        xs = [self.base_start] + [s.x for s in self.stops]
        return float(sum(abs(b - a) for a, b in zip(xs, xs[1:])))

    def summary(self) -> "PlanSummary":
        """What a plan decided, without its joint paths: stops with cut ids, refusals with reasons."""
        return PlanSummary(tuple(StopSummary(s.x, tuple(c.target.id for c in s.cuts)) for s in self.stops),
                           tuple(RefusalSummary(r.target.id, r.reason, r.detail) for r in self.refusals),
                           self.base_travel)


@dataclass(frozen=True)
class StopSummary:
    """A platform stop [m] and the ids of the cuts made from it, in order."""

    x_m: float
    cut_ids: tuple[str, ...]


@dataclass(frozen=True)
class RefusalSummary:
    """A refused target's id, its reason (:data:`REFUSAL_REASONS`) and the one-line detail."""

    id: str
    reason: str
    detail: str


@dataclass(frozen=True)
class PlanSummary:
    """A :class:`Plan` as results.json's ``plan`` records it (``to_json`` / ``from_json``): the stops with
    their cut ids, the refusals, and the platform travel [m]."""

    stops: tuple[StopSummary, ...]
    refusals: tuple[RefusalSummary, ...]
    base_travel_m: float

    def to_json(self) -> dict:
        return {
            "stops": [{"x": s.x_m, "cuts": list(s.cut_ids)} for s in self.stops],
            "refusals": [{"id": r.id, "reason": r.reason, "detail": r.detail} for r in self.refusals],
            "base_travel_m": self.base_travel_m,
        }

    @classmethod
    def from_json(cls, d: dict) -> "PlanSummary":
        return cls(tuple(StopSummary(float(s["x"]), tuple(str(i) for i in s["cuts"])) for s in d["stops"]),
                   tuple(RefusalSummary(str(r["id"]), str(r["reason"]), str(r["detail"])) for r in d["refusals"]),
                   float(d["base_travel_m"]))


CollisionCheck = Callable[[np.ndarray, float, CutTarget], "str | None"]
#: ``tool_check(T, target)``: why the tool frame at world pose ``T`` (4x4) would be refused as a cut pose
#: of ``target`` from every arm configuration and platform position (None: it may not be), e.g.
#: :func:`vinebench.sim_execution.tool_pose_check`.
ToolCheck = Callable[[np.ndarray, CutTarget], "str | None"]


def _same_angle(a: float, b: float, tol: float = 1e-3) -> bool:
    """Whether two angles [rad] agree modulo 2 pi."""
    return abs((a - b + np.pi) % (2 * np.pi) - np.pi) < tol


def _pose_key(target: CutTarget, world_from_base: np.ndarray, T: np.ndarray) -> tuple[str, bytes]:
    """Key of :attr:`Planner._blocked_poses`: the target and the tool's world pose (``T`` in the base frame), to 1 nm."""
    return target.id, np.round(world_from_base @ T, 9).tobytes()


def joint_limits_check(robot: RobotModel) -> CollisionCheck:
    """The default check (no world model): only that the configuration respects the joint limits."""

    def check(q: np.ndarray, base_x: float, target: CutTarget) -> str | None:
        return None if robot.within_limits(q, -1e-9) else "configuration outside the joint limits"

    return check


def _travel_time(robot: RobotModel, qa: np.ndarray, qb: np.ndarray) -> float:
    """[s] lower bound of a synchronised joint move: the slowest joint at full speed."""
    return float(np.max(np.abs(qb - qa) / robot.v_max))


def order_cuts(robot: RobotModel, cuts: Sequence[PlannedCut], q_start: np.ndarray) -> list[PlannedCut]:
    """Greedy nearest neighbour from ``q_start``, then 2-opt, on joint travel time between pre-cut poses."""
    if len(cuts) < 3:
        rest = list(cuts)
        out: list[PlannedCut] = []
        q = q_start
        while rest:
            nxt = min(rest, key=lambda c: _travel_time(robot, q, c.q_pre))
            rest.remove(nxt)
            out.append(nxt)
            q = nxt.q_pre
        return out
    pts = [q_start] + [c.q_pre for c in cuts]
    n = len(pts)
    D = np.array([[_travel_time(robot, a, b) for b in pts] for a in pts])
    tour = [0]
    left = set(range(1, n))
    while left:
        nxt = min(left, key=lambda j: (D[tour[-1], j], j))
        tour.append(nxt)
        left.remove(nxt)
    # 2-opt on an open path that starts at the current pose (node 0 fixed).
    improved = True
    while improved:
        improved = False
        for i, j in itertools.combinations(range(1, n), 2):
            a, b = tour[i - 1], tour[i]
            c = tour[j]
            d = tour[j + 1] if j + 1 < n else None
            old = D[a, b] + (D[c, d] if d is not None else 0.0)
            new = D[a, c] + (D[b, d] if d is not None else 0.0)
            if new < old - 1e-12:
                tour[i : j + 1] = tour[i : j + 1][::-1]
                improved = True
    return [cuts[k - 1] for k in tour[1:]]


def precedence_order(cuts: Sequence[PlannedCut], precedes: Callable[[PlannedCut, PlannedCut], bool]) -> list[PlannedCut]:
    """``cuts`` with each one after every cut ``b`` for which ``precedes(b, a)`` holds, and otherwise in their
    given order: each place goes to the first cut left whose predecessors are all placed (in a cycle, the
    first cut left)."""
    rest = list(cuts)
    before = {id(a): [b for b in rest if b is not a and precedes(b, a)] for a in rest}
    out: list[PlannedCut] = []
    while rest:
        placed = {id(c) for c in out}
        nxt = next((a for a in rest if all(id(b) in placed for b in before[id(a)])), rest[0])
        rest.remove(nxt)
        out.append(nxt)
    return out




class Planner:
    """Plans cuts for one robot on its platform.

    ``collision_check(q, base_x, target)`` returns None when the robot at arm joints ``q`` with
    the platform at ``base_x`` touches nothing but the target's organ, else a description;
    :func:`sim.robot.collision_checker` is the MuJoCo one. The arm's self-collision
    (:class:`control.self_collision.SelfCollision`) is always checked unless ``self_collision`` is
    False. ``rng`` draws the IK restart seeds. ``tilt_deg`` [deg]: blade-plane tilts away from square
    tried when the square cut is refused (:meth:`plan_at`); empty = square cuts only. ``order_key(target)``:
    cuts of a stop run in increasing key (ties in the short joint-travel order), e.g. wood-removing cuts first.
    ``precedes(b, a)``: cut ``b`` of a stop must run before cut ``a`` (:func:`precedence_order`), e.g. ``b``
    takes off wood that ``a``'s approach pushes through.
    """

    def __init__(self, robot: RobotModel, mount: BaseMount | None = None, *, standoff: float = 0.08,
                 collision_check: CollisionCheck | None = None, rng: np.random.Generator | None = None,
                 n_seeds: int = PlannerParams.ik_seeds, clear_back: tuple[float, ...] = PlannerParams.clear_back_m,
                 self_collision: bool = True, tilt_deg: tuple[float, ...] = (),
                 order_key: Callable[[CutTarget], float] | None = None,
                 clearance: Callable[[np.ndarray, float, CutTarget], float] | None = None,
                 roomy_m: float = PlannerParams.roomy_m, tool_blocked: Callable[[str], bool] | None = None,
                 side_deg: tuple[float, ...] = (), refine_steps: int = 0,
                 tool_check: ToolCheck | None = None, steep_tilt_deg: tuple[float, ...] = (),
                 shallow_m: float = 0.0, plough_check: CollisionCheck | None = None,
                 tilt_turns_deg: tuple[float, ...] = PlannerParams.tilt_turns_deg,
                 cut_pose_stall_iter: int = PlannerParams.cut_pose_stall_iter,
                 transfer_step_rad: float = PlannerParams.transfer_step_rad,
                 executed_step_rad: float = PlannerParams.executed_step_rad,
                 transfer_check: CollisionCheck | None = None,
                 precedes: Callable[[PlannedCut, PlannedCut], bool] | None = None) -> None:
        if standoff <= 0:
            raise ValueError(f"standoff {standoff} m: must be positive")
        self.robot = robot
        self.mount = mount or robot.info.mount
        self.standoff = standoff
        self.clear_back = clear_back  # [m] extra draw-backs used to route around the vine between cuts
        self.tilt_deg = tilt_deg  # [deg] blade-plane tilts tried when the square pose is refused
        # [deg] steeper tilts, tried at the point and then each fallback point once all of those collide
        self.steep_tilt_deg = steep_tilt_deg
        # [deg] rotations about the organ axis beyond cut_pose_candidates' +-60 deg, tried last (both signs)
        self.side_deg = side_deg
        self.refine_steps = refine_steps  # halvings of a fallback move towards the last point that collided
        # [m] when every pose of a cut collides, all of them again with the tool point this far back along
        # the approach (the organ deeper in the jaw, the blade tips less far past it); 0: off
        self.shallow_m = shallow_m
        self._shallow = 0.0  # the shift of the search under way
        # A stricter check for the straight approach: what it reports is wood the plan removes, which the
        # shear may push through (it goes anyway) but which pushes back, tens of N, and bends the arm off
        # its line by mm at the cut. Of two clear approaches, one that passes it by is taken first.
        self.plough_check = plough_check
        self.order_key = order_key
        self.precedes = precedes
        self.clearance = clearance  # [m] distance from the robot to what it must not touch (e.g. sim.robot.clearance_meter)
        self.roomy_m = roomy_m  # [m] cut poses with less clearance are tried after the roomier ones
        self.tilt_turns = tuple(np.deg2rad(list(tilt_turns_deg)))  # [rad] rotations tried for a tilted blade
        self.cut_pose_stall_iter = cut_pose_stall_iter
        self.transfer_step_rad = transfer_step_rad  # [rad] collision sampling while searching
        self.executed_step_rad = executed_step_rad  # [rad] ... and on the routes the arm takes
        # Whether a collision message names a part rigid with the tool (the shear, its jaw): such a tool pose
        # is blocked from every platform position, so plan() tries it at one only (a static world per plan).
        self.tool_blocked = tool_blocked
        # Why a cut pose (world tool pose) is refused whatever the arm's joints (the shear itself collides),
        # asked before its IK: most rotations of a cut hemmed in at a junction fail so, and IK is most of planning.
        self.tool_check = tool_check
        self._blocked_poses: dict[tuple[str, bytes], str] = {}
        world_check = collision_check or joint_limits_check(robot)
        # The moves off the approach (transfers, draw-backs, the way home) may ask for more, e.g. a clearance
        # from what does not give way (sim.robot.collision_checker's clearance_m); by default the same check.
        own = SelfCollision(robot) if self_collision else None
        self.check: CollisionCheck = _with_self_collision(world_check, own)
        self.transfer_check: CollisionCheck = (_with_self_collision(transfer_check, own)
                                               if transfer_check is not None else self.check)
        rng = rng if rng is not None else np.random.default_rng(0)
        lo, hi = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
        self.seeds = [robot.q_home] + [rng.uniform(lo, hi) for _ in range(n_seeds)]
        self._ik_memo: dict = {}  # cut-pose IK solves by exact pose (control.ik.cut_pose_candidates)

    def plan_at(self, target: CutTarget, base_x: float, sides: bool = True) -> PlannedCut | Refusal:
        """The cut of ``target`` from platform position ``base_x`` [m], or why not.

        The requested pose first; when it is refused, the blade plane tilted by each of
        :attr:`tilt_deg` about the tool's y axis (approach leaning along the organ) and z axis (blade
        turned in its plane), both ways: the cut stays within that angle of square to the organ.
        When all of those collide, the target's :attr:`CutTarget.alternatives` (the cut moved along
        its organ) in turn, each square and then tilted the same ways; the first clear one is moved
        back towards the last blocked point by :attr:`refine_steps` halvings (:meth:`_refine`). When
        those collide too and ``sides``, :meth:`plan_side` (:meth:`plan` asks for it only once every
        platform position has failed without). When all of that collides and :attr:`shallow_m` is set, the
        whole search once more with each pose's tool point that far back along its approach.

        A refusal gives the requested pose's reason: the tilted, fallback and side poses tried after it
        are looked at only for a plan (working out why each was refused would cost IK solves of the poses
        the tool check refused); the shallower repeat is a plan_at of its own."""
        robot = self.robot
        base_from_world = np.linalg.inv(self.mount.world_from_base(base_x))
        T = base_from_world @ target.pose()
        if not robot.can_reach(T[:3, 3]):
            return Refusal(target, UNREACHABLE, f"{np.linalg.norm(T[:3, 3] - robot.reach_centre):.2f} m from the "
                                                f"arm's first joint at base x = {base_x:.2f} m, beyond its "
                                                f"{robot.reach_radius:.2f} m reach")
        first = self._plan_pose(target, T, base_x)
        if isinstance(first, PlannedCut):
            return first
        res = self._plan_tilted(target, T, base_x, square=False)
        if isinstance(res, PlannedCut):
            return res
        if first.reason != COLLISION:
            return first
        p0 = np.asarray(target.position, float)
        blocked: list[np.ndarray] = [p0]  # points whose every pose collides
        for p in target.alternatives:
            p = np.asarray(p, float)
            res = self._plan_alternative(target, p, base_from_world, base_x)
            if isinstance(res, PlannedCut):
                return self._refine(target, res, p, blocked, base_from_world, base_x)
            blocked.append(p)
        for deg in self.steep_tilt_deg:  # a cut nearer the window's limit of square beats a steep one
            for p in blocked:
                alt = dataclasses.replace(target, position=p, alternatives=())
                res = self._plan_tilted(alt, base_from_world @ alt.pose(), base_x, square=False, tilts=(deg,))
                if isinstance(res, PlannedCut):
                    return res
        res = self.plan_side(target, base_x) if sides else None
        if isinstance(res, PlannedCut):
            return res
        if self.shallow_m > 0.0 and self._shallow == 0.0:
            self._shallow = self.shallow_m
            try:
                res = self.plan_at(target, base_x, sides)
            finally:
                self._shallow = 0.0
            if isinstance(res, PlannedCut):
                return res
        return first

    def plan_side(self, target: CutTarget, base_x: float) -> PlannedCut | None:
        """The point, then each fallback point, square at :attr:`side_deg` about the organ axis, both
        ways (the shear coming in from the side); None when none is clear or without :attr:`side_deg`.
        A last resort: a side approach crosses more of the vine than one from the front."""
        base_from_world = np.linalg.inv(self.mount.world_from_base(base_x))
        angles = tuple(np.deg2rad(sign * d) for d in self.side_deg for sign in (1.0, -1.0))
        for pos in [target.position, *target.alternatives] if angles else ():
            alt = dataclasses.replace(target, position=np.asarray(pos, float), alternatives=())
            T = base_from_world @ alt.pose()
            if not self.robot.can_reach(T[:3, 3]):
                continue
            res = self._plan_pose(alt, T, base_x, explain=False, angles=angles)
            if res is not None:
                return res
        return None

    def _plan_alternative(self, target: CutTarget, p: np.ndarray, base_from_world: np.ndarray,
                          base_x: float) -> PlannedCut | None:
        """``target`` moved to ``p`` [m, world], square and then tilted (:meth:`_plan_tilted`)."""
        alt = dataclasses.replace(target, position=p, alternatives=())
        return self._plan_tilted(alt, base_from_world @ alt.pose(), base_x, square=True)

    def _refine(self, target: CutTarget, found: PlannedCut, p: np.ndarray, blocked: list[np.ndarray],
                base_from_world: np.ndarray, base_x: float) -> PlannedCut:
        """The fallback cut at ``p`` moved back, by :attr:`refine_steps` halvings, towards the last
        point on the same side of the pruning point whose every pose collided: the least move that
        is clear keeps the cut nearest where the pruning side placed it (and farthest from the end
        of its estimated room). The halfway points are tried square and tilted, as fallback points are
        (near what collided, a point is often clear only tilted)."""
        p0 = blocked[0]
        same_way = [b for b in blocked if np.dot(b - p0, p - p0) >= 0.0]
        lo = same_way[-1]  # the nearest blocked point on p's side (the pruning point itself at worst)
        hi, best = p, found
        # a point nearer the collision is taken only with as much room along its approach (up to
        # roomy_m): the least clear move otherwise grazes what blocked the last point (such as a wire)
        need = None if self.clearance is None else min(self.roomy_m, self._approach_room(found.approach, base_x, target))
        for _ in range(self.refine_steps):
            mid = 0.5 * (lo + hi)
            res = self._plan_alternative(target, mid, base_from_world, base_x)
            if res is not None and (need is None or self._approach_room(res.approach, base_x, res.target) >= need):
                hi, best = mid, res
            else:
                lo = mid
        return best

    def _plan_tilted(self, target: CutTarget, T: np.ndarray, base_x: float, square: bool,
                     tilts: tuple[float, ...] | None = None) -> PlannedCut | None:
        """The cut at ``T`` (square first when ``square``), then tilted by each of ``tilts`` [deg] (default
        :attr:`tilt_deg`) about the tool's y and z axes, both ways; the first plan found, else None."""
        res = self._plan_pose(target, T, base_x, explain=False, angles=self.tilt_turns) if square else None
        if res is not None:
            return res
        for deg in self.tilt_deg if tilts is None else tilts:
            for axis in ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)):
                for sign in (1.0, -1.0):
                    Tt = T.copy()
                    Tt[:3, :3] = T[:3, :3] @ pin.exp3(np.asarray(axis) * np.deg2rad(sign * deg))
                    res = self._plan_pose(target, Tt, base_x, explain=False, angles=self.tilt_turns)
                    if res is not None:
                        return res
        return None

    def _plan_pose(self, target: CutTarget, T: np.ndarray, base_x: float, explain: bool = True,
                   **ik_kw) -> PlannedCut | Refusal | None:
        """The cut at base-frame pose ``T`` over the rotations about its organ axis, or why not; with
        ``explain`` False, None instead of a refusal (not worked out: for the attempts whose refusal
        :meth:`plan_at` drops)."""
        robot = self.robot
        # why each refused pose was refused, in the order tried; with the pose when the tool check refused
        # it before its IK (a refusal names a collision only of a pose the arm reaches, as without the check)
        collisions: list[tuple[np.ndarray | None, str]] = []
        world_from_base = self.mount.world_from_base(base_x)

        def pose_key(Tc: np.ndarray) -> tuple[str, bytes]:
            return _pose_key(target, world_from_base, Tc)

        def known_blocked(Tc: np.ndarray) -> bool:
            msg = self._blocked_poses.get(pose_key(Tc))
            if msg is not None:
                collisions.append((None, msg))
                return True
            msg = self.tool_check(world_from_base @ Tc, target) if self.tool_check is not None else None
            if msg is not None:
                collisions.append((Tc, msg))
            return msg is not None

        def clearance(q: np.ndarray, Tc: np.ndarray) -> float | None:
            msg = self.check(q, base_x, target)
            if msg is not None:
                collisions.append((None, msg))
                if self.tool_blocked is not None and self.tool_blocked(msg):
                    self._blocked_poses[pose_key(Tc)] = msg
                return None
            return self.clearance(q, base_x, target) if self.clearance is not None else 0.0

        cands = cut_pose_candidates(robot, T, robot.q_home, clearance=clearance, seeds=self.seeds[1:],
                                    stall_iter=self.cut_pose_stall_iter, memo=self._ik_memo,
                                    skip=known_blocked if self.tool_blocked is not None or self.tool_check is not None else None,
                                    roomy_m=self.roomy_m if self.clearance is not None else None,
                                    shallow_m=self._shallow, **ik_kw)
        cands = [c for c in cands if not any(_same_angle(c.turn, a) for a in target.avoid_angles)]
        if not cands:
            if not explain:
                return None
            first = next((m for m in (self._reported(c, base_x, target) for c in collisions) if m is not None), None)
            if first is not None:
                return Refusal(target, COLLISION, f"every reachable cut pose collides ({first})")
            return Refusal(target, UNREACHABLE, f"no joint configuration reaches the cut from base x = {base_x:.2f} m")
        refusal: Refusal | None = None
        tight: PlannedCut | None = None  # the first plan whose approach passes closer than roomy_m
        ploughing: PlannedCut | None = None  # the first roomy plan whose approach pushes through removed wood
        in_transfer = target.in_transfer()  # the target as the draw-backs see it
        for sol in cands:  # best first; a later angle may have a reachable, clear approach
            if ((tight is not None or ploughing is not None) and self.clearance is not None
                    and sol.clearance is not None and sol.clearance < self.roomy_m):
                break  # roomy cut poses come first, and no approach has more room than its cut pose
            T_pre = sol.target.copy()
            T_pre[:3, 3] -= self.standoff * sol.target[:3, 2]
            pre = solve_pose(robot, T_pre, sol.ik.q)
            if not pre.success:
                refusal = refusal or Refusal(target, UNREACHABLE, f"pre-cut pose {self.standoff * 100:.0f} cm back is out of reach")
                continue
            try:
                path = line_path(robot, pre.q, T_pre, sol.target)
            except TrajectoryError as exc:
                refusal = refusal or Refusal(target, UNREACHABLE, f"straight approach: {exc}")
                continue
            msg = next((m for m in (self.check(q, base_x, target) for q in path.q) if m is not None), None)
            if msg is not None:
                refusal = Refusal(target, COLLISION, f"approach: {msg}")
                continue
            world_pose = self.mount.world_from_base(base_x) @ sol.target
            q_back: list[np.ndarray] = []
            q_prev = path.q[0]
            for back in self.clear_back:
                T_back = T_pre.copy()
                T_back[:3, 3] -= back * sol.target[:3, 2]
                res = solve_pose(robot, T_back, q_prev)
                if not res.success or self.segment_collision(q_prev, res.q, base_x, in_transfer) is not None:
                    break
                q_back.append(res.q)
                q_prev = res.q
            # Every transfer may route through home (:meth:`connect`), so a pose reachable from home is
            # reachable from any other cut of the stop; one that is not would be refused there.
            if self.connect(robot.q_home, (), path.q[0], tuple(q_back), base_x, target) is None:
                refusal = refusal or Refusal(target, COLLISION, "no collision-free transfer from home to the pre-cut pose")
                continue
            planned = PlannedCut(target, base_x, world_pose, sol.turn,
                                 path.q[0].copy(), path.q[-1].copy(), path, tuple(q_back),
                                 **self._feed(path.q[-1], target))
            roomy = self.clearance is None or self._approach_room(path, base_x, target) >= self.roomy_m
            if roomy and not self._ploughs(path, base_x, target):
                return planned
            if roomy:
                ploughing = ploughing or planned
            else:
                tight = tight or planned
        return ploughing or tight or (refusal if explain else None)

    def _reported(self, refused: tuple[np.ndarray | None, str], base_x: float, target: CutTarget) -> str | None:
        """What the check reports for a refused cut pose ``(Tc, msg)`` of :meth:`_plan_pose`: ``msg``, or for a
        pose the tool check refused (``Tc``, base frame) the check's own report at its IK solution (as
        without the tool check: the same solve), None when the arm does not reach it."""
        Tc, msg = refused
        if Tc is None:
            return msg
        ik = solve_cached(self.robot, Tc, (self.robot.q_home, *self.seeds[1:]), self.cut_pose_stall_iter, self._ik_memo)
        if not ik.success:
            return None
        msg = self.check(ik.q, base_x, target) or msg
        if self.tool_blocked is not None and self.tool_blocked(msg):  # as the check after the IK records it
            self._blocked_poses[_pose_key(target, self.mount.world_from_base(base_x), Tc)] = msg
        return msg

    def _ploughs(self, path: LinePath, base_x: float, target: CutTarget) -> bool:
        """Whether :attr:`plough_check` reports anything along the straight approach (every other waypoint)."""
        if self.plough_check is None:
            return False
        return any(self.plough_check(q, base_x, target) is not None for q in list(path.q[::2]))

    def _feed(self, q_cut: np.ndarray, target: CutTarget) -> dict[str, float]:
        """:class:`PlannedCut`'s feed fields at ``q_cut``: none for a tool with no reaction on the arm."""
        tool = self.robot.tool
        if tool.reaction_n(target.diameter, CULTIVAR_STRENGTH_N_PER_MM2[1]) <= 0.0:
            return {}
        # the reaction on the tool points along tool +y (the moving part sweeps towards -y)
        limit = holding_force_n(self.robot, q_cut, self.robot.tool_pose(q_cut)[:3, 1])
        _, slow = tool.held_feed(target.diameter, CULTIVAR_STRENGTH_N_PER_MM2[1], limit)
        return {"feed_limit_n": round(limit, 3), "feed_slowdown": slow}

    def _approach_room(self, path: LinePath, base_x: float, target: CutTarget) -> float:
        """[m] the least :attr:`clearance` along the straight approach (every other waypoint and the cut pose)."""
        qs = list(path.q[::2]) + [path.q[-1]]
        return min(self.clearance(q, base_x, target) for q in qs)

    def plan(self, targets: Iterable[CutTarget], base_x0: float = 0.0, sides: bool = True) -> Plan:
        """Stops along the row (platform reach window :attr:`RobotInfo.reach`), cuts per stop in a
        short order, refusals with reasons. The platform travels the row once, from the end nearer
        ``base_x0`` [m]. With ``sides`` (and :attr:`side_deg`), a target refused as ``collision`` from
        every platform position tried is tried from the side there (:meth:`plan_side`)."""
        robot = self.robot
        self._blocked_poses = {}  # the world may have changed since the last plan (wood cut away)
        refusals: list[Refusal] = []
        todo: list[CutTarget] = []
        for t in targets:
            # refused only when certain to fail: even the softest wood of the cultivar range is beyond the tool
            if not robot.tool.can_cut(t.diameter, CULTIVAR_STRENGTH_N_PER_MM2[0]):
                refusals.append(Refusal(t, INSUFFICIENT_FORCE, beyond_tool_note(robot.tool, t.diameter,
                                                                                CULTIVAR_STRENGTH_N_PER_MM2[0])))
            else:
                todo.append(t)
        lo, hi = self.mount.x_range
        reach = robot.info.reach
        todo.sort(key=lambda t: (float(t.position[0]), t.id))
        stops: dict[float, list[PlannedCut]] = {}
        i = 0
        while i < len(todo):
            centre = float(np.clip(todo[i].position[0] + reach, lo, hi))
            group = [t for t in todo[i:] if t.position[0] <= centre + reach]
            i += len(group)
            for t in group:
                tries = [centre] + [x for x in (float(np.clip(t.position[0], lo, hi)),) if abs(x - centre) > 1e-6]
                result: PlannedCut | Refusal | None = None
                for x in tries:
                    result = self.plan_at(t, x, sides=False)
                    if isinstance(result, PlannedCut):
                        break
                if sides and isinstance(result, Refusal) and result.reason == COLLISION and self.side_deg:
                    for x in tries:  # from the side only where no platform position has a way in from the front
                        from_side = self.plan_side(t, x)
                        if isinstance(from_side, PlannedCut):
                            result = from_side
                            break
                if isinstance(result, PlannedCut):
                    stops.setdefault(result.base_x, []).append(result)
                else:
                    refusals.append(result)
        xs = sorted(stops)
        if xs and abs(base_x0 - xs[-1]) < abs(base_x0 - xs[0]):
            xs.reverse()
        ordered: list[BaseStop] = []
        for x in xs:
            stop = BaseStop(x)
            q, q_back = robot.q_home, ()
            sequence = order_cuts(robot, stops[x], robot.q_home)
            if self.order_key is not None:  # stable: the short order stays among equal keys
                sequence.sort(key=lambda c: self.order_key(c.target))
            if self.precedes is not None:
                sequence = precedence_order(sequence, self.precedes)
            for cut in sequence:
                via = self.connect(q, q_back, cut.q_pre, cut.q_back, x, cut.target, self.executed_step_rad)
                if via is None:
                    refusals.append(Refusal(cut.target, COLLISION, "no collision-free transfer to the pre-cut pose"))
                    continue
                stop.cuts.append(dataclasses.replace(cut, via=via))
                q, q_back = cut.q_pre, cut.q_back
            while stop.cuts:
                last = stop.cuts[-1]
                # The way out may touch what the way in to this cut may (wood the cut removes), as transfers between cuts do.
                exit_via = self.connect(last.q_pre, last.q_back, robot.q_home, (), x, last.target, self.executed_step_rad)
                if exit_via is not None:
                    stop.exit_via = exit_via
                    break
                # No safe way home from here: the cut is not made (the one before it had one on the way in).
                stop.cuts.pop()
                refusals.append(Refusal(last.target, COLLISION, "no collision-free way back from the pre-cut pose"))
            if stop.cuts:
                ordered.append(stop)
        return Plan(ordered, refusals, base_x0, self.mount, self.robot.tool.name)

    def segment_collision(self, qa: np.ndarray, qb: np.ndarray, base_x: float, target: CutTarget | None,
                          step: float | None = None) -> str | None:
        """First collision along the joint-space segment qa -> qb (checked every ``step`` [rad], by default
        ``transfer_step_rad``, with :attr:`transfer_check`), or None."""
        step = self.transfer_step_rad if step is None else step
        n = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / step)))
        for k in range(1, n + 1):
            msg = self.transfer_check(qa + (qb - qa) * (k / n), base_x, target)
            if msg is not None:
                return msg
        return None

    def connect(self, qa: np.ndarray, qa_back: Sequence[np.ndarray], qb: np.ndarray, qb_back: Sequence[np.ndarray],
                base_x: float, target: CutTarget | None, step: float | None = None) -> tuple[np.ndarray, ...] | None:
        """Via configurations for a collision-free transfer qa -> qb made of joint-space segments (the
        path :func:`control.trajectory.point_to_point` follows), each checked every ``step`` [rad] (by default
        ``transfer_step_rad``): direct,
        else out along qa's drawn-back poses, optionally through home, and in along qb's. None when every
        route collides. ``target`` is seen as in a transfer (:meth:`CutTarget.in_transfer`)."""
        target = target.in_transfer() if target is not None else None
        home = self.robot.q_home
        outs = [list(qa_back[:k]) for k in range(len(qa_back) + 1)]
        ins = [list(qb_back[:k])[::-1] for k in range(len(qb_back) + 1)]
        routes = [o + i for o in outs for i in ins] + [o + [home] + i for o in outs for i in ins]
        routes.sort(key=len)
        for via in routes:
            pts = [qa, *via, qb]
            if all(self.segment_collision(a, b, base_x, target, step) is None for a, b in zip(pts, pts[1:])):
                return tuple(np.asarray(v).copy() for v in via)
        return None


__all__ = [
    "COLLISION", "INSUFFICIENT_FORCE", "REFUSAL_REASONS", "UNREACHABLE", "BaseStop", "CollisionCheck", "Plan", "CutTarget",
    "PlanSummary", "PlannedCut", "Planner", "Refusal", "RefusalSummary", "StopSummary", "ToolCheck",
    "joint_limits_check", "order_cuts", "precedence_order", "target_from_axes",
]
