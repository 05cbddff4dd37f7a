"""Splitting and joining thin, roughly straight organs (canes, the cordon) by local line orientation.

Canes cross one another, so one connected component of cane pixels often holds several
canes. Away from a crossing each cane's pixels share one orientation, read from the
structure tensor of the predicted mask; pixels are linked only to neighbours of similar
orientation, and the low-coherence pixels where two canes cross link to none, which cuts
the component into straight pieces; those unlinked pixels then rejoin the piece next to
them (``regrow_px``), so a piece keeps its organ's full width. Pieces of one organ (cut at
a crossing, at a bud, or by an occluder) are joined again when they lie on one line:
similar axis directions, each centroid close to the other's axis, and a small gap between
their ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True)
class LineParams:
    """Thresholds of :func:`split_by_orientation` and :func:`join_collinear` (image pixels, degrees)."""

    sigma_px: float = 3.0  # structure tensor window
    max_turn_deg: float = 20.0  # neighbours further apart in orientation are not linked
    min_coherence: float = 0.5  # below it (crossings, blobs) a pixel links to no neighbour
    join_angle_deg: float = 15.0  # pieces whose axes differ more are not joined
    join_offset_px: float = 8.0  # each centroid within this distance of the other's axis
    join_gap_px: float = 60.0  # nearest ends of the two pieces at most this far apart
    #: Mask pixels left unlinked (low coherence: crossings, the rim of a bud) join the piece next to
    #: them, growing each piece by up to this many pixels, so a split keeps the organ's full width.
    regrow_px: int = 0


def orientation(mask: np.ndarray, sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(line angle [rad] in [0, pi), coherence in [0, 1]) per pixel of a bool mask, from its structure tensor."""
    m = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.0)
    gx = cv2.Sobel(m, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(m, cv2.CV_32F, 0, 1, ksize=3)
    jxx = cv2.GaussianBlur(gx * gx, (0, 0), sigma_px)
    jyy = cv2.GaussianBlur(gy * gy, (0, 0), sigma_px)
    jxy = cv2.GaussianBlur(gx * gy, (0, 0), sigma_px)
    # Gradient direction is across the line; the line runs at +90 deg.
    theta = (0.5 * np.arctan2(2 * jxy, jxx - jyy) + np.pi / 2) % np.pi
    coherence = np.sqrt((jxx - jyy) ** 2 + 4 * jxy**2) / (jxx + jyy + 1e-9)
    return theta, coherence


def split_by_orientation(mask: np.ndarray, p: LineParams) -> tuple[int, np.ndarray]:
    """(n, labels int32 0..n-1 with 0 = off) of ``mask`` cut where line orientation turns or is unclear."""
    h, w = mask.shape
    theta, coh = orientation(mask, p.sigma_px)
    ok = mask & (coh >= p.min_coherence)
    idx = np.full(mask.shape, -1, np.int64)
    vv, uu = np.nonzero(ok)
    idx[vv, uu] = np.arange(len(vv))
    max_turn = np.deg2rad(p.max_turn_deg)
    rows, cols = [], []
    for dv, du in ((0, 1), (1, 0), (1, 1), (1, -1)):
        # Pixel (v, u) in window a pairs with (v + dv, u + du) in window b.
        wa = (slice(0, h - dv), slice(max(0, -du), w - max(0, du)))
        wb = (slice(dv, h), slice(max(0, du), w - max(0, -du)))
        a, b = idx[wa], idx[wb]
        d = np.abs(theta[wa] - theta[wb])
        link = (a >= 0) & (b >= 0) & (np.minimum(d, np.pi - d) < max_turn)
        rows.append(a[link])
        cols.append(b[link])
    r, c = np.concatenate(rows), np.concatenate(cols)
    n = len(vv)
    labels = np.zeros(mask.shape, np.int32)
    if n == 0:
        return 1, labels
    k, lab = connected_components(coo_matrix((np.ones(len(r)), (r, c)), shape=(n, n)), directed=False)
    labels[vv, uu] = lab + 1
    return k + 1, grow_labels(labels, mask, p.regrow_px)


def grow_labels(labels: np.ndarray, mask: np.ndarray, steps: int) -> np.ndarray:
    """``labels`` (int, 0 = none) grown over the unlabelled pixels of ``mask``, one 3 x 3 ring per
    step, for up to ``steps`` steps; where pieces meet, the larger label takes the pixel."""
    grown = labels.astype(np.float32)  # labels < 2**24 are exact; cv2.dilate takes float images
    ring = np.ones((3, 3), np.uint8)
    for _ in range(steps):
        gap = mask & (grown == 0)
        if not gap.any():
            break
        grown = np.where(gap, cv2.dilate(grown, ring), grown)
    return grown.astype(np.int32)


def _axis(vv: np.ndarray, uu: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(centroid (u, v), unit axis, min, max of the pixels' projections on the axis) of a piece [px]."""
    pts = np.stack([uu, vv], 1).astype(np.float64)
    c = pts.mean(0)
    if len(pts) < 2:
        return c, np.array([1.0, 0.0]), 0.0, 0.0
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    a = vt[0]
    t = (pts - c) @ a
    return c, a, float(t.min()), float(t.max())


def join_groups(n: int, pairs) -> np.ndarray:
    """Group label per item 0..n-1 after joining every (i, j) of ``pairs``, transitively (union-find)."""
    parent = np.arange(n)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in pairs:
        parent[find(int(i))] = find(int(j))
    return np.array([find(i) for i in range(n)])


def join_collinear(pieces: list[tuple[np.ndarray, np.ndarray]], p: LineParams) -> np.ndarray:
    """Group label per piece ((vv, uu) pixel arrays): pieces lying on one line join (transitively)."""
    n = len(pieces)
    axes = [_axis(vv, uu) for vv, uu in pieces]
    cos_max = np.cos(np.deg2rad(p.join_angle_deg))
    pairs = []
    for i in range(n):
        ci, ai, lo_i, hi_i = axes[i]
        for j in range(i + 1, n):
            cj, aj, lo_j, hi_j = axes[j]
            if abs(float(ai @ aj)) < cos_max:
                continue
            d = cj - ci
            if abs(d[0] * ai[1] - d[1] * ai[0]) > p.join_offset_px or abs(d[0] * aj[1] - d[1] * aj[0]) > p.join_offset_px:
                continue
            # Gap along i's axis between the two pieces' extents.
            s = float(d @ ai)
            half_j = (hi_j - lo_j) / 2.0
            gap = max(lo_i - (s + half_j), (s - half_j) - hi_i, 0.0)
            if gap <= p.join_gap_px:
                pairs.append((i, j))
    return join_groups(n, pairs)
