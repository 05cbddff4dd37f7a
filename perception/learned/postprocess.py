"""Grouping OrganNet's per-pixel output into organ instances.

Each class's pixels are split into 8-connected components (connected through node pixels,
since buds cut canes and spurs into pieces); a component whose pixels vote
(pixel + predicted centre offset) for several distinct centres (two canes that cross, two
nodes that touch) is split by clustering the votes, and pieces whose votes meet (an organ
seen in two parts behind an occluder) are merged. A network whose offsets are poor
therefore degrades to about plain connected components.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.ndimage import find_objects

from perception.base import CATEGORIES, Instance
from perception.learned.lines import LineParams, grow_labels, join_collinear, join_groups, split_by_orientation
from perception.learned.model import OFFSET_SCALE_PX


@dataclass(frozen=True)
class GroupingParams:
    """Thresholds of :func:`group_instances` (pixels are full-resolution image pixels)."""

    min_area_px: tuple[int, ...] = (100, 20, 8, 20, 1)  # per class, CATEGORIES order; buds are 1-9 px
    cluster_px: float = 24.0  # votes of one instance lie within about this many px of each other
    min_cluster_fraction: float = 0.3  # smaller vote clusters are merged into their neighbour
    max_votes: int = 300  # votes sampled per component for clustering
    # Centre votes split components and merge pieces (the design's first grouping). Measured
    # on the val vines of the training seeds (docs/perception.md), votes cost AP with the
    # shipped weights: their offsets for long canes are too coarse, so they are off by default.
    use_votes: bool = False
    erode_px: tuple[int, ...] = (0, 0, 0, 0, 0)  # per class: erosion radius that parts organs touching by a thin neck
    split_lines: tuple[str, ...] = ("cane",)  # classes whose components are cut by line orientation
    #: Classes whose pieces are joined when collinear, with the thresholds of each (perception.learned.lines).
    #: Cane thresholds chosen on the val vines of the training seeds by the cuts learned pruning finds
    #: there (coherence 0.9 with an 8 px offset found more than 0.8 with 12 px, the regrowth more
    #: again), never on held-out vines.
    lines: Mapping[str, LineParams] = field(default_factory=lambda: {
        "cane": LineParams(sigma_px=2.0, max_turn_deg=10.0, min_coherence=0.9, join_angle_deg=25.0, join_offset_px=8.0,
                          regrow_px=3),
        "main_cordon": LineParams(join_angle_deg=30.0, join_offset_px=16.0, join_gap_px=100.0),
    })
    node_prob: float = 1.0  # a pixel is node where its node probability reaches this, even when not the arg max


def _components(mask: np.ndarray, erode_px: int) -> tuple[int, np.ndarray]:
    """(n, labels int32 0..n-1, 0 = off) of the 8-connected components of ``mask``.

    With ``erode_px`` > 0 the components are those of the eroded mask (two canes that touch
    over a few pixels come apart), grown back over ``mask`` pixel ring by pixel ring; pieces
    the erosion removed entirely keep their own component.
    """
    m8 = mask.astype(np.uint8)
    if erode_px <= 0:
        n, comp = cv2.connectedComponents(m8, connectivity=8)
        return n, comp
    k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
    n, comp = cv2.connectedComponents(cv2.erode(m8, k), connectivity=8)
    comp = grow_labels(comp, mask, 2 * erode_px + 1)
    rest_n, rest = cv2.connectedComponents((mask & (comp == 0)).astype(np.uint8), connectivity=8)
    comp = np.where(rest > 0, rest + n - 1, comp)
    return n + rest_n - 1, comp


def _split_component(uu: np.ndarray, vv: np.ndarray, votes: np.ndarray, p: GroupingParams, rng: np.random.Generator) -> np.ndarray:
    """Cluster label (0..k-1) per pixel of one component."""
    n = len(uu)
    if n < 2 * min(p.min_area_px) or np.ptp(votes, axis=0).max() < p.cluster_px:
        return np.zeros(n, np.int64)
    pick = rng.choice(n, size=min(n, p.max_votes), replace=False)
    labels = fcluster(linkage(votes[pick], method="average"), t=p.cluster_px, criterion="distance") - 1
    k = int(labels.max()) + 1
    if k == 1:
        return np.zeros(n, np.int64)
    centres = np.stack([votes[pick][labels == j].mean(0) for j in range(k)])
    sizes = np.bincount(labels, minlength=k) / len(pick)
    keep = sizes >= p.min_cluster_fraction
    if keep.sum() <= 1:
        return np.zeros(n, np.int64)
    centres = centres[keep]
    d = np.linalg.norm(votes[:, None, :] - centres[None], axis=2)
    return np.argmin(d, axis=1)


def _merge_pieces(centres: np.ndarray, radius: float) -> np.ndarray:
    """Group label per piece: pieces whose vote centres lie within ``radius`` px (transitively) join."""
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    return join_groups(len(centres), zip(*np.nonzero(np.triu(d < radius, 1))))


def group_instances(probs: np.ndarray, offsets: np.ndarray, params: GroupingParams | None = None) -> list[Instance]:
    """(6, H, W) class probabilities + (2, H, W) offsets [OFFSET_SCALE_PX px] -> instances.

    Components are split where their votes disagree; pieces of one class (nodes excepted:
    neighbouring buds are distinct) whose votes meet are merged again, which rejoins an organ
    cut in two by an occluding one. Scores are the mean probability of the instance's class
    over its pixels, in [0, 1]. Deterministic: vote subsampling uses a fixed-seed generator.
    """
    p = params or GroupingParams()
    rng = np.random.default_rng(0)
    semantic = probs.argmax(0)
    node_cls = CATEGORIES.index("node") + 1
    semantic[probs[node_cls] >= p.node_prob] = node_cls  # buds are small: argmax alone erodes them
    node = semantic == node_cls
    out: list[Instance] = []
    for cls, name in enumerate(CATEGORIES, start=1):
        own = semantic == cls
        if not own.any():
            continue
        # Buds sit on canes and spurs and cut their masks into pieces between nodes: connect
        # through node pixels, then keep only the class's own pixels of each component.
        mask = (own | node) if name != "node" else own
        if name in p.split_lines:
            n, comp = split_by_orientation(mask, p.lines.get(name, LineParams()))
        else:
            n, comp = _components(mask, p.erode_px[cls - 1])
        comp = np.where(own, comp, 0)
        pieces: list[tuple[np.ndarray, np.ndarray]] = []
        centres = []
        for c, box in enumerate(find_objects(comp), start=1):
            if box is None:
                continue
            vv, uu = np.nonzero(comp[box] == c)
            if len(vv) < p.min_area_px[cls - 1]:
                continue
            vv, uu = vv + box[0].start, uu + box[1].start
            votes = np.stack([uu + offsets[0, vv, uu] * OFFSET_SCALE_PX, vv + offsets[1, vv, uu] * OFFSET_SCALE_PX], axis=1)
            labels = _split_component(uu, vv, votes, p, rng) if p.use_votes else np.zeros(len(vv), np.int64)
            for j in range(int(labels.max()) + 1):
                sel = labels == j
                if sel.sum() >= p.min_area_px[cls - 1]:
                    pieces.append((vv[sel], uu[sel]))
                    centres.append(votes[sel].mean(0))
        if not pieces:
            continue
        if name in p.lines:
            groups = join_collinear(pieces, p.lines[name])
        elif name != "node" and p.use_votes:
            groups = _merge_pieces(np.array(centres), p.cluster_px)
        else:
            groups = np.arange(len(pieces))
        for g in np.unique(groups):
            vv = np.concatenate([pieces[i][0] for i in np.flatnonzero(groups == g)])
            uu = np.concatenate([pieces[i][1] for i in np.flatnonzero(groups == g)])
            m = np.zeros(semantic.shape, bool)
            m[vv, uu] = True
            out.append(Instance(name, m, float(probs[cls, vv, uu].mean())))
    return out
