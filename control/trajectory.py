"""Jerk-limited joint trajectories (ruckig) and straight-line Cartesian approaches.

Every trajectory is sampled at the controller period ``dt`` [s] so the executor
can follow it sample by sample: positions [rad], velocities [rad/s],
accelerations [rad/s^2].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ruckig
from scipy.interpolate import CubicSpline

from control.ik import solve_pose
from control.model import RobotModel


class TrajectoryError(RuntimeError):
    """No trajectory within the limits (ruckig refused, or IK failed along a line)."""


@dataclass(frozen=True)
class JointTrajectory:
    """Samples at times ``t`` (N,) [s] from 0; ``q``, ``dq``, ``ddq`` are (N, n)."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray

    @property
    def duration(self) -> float:
        """[s] time of the last sample."""
        return float(self.t[-1])

    def reversed(self) -> "JointTrajectory":
        """The same path run backwards in time (velocities change sign)."""
        return JointTrajectory(self.t.copy(), self.q[::-1].copy(), -self.dq[::-1], self.ddq[::-1].copy())


@dataclass(frozen=True)
class Limits:
    """Joint limits a trajectory must respect: velocity [rad/s], acceleration [rad/s^2], jerk [rad/s^3]."""

    v: np.ndarray
    a: np.ndarray
    j: np.ndarray

    @classmethod
    def of(cls, robot: RobotModel, velocity_scale: float = 0.5, acceleration_scale: float = 0.3,
           jerk_scale: float | None = None) -> "Limits":
        """The robot's limits scaled down (a safety margin for torque limits and tracking); ``jerk_scale``
        None scales the jerk limits like the accelerations."""
        jerk_scale = acceleration_scale if jerk_scale is None else jerk_scale
        if not (0 < velocity_scale <= 1 and 0 < acceleration_scale <= 1 and 0 < jerk_scale <= 1):
            raise ValueError("velocity_scale, acceleration_scale and jerk_scale must be in (0, 1]")
        return cls(robot.v_max * velocity_scale, robot.a_max * acceleration_scale, robot.j_max * jerk_scale)

    @classmethod
    def full(cls, robot: RobotModel) -> "Limits":
        """The robot's own velocity, acceleration and jerk limits, unscaled (the time-optimal bound's)."""
        return cls.of(robot, 1.0, 1.0, 1.0)

    def respected_by(self, traj: JointTrajectory, tol: float = 1e-6) -> bool:
        """True when ``traj`` stays within these velocity and acceleration limits (relative ``tol``)."""
        okv = np.all(np.abs(traj.dq) <= self.v * (1 + tol) + 1e-9)
        oka = np.all(np.abs(traj.ddq) <= self.a * (1 + tol) + 1e-9)
        return bool(okv and oka)


def _sample_ruckig(pieces, dt: float, n: int) -> JointTrajectory:
    """Sample ruckig trajectories run one after the other (a single one, or a sequence) every ``dt``."""
    pieces = [pieces] if isinstance(pieces, ruckig.Trajectory) else list(pieces)
    ends = np.cumsum([p.duration for p in pieces])
    T = float(ends[-1])
    steps = max(1, int(np.ceil(T / dt - 1e-9)))
    t = np.arange(steps + 1) * dt
    q = np.empty((len(t), n))
    dq = np.empty_like(q)
    ddq = np.empty_like(q)
    for i, ti in enumerate(t):
        ti = min(ti, T)
        k = min(int(np.searchsorted(ends, ti - 1e-12)), len(pieces) - 1)  # the piece ti falls in
        p, v, a = pieces[k].at_time(ti - (ends[k - 1] if k else 0.0))
        q[i], dq[i], ddq[i] = p, v, a
    return JointTrajectory(t, q, dq, ddq)


def _ruckig_plan(q0: np.ndarray, q1: np.ndarray, limits: Limits, v0: np.ndarray | None = None,
                 v1: np.ndarray | None = None) -> ruckig.Trajectory:
    """Time-optimal jerk-limited motion from ``q0`` to ``q1`` (ruckig's, unsampled): from rest to rest, or
    from speed ``v0`` to speed ``v1`` (zero acceleration at both ends)."""
    n = len(q0)
    inp = ruckig.InputParameter(n)
    inp.current_position = list(map(float, q0))
    inp.current_velocity = [0.0] * n if v0 is None else list(map(float, v0))
    inp.current_acceleration = [0.0] * n
    inp.target_position = list(map(float, q1))
    inp.target_velocity = [0.0] * n if v1 is None else list(map(float, v1))
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = list(map(float, limits.v))
    inp.max_acceleration = list(map(float, limits.a))
    inp.max_jerk = list(map(float, limits.j))
    traj = ruckig.Trajectory(n)
    result = ruckig.Ruckig(n).calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise TrajectoryError(f"ruckig could not plan the motion: {result}")
    return traj


