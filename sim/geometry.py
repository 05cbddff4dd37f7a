"""Vectorised geometry on spec organs (the spec's own ``Organ.project`` handles one point); no MuJoCo."""

from __future__ import annotations

import numpy as np

from sim.spec import Organ


def project_points(organ: Organ, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest centreline points to ``pts`` (N x 3, m): (arc length s [m], distance [m]), each (N,)."""
    pts = np.asarray(pts, float).reshape(-1, 3)
    a, b = organ.points[:-1], organ.points[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    t = np.clip(np.einsum("nij,ij->ni", pts[:, None, :] - a[None], ab) / L2, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(closest - pts[:, None, :], axis=2)
    k = np.argmin(d, axis=1)
    cum = organ.cumulative_length
    idx = np.arange(len(pts))
    return cum[k] + t[idx, k] * np.sqrt(L2[k]), d[idx, k]


def exit_arc_length(organ: Organ, parent: Organ, step_m: float = 0.001, search_m: float = 0.1) -> float:
    """Arc length [m] at which ``organ`` leaves its parent's surface (0 if its origin is already outside)."""
    s = np.arange(0.0, min(search_m, organ.length) + step_m / 2, step_m)
    sp, dist = project_points(parent, organ.points_at(s))
    radii = parent.radii_at(sp)
    outside = np.flatnonzero(dist > radii)
    return float(s[outside[0]]) if outside.size else float(s[-1])
