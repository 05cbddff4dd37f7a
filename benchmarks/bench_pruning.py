"""Pruning-stage benchmark: oracle (or learned) perception with depth noise on generated vines.

    python benchmarks/bench_pruning.py [--seeds 1000:1020] [--views N|auto] [--policy FILE] [--no-noise] [--size WxH]
                                       [--perception oracle|learned] [--weights W] [--trial-views] [--rooms] [--verbose]

Seeds 1000 and up are not used by the tests. ``--views 1`` is the single whole-vine
view; ``auto`` (default) the close row views of ``sim.camera.row_views`` fused by
``pruning.multiview``. Prints pp_precision, pp_recall and pp_median_error_mm pooled
over all vines, views per vine, and the pruning stage's time per view (model + cuts,
rendering and scoring excluded; fusion reported apart) on this machine. With
``--perception learned`` the masks come from the learned segmenter (shipped weights unless
``--weights``; its inference time is not in the pruning time). ``--trial-views`` renders the
views a trial of that seed renders (``vinebench.trial.trial_scene``: the trial's world and random
streams; the default draws them as ``vinebench prune`` does), so the figures are those of the
trials' pruning stage; camera poses differ between the two by the platform's pose jitter.
``--rooms`` also prints how far each end of a cut's estimated room (``room_m``, where a trial may move
the cut) lies from its exact window, by rule (parent cuts split by what ends their exact window: the
4 cm, the parent's end or the next organ), for the estimated cuts on a ground-truth cut's organ and rule.
It also counts, by rule, the estimated cuts that would be damaging cuts in a trial (made where they
are estimated: on the main cordon, or removing a bud the exact cuts keep, ``vinebench.scoring``): a
rule that trades a missed cut for one of these trades a failure for damage.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from perception.base import Frame
from pruning.multiview import run_multiview
from pruning.policy import Policy, load_policy
from pruning.rules import WINDOWS
from sim.camera import DEFAULT_SIZE
from sim.generator import generate
from vinebench.api import render_views, segment
from vinebench.commands.prune import parse_views
from vinebench.evaluation.ground_truth import multiview_ground_truth
from vinebench.evaluation.pruning_score import label_cuts, match_cuts
from vinebench.io import parse_seed_range
from vinebench.scoring import damaging_cuts, kept_parts
from vinebench.trial import trial_scene


def segmented_views(vine, seed: int, learned=None, trial_views: bool = False, views: int | None = None, *,
                    noise: bool = True, width: int | None = None, height: int | None = None) -> list[tuple[Frame, list]]:
    """(frame, instances) of each view of ``vine``: the views a trial of ``seed`` renders (``trial_views``:
    ``vinebench.trial.trial_scene``, its own noise and size) or the draw ``vinebench prune`` makes; masks
    from the ``learned`` segmenter, else the renderer's exact ones (oracle)."""
    if trial_views:
        ts = trial_scene(vine, seed, views="auto" if views is None else views)
        ts.renderer.close()
        rendered = ts.pviews  # each with its camera
    else:
        rendered = render_views(vine, seed, views, noise=noise, width=width, height=height)
    return segment(rendered, learned)


def damaging_estimates(vine, cuts: list, gt: list[dict]) -> list[int]:
    """Indices of the labelled estimated cuts that, made at their estimated point, cut the main cordon or
    remove a bud that the exact cuts ``gt`` keep (a trial's damaging cut, ``vinebench.scoring``)."""
    _, kept_buds, _ = kept_parts(vine, gt)
    # each labelled cut as an attempt that made it, for the trials' own judgement
    made = [{"index": i, "cuts": [{"organ": c.organ, "s": c.s_m}]} for i, c in enumerate(cuts)
            if c.organ is not None and c.s_m is not None]
    return sorted({d["attempt"] for d in damaging_cuts(vine, made, kept_buds)})


