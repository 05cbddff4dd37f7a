"""The RGB-D camera: a pinhole model of an Intel RealSense D435-class sensor (the seed paper's camera).

Frames: ``world_from_camera`` is a 4 x 4 transform (m) from the OpenCV camera
frame (x right, y down, z forward) to the world (z up, x along the row, vine
near y = 0, camera on the y < 0 side). MuJoCo cameras look along their -z with
y up; :func:`mujoco_camera_pose` converts. See ``docs/camera.md``.

The principal point sits exactly at the image centre, ``cx = (W - 1) / 2``
(OpenCV pixel centres are integers), and ``fx = fy``: that is the projection
MuJoCo renders with a vertical ``fovy`` and square pixels, so K describes the
rendered image exactly. No MuJoCo import here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.spec import SpecError, VineSpec, show_value

#: D435 colour stream focal length (px) at 640 x 480; other sizes scale with the height
#: (1280 x 720 gives 922.5 px, the D435's ~920 px).
D435_FOCAL_PX_AT_480 = 615.0
DEFAULT_SIZE = (640, 480)
DEPTH_SCALE_M = 0.001
#: Largest image side accepted (px).
MAX_SIDE_PX = 4096

#: Auto framing: fraction of the vine's bounding box added on each side.
FRAME_MARGIN = 0.10
#: Auto framing jitter: position (m, uniform per axis) and orientation (deg, uniform per axis).
JITTER_POS_M = 0.03
JITTER_ROT_DEG = 2.0
#: Never closer than this to the vine's front face (m): the D435's minimum range is ~0.28 m.
MIN_STANDOFF_M = 0.35

# OpenCV camera axes -> MuJoCo camera axes (y and z flip).
_CV_TO_MJ = np.diag([1.0, -1.0, -1.0])


def d435_intrinsics(width: int, height: int) -> np.ndarray:
    """K (3 x 3, px) for a ``width`` x ``height`` D435-like colour stream."""
    f = D435_FOCAL_PX_AT_480 * height / 480.0
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """``world_from_camera`` (4 x 4, OpenCV frame) for a camera at ``position`` (m) looking at ``target`` (m)."""
    p = np.asarray(position, dtype=float)
    z = np.asarray(target, dtype=float) - p
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("camera position and look_at coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight up or down: any right vector
        x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = p
    return T


def _rot(axis: int, angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


@dataclass(frozen=True)
class CameraModel:
    """Pinhole RGB-D camera: image size (px), K (3 x 3, px), pose, depth PNG unit (m per count)."""

    width: int
    height: int
    K: np.ndarray
    world_from_camera: np.ndarray
    depth_scale: float = DEPTH_SCALE_M

    @classmethod
    def d435(cls, world_from_camera: np.ndarray, width: int = 640, height: int = 480) -> "CameraModel":
        check_size(width, height)
        return cls(width, height, d435_intrinsics(width, height), np.asarray(world_from_camera, dtype=float))

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view (deg) that MuJoCo needs to reproduce ``K[1, 1]``."""
        return math.degrees(2.0 * math.atan(self.height / 2.0 / self.K[1, 1]))

    @property
    def position(self) -> np.ndarray:
        return self.world_from_camera[:3, 3].copy()

    def to_json(self) -> dict[str, Any]:
        """The ``camera.json`` object of :mod:`perception.io` (``vinebench.camera/1``)."""
        return {
            "format": "vinebench.camera/1",
            "convention": "opencv",
            "width": int(self.width),
            "height": int(self.height),
            "K": [[round(float(v), 6) for v in row] for row in self.K],
            "depth_scale": float(self.depth_scale),
            "world_from_camera": [[round(float(v), 9) for v in row] for row in self.world_from_camera],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "CameraModel":
        return cls(int(data["width"]), int(data["height"]), np.asarray(data["K"], dtype=float),
                   np.asarray(data["world_from_camera"], dtype=float), float(data.get("depth_scale", DEPTH_SCALE_M)))


def mujoco_camera_pose(world_from_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV ``world_from_camera`` -> (position (3,) m, MuJoCo camera rotation 3 x 3, columns = its axes in world)."""
    T = np.asarray(world_from_camera, dtype=float)
    return T[:3, 3].copy(), T[:3, :3] @ _CV_TO_MJ


def check_size(width: Any, height: Any) -> None:
    """Raise ``ValueError`` naming the bad side unless both are whole pixel counts in 16..MAX_SIDE_PX."""
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 16 <= int(v) <= MAX_SIDE_PX:
            raise ValueError(f"{name} {show_value(v)}: expected a whole number of pixels from 16 to {MAX_SIDE_PX} (e.g. 640 x 480 or 1280 x 720)")


def auto_frame(vine: VineSpec, width: int, height: int, rng: np.random.Generator | None) -> np.ndarray:
    """``world_from_camera`` on the y < 0 side, looking along +y at the vine's box centre, fitting the box.

    The distance makes the box (organs only, plus :data:`FRAME_MARGIN` each side)
    fit both image axes when seen at its front face (its smallest y), the
    conservative plane. ``rng`` adds jitter (:data:`JITTER_POS_M`,
    :data:`JITTER_ROT_DEG`); ``None`` gives the exact pose.
    """
    lo, hi = vine.bounds()
    centre = (lo + hi) / 2.0
    K = d435_intrinsics(width, height)
    half_w = (hi[0] - lo[0]) / 2.0 * (1.0 + 2.0 * FRAME_MARGIN)
    half_h = (hi[2] - lo[2]) / 2.0 * (1.0 + 2.0 * FRAME_MARGIN)
    standoff = max(half_w * K[0, 0] / (width / 2.0), half_h * K[1, 1] / (height / 2.0), MIN_STANDOFF_M)
    position = np.array([centre[0], lo[1] - standoff, centre[2]])
    T = look_at(position, np.array([centre[0], centre[1], centre[2]]))
    return jitter_pose(T, rng) if rng is not None else T


def jitter_pose(world_from_camera: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A copy of the pose moved by U(+-JITTER_POS_M) per axis and turned by U(+-JITTER_ROT_DEG) about each camera axis."""
    T = np.array(world_from_camera, dtype=float)
    T[:3, 3] += rng.uniform(-JITTER_POS_M, JITTER_POS_M, size=3)
    a = np.radians(rng.uniform(-JITTER_ROT_DEG, JITTER_ROT_DEG, size=3))
    T[:3, :3] = T[:3, :3] @ _rot(0, a[0]) @ _rot(1, a[1]) @ _rot(2, a[2])
    return T


def _vec3(block: dict, key: str) -> np.ndarray:
    v = block.get(key)
    if not isinstance(v, list) or len(v) != 3 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise SpecError(f"spec: field 'camera.{key}': expected [x, y, z] in metres, got {v!r}", None, f"camera.{key}")
    return np.asarray(v, dtype=float)


def camera_for_vine(vine: VineSpec, rng: np.random.Generator | None, width: int | None = None,
                    height: int | None = None) -> CameraModel:
    """The camera for a vine: the spec's ``camera`` block if it has one, else :func:`auto_frame`.

    ``camera`` block fields (all optional): ``position`` + ``look_at`` ([x, y, z] m) or
    ``world_from_camera`` (4 x 4, OpenCV frame); ``width``/``height`` (px, used when
    the caller gives none); ``jitter`` (bool, default false: a placed camera stays put).
    Size precedence: arguments, then the block, then 640 x 480.
    """
    block = vine.camera or {}
    w = width if width is not None else block.get("width", DEFAULT_SIZE[0])
    h = height if height is not None else block.get("height", DEFAULT_SIZE[1])
    try:
        check_size(w, h)
    except ValueError as exc:
        if width is None or height is None:
            raise SpecError(f"spec: field 'camera': {exc}", None, "camera") from None
        raise
    w, h = int(w), int(h)
    if "world_from_camera" in block:
        T = np.asarray(block["world_from_camera"], dtype=float) if isinstance(block["world_from_camera"], list) else None
        if T is None or T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4):
            raise SpecError("spec: field 'camera.world_from_camera': expected a 4 x 4 rigid transform (OpenCV frame)", None, "camera.world_from_camera")
    elif "position" in block or "look_at" in block:
        p, t = _vec3(block, "position"), _vec3(block, "look_at")
        if np.linalg.norm(t - p) < 1e-6:
            raise SpecError("spec: field 'camera.look_at': must differ from camera.position", None, "camera.look_at")
        T = look_at(p, t)
    else:
        return CameraModel.d435(auto_frame(vine, w, h, rng), w, h)
    if block.get("jitter", False) and rng is not None:
        T = jitter_pose(T, rng)
    return CameraModel.d435(T, w, h)


#: Which sides of the row the platform camera takes its row views from (:func:`row_views`).
SIDES = ("one", "both")
#: Row views (:func:`row_views`): the thinnest cane whose vigor is judged (m) and the
#: fewest pixels it must span, which caps the stand-off at f * ROW_MIN_CANE_M / ROW_MIN_CANE_PX.
ROW_MIN_CANE_M = 0.006
ROW_MIN_CANE_PX = 3.0
#: Default pruning band around the cordon axis (m below, m above): ventral regions hang
#: below it, the cuts lie within ~0.3 m above it and node N+1 a little higher.
ROW_BAND_M = (0.20, 0.45)
#: Default overlap of neighbouring views (fraction of a view's width at the vine plane).
ROW_OVERLAP = 0.5
#: The views cover the cordon's x extent plus this much at each end (m): regions near a tip
#: then lie about as far inside the end view as the others inside the middle of some view.
ROW_END_MARGIN_M = 0.20
#: Vertical margin (fraction of the band's height) added when fitting the band.
ROW_BAND_MARGIN = 0.10


def row_standoff(width: int, height: int, band: tuple[float, float] = ROW_BAND_M) -> float:
    """Default stand-off (m, camera to the cordon's vertical plane) of :func:`row_views`.

    The smallest distance at which the band (grown by :data:`ROW_BAND_MARGIN`) fits the
    image height, but never beyond the distance where a :data:`ROW_MIN_CANE_M` cane
    spans :data:`ROW_MIN_CANE_PX` px (1.23 m at 640 x 480) nor closer than
    :data:`MIN_STANDOFF_M` (which wins in small images, where no stand-off gives a thin cane
    its pixels). At 640 x 480 and the default band: 0.92 m, 4.1 px per 6 mm.
    """
    f = d435_intrinsics(width, height)[1, 1]
    fit = (band[0] + band[1]) * (1.0 + ROW_BAND_MARGIN) * f / height
    return float(max(min(fit, f * ROW_MIN_CANE_M / ROW_MIN_CANE_PX), MIN_STANDOFF_M))


def row_views(vine: VineSpec, rng: np.random.Generator | None, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1],
              *, distance_m: float | None = None, overlap: float = ROW_OVERLAP,
              band: tuple[float, float] = ROW_BAND_M, count: int | None = None, sides: str = "one") -> list[CameraModel]:
    """Close views along the row, as a camera on the robot's platform takes them (left to right).

    Each camera stands ``distance_m`` (m; default :func:`row_standoff`) in front of the
    cordon's mean y, on the y < 0 side, at the height of the middle of the pruning band
    (``band`` = (m below, m above) the cordon axis's mean height), looking along +y. The
    centres step along x so that the views, each ``W * distance_m / fx`` wide at the
    vine plane, cover the cordon's x extent plus :data:`ROW_END_MARGIN_M` at each end
    with at least ``overlap`` (fraction of a view's width) between neighbours: with the
    default 0.5 every point of the cordon lies in the middle half of some view, so a
    region reaching up to a quarter view (~0.24 m) either side of its origin is whole in
    it. ``count`` fixes the number of views (evenly spaced over the same extent). Each
    pose gets :func:`jitter_pose` from ``rng`` (``None``: exact poses).

    ``sides``: ``"one"`` the views on the y < 0 side; ``"both"`` those, then as many on the y > 0 side
    (the platform's pass down the other side of the row), each standing as far in front of the
    cordon's plane and looking towards -y, at the same x positions, left to right. The y < 0 views are
    the same as with ``"one"`` (their jitter is drawn first).

    A spec ``camera`` block that places the camera (``position``/``look_at`` or
    ``world_from_camera``) overrides: one view, :func:`camera_for_vine`.
    """
    if sides not in SIDES:
        raise ValueError(f"sides {sides!r}: choose one of {', '.join(SIDES)}")
    block = vine.camera or {}
    if "world_from_camera" in block or "position" in block or "look_at" in block:
        return [camera_for_vine(vine, rng, width, height)]
    check_size(width, height)
    if not 0.0 <= overlap < 1.0:
        raise ValueError(f"overlap {overlap!r}: expected a fraction in [0, 1)")
    if count is not None and (isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1):
        raise ValueError(f"count {count!r}: expected a whole number of views >= 1")
    d = row_standoff(width, height, band) if distance_m is None else float(distance_m)
    if not d >= MIN_STANDOFF_M:
        raise ValueError(f"distance_m {distance_m!r}: expected at least {MIN_STANDOFF_M} m (the D435's minimum range)")
    cordon = vine.main_cordon.points
    x0, x1 = cordon[:, 0].min() - ROW_END_MARGIN_M, cordon[:, 0].max() + ROW_END_MARGIN_M
    y_plane, z_axis = float(cordon[:, 1].mean()), float(cordon[:, 2].mean())
    z_mid = z_axis + (band[1] - band[0]) / 2.0
    K = d435_intrinsics(width, height)
    view_w = width * d / K[0, 0]
    span = max(x1 - x0 - view_w, 0.0)
    n = count if count is not None else (1 if span == 0.0 else 1 + math.ceil(span / (view_w * (1.0 - overlap)) - 1e-9))
    xs = [(x0 + x1) / 2.0] if n == 1 else list(np.linspace(x0 + view_w / 2.0, x1 - view_w / 2.0, n))
    views = []
    for side in (-1.0, 1.0) if sides == "both" else (-1.0,):
        for x in xs:
            T = look_at(np.array([x, y_plane + side * d, z_mid]), np.array([x, y_plane, z_mid]))
            views.append(CameraModel.d435(jitter_pose(T, rng) if rng is not None else T, width, height))
    return views


def camera_side(world_from_camera: np.ndarray) -> str:
    """``"near"`` for a camera looking towards +y (from the y < 0 side, the robot's), else ``"far"``."""
    return "near" if float(np.asarray(world_from_camera)[1, 2]) >= 0.0 else "far"
