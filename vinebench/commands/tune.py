"""``vinebench tune``: tune the approach parameters (Optuna, embedded; or Ray Tune with Optuna's sampler)."""

from __future__ import annotations

from pathlib import Path

from vinebench.io import add_force


def add_parser(sub) -> None:
    p = sub.add_parser("tune", help="tune approach trajectories: the fastest cuts that keep the defaults' success on the same vines "
                                    "(best_params.json for trial --approach, study.png, report.html)")
    p.add_argument("--trials", type=int, required=True,
                   help="trials to add to the study (a second call continues it; 0 with --holdout: only the check)")
    p.add_argument("--seeds", required=True, help="A:B tunes on the small generated vines of seeds A to B-1")
    p.add_argument("--storage", default=None, help="Optuna storage URL (default sqlite:///OUT/study.db)")
    p.add_argument("--backend", choices=("optuna", "ray"), default="optuna",
                   help="optuna: in this process (default); ray: Ray Tune with Optuna's sampler (pip install '.[ray]')")
    p.add_argument("--workers", type=int, default=None,
                   help="concurrent trials: worker processes on the study's storage (optuna, default 1) "
                        "or Ray Tune trials (ray, default 2)")
    p.add_argument("--success-tolerance", type=float, default=None,
                   help="largest mean cut_success_rate deficit against the defaults, paired on the same vines, "
                        "that a feasible trial may have (default: vinebench.tune.SUCCESS_TOLERANCE, see "
                        "docs/tuning.md); fixed for the study")
    p.add_argument("--objective", choices=("time", "pareto"), default=None,
                   help="time: minimize time per cut under the feasibility constraints (default for a new study); "
                        "pareto: maximize cut success and minimize time per cut; fixed for the study")
    p.add_argument("--holdout", default=None,
                   help="A:B after the search, run the pick and the defaults on seeds A to B-1 (not the study's): "
                        "holdout.json, holdout.png, report.html")
    p.add_argument("--holdout-vines", choices=("small", "full"), default="small",
                   help="what the held-out check runs: small, the study's per-cut episodes on small vines (default); "
                        "full, whole cut trials of the generated vines as vinebench trials runs them (exact masks)")
    p.add_argument("--ray-address", default=None, help="Ray cluster address for --backend ray (default: start Ray here)")
    p.add_argument("--robot", default="panda", help="example-robot-data arm (default panda)")
    p.add_argument("--sampler-seed", type=int, default=0, help="seed of Optuna's TPE sampler (default 0)")
    p.add_argument("--out", type=Path, required=True,
                   help="study folder: study.db, best_params.json, study.json, study.png, report.html "
                        "(an existing study continues; "
                        "a non-empty folder that is not one is refused)")
    add_force(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from vinebench.errors import UsageError
    from vinebench.io import parse_seed_range
    from vinebench.trial import check_options
    from vinebench.tune import SUCCESS_TOLERANCE, run_study

    seeds = parse_seed_range(args.seeds)
    holdout = parse_seed_range(args.holdout, "--holdout") if args.holdout is not None else None
    check_options({"robot": args.robot})
    if args.sampler_seed < 0:
        raise UsageError(f"--sampler-seed {args.sampler_seed}: seeds are non-negative")
    if args.backend == "ray":
        from vinebench.distributed import require_ray

        require_ray()
    workers = args.workers if args.workers is not None else (2 if args.backend == "ray" else 1)
    tolerance = SUCCESS_TOLERANCE if args.success_tolerance is None else args.success_tolerance
    summary = run_study(args.trials, seeds, args.out, storage=args.storage, robot=args.robot, backend=args.backend,
                        workers=workers, address=args.ray_address, sampler_seed=args.sampler_seed,
                        tolerance=tolerance, holdout=holdout, objective_mode=args.objective, force=args.force,
                        holdout_vines=args.holdout_vines)
    best, default = summary["best"], summary["default"]
    print(f"{summary['trials_complete']} trials complete ({summary['trials_feasible']} feasible), "
          f"{summary['trials_pruned']} pruned: pick (trial {best['trial']}"
          f"{', the defaults' if best['is_default'] else ''}) cut success {best['cut_success_rate']:.3f}, "
          f"{best['time_per_cut_s']:.2f} s/cut simulated; defaults {default['cut_success_rate']:.3f}, "
          f"{default['time_per_cut_s']:.2f} s/cut")
    if "holdout" in summary:
        from vinebench.holdout import summary_line

        print(summary_line(summary["holdout"]))
    print(f"best parameters: {args.out / 'best_params.json'}  report: {args.out / 'report.html'}")
    return 0
