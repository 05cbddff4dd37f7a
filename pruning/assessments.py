"""The seed paper's pruning-region assessments (section "Pruning Points Detection"):
location, canes number, basal cane, growth direction, vigor, origin and adjacent
pruning regions distance.
"""

from __future__ import annotations

import math

import numpy as np

from perception.base import Frame
from pruning.depth import SIGMA_MIN_M, axial_sigma_m
from pruning.model import GrapevineItem, PlantModel
from pruning.policy import Policy


def region_location(origin_px: np.ndarray, cordon_mask: np.ndarray, alpha_dorsal_deg: float, alpha_ventral_deg: float) -> str | None:
    """Dorsal / intermediate / ventral from the region's image origin (paper's location formula).

    With y the first cordon row and d_MC the cordon's diameter [px], both at the
    origin's column x_PR: dorsal if y_PR < y + d_MC/2 (1 - cos(α_D/2)), ventral if
    y_PR > y + d_MC - d_MC/2 (1 - cos(α_V/2)) (the paper prints ``d`` for d_MC there),
    else intermediate. Columns without cordon pixels take the nearest column that has
    some. None if the cordon mask is empty.
    """
    cols = np.flatnonzero(cordon_mask.any(axis=0))
    if cols.size == 0:
        return None
    x = int(round(float(origin_px[0])))
    x = int(cols[np.argmin(np.abs(cols - x))])
    rows = np.flatnonzero(cordon_mask[:, x])
    y, d = float(rows.min()), float(rows.max() - rows.min() + 1)
    y_pr = float(origin_px[1])
    if y_pr < y + d / 2 * (1 - math.cos(math.radians(alpha_dorsal_deg) / 2)):
        return "dorsal"
    if y_pr > y + d - d / 2 * (1 - math.cos(math.radians(alpha_ventral_deg) / 2)):
        return "ventral"
    return "intermediate"


def location_from_angle(theta_from_up_deg: float, alpha_dorsal_deg: float, alpha_ventral_deg: float) -> str:
    """The same classes from the angle [deg] around the cordon axis between 'up' and the origin.

    A point at angle θ on the cordon's section sits d/2 (1 - cos θ) below its top, so
    this is the image formula read in the cordon's own frame (used for ground truth).
    """
    if theta_from_up_deg < alpha_dorsal_deg / 2:
        return "dorsal"
    if 180.0 - theta_from_up_deg < alpha_ventral_deg / 2:
        return "ventral"
    return "intermediate"


def canes_number(model: PlantModel, region_id: int) -> int:
    """Canes in the region's sub-tree, the region itself included (depth-first search)."""
    own = 1 if model.item(region_id).organ_type == "cane" else 0
    return own + sum(1 for it in model.subtree(region_id) if it.organ_type == "cane")


def seen_length_m(it: GrapevineItem) -> float:
    """How far [m] an organ is seen: origin to endpoint in the image at the origin's scale
    (``m_per_px``), else in 3D (ground truth is not seen in an image); inf when neither is known."""
    if it.m_per_px is not None and it.origin_px is not None and it.endpoint_px is not None:
        return float(np.linalg.norm(it.endpoint_px - it.origin_px)) * it.m_per_px
    if it.origin_3d is None or it.endpoint_3d is None:
        return math.inf
    return float(np.linalg.norm(it.endpoint_3d - it.origin_3d))


def basal_cane(model: PlantModel, region_id: int, min_seen_m: float | None = None) -> GrapevineItem | None:
    """The region's cane closest to the main cordon (paper): the region itself if it
    is a cane, else the sub-tree cane with the smallest ``cordon_distance_m``.

    Without that distance (no cordon mask or depth) the cane whose 3D origin lies
    nearest the region's origin is taken. With ``min_seen_m`` [m], canes seen for less
    (:func:`seen_length_m`) are passed over while a longer one is in the region: a
    segmenter leaves pieces of a few pixels at a junction, nearest the cordon of all.
    """
    region = model.item(region_id)
    if region.organ_type == "cane":
        return region
    canes = [it for it in model.subtree(region_id) if it.organ_type == "cane"]
    if not canes:
        return None
    if min_seen_m is not None:
        long_enough = [c for c in canes if seen_length_m(c) >= min_seen_m]
        canes = long_enough or canes

    def key(c: GrapevineItem) -> tuple[int, float, int]:
        if c.cordon_distance_m is not None:
            return (0, c.cordon_distance_m, c.id)
        if c.origin_3d is not None and region.origin_3d is not None:
            return (1, float(np.linalg.norm(c.origin_3d - region.origin_3d)), c.id)
        return (2, math.inf, c.id)

    return min(canes, key=key)


