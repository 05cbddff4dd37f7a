"""Cut-trial benchmark on generated vines (seeds not used by the tests): success, damage, time per cut, wall time.

    python benchmarks/bench_trial.py [--seeds 2000:2010] [--perception oracle] [--robot panda]

Runs the trials one after another in this process (wall times are per trial on
this machine, no parallel workers), prints the per-vine table, the failure
reasons over all vines and the issue-4 targets: cut_success_rate >= 0.90 and zero
damaging cuts with oracle perception, time_per_cut_s <= 6 s simulated, one trial
<= 60 s wall.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import platform
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from control.planner_params import PlannerParams, load_planner_params  # noqa: E402
from sim.robot import TOUCH  # noqa: E402
from vinebench.sim_execution import JAW_OTHERS  # noqa: E402
from vinebench.io import parse_seed_range  # noqa: E402
from vinebench.runner import format_table, run_trials, trial_dir  # noqa: E402
from vinebench.trial import trial_for_seed  # noqa: E402


def refusal_kind(attempt: dict) -> str:
    """A refusal's reason with the first words of its detail: what blocked it."""
    detail = str(attempt.get("detail", ""))
    if TOUCH in detail:
        name = detail.split(TOUCH, 1)[1].split()[0].rstrip(")").split("/")
        return f"{attempt['reason']}: touch {'vine' if name[0] == 'vine' else '/'.join(name[:2])}"
    if JAW_OTHERS in detail:
        return f"{attempt['reason']}: jaw"
    return f"{attempt['reason']}: {' '.join(detail.split()[:3])}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="2000:2010")
    ap.add_argument("--perception", default="oracle")
    ap.add_argument("--robot", default="panda")
    ap.add_argument("--targets", choices=("pipeline", "ground_truth"), default="pipeline",
                    help="cut the pruning points (default) or the exact ground-truth cuts (the robot's share alone)")
    ap.add_argument("--soft-depth", type=float, default=None,
                    help="m the planner lets the shear press into canes near the target (default 0: any contact collides)")
    ap.add_argument("--no-replan", action="store_true",
                    help="one plan only (no second pass for the targets refused as collision)")
    ap.add_argument("--removed-first", action="store_true",
                    help="per platform stop, cuts that remove more buds first (default: shortest joint travel)")
    ap.add_argument("--no-close-sweep", action="store_true",
                    help="the planner does not check the moving blade's closing sweep at the cut pose")
    ap.add_argument("--verbose", action="store_true",
                    help="print every failed ground-truth cut (reason, detail) and every damaging cut")
    ap.add_argument("--views", default="auto", help="pruning views: auto (row views) or a number (1 = whole vine)")
    ap.add_argument("--keep", type=Path, help="keep the trial folders here (default: a temporary folder)")
    ap.add_argument("--planner", type=Path, help="planner parameters, TOML or JSON (control.planner_params)")
    args = ap.parse_args()
    seeds = parse_seed_range(args.seeds)
    out = args.keep or Path(tempfile.mkdtemp(prefix="bench_trial_"))
    planner = load_planner_params(args.planner) if args.planner else PlannerParams()
    flags = {"soft_depth_m": args.soft_depth, "replan": False if args.no_replan else None,
             "removed_first": True if args.removed_first else None, "close_sweep": False if args.no_close_sweep else None}
    planner = dataclasses.replace(planner, **{k: v for k, v in flags.items() if v is not None})  # flags given win
    options = {"perception": args.perception, "robot": args.robot, "targets": args.targets,
               "views": args.views if args.views == "auto" else int(args.views)}
    if planner != PlannerParams():
        options["planner"] = planner.to_dict()
    summary = run_trials(seeds, out, trial_for_seed, options=options, resume=True)
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print(format_table(summary))
    reasons: collections.Counter = collections.Counter()
    stages: collections.defaultdict = collections.defaultdict(float)
    refusals: collections.Counter = collections.Counter()
    for s in seeds:
        r = json.loads((trial_dir(out, s) / "results.json").read_text())
        reasons.update(g["reason"] for g in r["scoring"]["gt"] if not g["success"])
        refusals.update(refusal_kind(a) for a in r["execution"] if a["status"] == "refused")
        if args.verbose:
            for g in r["scoring"]["gt"]:
                if not g["success"]:
                    w = g["window"]
                    print(f"  seed {s} organ {g['organ']} window [{w['s_min']:.4f}, {w['s_max']:.4f}] "
                          f"attempt {g.get('attempt')}: {g['reason']}"
                          f"{' (' + g['side'] + ')' if g.get('side') else ''}: {g.get('detail', '')}")
            for d in r["scoring"]["damaging"]:
                print(f"  seed {s} DAMAGING attempt {d['attempt']} organ {d['organ']} s {d['s']:.4f}: {d['why']}")
        for k, v in r["metrics"]["stage_wall_time_s"].items():
            stages[k] += v / len(seeds)
    t = summary["totals"]
    gt_total = sum(json.loads((trial_dir(out, s) / "results.json").read_text())["metrics"]["gt_cuts"] for s in seeds)
    print(f"ground-truth cuts: {gt_total}, succeeded {t['cuts_succeeded']} "
          f"(pooled success {t['cuts_succeeded'] / max(gt_total, 1):.3f}), failures: {dict(reasons.most_common())}")
    print(f"refusals by kind: {dict(refusals.most_common())}")
    print("mean wall time per stage (s): " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    m = summary["metrics"]
    print("targets: "
          f"cut_success_rate mean {m['cut_success_rate']['mean']:.3f} (>= 0.90), "
          f"damaging cuts {t['damaging_cuts']} (0), "
          f"time_per_cut_s max {m['time_per_cut_s']['max']:.2f} s (<= 6), "
          f"wall_time_s max {m['wall_time_s']['max']:.1f} s (<= 60)")
    print(f"trial folders: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
