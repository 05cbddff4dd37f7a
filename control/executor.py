"""Run joint trajectories on a :class:`~control.interface.RobotInterface` by computed torque.

Every control period: read (q, dq), compute the torque toward the trajectory
sample, command it, call ``on_step`` (the trial records contacts or video frames
there; returning True aborts the motion), step. The log keeps the measured and
reference joints so the tracking error can be read at any instant.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from control.computed_torque import ComputedTorque, Gains
from control.interface import RobotInterface
from control.model import RobotModel
from control.trajectory import JointTrajectory, scalar_profile


@dataclass(frozen=True)
class StepInfo:
    """What ``on_step`` sees each control period (joints [rad], [rad/s], torques [N m], time [s]).

    ``tau`` is what the joints are commanded (saturated at the effort limits), ``tau_demand`` what the
    torque law asked for (None: not known; then ``tau``)."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    q_ref: np.ndarray
    tau: np.ndarray
    phase: str
    tau_demand: np.ndarray | None = None

    @property
    def demand(self) -> np.ndarray:
        """[N m] what the torque law asked of each joint (``tau_demand``, else ``tau``)."""
        return self.tau if self.tau_demand is None else self.tau_demand


OnStep = Callable[[StepInfo], "bool | None"]


def tool_tracking_error_m(robot, info: StepInfo) -> float:
    """[m] the tool's distance between its pose at the measured joints and at the reference joints of the
    step ``info`` (``robot``'s kinematic model: what a real arm's encoders give)."""
    return float(np.linalg.norm(robot.tool_pose(info.q)[:3, 3] - robot.tool_pose(np.asarray(info.q_ref))[:3, 3]))


@dataclass
class TrackingLog:
    """Measured and reference joints per control step of one motion."""

    t: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    q_ref: list[np.ndarray] = field(default_factory=list)
    tau: list[np.ndarray] = field(default_factory=list)
    aborted: bool = False
    stopped_at: int | None = None  # the sample at which ``stop`` ended the motion (Executor.follow)


