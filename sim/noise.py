"""Depth noise of a RealSense D435-class active stereo camera (see ``docs/camera.md``).

Applied to the renderer's exact depth (m along the optical axis, 0 = nothing
hit), in this order, all draws from the one generator passed in:

1. holes at depth edges: pixels next to a jump between 4-neighbours larger than
   ``edge_jump_m + edge_jump_rel * z`` lose their depth with probability
   ``edge_hole_prob``;
2. flying pixels: of the remaining edge pixels, ``flying_prob`` get a depth
   drawn uniformly between the nearest and farthest valid depth of their
   3 x 3 neighbourhood (stereo matching
   mixes foreground and background there);
3. thin structures: pixels of an object whose image is at most
   ``thin_width_px`` wide lose their depth with probability ``thin_hole_prob``
   (the stereo window is wider than the object);
4. axial noise sigma(z) = ``sigma_axial_m_per_m2`` * z**2 (stereo depth error
   grows with z**2; about 2 mm at 1 m for the D435 at 640 x 480);
5. range: depths outside [``min_range_m``, ``max_range_m``] become 0;
6. quantization to ``quantization_m`` (the 16-bit depth PNG counts millimetres).

``noise=None``/``False`` at the callers means step 6 only. No MuJoCo here.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.sensor import DEPTH_SIGMA_M_PER_M2


@dataclass(frozen=True)
class DepthNoise:
    """Parameters of the depth noise model; units in the names."""

    sigma_axial_m_per_m2: float = DEPTH_SIGMA_M_PER_M2
    quantization_m: float = 0.001
    min_range_m: float = 0.28
    max_range_m: float = 10.0
    edge_jump_m: float = 0.03
    edge_jump_rel: float = 0.03
    edge_hole_prob: float = 0.3
    flying_prob: float = 0.2
    thin_width_px: int = 2
    thin_hole_prob: float = 0.3


def quantize(depth_m: np.ndarray, step_m: float) -> np.ndarray:
    """Round to the nearest multiple of ``step_m`` (m); 0 stays 0. float32."""
    return (np.round(np.asarray(depth_m, dtype=np.float64) / step_m) * step_m).astype(np.float32)


def _edges(depth: np.ndarray, jump_m: float, jump_rel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels beside a depth jump (either side) and the 3 x 3 near/far depths around them (m).

    A jump between 4-neighbours counts when it exceeds ``jump_m + jump_rel * z``:
    the relative part keeps a plane seen at a grazing angle (the ground far away) from counting.
    """
    valid = depth > 0
    # Missing depth counts as far (a vine against the sky is an edge too).
    filled = np.where(valid, depth, np.float32(1e3)).astype(np.float32)
    edge = np.zeros(depth.shape, dtype=bool)
    for a, b in ((np.s_[:, 1:], np.s_[:, :-1]), (np.s_[1:, :], np.s_[:-1, :])):
        za, zb = filled[a], filled[b]
        jump = np.abs(za - zb) > jump_m + jump_rel * np.minimum(za, zb)
        edge[a] |= jump
        edge[b] |= jump
    edge &= valid
    kernel = np.ones((3, 3), np.uint8)
    near = cv2.erode(filled, kernel, borderType=cv2.BORDER_REPLICATE)
    far = cv2.dilate(np.where(valid, depth, 0).astype(np.float32), kernel, borderType=cv2.BORDER_REPLICATE)
    return edge, near, far


def thin_mask(labels: np.ndarray, width_px: int) -> np.ndarray:
    """Pixels of label > 0 not covered by any (width_px + 1)-square window of their own label.

    That is the part of each object whose image is at most ``width_px`` px wide
    (a morphological opening per label, done at once for all labels).
    """
    k = np.ones((width_px + 1, width_px + 1), np.uint8)
    a = (width_px + 1) // 2
    lab = labels.astype(np.float32)  # exact for labels < 2**24
    # Window at x spans x - a .. x - a + width_px; it is uniform when its min equals its max.
    lo = cv2.erode(lab, k, anchor=(a, a), borderType=cv2.BORDER_REPLICATE)
    hi = cv2.dilate(lab, k, anchor=(a, a), borderType=cv2.BORDER_REPLICATE)
    uniform = ((lo == hi) & (labels > 0)).astype(np.uint8)
    # The mirrored anchor spreads each uniform window back over the pixels it spans.
    b = width_px - a
    covered = cv2.dilate(uniform, k, anchor=(b, b), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    return (labels > 0) & ~covered


def apply_depth_noise(depth_true_m: np.ndarray, labels: np.ndarray, rng: np.random.Generator,
                      params: DepthNoise = DepthNoise()) -> np.ndarray:
    """Noisy depth (H x W float32, m, 0 = no data) from exact depth and an object label image (0 = nothing)."""
    z = np.asarray(depth_true_m, dtype=np.float32).copy()
    edge, near, far = _edges(z, params.edge_jump_m, params.edge_jump_rel)
    # Draws only for the pixels concerned (edge pixels, then thin ones), in row-major order.
    ev, eu = np.nonzero(edge)
    u_hole, u_fly, t_fly = rng.random((3, len(ev)), dtype=np.float32)
    hole = u_hole < params.edge_hole_prob
    fly = ~hole & (u_fly < params.flying_prob)
    fv, fu = ev[fly], eu[fly]
    z[fv, fu] = near[fv, fu] + t_fly[fly] * (far[fv, fu] - near[fv, fu])
    z[ev[hole], eu[hole]] = 0.0
    tv, tu = np.nonzero(thin_mask(labels, params.thin_width_px))
    drop = rng.random(len(tv), dtype=np.float32) < params.thin_hole_prob
    z[tv[drop], tu[drop]] = 0.0
    valid = z > 0
    z[valid] += (params.sigma_axial_m_per_m2 * z[valid] ** 2 * rng.standard_normal(int(valid.sum()), dtype=np.float32))
    z[(z < params.min_range_m) | (z > params.max_range_m)] = 0.0
    return quantize(z, params.quantization_m)
