"""Executed motion time against ruckig's time-optimal bound, per motion phase.

Every executed attempt in ``results.json`` lists its arm motions (``motions``: ``phase``,
``motion_time_s``, ``time_optimal_s``; :class:`control.executor.MotionRecord`). The bound is the
rest-to-rest duration through the same waypoints at the arm's full velocity, acceleration and jerk
limits, so the ratio says how much slower than its limits allow the arm moves. ``to_pre`` and
``home`` are the free-space joint moves; ``approach`` and ``retreat`` are the straight tool lines,
bounded by the joints alone (their tool speed limit is a choice, not the arm's).

Usage::

    python benchmarks/bench_time_optimal.py --seeds 3000:3010 [--approach FILE] [--out FILE]
    python benchmarks/bench_time_optimal.py --runs RUN_DIR [RUN_DIR ...] [--out FILE]

``--seeds`` runs the tuner's evaluation (one PruneVine-v0 episode per small vine, every ground-truth
cut; :func:`vinebench.tune.evaluate`) with the approach parameters of ``--approach`` (default: the
defaults); ``--runs`` reads the ``results.json`` files under trial folders instead. Prints one line per
phase: motions, mean motion time, mean bound, mean ratio of each motion to its bound, the ratio of the
sums; and the same for the free-space moves together. ``--out`` writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Iterable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

#: Phases of the free joint moves (the rest are the straight tool lines at the cut).
FREE_SPACE = ("to_pre", "home")
PHASES = ("to_pre", "approach", "retreat", "home")
#: Motions shorter than this bound [s] are left out of the ratios (a via pose a few mrad away).
MIN_BOUND_S = 1e-3


def summarize(motions: Iterable[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per phase (and ``free_space``): count, mean motion time [s], mean bound [s], mean and pooled ratio."""
    groups: dict[str, list[tuple[float, float]]] = {}
    for m in motions:
        if m["time_optimal_s"] < MIN_BOUND_S:
            continue
        pair = (float(m["motion_time_s"]), float(m["time_optimal_s"]))
        groups.setdefault(m["phase"], []).append(pair)
        if m["phase"] in FREE_SPACE:
            groups.setdefault("free_space", []).append(pair)
    out = {}
    for phase in (*PHASES, "free_space"):
        pairs = groups.get(phase, [])
        if not pairs:
            continue
        took, bound = sum(p[0] for p in pairs), sum(p[1] for p in pairs)
        out[phase] = {"motions": len(pairs), "mean_motion_time_s": took / len(pairs),
                      "mean_time_optimal_s": bound / len(pairs),
                      "mean_ratio": sum(p[0] / p[1] for p in pairs) / len(pairs), "pooled_ratio": took / bound}
    return out


def motions_of_runs(dirs: list[Path]) -> list[dict[str, Any]]:
    found = []
    for d in dirs:
        files = sorted(d.rglob("results.json"))
        if not files:
            raise SystemExit(f"--runs {d}: no results.json under it")
        for f in files:
            for a in json.loads(f.read_text()).get("execution", []):
                found += a.get("motions") or []
    return found


def motions_of_seeds(seeds: range, approach: Path | None) -> list[dict[str, Any]]:
    """The motions of one PruneVine-v0 episode per seed (every ground-truth cut of the small vine), with the
    approach parameters as a constant action, as the tuner evaluates them (:func:`vinebench.tune.episode_steps`)."""
    from tqdm import tqdm

    from vinebench.approach import ApproachParams
    from vinebench.tune import episode_steps

    params = ApproachParams.from_json(approach) if approach else ApproachParams()
    return [m for seed in tqdm(seeds, desc="vines", unit="vine", file=sys.stderr)
            for _, info in episode_steps(params, seed) for m in info["attempt"].get("motions") or []]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--seeds", help="A:B: the small generated vines of seeds A to B-1")
    src.add_argument("--runs", type=Path, nargs="+", help="trial folders (results.json files under them)")
    ap.add_argument("--approach", type=Path, default=None, help="approach parameters file (with --seeds)")
    ap.add_argument("--out", type=Path, default=None, help="write the table as JSON")
    args = ap.parse_args()
    if args.seeds:
        from vinebench.io import parse_seed_range

        motions = motions_of_seeds(parse_seed_range(args.seeds), args.approach)
    else:
        motions = motions_of_runs(args.runs)
    table = summarize(motions)
    print(f"{'phase':<11} {'motions':>7} {'time [s]':>9} {'bound [s]':>9} {'mean ratio':>10} {'pooled':>7}")
    for phase, row in table.items():
        print(f"{phase:<11} {row['motions']:>7d} {row['mean_motion_time_s']:>9.3f} {row['mean_time_optimal_s']:>9.3f} "
              f"{row['mean_ratio']:>10.3f} {row['pooled_ratio']:>7.3f}")
    if args.out:
        from vinebench.io import write_json

        write_json(args.out, {"source": args.seeds or [str(d) for d in args.runs],
                              "approach": str(args.approach) if args.approach else None, "phases": table})


if __name__ == "__main__":
    main()
