"""Vigor accuracy of a segmenter's masks, and the mask-edge calibration that pruning takes off.

    python benchmarks/bench_vigor.py [--seeds 3000:3040] [--perception oracle|learned] [--weights W]
                                     [--trial-views] [--edge-px X] [--json OUT]

Runs the pruning pipeline (``pruning.multiview``) on each vine's views and pairs every fused region's
measured vigor (basal cane diameter, ``Policy.vigor_length_m`` basal mean) with the exact region's
(``pruning.multiview.vigor_errors``). Prints the error (measured - true) in mm and in pixels at the
region's depth, overall and by band of true diameter, and how many regions the vigor thresholds call
the other way (``min_vigor_m`` less a margin, ``vigor_doubt_m``, and ``max_vigor_m``), for the edge taken
off and for the calibrated one, at several margins: a cane the exact model keeps read out of range gets
a base-bud cut that takes its kept buds (damaging in a trial), an out-of-range cane read in range is left
as a spur (a missed cut). Another edge is applied as its pixels at each region's depth, without a rerun.

``--edge-px`` is the mask edge [px] taken off every row (``Policy.mask_edge_px``); the default 0 measures
the raw masks, and their median excess in pixels is then the calibration for these weights: put it in
the weights' metadata (``mask_edge_px``) or a policy file. With another value the printed excess is what
remains after it. Seeds 3000 and up are dev vines (oracle); for learned weights use the val vines of
their training data (``split.val`` in the dataset's ``dataset.json``), never the vines they are scored
on. ``--trial-views`` renders the views a trial of that seed renders (``vinebench.trial.trial_scene``),
as ``bench_pruning.py`` does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from bench_pruning import segmented_views  # this folder: the script's own
from pruning.multiview import run_multiview
from pruning.policy import Policy, load_policy
from sim.generator import generate
from vinebench.evaluation.ground_truth import vigor_errors
from vinebench.io import UsageError, parse_seed_range

#: Margins under ``min_vigor_m`` [mm] (``Policy.vigor_doubt_m``) the threshold calls are counted for.
DOUBTS_MM = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7)
#: Bands of true diameter [mm] the error is reported in.
BANDS_MM = ((0.0, 6.0), (6.0, 9.0), (9.0, 12.0), (12.0, 14.0), (14.0, 40.0))


def summary(pairs: list[dict], policy: Policy, edges_px: tuple[float, ...] = ()) -> list[str]:
    """Lines of the report for ``pairs`` (``vigor_errors`` dicts) under ``policy``'s thresholds; the
    threshold calls for the edge taken off, the calibrated edge and ``edges_px`` [px]."""
    m = np.array([p["measured_m"] for p in pairs]) * 1e3  # [mm]
    t = np.array([p["true_m"] for p in pairs]) * 1e3
    px = np.array([p["m_per_px"] for p in pairs]) * 1e3  # [mm / px]
    e = m - t

    def line(name: str, k: np.ndarray) -> str:
        if not k.any():
            return f"{name:14s} n    0"
        p10, p90 = np.percentile(e[k], [10, 90])
        return (f"{name:14s} n {k.sum():4d}  error mm median {np.median(e[k]):+.3f} mean {e[k].mean():+.3f} "
                f"(p10 {p10:+.3f}, p90 {p90:+.3f})  px median {np.median(e[k] / px[k]):+.3f}")

    out = [line("all", np.ones(len(pairs), bool))]
    out += [line(f"true {lo:g}-{hi:g} mm", (t >= lo) & (t < hi)) for lo, hi in BANDS_MM]
    lo, hi = policy.min_vigor_m * 1e3, policy.max_vigor_m * 1e3
    keep = (t >= lo) & (t <= hi)  # the exact model's call (no doubt)
    excess = float(np.median(e / px))
    calibration = policy.mask_edge_px + excess
    out.append(f"median excess {excess:+.3f} px at {px.mean():.2f} mm/px on average (edge taken off: "
               f"{policy.mask_edge_px:g} px; calibration = edge + excess = {calibration:.2f} px)")
    out.append(f"calls at the thresholds {lo:g}-{hi:g} mm: kept canes read too thin or too thick get base-bud cuts "
               f"that take their kept buds; of {(t < lo).sum()} thin and {(t > hi).sum()} thick ones, those read in range "
               f"are left as spurs (policy doubt: {policy.vigor_doubt() * 1e3:g} mm)")
    out.append("  edge px | doubt mm | kept read too thin | kept read too thick | thin read in range | thick read in range")
    for edge in sorted({policy.mask_edge_px, round(calibration, 2), *edges_px}):
        shifted = m - (edge - policy.mask_edge_px) * px  # the edge's pixels at each region's depth
        for doubt in DOUBTS_MM:
            read = (shifted >= lo - doubt) & (shifted <= hi)
            out.append(f"  {edge:7.2f} | {doubt:8.1f} | {(keep & (shifted < lo - doubt)).sum():18d} | "
                       f"{(keep & (shifted > hi)).sum():19d} | {(~keep & (t < lo) & read).sum():18d} | "
                       f"{(~keep & (t > hi) & read).sum():19d}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="3000:3040", help="A:B (seeds A to B-1) or a list a,b,c")
    ap.add_argument("--perception", choices=("oracle", "learned"), default="oracle")
    ap.add_argument("--weights", default=None, help="with --perception learned: weights file (default: shipped)")
    ap.add_argument("--policy", default=None)
    ap.add_argument("--trial-views", action="store_true", help="the views a trial of each seed renders")
    ap.add_argument("--edge-px", type=float, default=0.0, help="mask edge taken off each row [px] (default 0: raw)")
    ap.add_argument("--json", default=None, help="also write the pairs to this file")
    args = ap.parse_args(argv)
    try:
        seeds = [int(x) for x in args.seeds.split(",")] if "," in args.seeds else parse_seed_range(args.seeds)
    except (ValueError, UsageError) as exc:
        print(f"bench_vigor: {exc}", file=sys.stderr)
        return 2
    if args.edge_px < 0:
        print(f"bench_vigor: --edge-px {args.edge_px}: must be >= 0", file=sys.stderr)
        return 2
    learned = None
    if args.perception == "learned":
        from perception.learned import LearnedSegmenter
        learned = LearnedSegmenter(args.weights, threads=1)  # one thread: other jobs share the two cores
    policy = dataclasses.replace(load_policy(args.policy) if args.policy else Policy(), mask_edge_px=args.edge_px).for_segmenter(learned)
    pairs: list[dict] = []
    for seed in tqdm(seeds, file=sys.stderr, desc="vines"):
        vine = generate(seed)
        views = segmented_views(vine, seed, learned, args.trial_views)
        pairs += [{"seed": seed, **p} for p in vigor_errors(vine, policy, run_multiview(views, policy))]
    if not pairs:
        print("bench_vigor: no region with a measured vigor", file=sys.stderr)
        return 1
    print(f"vines: {len(seeds)} (seeds {args.seeds}), {args.perception} perception"
          f"{', the trials views' if args.trial_views else ''}; {len(pairs)} regions paired")
    own = float(getattr(learned, "mask_edge_px", 0.0))  # the segmenter's calibration in use
    print("\n".join(summary(pairs, policy, (own,))))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(args.json).with_suffix(".tmp")  # written whole, then renamed
        tmp.write_text(json.dumps(pairs, indent=1))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