def room_errors(vine, cuts: list, gt: list[dict]) -> dict[str, list[tuple[float, float]]]:
    """(estimated room start - window s_min, room end - window s_max) [m] of each labelled estimated cut
    with a ground-truth cut of the same organ and rule, keyed by rule (parent rules by what ends the window)."""
    exact = {(g["organ"], g["rule"]): g for g in gt}
    out: dict[str, list[tuple[float, float]]] = collections.defaultdict(list)
    for c in cuts:
        g = exact.get((c.organ, c.rule))
        if g is None or c.room_m is None or c.s_m is None:
            continue
        w, key = g["window"], c.rule
        if key.endswith(":parent"):
            organ = vine.organ(int(c.organ))
            key += (" (parent's end)" if abs(w["s_max"] - organ.length) < 1e-4
                    else " (4 cm)" if abs(w["s_max"] - w["s_min"] - WINDOWS.parent_m) < 1e-4 else " (next organ)")
        out[key].append((c.s_m + c.room_m[0] - w["s_min"], c.s_m + c.room_m[1] - w["s_max"]))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000:1020", help="A:B (seeds A to B-1) or a list a,b,c")
    ap.add_argument("--policy", default=None)
    ap.add_argument("--verbose", action="store_true", help="list every unmatched cut")
    ap.add_argument("--no-noise", action="store_true", help="exact depth (to separate depth noise from the rest)")
    ap.add_argument("--size", default="640x480", help="image size WxH (the targets are for 640x480)")
    ap.add_argument("--views", default="auto", help="views per vine: N or auto (row views); 1 = the whole-vine view")
    ap.add_argument("--perception", choices=("oracle", "learned"), default="oracle")
    ap.add_argument("--weights", default=None, help="with --perception learned: weights file (default: shipped)")
    ap.add_argument("--trial-views", action="store_true",
                    help="the views a trial of each seed renders (its world, camera poses and depth noise)")
    ap.add_argument("--rooms", action="store_true",
                    help="also print each estimated room's ends against the exact windows, by rule")
    args = ap.parse_args()
    width, height = (int(x) for x in args.size.lower().split("x"))
    if args.trial_views and (args.no_noise or (width, height) != DEFAULT_SIZE):
        print(f"bench_pruning: --trial-views renders as a trial does ({DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]}, depth noise): "
              "drop --size/--no-noise", file=sys.stderr)
        return 2
    learned = None
    if args.perception == "learned":
        from perception.learned import LearnedSegmenter
        learned = LearnedSegmenter(args.weights, threads=1)  # one thread: other jobs share the two cores
    policy = (load_policy(args.policy) if args.policy else Policy()).for_segmenter(learned)
    n_est = n_gt = n_match = 0
    errors: list[float] = []
    times: list[float] = []
    fusion: list[float] = []
    n_views: list[int] = []
    views = parse_views(args.views)
    missed = collections.Counter()
    rooms: collections.defaultdict = collections.defaultdict(list)
    spurious = collections.Counter()
    damaging = collections.Counter()
    seeds = [int(x) for x in args.seeds.split(",")] if "," in args.seeds else parse_seed_range(args.seeds)
    for seed in tqdm(seeds, file=sys.stderr, desc="vines"):
        vine = generate(seed)
        pairs = segmented_views(vine, seed, learned, args.trial_views, views, noise=not args.no_noise,
                                width=width, height=height)
        res = run_multiview(pairs, policy)
        n_views.append(len(pairs))
        times += [res.timings_s[f"view{k}_model_s"] + res.timings_s[f"view{k}_cuts_s"] for k in range(len(pairs))]
        fusion.append(res.timings_s["fusion_s"])
        gt, _ = multiview_ground_truth(vine, policy, res)
        label_cuts(res.cuts, vine)
        m = match_cuts(res.cuts, gt)
        n_est, n_gt, n_match = n_est + len(res.cuts), n_gt + len(gt), n_match + len(m)
        if args.rooms:
            for key, ends in room_errors(vine, res.cuts, gt).items():
                rooms[key] += ends
        errors += [d * 1000 for _, _, d in m]
        for i in damaging_estimates(vine, res.cuts, gt):
            damaging[res.cuts[i].rule] += 1
            if args.verbose:
                c = res.cuts[i]
                print(f"seed {seed} damaging est organ {c.organ} {c.rule} s={c.s_m} region {c.region} "
                      f"view {c.view} px {c.image_xy_px}", file=sys.stderr)
        got_e, got_g = {i for i, _, _ in m}, {j for _, j, _ in m}
        for j, g in enumerate(gt):
            if j not in got_g:
                missed[g["rule"]] += 1
                if args.verbose:
                    print(f"seed {seed} missed gt organ {g['organ']} {g['rule']} s={g['s']} region {g['region']} view {g['view']} px {g['image_xy']}", file=sys.stderr)
        for i, c in enumerate(res.cuts):
            if i not in got_e:
                spurious[c.rule] += 1
                if args.verbose:
                    print(f"seed {seed} spurious est organ {c.organ} {c.rule} s={c.s_m} d={c.label_distance_m} "
                          f"region {c.region} view {c.view} px {c.image_xy_px}", file=sys.stderr)
    print(f"vines: {len(n_views)} (seeds {args.seeds}), views {args.views}: {statistics.mean(n_views):.2f} per vine "
          f"({min(n_views)}-{max(n_views)}), {args.perception} perception, depth noise {'off' if args.no_noise else 'on'}, {width}x{height}"
          f"{', the trials views' if args.trial_views else ''}")
    print(f"pp_precision: {n_match / max(n_est, 1):.4f}  ({n_match}/{n_est})")
    print(f"pp_recall: {n_match / max(n_gt, 1):.4f}  ({n_match}/{n_gt})")
    print(f"pp_median_error_mm: {statistics.median(errors):.2f}" if errors else "pp_median_error_mm: n/a")
    print(f"pruning stage s/view: mean {statistics.mean(times):.3f}, max {max(times):.3f}; fusion s/vine: mean {statistics.mean(fusion):.4f}")
    print(f"missed gt cuts by rule: {dict(missed)}")
    print(f"unmatched estimated cuts by rule: {dict(spurious)}")
    print(f"damaging estimated cuts (cordon or a kept bud): {sum(damaging.values())}, by rule: {dict(damaging)}")
    if args.rooms:
        print("estimated room - exact window [mm], (start, end): median (p10, p90), by rule:")
        for key, ends in sorted(rooms.items()):
            a = np.array(ends) * 1000
            print(f"  {key:24s} n {len(a):4d}  start {np.median(a[:, 0]):+5.1f} ({np.percentile(a[:, 0], 10):+5.1f}, "
                  f"{np.percentile(a[:, 0], 90):+5.1f})  end {np.median(a[:, 1]):+5.1f} ({np.percentile(a[:, 1], 10):+5.1f}, "
                  f"{np.percentile(a[:, 1], 90):+5.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
