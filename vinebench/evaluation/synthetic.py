"""A pinhole rasterizer for vine specs: Frame + oracle instances without a simulator.

Each organ is drawn as discs along its centreline (radius from the spec), nodes as
small discs on their cane, with a z-buffer so nearer organs hide farther ones. It
is the test bench of the pruning stage (hand-written vines through the whole
pipeline in milliseconds) and a way to try a policy without rendering; the real
views come from ``sim.render``.
"""

from __future__ import annotations

import numpy as np

from perception.base import Frame, Instance
from perception.sensor import DEPTH_SIGMA_M_PER_M2
from sim.camera import look_at as look_at_camera  # world_from_camera, OpenCV axes
from sim.spec import VineSpec

#: Bud radius [m] drawn at each node.
BUD_RADIUS_M = 0.004


def default_frame_geometry(width: int = 640, height: int = 480, distance_m: float = 1.2, f_px: float = 615.0) -> tuple[np.ndarray, np.ndarray]:
    """(K, world_from_camera): a camera on the y < 0 side at ``distance_m``, looking at (0, 0, 1.1) m."""
    K = np.array([[f_px, 0, (width - 1) / 2], [0, f_px, (height - 1) / 2], [0, 0, 1.0]])
    return K, look_at_camera(np.array([0.0, -distance_m, 1.1]), np.array([0.0, 0.0, 1.1]))


def rasterize(vine: VineSpec, K: np.ndarray, world_from_camera: np.ndarray, width: int = 640, height: int = 480,
              step_m: float = 0.002) -> tuple[Frame, list[Instance]]:
    """Frame (grey background without depth, organs dark brown) and one instance per organ and node."""
    frame = Frame(np.full((height, width, 3), 200, np.uint8), np.zeros((height, width), np.float32), K, world_from_camera)
    zbuf = np.full((height, width), np.inf)
    label = np.full((height, width), -1, np.int32)
    owners: list[tuple[str, int, int | None]] = []

    def draw(points: np.ndarray, radii: np.ndarray, idx: int) -> None:
        uv, z = frame.project(points)
        for (u, v), zz, r in zip(uv, z, radii):
            if zz <= 0 or not np.isfinite(u):
                continue
            rp = max(r * K[0, 0] / zz, 0.5)
            u0, u1 = int(np.floor(u - rp)), int(np.ceil(u + rp))
            v0, v1 = int(np.floor(v - rp)), int(np.ceil(v + rp))
            uu, vv = np.meshgrid(np.arange(max(u0, 0), min(u1 + 1, width)), np.arange(max(v0, 0), min(v1 + 1, height)))
            inside = (uu - u) ** 2 + (vv - v) ** 2 <= rp * rp
            uu, vv = uu[inside], vv[inside]
            zs = zz - r  # the surface facing the camera
            nearer = zs < zbuf[vv, uu]
            zbuf[vv[nearer], uu[nearer]] = zs
            label[vv[nearer], uu[nearer]] = idx

    for o in vine.organs:
        s = np.arange(0.0, o.length + step_m / 2, step_m)
        owners.append((o.type, o.id, None))
        draw(np.array([o.point_at(x) for x in s]), np.array([o.radius_at(x) for x in s]), len(owners) - 1)
    for o in vine.organs:
        for j, sn in enumerate(o.nodes):
            owners.append(("node", o.id, j))
            t = o.tangent_at(sn)
            side = np.cross(t, [0.0, 1.0, 0.0])
            side = side / (np.linalg.norm(side) or 1.0)
            p = o.point_at(sn) + side * o.radius_at(sn) - np.array([0.0, 1.0, 0.0]) * o.radius_at(sn) * 0.5
            draw(p[None], np.array([BUD_RADIUS_M]), len(owners) - 1)
    hit = np.isfinite(zbuf)
    frame.depth_m[hit] = zbuf[hit]
    frame.rgb[hit] = (60, 40, 25)
    instances = []
    for idx, (cat, oid, j) in enumerate(owners):
        m = label == idx
        if m.any():
            instances.append(Instance(cat, m, 1.0, oid, j))
    return frame, instances


def add_depth_noise(frame: Frame, rng: np.random.Generator, sigma_m_per_m2: float = DEPTH_SIGMA_M_PER_M2,
                    hole_prob: float = 0.2) -> Frame:
    """A copy with axial noise sigma = k z² [m] and random holes (0) on valid pixels."""
    d = frame.depth_m.astype(np.float64)
    valid = d > 0
    noisy = d + rng.normal(0.0, 1.0, d.shape) * sigma_m_per_m2 * d * d
    noisy[rng.random(d.shape) < hole_prob] = 0.0
    noisy[~valid] = 0.0
    return Frame(frame.rgb.copy(), noisy.astype(np.float32), frame.K.copy(), frame.world_from_camera.copy())


__all__ = ["rasterize", "add_depth_noise", "default_frame_geometry", "look_at_camera"]