class Executor:
    """Computed-torque execution of trajectories, shear commands and platform moves."""

    def __init__(self, robot: RobotModel, interface: RobotInterface, gains: Gains = Gains()) -> None:
        self.robot = robot
        self.io = interface
        self.law = ComputedTorque(robot, gains)

    def _track(self, q_ref, dq_ref, ddq_ref, phase: str, log: TrackingLog,
               on_step: OnStep | None, law: ComputedTorque | None = None) -> tuple[bool, StepInfo]:
        law = law or self.law
        q, dq = self.io.read()
        demand = law.demand(q, dq, q_ref, dq_ref, ddq_ref)
        tau = law.saturate(demand)
        self.io.command_torque(tau)
        log.t.append(self.io.time())
        log.q.append(q)
        log.q_ref.append(np.asarray(q_ref, float).copy())
        log.tau.append(tau)
        info = StepInfo(self.io.time(), q, dq, q_ref, tau, phase, demand)
        abort = bool(on_step(info)) if on_step else False
        self.io.step()
        return abort, info

    def follow(self, traj: JointTrajectory, on_step: OnStep | None = None, phase: str = "move",
               stop: Callable[[StepInfo], bool] | None = None, gains: Gains | None = None) -> TrackingLog:
        """Track every sample of ``traj`` (sampled at the interface's control period); ``stop(info)`` true ends
        the motion after that step (``log.stopped_at``), as ``on_step``'s abort ends the whole plan.
        ``gains``: the torque law's for this motion (None: the executor's)."""
        log = TrackingLog()
        law = ComputedTorque(self.robot, gains) if gains is not None else None
        for i in range(len(traj.t)):
            abort, info = self._track(traj.q[i], traj.dq[i], traj.ddq[i], phase, log, on_step, law)
            if abort:
                log.aborted = True
                break
            if stop is not None and stop(info):
                log.stopped_at = i
                break
        return log

    def hold(self, q: np.ndarray, duration: float, on_step: OnStep | None = None, phase: str = "hold",
             until: Callable[[], bool] | None = None, gains: Gains | None = None) -> TrackingLog:
        """Hold joints ``q`` for ``duration`` [s] (or until ``until()`` is true); ``gains`` as :meth:`follow`'s."""
        log = TrackingLog()
        zero = np.zeros(self.robot.nq)
        law = ComputedTorque(self.robot, gains) if gains is not None else None
        for _ in range(max(1, int(round(duration / self.io.control_dt)))):
            if until is not None and until():
                break
            if self._track(q, zero, zero, phase, log, on_step, law)[0]:
                log.aborted = True
                break
        return log

    def shear(self, closed: bool, q: np.ndarray, timeout: float = 0.5, on_step: OnStep | None = None,
              feed_limit_n: float | None = None) -> TrackingLog:
        """Command the shear (``feed_limit_n``: :meth:`RobotInterface.command_shear`) and hold the arm at ``q``
        until the blade is closed (or ``timeout`` [s])."""
        self.io.command_shear(closed, feed_limit_n)
        if closed:
            return self.hold(q, timeout, on_step, "close", until=lambda: self.io.shear_closed() or self.io.shear_stalled())
        return self.hold(q, timeout, on_step, "open")

    def move_base(self, x: float, q: np.ndarray, speed: float, accel: float, jerk: float,
                  on_step: OnStep | None = None) -> TrackingLog:
        """Drive the platform to ``x`` [m] on a jerk-limited profile (``speed`` [m/s], ``accel`` [m/s^2],
        ``jerk`` [m/s^3]) while the arm holds ``q``; then let the platform settle briefly."""
        x0 = self.io.base_x()
        log = TrackingLog()
        zero = np.zeros(self.robot.nq)
        if abs(x - x0) > 1e-6:
            prof = scalar_profile(abs(x - x0), speed, accel, jerk, self.io.control_dt)
            sign = np.sign(x - x0)
            for s in prof.q[:, 0]:
                self.io.command_base(x0 + sign * s)
                if self._track(q, zero, zero, "base", log, on_step)[0]:
                    log.aborted = True
                    return log
        self.io.command_base(x)
        settle = self.hold(q, 0.1, on_step, "base")
        log.t += settle.t
        log.q += settle.q
        log.q_ref += settle.q_ref
        log.tau += settle.tau
        log.aborted = settle.aborted
        return log


@dataclass(frozen=True)
class CutRecord:
    """What happened at one cut: ``position_error`` [m] is |tool - planned cut point| (world, from the
    measured joints through the kinematic model) at the end of the approach, before the shear closes."""

    id: str
    base_x: float
    t_start: float  # [s]
    t_cut: float  # [s] end of the approach
    t_end: float  # [s] back at the pre-cut pose
    position_error: float
    closed: bool
    aborted: bool
    #: the approach was stopped by the guard (:class:`ApproachGuard`): the shear stayed open
    stopped: bool = False


@dataclass(frozen=True)
class ApproachGuard:
    """A collision reflex on the straight approach: it stops where any arm joint's torque demand reaches
    ``torque_ratio`` of its URDF effort limit [-]. On the slow straight line the arm's own dynamics need
    little torque, so such a demand is the tool pressing on something it does not push through; going on
    would ask a joint for more than it has. The arm then holds ``hold_s`` [s] and backs out along the
    stretch of the approach it made, both with the softer ``back_out_gains`` (a reflex that lowers the
    arm's stiffness: pressed on stiff wood, the tracking gains would fight every rebound of the wood
    with more torque than the joints have; softer, the arm gives a few mm and lets the wood go).
    None of ``execute_plan``'s ``guard``: no reflex."""

    torque_ratio: float = 0.9
    hold_s: float = 0.05
    #: critically damped at 20 rad/s, against the tracking gains' 50 rad/s
    back_out_gains: Gains = Gains(kp=400.0, kd=40.0)
    #: [m] the tool's distance from where the reference puts it (the tool frame at the measured joints
    #: against at the reference joints) that stops the approach too. On a free line the tracking keeps
    #: the tool well within it and a brushed cane moves it a little (the wrist is the arm's softest
    #: part); wood the tool cannot push aside holds it back this far before any joint's demand nears its
    #: limit, while that wood has taken less load. None: the torque alone.
    tracking_error_m: float | None = 0.002

    def tripped(self, robot, info: StepInfo) -> bool:
        """Whether the approach step ``info`` asks any joint for ``torque_ratio`` of the effort limit the
        controller itself works to (``robot.tau_max``) or more, or leaves the tool ``tracking_error_m`` or
        more from its reference."""
        if info.phase != "approach":
            return False
        if np.max(np.abs(info.demand) / robot.tau_max) >= self.torque_ratio:
            return True
        if self.tracking_error_m is None:
            return False
        return tool_tracking_error_m(robot, info) >= self.tracking_error_m


