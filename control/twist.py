"""Tool twist to joint velocity: the damped pseudo-inverse of the tool Jacobian.

Shared by ``vinebench/ApproachCut-v0`` (its twist action) and a trial's learned approach, so a
policy's action means the same joint motion in both.
"""

from __future__ import annotations

import numpy as np

from control.model import RobotModel

#: [m^2] damping of the pseudo-inverse: bounded rates near singular poses
DAMPING_M2 = 1e-4


def joint_rates_for_twist(robot: RobotModel, q: np.ndarray, world_from_base: np.ndarray, twist_world: np.ndarray,
                          v_lim: np.ndarray) -> np.ndarray:
    """Joint velocity [rad/s] for the tool twist ``twist_world`` (vx, vy, vz [m/s], wx, wy, wz [rad/s], world
    frame) at joints ``q`` [rad], ``J^T (J J^T + DAMPING_M2 I)^-1`` in the base frame, scaled down uniformly so
    that no joint exceeds ``v_lim`` [rad/s]."""
    R = np.asarray(world_from_base, float)[:3, :3]
    twist_w = np.asarray(twist_world, float)
    twist_b = np.concatenate([R.T @ twist_w[:3], R.T @ twist_w[3:]])
    J = robot.jacobian(q)
    dq = J.T @ np.linalg.solve(J @ J.T + DAMPING_M2 * np.eye(6), twist_b)
    scale = float(np.max(np.abs(dq) / v_lim))
    return dq / scale if scale > 1.0 else dq
