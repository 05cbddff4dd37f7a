"""What the controller needs from an arm, real or simulated.

A real Panda/UR driver or :class:`sim.robot.MujocoRobot` implements this; the
controller (``control.executor``) only talks to it, so it never knows whether it
drives MuJoCo. Joint order is the robot model's (URDF order); units SI.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class RobotInterface(Protocol):
    """Torque-controlled arm with a shear on a platform that moves along the row."""

    @property
    def control_dt(self) -> float:
        """[s] the control period: one :meth:`step` advances this much."""
        ...

    def time(self) -> float:
        """[s] robot clock."""
        ...

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured joint positions [rad] and velocities [rad/s] of the arm."""
        ...

    def command_torque(self, tau: np.ndarray) -> None:
        """Joint torques [N m] applied until the next command."""
        ...

    def command_shear(self, closed: bool, feed_limit_n: float | None = None) -> None:
        """Close (True) or open (False) the shear. ``feed_limit_n`` [N]: the most force the tool's feed may
        press the wood with while it closes (a rotary cutter's feed slows to keep to it); None: the tool's own.
        :meth:`shear_closed` holds off until the cut is through."""
        ...

    def shear_closed(self) -> bool:
        """True once the moving blade has reached the closed position."""
        ...

    def shear_stalled(self) -> bool:
        """True when the closing blade has stopped on wood it cannot cut (a drive's stall detection); the
        controller then opens the shear instead of pressing on until its timeout."""
        ...

    def base_x(self) -> float:
        """[m] platform position along the row (world x)."""
        ...

    def command_base(self, x: float) -> None:
        """[m] platform position set-point along the row (the platform's own servo tracks it)."""
        ...

    def step(self) -> None:
        """Advance one control period (simulation: integrate; real arm: wait for the next tick)."""
        ...