def _ruckig(q0: np.ndarray, q1: np.ndarray, limits: Limits, dt: float) -> JointTrajectory:
    """Time-optimal jerk-limited rest-to-rest motion from ``q0`` to ``q1``, sampled every ``dt``."""
    return _sample_ruckig(_ruckig_plan(q0, q1, limits), dt, len(q0))


def _segment_limits(d: np.ndarray, limits: Limits) -> Limits | None:
    """Limits of the path parameter u in [0, 1] along the joint segment ``d`` [rad] (or of any path parameter
    whose joints move ``d`` per unit of it): the tightest of the moving joints' limits over their travel
    (None: no joint moves)."""
    moving = np.abs(d) > 1e-12
    if not np.any(moving):
        return None
    ad = np.abs(d[moving])
    return Limits(np.array([np.min(limits.v[moving] / ad)]), np.array([np.min(limits.a[moving] / ad)]),
                  np.array([np.min(limits.j[moving] / ad)]))


def point_to_point(q0: np.ndarray, q1: np.ndarray, limits: Limits, dt: float) -> JointTrajectory:
    """Jerk-limited rest-to-rest motion along the joint-space segment ``q0`` -> ``q1`` [rad].

    A ruckig profile of the path parameter u in [0, 1], with the tightest of the joints' limits
    divided by their travel |q1 - q0|, so every joint stays within its limits and the path is exactly
    the straight segment the planner checked for collisions.
    """
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    d = q1 - q0
    u_lim = _segment_limits(d, limits)
    if u_lim is None:
        z = np.zeros((1, len(q0)))
        return JointTrajectory(np.zeros(1), q0[None].copy(), z, z.copy())
    u = _ruckig(np.zeros(1), np.ones(1), u_lim, dt)
    return JointTrajectory(u.t, q0 + u.q * d, u.dq * d, u.ddq * d)


def time_optimal_segment(q0: np.ndarray, q1: np.ndarray, limits: Limits) -> float:
    """[s] ruckig's time-optimal rest-to-rest duration along the joint segment ``q0`` -> ``q1`` within
    ``limits``: what :func:`point_to_point` takes before its samples are rounded up to the control period."""
    u_lim = _segment_limits(np.asarray(q1, float) - np.asarray(q0, float), limits)
    return 0.0 if u_lim is None else float(_ruckig_plan(np.zeros(1), np.ones(1), u_lim).duration)


def time_optimal_line(path: "LinePath", limits: Limits) -> float:
    """[s] ruckig's time-optimal rest-to-rest duration through the waypoints of a straight tool path within
    the joint ``limits`` alone (no tool speed limit): the path parameter s [m] profiled with each joint's
    limits over the largest |dq/ds| [rad/m] met along the waypoints."""
    L = float(path.s[-1])
    if L <= 0.0:
        return 0.0
    slope = np.max(np.abs(np.diff(path.q, axis=0)) / np.diff(path.s)[:, None], axis=0)
    s_lim = _segment_limits(slope, limits)  # per metre of s, as the segment's are per unit of u
    return 0.0 if s_lim is None else float(_ruckig_plan(np.zeros(1), np.array([L]), s_lim).duration)


def scalar_profile(length: float, v: float, a: float, j: float, dt: float) -> JointTrajectory:
    """Jerk-limited rest-to-rest profile of a path parameter s from 0 to ``length`` (1-DoF trajectory)."""
    return _ruckig(np.zeros(1), np.array([length]), Limits(np.array([v]), np.array([a]), np.array([j])), dt)


