"""Pruning point and orientation (seed paper, section "Pruning Points Detection").

pp lies between p1 and p2 at distance d from p1: D = |p1 - p2|, w1 = |D - d| / D,
w2 = 1 - w1, pp = w1 p1 + w2 p2. Here d is in metres and clamped to [0, D], so pp
stays on the segment (the paper's remark that d = 1/2 gives the midpoint holds only
for a segment of unit length). The image orientation angle α is the paper's formula.
"""

from __future__ import annotations

import math

import numpy as np


def pruning_point(p1: np.ndarray, p2: np.ndarray, d: float) -> np.ndarray:
    """Point at distance ``d`` (same unit as the points) from p1 toward p2, clamped to the segment."""
    p1, p2 = np.asarray(p1, float), np.asarray(p2, float)
    D = float(np.linalg.norm(p1 - p2))
    if D <= 0:
        return p1.copy()
    d = min(max(float(d), 0.0), D)
    w1 = abs(D - d) / D
    return w1 * p1 + (1.0 - w1) * p2


def orientation_angle(p1_px: np.ndarray, p2_px: np.ndarray) -> float:
    """Paper's cut orientation α [rad] in the image from the pixel points p1, p2.

    δx = p1x - p2x, δy = p1y - p2y; α = 0 if δx = 0, π/2 if δy = 0, else
    atan(δy/δx) - sign(δy/δx) π/2: the direction perpendicular to the organ.
    """
    dx = float(p1_px[0] - p2_px[0])
    dy = float(p1_px[1] - p2_px[1])
    if dx == 0:
        return 0.0
    if dy == 0:
        return math.pi / 2
    r = dy / dx
    return math.atan(r) - math.copysign(1.0, r) * math.pi / 2


def move_onto_mask(uv: np.ndarray, mask: np.ndarray, depth_m: np.ndarray, max_px: int) -> tuple[np.ndarray, int] | None:
    """Move a pixel horizontally or vertically onto ``mask`` where depth is valid (paper).

    Tries the four directions one pixel at a time and keeps the shortest move; if none
    reaches a valid pixel within ``max_px``, takes the nearest valid mask pixel.
    Returns ((u, v) [px], pixels moved) or None when the mask has no valid pixel.
    """
    H, W = mask.shape
    good = mask & (depth_m > 0)
    u, v = int(round(float(uv[0]))), int(round(float(uv[1])))
    if 0 <= u < W and 0 <= v < H and good[v, u]:
        return np.array([u, v], float), 0
    for step in range(1, max_px + 1):
        for du, dv in ((step, 0), (-step, 0), (0, step), (0, -step)):
            uu, vv = u + du, v + dv
            if 0 <= uu < W and 0 <= vv < H and good[vv, uu]:
                return np.array([uu, vv], float), step
    rows, cols = np.nonzero(good)
    if rows.size == 0:
        return None
    k = int(np.argmin((cols - u) ** 2 + (rows - v) ** 2))
    return np.array([cols[k], rows[k]], float), int(round(math.hypot(cols[k] - u, rows[k] - v)))


def best_view(position: np.ndarray, frames) -> int | None:
    """Index of the frame that sees world ``position`` [m] farthest inside its image (in front of the
    camera); None when none does."""
    best, best_margin = None, -np.inf
    for k, f in enumerate(frames):
        (uv,), (z,) = f.project(np.asarray(position, float)[None])
        if z > 0 and np.isfinite(uv).all():
            margin = min(uv[0], uv[1], f.width - 1 - uv[0], f.height - 1 - uv[1])
            if margin > best_margin:
                best, best_margin = k, margin
    return best
