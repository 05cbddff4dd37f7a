"""Where a trial's planning time goes: IK solves and their iterations, successful and failed.

    python benchmarks/bench_planning.py [--seed 6015] [--stall N]

Runs one oracle trial (``vinebench trial --seed S``) with its IK calls counted and prints the
planning stage's wall time, the time inside ``control.ik.solve_from``, and the
``control.ik.solve_pose`` calls and iterations, split by success. ``--stall N`` runs the planner's
cut-pose search with an IK stall test of N iterations instead of
``PlannerParams.cut_pose_stall_iter`` (the trial's ``--planner`` key). Wall times move by 20 % or more from run to run on this
shared 2-core machine; the iteration counts are exact and the same for the same seed.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import control.ik as ik  # noqa: E402
import control.planner as planner  # noqa: E402
from control.planner_params import PlannerParams  # noqa: E402
from vinebench.trial import trial_for_seed  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=6015, help="vine seed (6015: the longest planning of seeds 6000-6019)")
    ap.add_argument("--stall", type=int, default=None, help="IK stall test of the cut-pose search (default: the planner's)")
    args = ap.parse_args()
    if args.stall is not None:
        if args.stall < 1:
            print(f"--stall {args.stall}: must be at least 1", file=sys.stderr)
            return 2
    counts = {True: [0, 0], False: [0, 0]}  # success -> [calls, iterations]
    in_solve_from = [0.0]
    solve_pose, solve_from = ik.solve_pose, ik.solve_from

    def counted_pose(*a, **kw):
        res = solve_pose(*a, **kw)
        counts[res.success][0] += 1
        counts[res.success][1] += res.iterations
        return res

    def timed_from(*a, **kw):
        t0 = time.perf_counter()
        try:
            return solve_from(*a, **kw)
        finally:
            in_solve_from[0] += time.perf_counter() - t0

    ik.solve_pose, ik.solve_from = counted_pose, timed_from
    planner.solve_pose = counted_pose  # the planner's own pre-cut and draw-back solves
    with tempfile.TemporaryDirectory() as out:
        options = {} if args.stall is None else {"planner": {"cut_pose_stall_iter": args.stall}}
        doc = trial_for_seed(args.seed, Path(out), options)
    m = doc["metrics"]
    stall = PlannerParams.cut_pose_stall_iter if args.stall is None else args.stall
    print(f"seed {args.seed}, cut-pose IK stall test {stall} iterations")
    print(f"trial wall {m['wall_time_s']:.1f} s, planning {m['stage_wall_time_s']['planning']:.1f} s, "
          f"of which solve_from {in_solve_from[0]:.1f} s")
    for ok, name in ((True, "successful"), (False, "failed")):
        n, it = counts[ok]
        print(f"IK solves {name}: {n}, iterations {it}" + (f" ({it / n:.1f} each)" if n else ""))
    print(f"cut_success_rate {m['cut_success_rate']:.3f} ({m['cuts_succeeded']} / {m['gt_cuts']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
