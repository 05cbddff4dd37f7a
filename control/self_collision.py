"""Self-collision of the arm and its shear (Pinocchio + coal on the URDF collision meshes).

Meshes are replaced by their convex hulls (as MuJoCo collides them). Pairs checked: every pair of collision geometries on different, non-adjacent
bodies, less the pairs the robot's SRDF marks as never colliding. This check
needs no world model, so it runs on a real robot's controller as well as in
simulation; the planner always applies it.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from control.description import robot_urdf_file
from control.model import RobotModel
from control.robots import robots_dir


class SelfCollision:
    """``check(q)``: None when the arm at ``q`` [rad] does not touch itself, else which parts touch."""

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        self.geom = pin.buildGeomFromUrdf(robot.model, str(robot_urdf_file(robot.info.name, robot.tool)),
                                          pin.GeometryType.COLLISION)
        objs = self.geom.geometryObjects
        for go in objs:
            # Convex hulls, as MuJoCo collides meshes: a triangle soup would miss a part buried inside another.
            if hasattr(go.geometry, "buildConvexHull"):
                go.geometry.buildConvexHull(True, "Qt")  # qhull; buildConvexRepresentation keeps the raw faces
                go.geometry = go.geometry.convex
        parents = robot.model.parents
        for i in range(len(objs)):
            for j in range(i + 1, len(objs)):
                a, b = objs[i].parentJoint, objs[j].parentJoint
                if a == b or parents[a] == b or parents[b] == a:
                    continue  # one rigid body, or bodies joined by one joint (their meshes meet there)
                self.geom.addCollisionPair(pin.CollisionPair(i, j))
        if robot.info.srdf:
            srdf = robots_dir() / robot.info.srdf
            if srdf.is_file():
                pin.removeCollisionPairs(robot.model, self.geom, str(srdf), False)
        self.data = pin.GeometryData(self.geom)

    @property
    def n_pairs(self) -> int:
        return len(self.geom.collisionPairs)

    def check(self, q: np.ndarray) -> str | None:
        """None, or ``"<geom> touches <geom>"`` for the first colliding pair."""
        if not pin.computeCollisions(self.robot.model, self.robot.data, self.geom, self.data, q, True):
            return None
        for k, pair in enumerate(self.geom.collisionPairs):
            if self.data.collisionResults[k].isCollision():
                a = self.geom.geometryObjects[pair.first].name
                b = self.geom.geometryObjects[pair.second].name
                return f"self-collision: {a} touches {b}"
        return "self-collision"
