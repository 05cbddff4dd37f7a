"""Tuning and trial throughput.

1. Trials per hour of ``vinebench trials`` (vinebench.runner, full generated vines) with 1 and 2
   worker processes on the same seeds, and the speed-up.
2. A tuning run (``vinebench tune --holdout``, embedded Optuna) on training seeds, then the pick and the
   defaults on held-out seeds (vinebench.holdout: PruneVine-v0 episodes on the small generated vines):
   cut success rate, simulated time per cut and damaging cuts, with the paired differences and their
   bootstrap 95 % intervals (holdout.json).
3. Optionally (--ray) tuning trials per hour with Ray Tune at 1 and 2 concurrent trials.

Usage: python benchmarks/bench_tune.py [--trial-seeds 0:4] [--tune-trials 24] [--tune-seeds 0:4]
       [--holdout 100:110] [--workers 1] [--out DIR] [--skip-trials] [--ray]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from vinebench.io import parse_seed_range


def trials_per_hour(seeds: range, workers: int, root: Path) -> tuple[float, float]:
    from vinebench.runner import run_trials
    from vinebench.trial import trial_for_seed

    out = root / f"trials_w{workers}"
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    summary = run_trials(seeds, out, trial_for_seed, options={"perception": "oracle", "robot": "panda"},
                         workers=workers, progress=False)
    dt = time.perf_counter() - t0
    return 3600.0 * len(summary["finished"]) / dt, dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trial-seeds", default="0:4")
    ap.add_argument("--tune-trials", type=int, default=24)
    ap.add_argument("--tune-seeds", default="0:4")
    ap.add_argument("--holdout", default="100:110")
    ap.add_argument("--workers", type=int, default=1, help="tuning worker processes (default 1)")
    ap.add_argument("--out", type=Path, default=None, help="keep the study here (default: a temporary folder)")
    ap.add_argument("--skip-trials", action="store_true", help="skip part 1")
    ap.add_argument("--ray", action="store_true", help="also part 3")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_tune_"))
    try:
        if not args.skip_trials:
            seeds = parse_seed_range(args.trial_seeds)
            r1, t1 = trials_per_hour(seeds, 1, root)
            r2, t2 = trials_per_hour(seeds, 2, root)
            print(f"vinebench trials, seeds {args.trial_seeds}: 1 worker {r1:.0f} trials/h ({t1:.1f} s), "
                  f"2 workers {r2:.0f} trials/h ({t2:.1f} s), speed-up {r2 / r1:.2f}x")

        from vinebench.holdout import summary_line
        from vinebench.tune import run_study

        out = args.out or root / "study"
        t0 = time.perf_counter()
        summary = run_study(args.tune_trials, parse_seed_range(args.tune_seeds), out, workers=args.workers,
                            holdout=parse_seed_range(args.holdout, "--holdout"), progress=True)
        dt = time.perf_counter() - t0
        print(f"tune: {args.tune_trials} trials on seeds {args.tune_seeds} with {args.workers} worker(s) in {dt:.0f} s "
              f"(holdout {args.holdout} included; {summary['trials_complete']} complete, {summary['trials_pruned']} "
              f"pruned, {summary['trials_feasible']} feasible); picked trial {summary['best']['trial']}")
        print(summary_line(summary["holdout"]))
        best = summary["holdout"]["best"]["params"]
        print("tuned parameters:", json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                                               for k, v in best.items()}))
        if args.ray:
            from vinebench.distributed import init_ray

            init_ray(None, 2)
            for w in (1, 2):
                t0 = time.perf_counter()
                run_study(4, range(0, 1), root / f"ray_w{w}", backend="ray", workers=w, progress=False)
                dt = time.perf_counter() - t0
                print(f"tune --backend ray, {w} concurrent: {3600 * 4 / dt:.0f} tuning trials/h ({dt:.1f} s for 4)")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
