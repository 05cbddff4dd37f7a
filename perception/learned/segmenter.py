"""LearnedSegmenter: OrganNet behind the :class:`perception.base.Segmenter` interface."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from perception.base import Frame, Instance
from perception.learned.data import normalize_input, pad_to_stride
from perception.learned.model import NUM_CLASSES, load_weights
from perception.learned.postprocess import GroupingParams, group_instances

#: The weights shipped with the package (see perception/weights/MODEL_CARD.md).
DEFAULT_WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "organs.pt"


def pick_device(device: str | None) -> torch.device:
    """``None``/``"auto"``: CUDA when present, else CPU; otherwise the named device.

    Raises ``ValueError`` (one line) for a name torch does not know or a CUDA device this machine lacks.
    """
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"unknown device {device!r}; expected auto, cpu or cuda") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"{device}: no CUDA device here (this torch has no CUDA or sees no GPU); use cpu or auto")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"{device}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"{device}: expected auto, cpu or cuda")
    return dev


#: [px] The shipped weights' masks run this much wider than the organ, both edges together: the median
#: of (vigor from the masks - true diameter) in pixels over the basal canes that pruning measures on
#: the val vines of the training seeds (about the same in every band of 5-15 mm canes, so one number
#: serves them all; the renderer's exact masks: about 0). Vigor takes it off each row's width
#: (pruning.Policy.mask_edge_px).
MASK_EDGE_PX = 0.3
#: [m] How far under pruning's vigor minimum a vigor from these weights' masks still counts as in range
#: (pruning.Policy.vigor_doubt_m): 0.2 mm, as for exact masks. On the val vines of the training seeds
#: (``benchmarks/bench_vigor.py``, trial and dataset views), counting a kept cane read too thin (a
#: base-bud cut that takes its kept buds) twice and a thin cane read in range once, 0.4 mm misjudged
#: fewer canes, but the learned trials with it found fewer cuts and made more damaging ones, so 0.2 mm
#: stays (docs/pruning.md).
WEIGHTS_VIGOR_DOUBT_M = 0.0002


class LearnedSegmenter:
    """RGB-D frame -> organ instances (category, full-resolution bool mask, score in [0, 1]).

    ``weights``: a file written by ``vinebench train``; the shipped ``organs.pt`` by default.
    ``organ_id`` and ``node_index`` of the instances are None: a network does not know the spec.
    """

    def __init__(self, weights: str | Path | None = None, device: str | None = None, threads: int | None = 2,
                 grouping: GroupingParams | None = None):
        if threads is not None:
            torch.set_num_threads(threads)
        self.device = pick_device(device)
        self.weights = Path(weights) if weights is not None else DEFAULT_WEIGHTS
        self.model, self.meta = load_weights(self.weights, self.device)
        self.model = self.model.to(memory_format=torch.channels_last)
        self.grouping = grouping or GroupingParams()
        # [px] how much wider than the organ the masks run (both edges): the weights' own calibration, else
        # the shipped weights' (pruning.Policy.mask_edge_px)
        self.mask_edge_px = float(self.meta.get("mask_edge_px", MASK_EDGE_PX))
        self.vigor_doubt_m = float(self.meta.get("vigor_doubt_m", WEIGHTS_VIGOR_DOUBT_M))  # [m], likewise
        # [m] pruning's test for buds in front of their cane is off (0): these masks run onto pixels
        # reading far behind the cane, so its own buds read up to cm in front (pruning.Policy.bud_front_tol_m)
        self.bud_front_tol_m = 0.0
        # pruning's test for canes passing behind their parent at the junction is off (0) too: a right
        # parent's cane reads up to 17 mm behind it on these masks (pruning.Policy.junction_depth_ratio)
        self.junction_depth_ratio = 0.0

    @torch.inference_mode()
    def predict(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """(class probabilities (6, H, W), centre offsets (2, H, W) [OFFSET_SCALE_PX px]) for one frame."""
        h, w = frame.depth_m.shape
        if frame.rgb.shape[:2] != (h, w):
            raise ValueError(f"frame: rgb {frame.rgb.shape[:2]} and depth {(h, w)} sizes differ")
        x = torch.from_numpy(pad_to_stride(normalize_input(frame.rgb, frame.depth_m.astype(np.float32))))[None]
        y = self.model(x.to(self.device).contiguous(memory_format=torch.channels_last))[0, :, :h, :w]
        probs = torch.softmax(y[:NUM_CLASSES], dim=0)
        return probs.cpu().numpy(), y[NUM_CLASSES:].cpu().numpy()

    def segment(self, frame: Frame) -> list[Instance]:
        probs, offsets = self.predict(frame)
        return group_instances(probs, offsets, self.grouping)
