"""Inverse kinematics of the tool frame with joint limits (pin-pink, daqp QP backend).

A cut fixes the blade plane (tool x = the organ's axis) and the cutting point;
the rotation about tool x is free. :func:`solve_cut_pose` uses that freedom:
it tries several angles (and the blade plane's two orientations of x) and keeps
the solution with the best score from IK success, manipulability, joint-limit
margin, closeness to the current joints and an optional clearance check.
All poses are 4x4 in the arm's base frame [m].
"""

from __future__ import annotations

from ctypes import c_int
from dataclasses import dataclass
from typing import Callable, Sequence

import daqp
import numpy as np
import pinocchio as pin
import pink
from pink.exceptions import NoSolutionFound
from pink.limits import ConfigurationLimit
from pink.tasks import FrameTask, PostureTask

from control.description import TOOL_LINK
from control.model import RobotModel

POSITION_TOL = 1e-4  # [m] converged IK (the tests ask for 1 mm)
ROTATION_TOL = 1e-3  # [rad] (the tests ask for 1 degree)
STALL_ITER = 40  # iterations without 1 % progress before a solve gives up (solve_pose)
#: [rad] every configuration IK returns keeps this far inside the URDF position limits, so that the
#: computed-torque tracking (a few mrad off the plan under contact) does not carry a joint past its limit,
#: which :class:`control.limits.LimitWatch` would report as a violation.
JOINT_MARGIN_RAD = 0.02
NEAR_POSITION_M = 0.01  # [m] a failed solve this near the pose goes on without the stall test (solve_from)
NEAR_ROTATION_RAD = 0.1  # [rad]


@dataclass(frozen=True)
class IKResult:
    """One IK solve: joints [rad], residual errors [m], [rad], and whether they meet tolerance."""

    q: np.ndarray
    success: bool
    position_error: float
    rotation_error: float
    iterations: int


