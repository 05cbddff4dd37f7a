"""A cane's main path in the image, and the buds that lie off it.

A cane mask from a segmenter can hold two canes: siblings that leave one spur side by
side merge into a V of pixels. Their buds then interleave on one cane item, the node
count runs ahead, and the spur cut lands an internode short, taking a kept bud. A cane
is a path, so the item's buds are kept only where they sit on the path through its mask
from the origin to the pixel farthest along the mask (geodesic distance: the farther
arm of a V); the buds of the other arm lie off it.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra


def main_path(mask: np.ndarray, origin_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, 2) pixels (u, v) of the path from the origin to the geodesically farthest mask pixel,
    the mask's half-width there (n,) [px: distance to the background], and the mask pixels the
    origin reaches (H, W) bool (an occluding organ can cut a cane's mask in pieces).

    Shortest paths over the 8-connected mask pixels (step lengths 1 and sqrt 2), each step
    costing more near the mask's edge (1 + 1 / depth, depth = distance to the background
    [px]): shortest paths hug edges, this one keeps to the middle of the cane.
    """
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return np.zeros((0, 2), int), np.zeros(0), np.zeros(mask.shape, bool)
    r0, c0 = int(rows.min()), int(cols.min())
    crop = np.pad(mask[r0:int(rows.max()) + 1, c0:int(cols.max()) + 1], 1)
    depth = cv2.distanceTransform(crop.astype(np.uint8), cv2.DIST_L2, 3)
    index = np.full(crop.shape, -1, np.int64)
    rr, cc = np.nonzero(crop)
    index[rr, cc] = np.arange(rr.size)
    src, dst, w = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):  # each undirected neighbour pair once
        j = index[rr + dr, cc + dc]  # the padding keeps these in range
        ok = j >= 0
        i = np.flatnonzero(ok)
        src.append(i)
        dst.append(j[ok])
        d_mid = 0.5 * (depth[rr[ok], cc[ok]] + depth[rr[ok] + dr, cc[ok] + dc])
        w.append(np.hypot(dr, dc) * (1.0 + 1.0 / d_mid))
    n = rr.size
    graph = coo_matrix((np.concatenate(w), (np.concatenate(src), np.concatenate(dst))), shape=(n, n)).tocsr()
    k = int(np.argmin((cc - 1 + c0 - float(origin_uv[0])) ** 2 + (rr - 1 + r0 - float(origin_uv[1])) ** 2))
    cost, pred = dijkstra(graph, directed=False, indices=k, return_predecessors=True)
    cost[~np.isfinite(cost)] = -1.0
    path = [int(np.argmax(cost))]
    while path[-1] != k:
        path.append(int(pred[path[-1]]))
    path = np.array(path[::-1])
    reached = np.zeros(mask.shape, bool)
    ok = cost >= 0
    reached[rr[ok] - 1 + r0, cc[ok] - 1 + c0] = True
    return np.stack([cc[path] - 1 + c0, rr[path] - 1 + r0], axis=1), depth[rr[path], cc[path]], reached


def path_offsets(mask: np.ndarray, origin_uv: np.ndarray, buds_uv: list[np.ndarray]) -> list[float | None]:
    """Per bud (u, v): its distance [px] from the cane's main path less the cane's half-width
    there (a bud on the cane sits about a radius off its middle: about 0), or None where the
    bud lies on mask pixels the origin does not reach (a piece of the cane beyond an occluding
    organ is not on the path, yet its buds are the cane's). ``mask`` should include the buds'
    own pixels (they occlude the cane and cut its mask).
    """
    if not buds_uv:
        return []
    path, half, reached = main_path(mask, origin_uv)
    if len(path) == 0:
        return [None] * len(buds_uv)
    H, W = mask.shape
    out: list[float | None] = []
    for b in buds_uv:
        u, v = int(np.clip(round(float(b[0])), 0, W - 1)), int(np.clip(round(float(b[1])), 0, H - 1))
        d = np.hypot(path[:, 0] - float(b[0]), path[:, 1] - float(b[1]))
        k = int(np.argmin(d))
        out.append(float(d[k] - half[k]) if reached[v, u] else None)
    return out


def off_path(mask: np.ndarray, origin_uv: np.ndarray, buds_uv: list[np.ndarray], tol_px: float) -> list[bool]:
    """Per bud (u, v): True when it lies farther from the cane's main path than the cane's
    half-width there plus ``tol_px`` (:func:`path_offsets`; buds the origin does not reach are
    never off it)."""
    return [o is not None and o > tol_px for o in path_offsets(mask, origin_uv, buds_uv)]
