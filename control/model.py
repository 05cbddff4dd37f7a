"""The arm as the controller sees it: a Pinocchio model of the arm joints with the
shear's blade locked open, its tool frame and its limits.

All poses here are in the arm's base frame (the URDF root link); the platform's
pose in the world (:meth:`control.robots.BaseMount.world_from_base`) turns world
targets into base-frame ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from control.description import SHEAR, SHEAR_JOINT, TOOL_LINK, robot_urdf_file
from control.tool_spec import ToolSpec
from control.robots import RobotInfo, robot_info


@dataclass
class RobotModel:
    """Pinocchio model and data of one arm (joints: the arm's, in URDF order)."""

    info: RobotInfo
    tool: ToolSpec
    model: pin.Model
    data: pin.Data
    tool_frame: int
    joint_names: tuple[str, ...]
    q_lower: np.ndarray  # [rad]
    q_upper: np.ndarray  # [rad]
    v_max: np.ndarray  # [rad/s] URDF velocity limits
    a_max: np.ndarray  # [rad/s^2]
    j_max: np.ndarray  # [rad/s^3]
    tau_max: np.ndarray  # [N m] URDF effort limits
    q_home: np.ndarray  # [rad]
    reach_centre: np.ndarray  # [m] first joint's origin (base frame)
    reach_radius: float  # [m] no tool position lies farther than this from reach_centre
    #: :meth:`margin_model`'s copies, by margin [rad]
    _margin_models: dict[float, pin.Model] = field(default_factory=dict, repr=False, compare=False)

    def can_reach(self, p: np.ndarray) -> bool:
        """False only when base-frame point ``p`` [m] is certainly out of reach (cheap sphere bound)."""
        return bool(np.linalg.norm(np.asarray(p) - self.reach_centre) <= self.reach_radius)

    @property
    def nq(self) -> int:
        return self.model.nq

    def tool_pose(self, q: np.ndarray) -> np.ndarray:
        """4x4 pose of the tool frame (cutting point) in the base frame at ``q`` [rad]."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tool_frame].homogeneous.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """6 x nq tool Jacobian (linear; angular) in the base-aligned frame at the tool origin."""
        J = pin.computeFrameJacobian(self.model, self.data, q, self.tool_frame, pin.LOCAL_WORLD_ALIGNED)
        return J.copy()

    def manipulability(self, q: np.ndarray) -> float:
        """Yoshikawa's index sqrt(det(J J^T)) of the tool Jacobian (dimensionless mix of m, rad)."""
        J = self.jacobian(q)
        return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia M(q) [kg m^2], symmetric."""
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """tau = M(q) ddq + C(q, dq) dq + g(q) [N m] by Pinocchio's RNEA."""
        return pin.rnea(self.model, self.data, q, dq, ddq).copy()

    def margin_model(self, margin: float) -> pin.Model:
        """A copy of :attr:`model` whose position limits are shrunk by ``margin`` [rad] (bounded joints only),
        for an IK that must keep inside them; one copy per margin, kept."""
        m = self._margin_models.get(margin)
        if m is None:
            m = pin.Model(self.model)
            bounded = (m.upperPositionLimit < 1e20) & (m.lowerPositionLimit > -1e20)
            m.lowerPositionLimit = np.where(bounded, m.lowerPositionLimit + margin, m.lowerPositionLimit)
            m.upperPositionLimit = np.where(bounded, m.upperPositionLimit - margin, m.upperPositionLimit)
            self._margin_models[margin] = m
        return m

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """True when every joint is inside its range shrunk by ``margin`` [rad]."""
        return bool(np.all(q >= self.q_lower + margin) and np.all(q <= self.q_upper - margin))


def load_robot_model(name: str, tool: ToolSpec = SHEAR) -> RobotModel:
    """Build the Pinocchio model of robot ``name`` carrying ``tool`` from the shared URDF, the moving part locked open."""
    info = robot_info(name)
    full = pin.buildModelFromUrdf(str(robot_urdf_file(name, tool)))
    blade = full.getJointId(SHEAR_JOINT)
    model = pin.buildReducedModel(full, [blade], pin.neutral(full))
    names = tuple(model.names[i] for i in range(1, model.njoints))
    n = model.nq
    if len(info.accel_max) != n or len(info.jerk_max) != n or len(info.q_home) != n:
        raise ValueError(f"robot {name!r}: registry limits/home have the wrong length (arm has {n} joints)")
    # Triangle inequality: the tool is at most the sum of the link offsets after joint 1 away from it.
    frame = model.frames[model.getFrameId(TOOL_LINK)]
    chain = []
    j = frame.parentJoint
    while j > 1:
        chain.append(j)
        j = model.parents[j]
    radius = sum(float(np.linalg.norm(model.jointPlacements[k].translation)) for k in chain)
    radius += float(np.linalg.norm(frame.placement.translation))
    return RobotModel(
        info=info,
        tool=tool,
        model=model,
        data=model.createData(),
        tool_frame=model.getFrameId(TOOL_LINK),
        joint_names=names,
        q_lower=model.lowerPositionLimit.copy(),
        q_upper=model.upperPositionLimit.copy(),
        v_max=model.velocityLimit.copy(),
        a_max=np.array(info.accel_max, float),
        j_max=np.array(info.jerk_max, float),
        tau_max=model.effortLimit.copy(),
        q_home=np.array(info.q_home, float),
        reach_centre=model.jointPlacements[1].translation.copy(),
        reach_radius=radius,
    )
