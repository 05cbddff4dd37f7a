"""A trial's approach driven by a learned ApproachCut-v0 policy (``vinebench trial --approach-policy``).

:class:`PolicyApproach` is a :class:`control.executor.ApproachDriver`: from the pre-cut pose it runs the
policy closed loop with the environment's mapping: every ``control_dt`` (20 ms) the observation
(:func:`vinebench.envs.approach_cut.state_observation`, the tool pose from the measured joints through
the kinematic model, ``mount.world_from_base(base_x) @ robot.tool_pose(q)``), the action
(:meth:`vinebench.policy.LoadedPolicy.act`), the twist turned into joint rates
(:func:`control.twist.joint_rates_for_twist`) and integrated into the joint reference at the
executor's period, tracked by computed torque. It stops when the tool is at the cut pose within the
environment's :class:`~vinebench.envs.approach_cut.Tolerances` (the shear then closes as usual), when
the executor's guard trips, or after the environment's ``time_limit_s``.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from control.executor import Executor, OnStep, StepInfo, TrackingLog
from control.trajectory import JointTrajectory
from vinebench.envs.approach_cut import ApproachCutEnv, Tolerances, cut_poses, pose_errors, state_observation
from vinebench.policy import LoadedPolicy

#: Why the approach of a cut was stopped short, per cut id (the attempt's ``withheld``).
TIME_LIMIT_NOTE = "not closed: the learned approach did not reach the cut pose within its time limit"


def env_option(kwargs: dict[str, Any], name: str) -> Any:
    """An ApproachCut-v0 constructor option: from ``kwargs`` (the policy's environment), else its default."""
    if name in kwargs:
        return kwargs[name]
    return inspect.signature(ApproachCutEnv.__init__).parameters[name].default


@dataclass
class PolicyApproach:
    """The approach driver of a loaded policy (module docstring). ``notes``: cut id -> why its approach
    stopped before the cut pose (the guard's stops are the executor's own)."""

    policy: LoadedPolicy
    notes: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        kw = self.policy.spec.env_kwargs
        if env_option(kw, "action_type") != "twist":
            raise ValueError("PolicyApproach drives twist policies only (action_type='twist')")
        tol = env_option(kw, "tolerances")
        self.tolerances = Tolerances(**tol) if isinstance(tol, dict) else (tol or Tolerances())
        self.step_s = float(env_option(kw, "control_dt"))
        self.time_limit_s = float(env_option(kw, "time_limit_s"))
        self.max_tool_speed = float(env_option(kw, "max_tool_speed"))
        self.max_tool_rate = float(env_option(kw, "max_tool_rate"))

    def __call__(self, executor: Executor, cut, world_from_base: np.ndarray, on_step: OnStep | None,
                 stop: Callable[[StepInfo], bool] | None) -> TrackingLog:
        from control.twist import joint_rates_for_twist

        self.notes.pop(cut.target.id, None)
        robot, io = executor.robot, executor.io
        dt = io.control_dt
        n_sub = max(1, int(round(self.step_s / dt)))
        T_cut, T_pre = cut_poses(cut)
        q_ref = np.array(cut.q_pre, float)
        v_bound, v_lim = 2.0 * robot.v_max, 0.5 * robot.v_max
        lo, hi = robot.q_lower, robot.q_upper
        log, phase, t0 = TrackingLog(), 0, io.time()
        while True:
            q, dq = io.read()
            T = world_from_base @ robot.tool_pose(q)
            if phase == 0 and self.tolerances.at_pre_cut(pose_errors(T, T_pre)):
                phase = 1
            if phase == 1 and self.tolerances.at_cut(pose_errors(T, T_cut)):
                return log
            if io.time() - t0 >= self.time_limit_s - 1e-9:
                self.notes[cut.target.id] = TIME_LIMIT_NOTE
                log.stopped_at = max(0, len(log.t) - 1)
                return log
            a = self.policy.act(state_observation(q, dq, T, T_cut, T_pre, phase, v_bound))
            twist = np.concatenate([a[:3] * self.max_tool_speed, a[3:] * self.max_tool_rate])
            dq_ref = joint_rates_for_twist(robot, q, world_from_base, twist, v_lim)
            Q, DQ = np.empty((n_sub, robot.nq)), np.empty((n_sub, robot.nq))
            for k in range(n_sub):  # the environment's integration of the reference, physics step by step
                q_next = q_ref + dq_ref * dt
                DQ[k] = np.where((q_next < lo) | (q_next > hi), 0.0, dq_ref)
                Q[k] = q_ref = np.clip(q_next, lo, hi)
            part = executor.follow(JointTrajectory(np.arange(n_sub) * dt, Q, DQ, np.zeros_like(Q)), on_step,
                                   "approach", stop)
            n_before = len(log.t)
            log.t += part.t
            log.q += part.q
            log.q_ref += part.q_ref
            log.tau += part.tau
            if part.aborted or part.stopped_at is not None:
                log.aborted = part.aborted
                log.stopped_at = None if part.stopped_at is None else n_before + part.stopped_at
                return log