def is_vertical(origin: np.ndarray, endpoint: np.ndarray, alpha_lateral_deg: float, alpha_cross_deg: float) -> bool:
    """Paper's growth-direction test in the world frame (z up, x along the row, y across).

    The paper compares |x_o - x_e| / |y_o - y_e| with α_L (its y is vertical); a ratio
    is a tangent, so here |Δx| / |Δz| <= tan α_L and |Δy| / |Δz| <= tan α_C.
    """
    d = np.abs(np.asarray(endpoint, float) - np.asarray(origin, float))
    if d[2] <= 0:
        return False
    return bool(d[0] / d[2] <= math.tan(math.radians(alpha_lateral_deg)) and d[1] / d[2] <= math.tan(math.radians(alpha_cross_deg)))


def _local_lean(r: np.ndarray, c: np.ndarray, half_rows: float = 15.0) -> np.ndarray:
    """Lean [px/row] at each row: slope of a straight fit of the row centres within
    +-``half_rows`` rows (a 7-row difference jumps where a bud hides part of a row)."""
    if r.size < 5:
        return np.zeros(r.size)
    # Least-squares slope over each window from prefix sums (r is sorted).
    lo = np.searchsorted(r, r - half_rows, side="left")
    hi = np.searchsorted(r, r + half_rows, side="right")
    cs = [np.r_[0.0, np.cumsum(v)] for v in (np.ones_like(r), r, c, r * r, r * c)]
    n, sr, sc, srr, src = (v[hi] - v[lo] for v in cs)
    den = n * srr - sr * sr
    return np.where((n >= 3) & (den > 1e-9), (n * src - sr * sc) / np.where(den > 1e-9, den, 1.0), 0.0)


def _one_run_per_row(rows: np.ndarray, cols: np.ndarray, row0: float, col0: float, max_gap_px: int = 2) -> np.ndarray:
    """Pixels of one run per row (True), followed from the origin's row outwards.

    ``rows`` sorted, ``cols`` ascending within a row. A run is a stretch of the row with
    gaps of at most ``max_gap_px`` (a wire in front). In each row the run nearest to the
    previous row's run centre (the origin's column at the start) is kept: a mask that
    also holds another organ beside this one (a merged instance, or this organ's own far
    part curving back) would otherwise count both in the row's width.
    """
    keep = np.zeros(rows.size, bool)
    starts = np.flatnonzero(np.r_[True, np.diff(rows) > 0])
    ends = np.r_[starts[1:], rows.size]
    urows = rows[starts]
    runs = []
    for a, b in zip(starts, ends):
        c = cols[a:b]
        cut = np.flatnonzero(np.diff(c) > max_gap_px + 1) + 1
        runs.append([(a + i, a + j) for i, j in zip(np.r_[0, cut], np.r_[cut, b - a])])
    def pick(k: int, centre: float) -> float:
        i, j = min(runs[k], key=lambda ij: abs(0.5 * (cols[ij[0]] + cols[ij[1] - 1]) - centre))
        keep[i:j] = True
        return 0.5 * (cols[i] + cols[j - 1])

    first = int(np.argmin(np.abs(urows - row0)))
    c_first = centre = pick(first, col0)
    for k in range(first + 1, urows.size):
        centre = pick(k, centre)
    centre = c_first
    for k in range(first - 1, -1, -1):
        centre = pick(k, centre)
    return keep