#: [s] how often the arm, holding at the cut pose for a pushed neighbour to leave the jaw, looks again.
SETTLE_CHECK_S = 0.02


@dataclass(frozen=True)
class CutMotion:
    """How the tool moves at a cut, between the pre-cut pose and the cut pose.

    approach_speed [m/s] / approach_accel [m/s^2]: the straight approach's tool speed profile;
    retreat_speed [m/s] (None: the approach's, on the reversed approach) / retreat_accel [m/s^2]: the
    straight way back out; close_dwell_s [s]: hold at the cut pose before the shear closes (a pushed cane
    settles); close_timeout_s [s]: longest the shear may take to close; open_time_s [s]: hold while it
    opens (0: it opens on the way out); near_wood_m [m] / near_wood_speed [m/s]: the stretch of the line
    next to the cut pose (the approach's last, the retreat's first near_wood_m), where the open jaw passes
    the cut cane and its neighbours, runs at no more than near_wood_speed (a guarded move: fast in free
    space, slow where a touch would press a kept cane; near_wood_m 0: no such stretch); settle_timeout_s [s]:
    when the check before closing finds a neighbour pushed into the open jaw, how long the arm may hold at
    the cut pose, looking again every :data:`SETTLE_CHECK_S`, for it to swing back out (0: the cut is
    withheld at once)."""

    approach_speed: float = 0.05
    approach_accel: float = 0.5
    retreat_speed: float | None = None
    retreat_accel: float = 0.5
    close_dwell_s: float = 0.0
    close_timeout_s: float = 0.5
    open_time_s: float = 0.0
    near_wood_m: float = 0.0
    near_wood_speed: float = 0.1
    settle_timeout_s: float = 0.0

    def line(self, path, limits, dt: float, retreat: bool = False):
        """The straight approach along ``path`` (a :class:`control.trajectory.LinePath` from the pre-cut
        to the cut pose), or with ``retreat`` the way back out (run it reversed), timed as this motion says."""
        from control.trajectory import time_line

        speed, accel = self.approach_speed, self.approach_accel
        if retreat:
            speed, accel = self.retreat_speed or self.approach_speed, self.retreat_accel
        return time_line(path, limits, dt, speed=speed, accel=accel, slow_length=self.near_wood_m,
                         slow_speed=self.near_wood_speed)


@dataclass(frozen=True)
class MotionRecord:
    """One executed arm motion: ``phase`` (to_pre, approach, retreat, home), ``cut`` the id of the cut it
    belongs to (the way home after a stop's last cut belongs to that cut; None before the first),
    ``motion_time_s`` [s] the time it ran (its samples', to the last one followed) and ``time_optimal_s``
    [s] ruckig's time-optimal rest-to-rest duration through the same waypoints at the robot's full
    velocity, acceleration and jerk limits (:func:`control.trajectory.time_optimal_segment`,
    :func:`control.trajectory.time_optimal_line`)."""

    phase: str
    cut: str | None
    motion_time_s: float
    time_optimal_s: float

    def to_json(self) -> dict:
        return {"phase": self.phase, "motion_time_s": round(self.motion_time_s, 4),
                "time_optimal_s": round(self.time_optimal_s, 4)}


