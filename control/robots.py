"""The arms vinebench knows: where their example-robot-data files are and their limits.

Each :class:`RobotInfo` names the URDF, the links to drop (a gripper the shear
replaces), the flange the shear is bolted to, the joint acceleration and jerk
limits (URDFs carry only position, velocity and effort limits), a home pose and
how the arm stands on the vineyard platform. Nothing in ``control/`` branches on
the robot's name: a new arm is one more entry in :data:`ROBOTS`.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np


#: The sides of the row an arm works from (:attr:`BaseMount.side`): the registry's (y < 0) first.
ARM_SIDES = ("-y", "+y")


class RobotError(ValueError):
    """A robot name, file or configuration the user can fix; the message says how."""


@dataclass(frozen=True)
class BaseMount:
    """Where the arm's base frame sits on the platform that slides along the row.

    World frame: x along the row, z up, the vine near y = 0, robot on y < 0.
    The arm base frame is at (x_platform, y, z) with a yaw about world z.
    """

    y: float  # [m] offset from the row plane (negative: camera side)
    z: float  # [m] height of the arm base above the ground
    yaw: float  # [rad] about world z; pi/2 turns the arm's +x towards the row (+y)
    x_range: tuple[float, float] = (-3.0, 3.0)  # [m] platform travel along the row
    speed: float = 0.3  # [m/s] platform cruise speed (counted in cycle time)
    accel: float = 0.5  # [m/s^2]
    jerk: float = 2.0  # [m/s^3]

    def world_from_base(self, x: float) -> np.ndarray:
        """4x4 pose of the arm base frame in the world when the platform is at ``x`` [m]."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = [x, self.y, self.z]
        return T

    @property
    def side(self) -> str:
        """The side of the row the arm stands on: ``"-y"`` or ``"+y"`` (:data:`ARM_SIDES`)."""
        return "-y" if self.y < 0 else "+y"

    def other_side(self) -> BaseMount:
        """The same platform on the other side of the row, the arm turned to face it (the row plane
        y = 0 mirrors the base; the base frame turns by pi about z, so the arm's joints and home pose
        mean the same towards the row)."""
        return dataclasses.replace(self, y=-self.y, yaw=float(np.arctan2(np.sin(self.yaw + np.pi), np.cos(self.yaw + np.pi))))

    def base_from_camera(self, x: float, world_from_camera: np.ndarray) -> np.ndarray:
        """4x4 camera pose (OpenCV axes, as in camera.json) in the arm base frame, platform at ``x`` [m]:
        the calibrated extrinsics the controller uses to bring camera-frame points into its own frame."""
        return np.linalg.inv(self.world_from_base(x)) @ np.asarray(world_from_camera, float)


@dataclass(frozen=True)
class RobotInfo:
    """One arm from example-robot-data, as the shear-carrying pruning robot."""

    name: str
    urdf: str  # path relative to the example-robot-data ``robots`` folder
    flange: str  # link the shear is attached to (z out of the flange)
    drop_links: tuple[str, ...]  # gripper links the shear replaces (with their joints)
    accel_max: tuple[float, ...]  # [rad/s^2] per arm joint
    jerk_max: tuple[float, ...]  # [rad/s^3] per arm joint
    q_home: tuple[float, ...]  # [rad] a pose clear of the trellis, shear towards the row
    mount: BaseMount
    reach: float  # [m] half-width along x of the cuts one base stop serves (planner hint)
    srdf: str | None = None  # link pairs that never collide (MoveIt's disable_collisions), relative path


ROBOTS: dict[str, RobotInfo] = {
    "panda": RobotInfo(
        name="panda",
        urdf="panda_description/urdf/panda.urdf",
        flange="panda_link8",
        drop_links=("panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"),
        # Franka's documented joint-space limits (franka.de, "Robot and interface specifications").
        accel_max=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
        jerk_max=(7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0),
        q_home=(0.0, -0.6, 0.0, -2.4, 0.0, 1.9, 0.785),
        mount=BaseMount(y=-0.55, z=0.75, yaw=np.pi / 2),
        reach=0.35,
        srdf="panda_description/srdf/panda.srdf",
    ),
    "ur5": RobotInfo(
        name="ur5",
        urdf="ur_description/urdf/ur5_robot.urdf",
        flange="tool0",
        drop_links=("ee_link", "world"),
        # UR does not publish joint jerk limits; these are conservative values well
        # inside what URScript accepts (acceleration up to ~40 rad/s^2 for UR5 joints).
        accel_max=(8.0, 8.0, 8.0, 10.0, 10.0, 10.0),
        jerk_max=(2000.0, 2000.0, 2000.0, 4000.0, 4000.0, 4000.0),
        q_home=(0.0, -1.9, 2.0, -1.7, -1.5708, 0.0),
        mount=BaseMount(y=-0.55, z=0.75, yaw=np.pi / 2),
        reach=0.35,
        srdf="ur_description/srdf/ur5.srdf",
    ),
}


def robot_info(name: str) -> RobotInfo:
    """The registry entry for ``name``; an unknown name lists the known ones."""
    try:
        return ROBOTS[name]
    except KeyError:
        raise RobotError(f"--robot {name!r}: unknown robot; choose one of {', '.join(sorted(ROBOTS))}") from None


def robots_dir() -> Path:
    """The example-robot-data ``robots`` folder (``$EXAMPLE_ROBOT_DATA_MODEL_DIR`` overrides)."""
    env = os.environ.get("EXAMPLE_ROBOT_DATA_MODEL_DIR")
    candidates = [Path(env)] if env else []
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        candidates.append(Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    except importlib.metadata.PackageNotFoundError:
        pass
    for c in candidates:
        if c.is_dir():
            return c
    raise RobotError(
        "example-robot-data robots folder not found: install the `example-robot-data` package "
        "or set EXAMPLE_ROBOT_DATA_MODEL_DIR to its robots/ folder"
    )
