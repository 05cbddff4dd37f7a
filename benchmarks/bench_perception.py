"""Inference time of the learned segmenter per 640x480 frame on this CPU (network + grouping).

    python benchmarks/bench_perception.py [--weights W] [--frame DIR] [--repeats N] [--threads T]

Uses the shipped weights and the committed test view (tests/data/view) by default. Prints
the median and best wall-clock seconds of the network forward pass, of the grouping of
pixels into instances, and of the whole ``segment`` call, plus the weights file size.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from perception.io import load_frame
from perception.learned import DEFAULT_WEIGHTS, LearnedSegmenter
from perception.learned.model import count_parameters
from perception.learned.postprocess import group_instances

ROOT = Path(__file__).resolve().parent.parent


def _time(fn, repeats: int) -> list[float]:
    fn()  # warm-up (allocator, oneDNN kernel selection)
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS)
    ap.add_argument("--frame", type=Path, default=ROOT / "tests" / "data" / "view")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    seg = LearnedSegmenter(args.weights, device="cpu", threads=args.threads)
    frame = load_frame(args.frame)
    probs, offsets = seg.predict(frame)
    rows = {
        "forward": _time(lambda: seg.predict(frame), args.repeats),
        "grouping": _time(lambda: group_instances(probs, offsets, seg.grouping), args.repeats),
        "segment": _time(lambda: seg.segment(frame), args.repeats),
    }
    print(f"frame {frame.width}x{frame.height}, torch threads {torch.get_num_threads()}, "
          f"{count_parameters(seg.model)} parameters, weights {args.weights.stat().st_size / 1e6:.2f} MB, "
          f"{len(seg.segment(frame))} instances")
    for name, ts in rows.items():
        print(f"{name:<9} median {statistics.median(ts):.3f} s   best {min(ts):.3f} s   ({args.repeats} runs)")


if __name__ == "__main__":
    main()