class ApproachDriver(Protocol):
    """Drives a cut's approach in place of the straight line: from the pre-cut pose (the arm is there) to the
    cut pose, closed loop, through ``executor`` (``world_from_base``: the platform's pose now, 4x4).

    Returns the approach's log: its last ``q_ref`` is where the arm holds while the shear closes and from
    where it goes back to the pre-cut pose; ``stopped_at`` set means the cut pose was not reached (``stop``,
    the guard, or the driver's own limit), and the shear stays open."""

    def __call__(self, executor: "Executor", cut, world_from_base: np.ndarray, on_step: OnStep | None,
                 stop: Callable[[StepInfo], bool] | None) -> TrackingLog: ...


@dataclass
class ExecutionReport:
    """Per-cut records, every arm motion, and the time split [s] of a whole plan."""

    cuts: list[CutRecord] = field(default_factory=list)
    motions: list[MotionRecord] = field(default_factory=list)
    arm_time: float = 0.0
    base_time: float = 0.0
    aborted: bool = False

    @property
    def cycle_time(self) -> float:
        """[s] arm motions, shear actions and platform moves together."""
        return self.arm_time + self.base_time


def execute_plan(executor: Executor, plan, limits, on_step: OnStep | None = None,
                 motion: CutMotion = CutMotion(), before_close=None,
                 guard: ApproachGuard | None = ApproachGuard(),
                 approach_driver: ApproachDriver | None = None) -> ExecutionReport:
    """Run a :class:`control.planner.Plan`: per stop, move the platform (arm at home), then per cut
    ptp through the cut's via poses -> pre-cut, straight approach, [dwell], close, open, retreat (as
    ``motion``, a :class:`CutMotion`, says); home at the end.

    ``before_close(cut) -> bool``: asked at the end of each approach (after the dwell), e.g. whether a pushed
    neighbour now lies between the blades; while it says False the arm holds and asks again, up to
    ``motion.settle_timeout_s`` (phase ``dwell``); still False leaves the shear open (the cut is not
    made, the arm retreats). ``guard`` (:class:`ApproachGuard`) stops an approach that presses too hard: that cut is not
    made either. ``limits`` is a :class:`control.trajectory.Limits` for the joint moves and the lines.
    The measured arm joints feed the kinematic model to give the tool position at the cut instant (the
    same computation a real arm allows). Every arm motion is kept in ``report.motions`` with its
    time-optimal bound at the robot's full limits.
    ``approach_driver`` (:class:`ApproachDriver`, e.g. a learned policy) drives each approach instead of the
    straight line; the arm then closes where the driver left it and goes back to the pre-cut pose point to point.
    """
    from control.trajectory import Limits, point_to_point, time_optimal_line, time_optimal_segment

    robot, io = executor.robot, executor.io
    dt = io.control_dt
    mount = plan.mount or robot.info.mount
    full = Limits.full(robot)
    report = ExecutionReport()
    home = robot.q_home
    q_now, _ = io.read()
    owner: str | None = None  # the cut the next motions belong to (read by arm)

    def arm(traj, phase, bound_s, stop=None, gains=None):
        t0 = io.time()
        log = executor.follow(traj, on_step, phase, stop, gains)
        report.arm_time += io.time() - t0
        k = log.stopped_at if log.stopped_at is not None else len(log.t) - 1
        ran = float(traj.t[max(0, min(k, len(traj.t) - 1))])
        report.motions.append(MotionRecord(phase, owner, ran, bound_s))
        return log

    def move(q0, q1, phase, gains=None):
        return arm(point_to_point(q0, q1, limits, dt), phase, time_optimal_segment(q0, q1, full), gains=gains)

    def hold(q, seconds, phase, gains=None) -> bool:
        """Hold the arm at ``q`` for ``seconds``, counted as arm time; whether it was aborted."""
        t0 = io.time()
        aborted = executor.hold(q, seconds, on_step, phase, gains=gains).aborted
        report.arm_time += io.time() - t0
        return aborted

    tripped = (lambda info: guard.tripped(robot, info)) if guard is not None else None

    if np.max(np.abs(q_now - home)) > 1e-3:
        move(q_now, home, "home")
    for stop in plan.stops:
        t0 = io.time()
        log = executor.move_base(stop.x, home, mount.speed, mount.accel, mount.jerk, on_step)
        report.base_time += io.time() - t0
        if log.aborted:
            report.aborted = True
            return report
        q = home
        for cut in stop.cuts:
            owner = cut.target.id
            t_start = io.time()
            line_bound = time_optimal_line(cut.approach, full)
            approach = motion.line(cut.approach, limits, dt) if approach_driver is None else None  # a driver makes its own way in and out
            aborted = False
            for q_next in (*cut.via, cut.q_pre):
                aborted = aborted or move(q, q_next, "to_pre").aborted
                q = q_next
            if aborted:
                way_in = None
            elif approach_driver is not None:
                t1 = io.time()
                way_in = approach_driver(executor, cut, mount.world_from_base(io.base_x()), on_step, tripped)
                report.arm_time += io.time() - t1
                report.motions.append(MotionRecord("approach", owner, io.time() - t1, line_bound))
            else:
                way_in = arm(approach, "approach", line_bound, tripped)
            aborted = aborted or way_in.aborted
            stopped = way_in is not None and way_in.stopped_at is not None
            q_close = cut.q_cut if approach_driver is None or way_in is None or not way_in.q_ref else way_in.q_ref[-1]
            if not aborted and not stopped and motion.close_dwell_s > 0:
                aborted = hold(q_close, motion.close_dwell_s, "dwell")
            t_cut = io.time()
            q_meas, _ = io.read()
            T = mount.world_from_base(io.base_x()) @ robot.tool_pose(q_meas)
            err = float(np.linalg.norm(T[:3, 3] - cut.tool_pose[:3, 3]))
            closed = False
            if not aborted and stopped:  # the guard: hold, then back out along the stretch made, softly
                soft = guard.back_out_gains if guard is not None else None
                q_hold, _ = io.read()
                aborted = hold(q_hold, guard.hold_s if guard is not None else 0.0, "retreat", soft)
                if approach_driver is None:
                    k = way_in.stopped_at + 1
                    made = JointTrajectory(approach.t[:k], approach.q[:k], approach.dq[:k], approach.ddq[:k])
                    frac = float(made.t[-1] / approach.t[-1]) if approach.t[-1] > 0 else 1.0
                    aborted = aborted or arm(made.reversed(), "retreat", line_bound * frac, gains=soft).aborted
                else:
                    aborted = aborted or move(q_hold, cut.q_pre, "retreat", soft).aborted
            elif not aborted:
                clear = before_close is None or before_close(cut)
                waited = 0.0
                while not clear and not aborted and waited < motion.settle_timeout_s - 1e-9:
                    step = min(SETTLE_CHECK_S, motion.settle_timeout_s - waited)
                    aborted = hold(q_close, step, "dwell")
                    waited += step
                    clear = before_close(cut)
                if clear and not aborted:
                    t1 = io.time()
                    aborted = executor.shear(True, q_close, timeout=motion.close_timeout_s * cut.feed_slowdown,
                                             on_step=on_step, feed_limit_n=cut.feed_limit_n).aborted
                    closed = io.shear_closed()
                    # opens on the way out (open_time_s 0); that step is watched too
                    executor.shear(False, q_close, timeout=motion.open_time_s, on_step=on_step)
                    report.arm_time += io.time() - t1
                if approach_driver is not None:
                    aborted = aborted or move(q_close, cut.q_pre, "retreat").aborted
                else:
                    retreat = approach
                    if motion.retreat_speed is not None or motion.retreat_accel != motion.approach_accel:
                        retreat = motion.line(cut.approach, limits, dt, retreat=True)
                    aborted = aborted or arm(retreat.reversed(), "retreat", line_bound).aborted
            report.cuts.append(CutRecord(cut.target.id, stop.x, t_start, t_cut, io.time(), err, closed, aborted,
                                         stopped))
            q = cut.q_pre
            if aborted:
                report.aborted = True
                return report
        for q_next in (*stop.exit_via, home):
            move(q, q_next, "home")
            q = q_next
    return report
