"""Computed-torque joint tracking: tau = M(q) (ddq_ref + Kp e + Kd de) + h(q, dq).

One call of Pinocchio's RNEA with the PD-corrected acceleration gives both the
inertial feed-forward and the Coriolis, centrifugal and gravity terms h(q, dq).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.model import RobotModel


@dataclass(frozen=True)
class Gains:
    """Error dynamics e'' + kd e' + kp e = 0 per joint; default: critically damped at ``omega``."""

    kp: float = 2500.0  # [1/s^2]
    kd: float = 100.0  # [1/s]


class ComputedTorque:
    """The torque law for one robot model; torques saturate at the URDF effort limits [N m]."""

    def __init__(self, robot: RobotModel, gains: Gains = Gains()) -> None:
        self.robot = robot
        self.gains = gains

    def demand(
        self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray
    ) -> np.ndarray:
        """Joint torques [N m] the law asks for to track (q_ref [rad], dq_ref [rad/s], ddq_ref [rad/s^2])
        from state (q, dq), before saturation: above a joint's effort limit when the motion needs more."""
        a = ddq_ref + self.gains.kp * (q_ref - q) + self.gains.kd * (dq_ref - dq)
        return self.robot.inverse_dynamics(q, dq, a)

    def saturate(self, tau: np.ndarray) -> np.ndarray:
        """``tau`` [N m] clipped to the effort limits: what the joints are commanded."""
        return np.clip(tau, -self.robot.tau_max, self.robot.tau_max)

    def torque(
        self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray
    ) -> np.ndarray:
        """The commanded joint torques [N m]: :meth:`demand` saturated at the effort limits."""
        return self.saturate(self.demand(q, dq, q_ref, dq_ref, ddq_ref))
