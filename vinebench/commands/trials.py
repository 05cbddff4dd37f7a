"""``vinebench trials``: one cut trial per vine seed, a summary and a table."""

from __future__ import annotations

from pathlib import Path

from vinebench.api import MODEL_CHOICES
from vinebench.io import add_force, parse_seed_range


def add_parser(sub) -> None:
    p = sub.add_parser("trials", help="run cut trials on many generated vines; summary.json with means and spread")
    p.add_argument("--seeds", required=True, help="A:B runs vine seeds A to B-1")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--resume", action="store_true", help="keep finished vines in --out and run only the rest")
    p.add_argument("--perception", choices=("oracle", "learned"), default="oracle")
    p.add_argument("--robot", default="panda", help="example-robot-data arm (default panda)")
    p.add_argument("--approach", type=Path, default=None, help="approach parameters JSON (vinebench.approach/1)")
    p.add_argument("--approach-policy", type=Path, default=None, metavar="POLICY.zip",
                   help="drive each cut's approach with a learned policy of vinebench train-policy (its sha256 is "
                        "kept in options.json: a resumed run uses the same policy)")
    p.add_argument("--planner", type=Path, default=None,
                   help="planner parameters, TOML or JSON (vinebench.planner/1; docs/control.md)")
    p.add_argument("--targets", choices=("pipeline", "ground_truth"), default="pipeline",
                   help="cut the pipeline's pruning points (default) or the exact ones (measures the robot alone)")
    p.add_argument("--model", choices=MODEL_CHOICES, default="auto",
                   help="the plant model the cuts are decided on: 2d, 3d (the views fused in 3D) or auto (default: "
                        "3d with learned masks, 2d with exact ones; with --resume, the run's own)")
    p.add_argument("--sides", choices=("one", "both"), default="one",
                   help="row views from the arm's side of the row (one, default) or from both sides")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the trials as Ray tasks (pip install '.[ray]'): on this machine with --workers CPUs, "
                        "or on the cluster at ADDRESS")
    p.add_argument("--out", type=Path, required=True,
                   help="output folder (trials/NNNNNN/ per vine, summary.json); a non-empty folder that is not a "
                        "trials run is refused")
    from vinebench.commands.trial import add_tool

    add_tool(p)
    add_force(p)
    p.set_defaults(func=run)


def _model(args) -> str:
    """The run's plant model: ``--model``, where auto resolves by the masks; resuming with auto keeps the
    model the run was started with (options.json; none stored is 2d)."""
    import json

    from vinebench.api import resolve_model
    from vinebench.runner import OPTIONS_FILE

    saved = args.out / OPTIONS_FILE
    if args.model == "auto" and args.resume and saved.is_file():
        try:
            return json.loads(saved.read_text()).get("model", "2d")
        except (OSError, ValueError, AttributeError):
            pass  # an unreadable options.json is refused by the resume check itself
    return resolve_model(args.model, args.perception)


def run(args) -> int:
    from vinebench.errors import UsageError
    from vinebench.io import check_output_dir
    from vinebench.runner import RUN_FILES, format_table, run_trials
    from vinebench.trial import check_options, tool_options, trial_for_seed

    seeds = parse_seed_range(args.seeds)
    options = {"perception": args.perception, "robot": args.robot, "targets": args.targets}
    if args.sides != "one":
        options["sides"] = args.sides
    model = _model(args)
    if model != "2d":
        options["model"] = model
    from vinebench.commands.trial import load_tool_arg

    options.update(tool_options(load_tool_arg(args.tool)))
    check_options(options)
    if args.workers < 1:
        raise UsageError(f"--workers {args.workers}: need at least 1")
    check_output_dir(args.out, force=args.force, accept=RUN_FILES)
    if args.planner is not None:
        from vinebench.commands.trial import load_planner

        options["planner"] = load_planner(args.planner).to_dict()
    if args.approach is not None:
        from vinebench.approach import ApproachParams

        options["approach"] = ApproachParams.from_json(args.approach).to_dict()
    if args.approach_policy is not None:
        from vinebench.policy import load_policy

        options["approach_policy"] = load_policy(args.approach_policy, "--approach-policy").reference()
    if args.ray is not None:
        from vinebench.distributed import run_trials_ray

        summary = run_trials_ray(seeds, args.out, trial_for_seed, options=options, resume=args.resume,
                                 address=None if args.ray == "local" else args.ray, workers=args.workers,
                                 force=args.force)
    else:
        summary = run_trials(seeds, args.out, trial_for_seed, options=options, workers=args.workers, resume=args.resume,
                             force=args.force)
    print(format_table(summary))
    print(f"summary: {args.out / 'summary.json'}")
    return 0