def vigor(mask: np.ndarray, frame: Frame, origin_px: np.ndarray | None = None, at_m: float | None = None,
          occluders: np.ndarray | None = None, others: np.ndarray | None = None, edge_px: float = 0.0,
          behind_m: float = Policy.occluder_behind_m) -> float | None:
    """Thickness [m] of an organ from its mask and depth (paper's row-by-row equation).

    For each row (columns if the bounding box is wider than tall), the mask's extreme
    columns are back-projected at the depth estimated at the row's mean column, and
    the row thickness is their distance. The paper averages all rows; that is what
    this returns without ``origin_px``. Refinements of the paper, needed when an organ
    is one or two pixels wide:

    * a row of k pixels spans k pixel widths (col_M - col_m + 1);
    * the width across a row of a leaning organ is multiplied by cos of its local lean
      (from the slope of the row centres) to give the diameter;
    * with ``origin_px`` and ``at_m``, the row thicknesses are fitted by a straight
      line (trimmed least squares) against their distance [m] from the origin and the
      line is read at ``at_m``: a cane tapers, and the fit uses every row (each at its
      own sub-pixel phase) instead of the few near the base.

    Rows whose mid pixel has no valid depth take it interpolated from their neighbours.
    Rows that ``occluders`` (a mask of things in front of or on the organ, such as its
    buds) touches are left out: there the organ's own mask is cut short, and the organ
    plus the occluder is wider than the organ (a bud sticks out of the cane by ~0.7 r).
    Rows whose first or last pixel borders ``others`` (a mask of the other organs' pixels)
    where that organ is not ``behind_m`` [m] behind this one (:attr:`Policy.occluder_behind_m`) are left out too: a
    cane running in front of the organ along its side hides part of its width there.
    ``edge_px`` [px]: how much wider than the organ the mask runs (both edges together, the
    segmenter's calibration, ``Policy.mask_edge_px``) is taken off every row's width.
    """
    rr, cc = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rr.size == 0:
        return None
    rows, cols = np.nonzero(mask[rr[0] : rr[-1] + 1, cc[0] : cc[-1] + 1])
    rows, cols = rows + rr[0], cols + cc[0]
    if rows.size < 3:
        return None
    horizontal = (cols.max() - cols.min()) > (rows.max() - rows.min())
    if horizontal:
        rows, cols = cols, rows
    f = frame.K[0, 0] if not horizontal else frame.K[1, 1]
    order = np.argsort(rows, kind="stable")
    rows, cols = rows[order], cols[order]
    if occluders is not None and occluders.any():
        occ = occluders if not horizontal else occluders.T
        # Occluded lines (+-1 px, for antialiased edges) within the organ's extent.
        lo, hi = int(rows.min()), int(rows.max())
        hit = np.zeros(occ.shape[0] + 2, bool)
        band = occ[lo : hi + 1, max(int(cols.min()) - 2, 0) : int(cols.max()) + 3].any(axis=1)
        hit[lo + 1 : hi + 2] = band
        bad = hit[:-2] | hit[1:-1] | hit[2:]
        keep = ~bad[rows]
        if np.unique(rows[keep]).size >= 3:
            rows, cols = rows[keep], cols[keep]
    if origin_px is not None:
        o = np.asarray(origin_px, float)
        keep = _one_run_per_row(rows, cols, *((o[1], o[0]) if not horizontal else (o[0], o[1])))
        if keep.sum() >= 3:
            rows, cols = rows[keep], cols[keep]
    starts = np.flatnonzero(np.r_[True, np.diff(rows) > 0])
    r = rows[starts]
    cmin = np.minimum.reduceat(cols, starts)
    cmax = np.maximum.reduceat(cols, starts)
    cmean = np.add.reduceat(cols.astype(float), starts) / np.diff(np.r_[starts, rows.size])
    depth = frame.depth_m if not horizontal else frame.depth_m.T
    sub = mask if not horizontal else mask.T
    c = np.clip(np.round(cmean).astype(int), 0, depth.shape[1] - 1)
    z = depth[r, c].astype(float)
    ok = (z > 0) & sub[r, c]
    if not ok.any():
        return None
    # Flying pixels read far behind the organ: drop readings beyond 3 sigma of the median.
    med = float(np.median(z[ok]))
    ok &= np.abs(z - med) <= 3 * max(axial_sigma_m(med), SIGMA_MIN_M)
    if not ok.any():
        return None
    z = np.interp(r, r[ok], z[ok])
    if others is not None:
        hidden = _edge_hidden(others if not horizontal else others.T, depth, r, cmin, cmax, z, behind_m)
        if (~hidden).sum() >= 3:
            r, cmin, cmax, cmean, z = r[~hidden], cmin[~hidden], cmax[~hidden], cmean[~hidden], z[~hidden]
    width = (cmax - cmin + 1).astype(float) - edge_px
    slope = _local_lean(r.astype(float), cmean)
    thickness = width * z / f / np.sqrt(1.0 + slope**2)
    # The depth reads the organ's near surface; its silhouette lies at the centreline's
    # depth, half a thickness farther (one fixed-point step: the correction is ~1 %).
    thickness *= (z + thickness / 2) / z
    if origin_px is None or at_m is None or r.size < 8:
        return float(np.mean(thickness))
    o = np.asarray(origin_px, float)
    orow, ocol = (o[1], o[0]) if not horizontal else (o[0], o[1])
    dist = np.hypot(r - orow, cmean - ocol) * z / f
    half_px = 0.5 * float(np.median(z)) / f  # [m]
    keep = np.ones(r.size, bool)
    for _ in range(3):
        A = np.stack([np.ones(keep.sum()), dist[keep]], axis=1)
        (a, b), *_ = np.linalg.lstsq(A, thickness[keep], rcond=None)
        res = thickness - (a + b * dist)
        # Widths are whole pixels: many rows of one width give a MAD of ~0, which would trim
        # every row a pixel off the line (the taper itself); half a pixel is the floor.
        mad = max(float(np.median(np.abs(res[keep]))), half_px)
        keep = np.abs(res) <= 2.5 * 1.4826 * mad
        if keep.sum() < 4:
            break
    if b >= 0:  # canes taper; a rising fit is noise, so take the trimmed mean
        return float(np.mean(thickness[keep]) if keep.any() else np.mean(thickness))
    # Read the line where rows were measured, never past them (a piece a few pixels long
    # extrapolated 3 cm reads zero), and within the thicknesses measured.
    k = keep if keep.any() else np.ones(r.size, bool)
    at = min(at_m, float(dist[k].max()))
    return float(np.clip(a + b * at, thickness[k].min(), thickness[k].max()))


