"""How near the arm came to its limits while it moved: joint torques against the URDF effort limits,
joint positions against the URDF position limits, and self-collision.

No simulator here: a real arm's controller feeds :class:`LimitWatch` the same measured joints and
torque demands as :class:`sim.robot.MujocoRobot` does in simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.model import RobotModel


@dataclass(frozen=True)
class JointLimits:
    """The limits checked, per arm joint (the robot model's joint order): ``effort_nm`` [N m],
    ``lower_rad`` / ``upper_rad`` [rad] (an unbounded joint has an infinite bound)."""

    effort_nm: np.ndarray
    lower_rad: np.ndarray
    upper_rad: np.ndarray

    @classmethod
    def of(cls, robot: RobotModel) -> "JointLimits":
        """The URDF's effort and position limits of ``robot`` (the shear's blade joint is not an arm joint)."""
        return cls(robot.tau_max.copy(), robot.q_lower.copy(), robot.q_upper.copy())

    def margin_rad(self, q: np.ndarray) -> float:
        """[rad] the smallest distance of any joint of ``q`` to its lower or upper limit; negative outside."""
        m = np.minimum(np.asarray(q, float) - self.lower_rad, self.upper_rad - np.asarray(q, float))
        m = m[np.isfinite(m)]
        return float(m.min()) if m.size else float("inf")

    def torque_ratio(self, tau: np.ndarray) -> np.ndarray:
        """|tau_j| / effort_j per joint [-] (``tau`` [N m]); above 1 the joint was asked for more than it has."""
        return np.abs(np.asarray(tau, float)) / self.effort_nm


#: Share of each joint's effort limit that a held reaction force may take (:func:`holding_force_n`); the
#: rest is left to the tracking law's answer to the force's onset, which overshoots the static torque.
HOLD_TORQUE_SHARE = 0.6


def holding_force_n(robot: RobotModel, q: np.ndarray, direction: np.ndarray,
                    share: float = HOLD_TORQUE_SHARE) -> float:
    """[N] the largest force along unit ``direction`` (base frame) on the tool frame's origin that the arm
    holds at rest at ``q`` [rad] with every joint's torque, gravity's and the force's together, within
    ``share`` of its effort limit; 0 when gravity alone is over that.

    The motors hold a force F on the tool with tau = g(q) - J(q)^T F (J: the tool frame's linear Jacobian)."""
    q = np.asarray(q, float)
    g = robot.inverse_dynamics(q, np.zeros(robot.nq), np.zeros(robot.nq))
    a = -robot.jacobian(q)[:3].T @ (np.asarray(direction, float) / np.linalg.norm(direction))  # [N m per N]
    cap = share * robot.tau_max
    if np.any(np.abs(g) > cap):
        return 0.0
    with np.errstate(divide="ignore"):
        room = np.where(a > 0, (cap - g) / a, np.where(a < 0, (cap + g) / -a, np.inf))
    return float(room.min())


@dataclass(frozen=True)
class LimitRecord:
    """What one stretch of motion did to the limits: per joint the peak torque ratio [-] (:meth:`JointLimits.torque_ratio`),
    the smallest joint-position margin [rad] (:meth:`JointLimits.margin_rad`) and the number of control steps
    in which the arm touched itself (:class:`control.self_collision.SelfCollision`)."""

    peak_torque_ratio: tuple[float, ...]
    min_joint_margin_rad: float | None  # None: no step, or no bounded joint
    self_collisions: int

    @property
    def violated(self) -> bool:
        """True when a torque ratio is over 1, a joint is outside its range, or the arm touched itself."""
        return max(self.peak_torque_ratio, default=0.0) > 1.0 or (self.min_joint_margin_rad or 0.0) < 0.0 or self.self_collisions > 0


class LimitWatch:
    """Accumulates :class:`LimitRecord` s step by step; :meth:`take` returns the record so far and starts anew.

    ``self_collision``: a ``check(q) -> str | None`` (:meth:`control.self_collision.SelfCollision.check`), or
    None to count no self-collisions."""

    def __init__(self, limits: JointLimits, self_collision=None) -> None:
        self.limits = limits
        self.self_collision = self_collision
        self._reset()

    def _reset(self) -> None:
        self.peak = np.zeros(len(self.limits.effort_nm))
        self.margin = float("inf")
        self.touches = 0

    def step(self, q: np.ndarray, tau_demand: np.ndarray) -> np.ndarray:
        """Record one control step: measured joints ``q`` [rad], torque demand ``tau_demand`` [N m] (before
        any saturation). Returns this step's torque ratios."""
        ratio = self.limits.torque_ratio(tau_demand)
        np.maximum(self.peak, ratio, out=self.peak)
        self.margin = min(self.margin, self.limits.margin_rad(q))
        if self.self_collision is not None and self.self_collision(q) is not None:
            self.touches += 1
        return ratio

    def take(self) -> LimitRecord:
        rec = LimitRecord(tuple(round(float(r), 4) for r in self.peak),
                          round(self.margin, 5) if np.isfinite(self.margin) else None, self.touches)
        self._reset()
        return rec
