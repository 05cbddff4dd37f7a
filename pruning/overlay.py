"""The plant model drawn on the colour image, as in the seed paper's figures
("Modeling Algorithm Results", "Pruning Points Estimation Results"): main cordon
dark blue, arms and spurs in their own colours, canes light blue, nodes yellow,
pruning points red with a tick along the paper's orientation angle α.
"""

from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np

from pruning.cut_request import CutRequest
from pruning.model import PlantModel

#: RGB colours by organ type.
COLOURS: dict[str, tuple[int, int, int]] = {
    "main_cordon": (0, 0, 139),
    "arm": (160, 32, 240),
    "spur": (0, 160, 80),
    "cane": (110, 190, 255),
    "node": (255, 230, 0),
}
CUT_COLOUR = (255, 0, 0)
GT_COLOUR = (255, 255, 255)


def draw_overlay(rgb: np.ndarray, model: PlantModel | None, cuts: Sequence[CutRequest],
                 rings_px: Sequence[Sequence[float] | None] = ()) -> np.ndarray:
    """RGB uint8 image: masks tinted by type, origin->endpoint lines, links to parents, cuts.

    ``model`` None draws the cuts alone (e.g. cuts from other views projected into this one).

    ``rings_px`` (image points, e.g. the ground-truth cuts' ``image_xy``; None or non-finite ones are
    skipped) are white rings, so misses show at a glance.
    """
    items = list(model.items.values()) if model is not None else []
    out = rgb.copy()
    tint = out.astype(np.float32)
    for it in items:
        if it.mask is not None and it.organ_type != "node":
            tint[it.mask] = 0.45 * tint[it.mask] + 0.55 * np.array(COLOURS[it.organ_type], np.float32)
    out = tint.astype(np.uint8)
    for it in items:
        if it.origin_px is None:
            continue
        o = tuple(int(round(x)) for x in it.origin_px)
        if it.organ_type == "node":
            cv2.circle(out, o, 2, COLOURS["node"], -1, cv2.LINE_AA)
            continue
        e = tuple(int(round(x)) for x in it.endpoint_px)
        cv2.line(out, o, e, COLOURS[it.organ_type], 1, cv2.LINE_AA)
        cv2.circle(out, o, 2, COLOURS[it.organ_type], -1, cv2.LINE_AA)
    for uv in rings_px:
        if uv is not None and all(math.isfinite(x) for x in uv):
            cv2.circle(out, tuple(int(round(x)) for x in uv), 5, GT_COLOUR, 1, cv2.LINE_AA)
    for c in cuts:
        u, v = c.image_xy_px
        a = c.alpha_rad if c.alpha_rad is not None else 0.0
        d = np.array([math.cos(a), math.sin(a)]) * 6
        p, q = (int(round(u - d[0])), int(round(v - d[1]))), (int(round(u + d[0])), int(round(v + d[1])))
        cv2.line(out, p, q, CUT_COLOUR, 2, cv2.LINE_AA)
        cv2.circle(out, (int(round(u)), int(round(v))), 2, CUT_COLOUR, -1, cv2.LINE_AA)
    return out


def mosaic(images: list[np.ndarray], columns: int = 3, scale: float = 0.5) -> np.ndarray:
    """RGB uint8 grid of equally sized images, each resized by ``scale``, row by row; black where none."""
    h, w = (int(round(x * scale)) for x in images[0].shape[:2])
    rows = -(-len(images) // columns)
    cols = min(columns, len(images))
    out = np.zeros((rows * h, cols * w, 3), np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, columns)
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return out