def _edge_hidden(others: np.ndarray, depth: np.ndarray, r: np.ndarray, cmin: np.ndarray, cmax: np.ndarray,
                 z: np.ndarray, behind_m: float) -> np.ndarray:
    """Per row: whether the pixel just outside its first or last column (up to 2 px out, for
    antialiased edges) is another organ's, not ``behind_m`` behind the row's depth ``z`` [m]: an organ
    farther behind leaves the edge seen (depth noise is about 2 mm at 1 m, a cane's radius 3-8 mm)."""
    w = others.shape[1]
    hidden = np.zeros(r.size, bool)
    for side, step in ((cmin, -1), (cmax, 1)):
        for k in (1, 2):
            c = side + step * k
            inside = (c >= 0) & (c < w)
            cc = np.clip(c, 0, w - 1)
            d = depth[r, cc].astype(float)
            near = others[r, cc] & ((d <= 0) | (d < z + behind_m))
            hidden |= inside & near
    return hidden


def origin_kind(parent_type: str | None) -> str:
    """Basal cane origin assessment: 'new' (parent main cordon), 'replacement' (arm), 'spur' (spur), 'orphan'."""
    return {"main_cordon": "new", "arm": "replacement", "spur": "spur"}.get(parent_type or "", "orphan")


def adjacent_distances(origins: list[np.ndarray | None]) -> list[float]:
    """Distance [m] from each region's 3D origin to its nearer neighbour along the cordon.

    ``origins`` are in cordon order. The paper takes the max over the previous and
    next regions; that max says whether a region is far from *both*, but "too close"
    is about the nearer one (a region 2 cm from one neighbour and 30 cm from the
    other is too close), so the min is used. inf where a neighbour or origin is missing.
    """
    out = []
    for i, p in enumerate(origins):
        ds = []
        for j in (i - 1, i + 1):
            if p is not None and 0 <= j < len(origins) and origins[j] is not None:
                ds.append(float(np.linalg.norm(p - origins[j])))
        out.append(min(ds) if ds else math.inf)
    return out
