"""Robust depth look-ups on an organ's pixels (no single, possibly empty, pixel is trusted).

Stereo depth on thin organs is sparse and dirty: holes (0), "flying" pixels mixing
the organ with the background behind it, and axial noise growing with z². The
estimate therefore gathers the organ's valid pixels around the point, rejects
outliers against a running median (3 sigma of the axial noise model), and takes
the median of the rest. (A plane fit through the same pixels did worse on rendered
views with depth noise: extrapolating at an organ's end amplifies the noise.)
"""

from __future__ import annotations

import numpy as np

from perception.base import Frame
from perception.sensor import DEPTH_SIGMA_M_PER_M2

#: The axial noise model sigma(z) = DEPTH_SIGMA_M_PER_M2 * z² [m] (:mod:`perception.sensor`) is
#: floored at SIGMA_MIN_M where outliers are told from noise (:func:`robust_depth`).
SIGMA_MIN_M = 0.004
MIN_PIXELS = 30


def axial_sigma_m(z_m: float) -> float:
    """[m] the depth noise's standard deviation at depth ``z_m`` [m]: DEPTH_SIGMA_M_PER_M2 z²."""
    return DEPTH_SIGMA_M_PER_M2 * z_m * z_m


def robust_depth(frame: Frame, mask: np.ndarray | None, u: float, v: float, window: int = 3, max_window: int = 24) -> float | None:
    """Depth [m] at (u, v) from the valid (> 0) pixels of ``mask`` within ``window`` px.

    The window doubles until it holds MIN_PIXELS valid pixels or exceeds
    ``max_window`` (then whatever was found is used). ``mask`` None means any pixel.
    Returns None when no valid depth is found.
    """
    H, W = frame.depth_m.shape
    ui, vi = int(round(u)), int(round(v))
    w = max(int(window), 1)
    found = None
    while True:
        r0, r1 = max(vi - w, 0), min(vi + w + 1, H)
        c0, c1 = max(ui - w, 0), min(ui + w + 1, W)
        if r0 < r1 and c0 < c1:
            z = frame.depth_m[r0:r1, c0:c1]
            ok = z > 0
            if mask is not None:
                ok &= mask[r0:r1, c0:c1]
            if ok.any():
                found = z[ok].astype(float)
                if found.size >= MIN_PIXELS:
                    break
        if w * 2 > max_window:
            break
        w *= 2
    if found is None:
        return None
    z = found
    keep = np.ones(z.size, bool)
    for _ in range(3):
        med = float(np.median(z[keep]))
        sigma = max(axial_sigma_m(med), SIGMA_MIN_M)
        new = np.abs(z - med) <= 3 * sigma
        if not new.any() or (new == keep).all():
            keep = new if new.any() else keep
            break
        keep = new
    return float(np.median(z[keep]))


def point_3d(frame: Frame, mask: np.ndarray | None, uv: np.ndarray, offset_m: float = 0.0, window: int = 3) -> np.ndarray | None:
    """World point [m] at pixel ``uv`` from robust depth, pushed ``offset_m`` further along the optical axis.

    The offset (half the organ's thickness) moves a surface reading onto the centreline.
    """
    z = robust_depth(frame, mask, float(uv[0]), float(uv[1]), window)
    if z is None:
        return None
    return frame.backproject(np.array([uv[0]]), np.array([uv[1]]), np.array([z + offset_m]))[0]
