"""The scripted approach of ``vinebench/ApproachCut-v0``: a proportional tool twist toward the current goal.

It reads only the environment's observation (the goals in the tool frame, the tool's orientation in the
world, the phase), so the same function drives the environment and a trial's approach
(:mod:`vinebench.policy_driver`), and a residual policy adds its correction to it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: [1/s] position gain: twist [m/s] per metre of error, before normalization by ``max_tool_speed``.
POSITION_GAIN = 50.0
#: [1/s] orientation gain per rad of error, before normalization by ``max_tool_rate``.
ANGLE_GAIN = 12.0
#: Largest normalized linear speed on the approach (phase 1): the last centimetres are slow.
APPROACH_SPEED = 0.3


def _rotation(quat_wxyz: np.ndarray) -> Rotation:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return Rotation.from_quat([x, y, z, w])


def scripted_twist(obs: dict[str, np.ndarray]) -> np.ndarray:
    """Normalized world twist (vx, vy, vz, wx, wy, wz) in [-1, 1] toward the pre-cut pose (``phase`` 0) or
    the cut pose (1), from an ApproachCut-v0 observation (``tool_pose``, ``pre_cut_in_tool``,
    ``target_in_tool``, ``phase``)."""
    approach = float(obs["phase"][0]) >= 0.5
    goal = np.asarray(obs["target_in_tool" if approach else "pre_cut_in_tool"], float)
    R_tool = _rotation(obs["tool_pose"][3:])
    dp_world = R_tool.apply(goal[:3])
    rv_world = R_tool.apply(_rotation(goal[3:]).as_rotvec())  # rotvec(G T^T) = R_T rotvec(T^T G)
    a = np.concatenate([np.clip(dp_world * POSITION_GAIN, -1, 1), np.clip(rv_world * ANGLE_GAIN, -1, 1)])
    if approach:
        a[:3] = np.clip(a[:3], -APPROACH_SPEED, APPROACH_SPEED)
    return a.astype(np.float32)
