"""Oracle perception: instance masks and classes straight from the renderer.

This is the seed paper's "ground-truth segmentation" setup (section "Experimental
Setup"): the pipeline downstream sees perfect masks, so what it gets wrong is its own.
"""

from __future__ import annotations

from perception.base import Frame, Instance
from perception.io import instances_from_coco


class OracleSegmenter:
    """Serves the renderer's COCO annotations of a view through the :class:`Segmenter` interface."""

    mask_edge_px = 0.0  # [px] the renderer's masks are exact (pruning.Policy.mask_edge_px)

    def __init__(self, coco: dict, image_id: int | None = None):
        self._instances = instances_from_coco(coco, image_id)

    def segment(self, frame: Frame) -> list[Instance]:
        h, w = frame.depth_m.shape
        return [i for i in self._instances if i.mask.shape == (h, w)]
