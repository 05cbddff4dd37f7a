"""``vinebench trial``: one cut trial on one vine; results.json, images, report.html [, video.mp4]."""

from __future__ import annotations

from pathlib import Path

from vinebench.api import MODEL_CHOICES
from vinebench.errors import UsageError
from vinebench.io import add_force, add_vine_source


def load_planner(path: Path | None):
    """``--planner FILE`` as :class:`control.planner_params.PlannerParams` (None: the defaults)."""
    from control.planner_params import PlannerParams, PlannerParamsError, load_planner_params

    if path is None:
        return PlannerParams()
    try:
        return load_planner_params(path)
    except PlannerParamsError as exc:
        raise UsageError(str(exc)) from None


def load_tool_arg(text: str):
    """``--tool NAME|FILE`` or ``--tool A+B+...`` as the tool set, a tuple of :class:`control.tool_spec.ToolSpec`
    with the mounted one first (a bad file or name: one line, exit status 2)."""
    from control.tool_spec import ToolError, load_tool_set

    try:
        return load_tool_set(text)
    except ToolError as exc:
        raise UsageError(str(exc)) from None


def add_tool(p) -> None:
    """The ``--tool`` option of the commands that run the arm."""
    from control.tool_spec import DEFAULT_TOOL, shipped_tools

    p.add_argument("--tool", default=DEFAULT_TOOL, metavar="NAME|FILE[+...]",
                   help=f"the cutting tool: a shipped one ({', '.join(shipped_tools())}; default {DEFAULT_TOOL}) or a "
                        "vinebench.tool/1 JSON file (docs/tools.md); A+B+...: a tool set, the arm carries A and a "
                        "tool changer the others, tried in order on what the tools before left")


def add_parser(sub) -> None:
    p = sub.add_parser("trial", help="run one cut trial: perception, pruning points, the arm cuts in MuJoCo, a score")
    add_vine_source(p)
    p.add_argument("--perception", choices=("oracle", "learned"), default="oracle",
                   help="instance masks from the renderer (oracle) or the learned segmenter")
    p.add_argument("--robot", default="panda", help="example-robot-data arm carrying the shear (panda, ur5)")
    p.add_argument("--targets", choices=("pipeline", "ground_truth"), default="pipeline",
                   help="cut the pipeline's pruning points (default) or the exact ones of the ground truth, "
                        "each with its window as its room (measures the robot alone)")
    p.add_argument("--video", action="store_true", help="also write video.mp4 of the arm at work")
    p.add_argument("--approach", type=Path, default=None,
                   help="approach parameters JSON (vinebench.approach/1, e.g. vinebench tune's best_params.json)")
    p.add_argument("--approach-policy", type=Path, default=None, metavar="POLICY.zip",
                   help="drive each cut's approach with a learned policy of vinebench train-policy "
                        "(pip install 'vinebench[rl]'; docs/howto/train-approach-policy.md)")
    p.add_argument("--planner", type=Path, default=None,
                   help="planner parameters, TOML or JSON (vinebench.planner/1; docs/control.md)")
    p.add_argument("--views", default="auto", metavar="N|auto",
                   help="pruning views: auto (default) = the platform camera's close views along the row; "
                        "1 = the single whole-vine view")
    p.add_argument("--model", choices=MODEL_CHOICES, default="auto",
                   help="the plant model the cuts are decided on: 2d (each view's own), 3d (the views fused into one "
                        "3D plant model) or auto (default: 3d with learned masks of several views, else 2d)")
    p.add_argument("--sides", choices=("one", "both"), default="one",
                   help="row views from the arm's side of the row (one, default) or from both sides; the arm works "
                        "from the y < 0 side")
    p.add_argument("--out", type=Path, required=True,
                   help="output folder, written atomically; an existing one is replaced only if vinebench wrote it")
    add_tool(p)
    add_force(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from vinebench.io import check_output_dir, load_vine_source, output_dir, write_json
    from vinebench.trial import check_options, run_trial

    check_options({"perception": args.perception, "robot": args.robot})
    from vinebench.approach import ApproachParams

    from vinebench.commands.prune import parse_views

    approach = ApproachParams.from_json(args.approach) if args.approach is not None else None
    planner = load_planner(args.planner)
    tool = load_tool_arg(args.tool)
    policy = None
    if args.approach_policy is not None:
        from vinebench.policy import load_policy

        policy = load_policy(args.approach_policy, "--approach-policy")
    n_views = parse_views(args.views)
    check_output_dir(args.out, force=args.force)
    vine, seed = load_vine_source(args)
    with output_dir(args.out, command="trial", force=args.force) as tmp:
        results = run_trial(vine, seed, tmp, perception=args.perception, robot=args.robot, video=args.video,
                            approach=approach, views="auto" if n_views is None else n_views, targets_from=args.targets,
                            planner=planner, sides=args.sides, model=args.model, tool=tool, approach_policy=policy)
        write_json(tmp / "results.json", results)
    m = results["metrics"]
    print(f"{vine.name}: cut success {m['cut_success_rate']:.2f} ({m['cuts_succeeded']}/{m['gt_cuts']}), "
          f"damaging {m['damaging_cuts']}, collisions {m['collisions']}, unreachable {m['unreachable']}, "
          f"{m['time_per_cut_s'] if m['time_per_cut_s'] is not None else '-'} s/cut simulated, wall {m['wall_time_s']:.1f} s")
    if results.get("tool_rack"):
        made = ", ".join(f"{name} {c['succeeded']}" for name, c in m["cuts_by_tool"].items())
        print(f"cuts made by tool: {made} ({m['tool_changes']} tool changes)")
    print(f"report: {args.out / 'report.html'}")
    return 0