def pose_error(robot: RobotModel, q: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(position error [m], rotation angle error [rad]) of the tool at ``q`` from ``target``."""
    T = robot.tool_pose(q)
    return _error_from(T[:3, 3], T[:3, :3], target)


def _error_from(p: np.ndarray, R: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """:func:`pose_error` of a tool at position ``p`` [m] and rotation ``R``."""
    dp = float(np.linalg.norm(p - target[:3, 3]))
    return dp, float(np.linalg.norm(pin.log3(R.T @ target[:3, :3])))


QP_DAMPING = 1e-12  # [cost]^2/[rad] pink.solve_ik's default Tikhonov damping, as solve_ik adds it
NO_LOWER_BOUND = -1e30  # qpsolvers' daqp wrapper: a one-sided inequality's lower bound


def qp_velocity(conf: pink.Configuration, tasks: Sequence, limit: ConfigurationLimit, dt: float) -> np.ndarray:
    """Joint velocity [rad/s] of one differential-IK step: ``pink.solve_ik(conf, tasks, dt, solver="daqp",
    limits=[limit], safety_break=False)``, value for value, without qpsolvers' problem checks and
    wrapper. The QP is pink's own (its tasks' objectives and the limit's inequalities, summed in
    solve_ik's order); only the hand-over to DAQP is made here, as qpsolvers makes it for an
    inequality-only problem: that layer takes a sizeable share of each step's time, and IK is much of a
    trial's planning. Raises :class:`pink.exceptions.NoSolutionFound` as solve_ik does."""
    H = QP_DAMPING * conf.tangent.eye
    c = conf.tangent.zeros.copy()
    for task in tasks:
        H_task, c_task = task.compute_qp_objective(conf)
        H += H_task
        c += c_task
    G, h = limit.compute_qp_inequalities(conf, dt)
    x, _, exitflag, _ = daqp.solve(H, c, G, h, np.full(h.size, NO_LOWER_BOUND), np.zeros(h.size, dtype=c_int))
    if exitflag <= 0:
        raise NoSolutionFound(None, None)
    return x / dt


def _pose_error_m(dp: float, dr: float) -> float:
    """One number for a pose error [m]: position [m] + 0.1 m per rad of rotation."""
    return dp + 0.1 * dr


def solve_pose(
    robot: RobotModel,
    target: np.ndarray,
    q0: np.ndarray,
    *,
    max_iter: int = 300,
    dt: float = 0.05,  # [s] pink's integration step: the QP's velocities act over dt
    posture_cost: float = 1e-6,  # [cost]/[rad] keeps a redundant arm near q0 without biasing the tool
    position_tol: float = POSITION_TOL,
    rotation_tol: float = ROTATION_TOL,
    stall_iter: int = STALL_ITER,
) -> IKResult:
    """Drive the tool frame to ``target`` from ``q0`` by differential IK with joint limits.

    Stops when the pose error has not fallen by 1 % in ``stall_iter`` iterations: at a joint
    limit or in a local minimum. Successful solves converge in far fewer iterations than a long
    stall test allows, while failing ones run until it stops them, so in a trial's planning the
    failures take most of the IK time: a shorter test saves it without losing successes
    (``benchmarks/bench_planning.py`` counts the iterations)."""
    lower, upper = robot.q_lower + JOINT_MARGIN_RAD, robot.q_upper - JOINT_MARGIN_RAD
    conf = pink.Configuration(robot.model, robot.data, np.clip(q0, lower, upper))
    task = FrameTask(TOOL_LINK, position_cost=1.0, orientation_cost=0.3)
    task.set_target(pin.SE3(target[:3, :3].copy(), target[:3, 3].copy()))
    posture = PostureTask(cost=posture_cost)
    posture.set_target(np.asarray(q0, float))
    limit = ConfigurationLimit(robot.margin_model(JOINT_MARGIN_RAD), config_limit_gain=0.6)
    tool = conf.data.oMf[robot.tool_frame]  # kept current by conf.update (the configuration's own data)
    dp = dr = np.inf
    it = 0
    best, best_it = np.inf, 0
    for it in range(1, max_iter + 1):
        try:
            v = qp_velocity(conf, (task, posture), limit, dt)
        except NoSolutionFound:  # the QP became infeasible (numerically, at a limit): report failure
            break
        # Clip: the QP's tolerance lets a joint overshoot its limit by ~1e-6 rad.
        conf.update(np.clip(pin.integrate(robot.model, conf.q, v * dt), lower, upper))
        dp, dr = _error_from(tool.translation, tool.rotation, target)  # pose_error, from conf.update's kinematics
        if dp < position_tol and dr < rotation_tol:
            break
        err = _pose_error_m(dp, dr)
        if err < 0.99 * best:
            best, best_it = err, it
        elif it - best_it > stall_iter:  # stuck at a limit or in a local minimum
            break
    q = conf.q.copy()
    ok = dp < position_tol and dr < rotation_tol and robot.within_limits(q, JOINT_MARGIN_RAD - 1e-9)
    return IKResult(q=q, success=bool(ok), position_error=dp, rotation_error=dr, iterations=it)


def solve_from(robot: RobotModel, target: np.ndarray, starts: Sequence[np.ndarray], polish: bool = True, **kw) -> IKResult:
    """:func:`solve_pose` (keywords ``kw``) from each start in turn until one succeeds (else the last attempt).

    With ``polish``, when every start has failed, the attempt that came nearest, if within ``NEAR_POSITION_M`` and
    ``NEAR_ROTATION_RAD`` of the pose, is resumed from where it stopped with no stall test (up to
    ``max_iter`` iterations; its posture target is then that configuration). The stall test can stop a
    solve on a plateau a few mm from the pose from every start (whether one does can differ from machine
    to machine); resumed, such a solve converges in a few more iterations."""
    if not len(starts):
        raise ValueError("solve_from needs at least one start configuration")
    near = None
    for start in starts:
        ik = solve_pose(robot, target, start, **kw)
        if ik.success:
            return ik
        if polish and ik.position_error < NEAR_POSITION_M and ik.rotation_error < NEAR_ROTATION_RAD and (
                near is None or _pose_error_m(ik.position_error, ik.rotation_error)
                < _pose_error_m(near.position_error, near.rotation_error)):
            near = ik
    if near is not None:
        more = solve_pose(robot, target, near.q, **{**kw, "stall_iter": 1 << 30})  # no stall test
        if more.success:
            return more
    return ik


def solve_cached(robot: RobotModel, target: np.ndarray, starts: Sequence[np.ndarray], stall_iter: int = STALL_ITER,
                 memo: dict | None = None) -> IKResult:
    """:func:`solve_from` with its stall test, reusing a solve of exactly the same pose, starts and stall
    test kept in ``memo`` (a dict the caller keeps for one robot; None: no reuse). The result's ``q`` is read-only."""
    # No polish: this is the planner's cut-pose search, which gives up early by design (a stalled pose is
    # one of dozens of candidates); on development vines polishing such failures made none succeed and
    # only added IK time.
    if memo is None:
        return solve_from(robot, target, starts, polish=False, stall_iter=stall_iter)
    key = (np.asarray(target, float).tobytes(), b"".join(np.asarray(q, float).tobytes() for q in starts), stall_iter)
    ik = memo.get(key)
    if ik is None:
        ik = memo[key] = solve_from(robot, target, starts, polish=False, stall_iter=stall_iter)
        ik.q.setflags(write=False)  # shared by every later call that asks for this pose
    return ik


def rotate_about_x(T: np.ndarray, angle: float, flip: bool = False) -> np.ndarray:
    """``T`` turned by ``angle`` [rad] about its own x axis; ``flip`` also turns it pi about z
    (x and y reversed: the same blade plane and approach, seen from the other side)."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if flip:
        R = R @ np.diag([-1.0, -1.0, 1.0])
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ R
    return out


@dataclass(frozen=True)
class CutPoseSolution:
    """The chosen rotation about the organ axis and the IK solution there."""

    angle: float  # [rad] about the target's x axis
    flip: bool
    target: np.ndarray  # 4x4 tool pose actually used (base frame)
    ik: IKResult
    score: float
    #: [m] what ``clearance`` gave (None without one)
    clearance: float | None = None

    @property
    def turn(self) -> float:
        """[rad] the whole rotation about the target's x axis: ``angle``, plus pi when flipped."""
        return self.angle + (np.pi if self.flip else 0.0)


def cut_pose_candidates(
    robot: RobotModel,
    target: np.ndarray,
    q0: np.ndarray,
    *,
    angles: Sequence[float] = tuple(np.deg2rad([0.0, -20.0, 20.0, -40.0, 40.0, -60.0, 60.0])),
    clearance: Callable[[np.ndarray, np.ndarray], float | None] | None = None,
    seeds: Sequence[np.ndarray] = (),
    roomy_m: float | None = None,
    stall_iter: int = STALL_ITER,
    memo: dict | None = None,
    skip: Callable[[np.ndarray], bool] | None = None,
    shallow_m: float = 0.0,
) -> list[CutPoseSolution]:
    """IK solutions over the free rotation about the target's x axis, best score first.

    ``angles`` [rad] stay within +-60 deg of the requested approach by default (beyond that the shear
    comes at the vine from the side, which ``control.planner.Planner(side_deg=...)`` asks for only as a
    last resort, or from behind). ``clearance(q, T)`` may return a distance-like score [m]
    (None: in collision, rejected). The score favours manipulability, joint-limit margin and small joint
    travel from ``q0``. With ``roomy_m`` [m], candidates whose clearance is below it rank after all
    those at or above it (a pose that grazes a kept cane pushes it on the way in). ``stall_iter``:
    :func:`solve_pose`'s stall test for each rotation's IK. ``memo``: a dict kept by the caller for
    one robot, reusing the solves of exactly the same pose, starts and stall test (IK does not depend on
    the world, and a planner asks for the same poses again when it plans refused cuts a second time).
    ``skip(T)``: asked before each rotation's IK; True drops that rotation unsolved (the caller already
    knows the tool cannot stand at ``T``). ``shallow_m`` [m]: each rotation's tool point moved this far back
    along its own approach axis (z): the organ sits that much deeper in the jaw and the blade tips reach
    that much less past it; the blade plane, and so the cut, stay.
    """
    out: list[CutPoseSolution] = []
    for flip in (False, True):
        for a in angles:
            T = rotate_about_x(target, float(a), flip)
            if shallow_m:
                T[:3, 3] -= shallow_m * T[:3, 2]
            if skip is not None and skip(T):
                continue
            ik = solve_cached(robot, T, (q0, *seeds), stall_iter, memo)
            if not ik.success:
                continue
            margin = float(np.min(np.minimum(ik.q - robot.q_lower, robot.q_upper - ik.q)))
            score = 10.0 * robot.manipulability(ik.q) + 0.5 * min(margin, 0.5) - 0.05 * float(np.linalg.norm(ik.q - q0))
            c = None
            if clearance is not None:
                c = clearance(ik.q, T)
                if c is None:
                    continue
                score += min(c, 0.1)
            out.append(CutPoseSolution(angle=float(a), flip=flip, target=T, ik=ik, score=score, clearance=c))
    out.sort(key=lambda c: (roomy_m is not None and c.clearance is not None and c.clearance < roomy_m, -c.score))
    return out


def solve_cut_pose(robot: RobotModel, target: np.ndarray, q0: np.ndarray, **kw) -> CutPoseSolution | None:
    """The best of :func:`cut_pose_candidates`, or None when no rotation about the organ axis reaches."""
    cands = cut_pose_candidates(robot, target, q0, **kw)
    return cands[0] if cands else None
