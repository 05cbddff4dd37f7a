"""Several trial runs taken together: cut_success_rate per set of vines and over all of them.

    python benchmarks/pool_trials.py SET [SET ...] [--target 0.75] [--resamples 10000] [--seed 0]

Each SET is one folder or several, comma separated, holding ``results.json`` files
(``vinebench.trial/1``) at any depth, as ``benchmarks/compare_trials.py`` reads them: the folders of
``vinebench trials --out DIR`` or ``benchmarks/bench_trial.py --keep DIR``. A vine may be in one set only.

For each set and for all sets together it prints the vines, the mean of the trials' own
``metrics.cut_success_rate`` (each vine counts once, as ``bench_trial.py`` reports it), the pooled rate
(cuts made over ground-truth cuts), the damaging cuts, and a 95 % bootstrap interval of the mean
(vines resampled with replacement, ``--resamples`` times, from a generator seeded ``--seed`` for each
line, so a set's interval does not depend on the sets listed with it). One cut
on a vine of 10 to 20 ground-truth cuts moves a 20-vine mean by 0.0025 to 0.005, so a set's mean is
only as sure as its interval says. With ``--target`` each line says whether its mean meets it.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from compare_trials import USAGE_EXIT, CompareError, load_runs


def vine_figures(doc: dict[str, Any]) -> tuple[float, int, int, int]:
    """(cut_success_rate, cuts succeeded, ground-truth cuts, damaging cuts) of one trial, from its metrics."""
    m = doc.get("metrics")
    keys = ("cut_success_rate", "cuts_succeeded", "gt_cuts", "damaging_cuts")
    if not isinstance(m, dict) or any(k not in m for k in keys):
        raise CompareError(f"{doc.get('_path', 'a results.json')}: no metrics.{'/'.join(keys)}")
    return float(m["cut_success_rate"]), int(m["cuts_succeeded"]), int(m["gt_cuts"]), int(m["damaging_cuts"])


def summarize(docs: list[dict[str, Any]], rng: np.random.Generator, resamples: int) -> dict[str, Any]:
    """Mean and pooled cut_success_rate of some trials, damaging cuts, and the mean's 95 % bootstrap interval."""
    figures = np.array([vine_figures(d) for d in docs], float)
    rates = figures[:, 0]
    means = rates[rng.integers(0, len(rates), size=(resamples, len(rates)))].mean(axis=1)
    succeeded, gt_cuts = int(figures[:, 1].sum()), int(figures[:, 2].sum())
    return {
        "vines": len(docs),
        "mean": float(rates.mean()),
        "succeeded": succeeded,
        "gt_cuts": gt_cuts,
        "pooled": succeeded / gt_cuts if gt_cuts else 1.0,
        "damaging": int(figures[:, 3].sum()),
        "interval": [float(v) for v in np.percentile(means, [2.5, 97.5])],
    }


def line(name: str, s: dict[str, Any], target: float | None) -> str:
    lo, hi = s["interval"]
    text = (f"{name}: {s['vines']} vines, mean {s['mean']:.4f} (95 % {lo:.3f}-{hi:.3f}), "
            f"pooled {s['succeeded']} / {s['gt_cuts']} ({s['pooled']:.4f}), damaging {s['damaging']}")
    if target is not None:
        text += f", target {target:g} {'met' if s['mean'] >= target else 'not met'}"
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sets", nargs="+", help="each: folder(s) of one set's results.json files, comma separated")
    ap.add_argument("--target", type=float, default=None, help="a cut_success_rate each mean is held against")
    ap.add_argument("--resamples", type=int, default=10000, help="bootstrap resamples of the vines (default 10000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the bootstrap's generator (default 0)")
    args = ap.parse_args(argv)
    try:
        if args.resamples < 1:
            raise CompareError(f"--resamples {args.resamples}: expected at least 1")
        runs = [load_runs(s) for s in args.sets]
        seen: dict[Any, str] = {}
        for name, run in zip(args.sets, runs):
            for seed in run:
                if seed in seen:
                    raise CompareError(f"vine {seed} in two sets ({seen[seed]} and {name})")
                seen[seed] = name
        lines = [(name, list(run.values())) for name, run in zip(args.sets, runs)]
        if len(runs) > 1:
            lines.append(("all", [d for run in runs for d in run.values()]))
        summaries = [(name, summarize(docs, np.random.default_rng(args.seed), args.resamples)) for name, docs in lines]
    except CompareError as exc:
        print(f"pool_trials: {exc}", file=sys.stderr)
        return USAGE_EXIT
    for name, s in summaries:
        print(line(name, s, args.target))
    return 0


if __name__ == "__main__":
    sys.exit(main())