def slowed_end_profile(length: float, v: float, a: float, j: float, dt: float, slow_length: float,
                       slow_speed: float) -> JointTrajectory:
    """Jerk-limited rest-to-rest profile of s from 0 to ``length`` [m] whose last ``slow_length`` [m] run
    at no more than ``slow_speed`` [m/s]: time-optimal at ``v``, ``a``, ``j`` to the start of that stretch,
    arriving at ``slow_speed``, then time-optimal within ``slow_speed`` to rest at the end. With no such
    stretch (``slow_length`` 0, or ``slow_speed`` not below ``v``) it is :func:`scalar_profile`; where the
    fast stretch is too short to slow down in without backing up, the whole line runs at ``slow_speed``."""
    slow_length = min(max(float(slow_length), 0.0), float(length))
    if slow_length <= 0.0 or slow_speed >= v:
        return scalar_profile(length, v, a, j, dt)
    if slow_length >= length:
        return scalar_profile(length, slow_speed, a, j, dt)

    def lim(speed: float) -> Limits:
        return Limits(np.array([speed]), np.array([a]), np.array([j]))

    start = length - slow_length
    pieces = [_ruckig_plan(np.zeros(1), np.array([start]), lim(v), v1=np.array([slow_speed])),
              _ruckig_plan(np.array([start]), np.array([length]), lim(slow_speed), v0=np.array([slow_speed]))]
    # a fast stretch shorter than the slow-down needs would make ruckig overshoot and come back
    for piece in pieces:
        ts = np.linspace(0.0, piece.duration, 64)
        if min(piece.at_time(float(t))[1][0] for t in ts) < -1e-9:
            return scalar_profile(length, slow_speed, a, j, dt)
    return _sample_ruckig(pieces, dt, 1)


#: [1/s] jerk over acceleration of a straight tool line's speed profile when no jerk is given.
LINE_JERK_PER_ACCEL = 10.0


@dataclass(frozen=True)
class LinePath:
    """Joint waypoints along a straight tool path; ``s`` [m] are arc lengths of the samples."""

    s: np.ndarray
    q: np.ndarray


def line_path(
    robot: RobotModel, q_start: np.ndarray, T_start: np.ndarray, T_end: np.ndarray, step: float = 0.005
) -> LinePath:
    """IK along the straight line from ``T_start`` to ``T_end`` (same orientation), every ``step`` [m].

    Each waypoint's IK is warm-started from the previous one, so the arm stays on one branch.
    Raises :class:`TrajectoryError` where a waypoint is not reached.
    """
    p0, p1 = T_start[:3, 3], T_end[:3, 3]
    L = float(np.linalg.norm(p1 - p0))
    k = max(2, int(np.ceil(L / step)) + 1)
    s = np.linspace(0.0, L, k)
    qs = np.empty((k, robot.nq))
    q = np.asarray(q_start, float)
    for i, si in enumerate(s):
        T = T_end.copy()
        T[:3, 3] = p0 + (p1 - p0) * (si / L if L > 0 else 1.0)
        res = solve_pose(robot, T, q)
        if not res.success:
            raise TrajectoryError(f"IK failed {si * 1000:.0f} mm along the line (error {res.position_error * 1000:.2f} mm)")
        # Continuity: a branch switch between neighbouring 5 mm samples would show as a jump.
        if i > 0 and np.max(np.abs(res.q - q)) > 0.2:
            raise TrajectoryError(f"IK jumped branch {si * 1000:.0f} mm along the line")
        q = res.q
        qs[i] = q
    return LinePath(s, qs)


def time_line(
    path: LinePath,
    limits: Limits,
    dt: float,
    speed: float = 0.05,
    accel: float = 0.5,
    jerk: float | None = None,
    slow_length: float = 0.0,
    slow_speed: float | None = None,
) -> JointTrajectory:
    """Time a :class:`LinePath` with a jerk-limited tool speed profile (``speed`` [m/s], ``accel`` [m/s^2],
    ``jerk`` [m/s^3]; None: :data:`LINE_JERK_PER_ACCEL` times ``accel``, a 0.1 s ramp to full acceleration);
    the joints follow q(s) by cubic spline. The last ``slow_length`` [m] of the line run at no more than
    ``slow_speed`` [m/s] (:func:`slowed_end_profile`; run the result :meth:`JointTrajectory.reversed` for a
    slow start). The speeds are halved until the joint velocity and acceleration limits hold."""
    jerk = LINE_JERK_PER_ACCEL * accel if jerk is None else jerk
    spline = CubicSpline(path.s, path.q, axis=0, bc_type="natural")
    d1, d2 = spline.derivative(1), spline.derivative(2)
    L = float(path.s[-1])
    for _ in range(8):
        prof = slowed_end_profile(L, speed, accel, jerk, dt, slow_length, speed if slow_speed is None else slow_speed)
        s, sd, sdd = prof.q[:, 0], prof.dq[:, 0], prof.ddq[:, 0]
        qs, q1, q2 = spline(s), d1(s), d2(s)
        traj = JointTrajectory(prof.t, qs, q1 * sd[:, None], q2 * (sd**2)[:, None] + q1 * sdd[:, None])
        if limits.respected_by(traj):
            return traj
        speed, accel, jerk = speed / 2, accel / 2, jerk / 2
        slow_speed = None if slow_speed is None else slow_speed / 2
    raise TrajectoryError("no approach speed keeps the joints within their limits")
