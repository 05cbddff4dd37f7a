"""Every shipped tool on the same vines, the arm working from one side and with both sides' views.

    python benchmarks/compare_tools.py --seeds A:B [--targets pipeline|ground_truth] [--workers N]
                                       [--sets [A+B+...] ...] [--out FILE.json] [--work DIR]

For each tool of ``vinebench tools``, then each tool set of ``--sets`` (``--tool A+B+...``: the arm
carries A, a tool changer the others; default one set, the default tool then the other shipped tools;
``--sets`` alone: none), and each of ``--sides one`` and ``--sides both``, runs the trials of
the generated vines A..B-1 (``vinebench.runner.run_trials``, oracle perception, the pipeline's cuts or,
with ``--targets ground_truth``, the exact ones) into ``DIR/<tool>-<sides>`` (``--work``, default a
temporary folder; an existing run there is resumed), then prints one row per tool and sides: the mean
cut_success_rate and cut_success_rate_within_tool over the vines, the totals of collisions, beyond_tool
cuts (left for hand), damaging cuts and limit violations, the refusals where every cut pose collides per
100 ground-truth cuts, and the mean simulated time per cut. ``--out`` writes the same table as JSON
(``vinebench.compare_tools/1``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from control.tool_spec import DEFAULT_TOOL, TOOL_SET_SEP, ToolError, load_tool_set, shipped_tools  # noqa: E402
from vinebench.io import parse_seed_range, write_json  # noqa: E402
from vinebench.runner import run_trials, trial_dir  # noqa: E402
from vinebench.trial import tool_options, trial_for_seed  # noqa: E402

FORMAT = "vinebench.compare_tools/1"
SIDES = ("one", "both")
COLUMNS = ("tool", "sides", "vines", "cut_success_rate", "cut_success_rate_within_tool", "collisions",
           "beyond_tool", "every_pose_collides_per_100", "time_per_cut_s", "damaging_cuts", "limit_violations")
#: the planner's refusal when no cut pose of a target is clear (control.planner.Planner.plan_at)
EVERY_POSE_COLLIDES = "every reachable cut pose collides"


def _mean(values: list) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return round(sum(vals) / len(vals), 4) if vals else None


def row(tool: str, sides: str, run: Path, seeds: list[int]) -> dict:
    """One table row from the run's results.json files."""
    results = [json.loads((trial_dir(run, s) / "results.json").read_text()) for s in seeds]
    metrics = [r["metrics"] for r in results]
    # a target every side refused so: its record keeps the first refusal and says the other side's in retry
    hemmed = sum(1 for r in results for a in r["execution"]
                 if a["status"] == "refused" and EVERY_POSE_COLLIDES in (a.get("detail") or "")
                 and (a.get("retry") is None or EVERY_POSE_COLLIDES in a["retry"]))
    gt = sum(m["gt_cuts"] for m in metrics)
    return {"tool": tool, "sides": sides, "vines": len(metrics),
            "cut_success_rate": _mean([m["cut_success_rate"] for m in metrics]),
            "cut_success_rate_within_tool": _mean([m.get("cut_success_rate_within_tool") for m in metrics]),
            "collisions": sum(m["collisions"] for m in metrics),
            "beyond_tool": sum(m.get("left_for_hand", 0) for m in metrics),
            "every_pose_collides_per_100": round(100.0 * hemmed / gt, 2) if gt else None,
            "time_per_cut_s": _mean([m["time_per_cut_s"] for m in metrics]),
            "damaging_cuts": sum(m["damaging_cuts"] for m in metrics),
            "limit_violations": sum(m.get("limit_violations", 0) for m in metrics)}


def format_rows(rows: list[dict]) -> str:
    def cell(v) -> str:
        return "-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)

    table = [COLUMNS] + [tuple(cell(r[c]) for c in COLUMNS) for r in rows]
    widths = [max(len(line[i]) for line in table) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(v.ljust(w) for v, w in zip(line, widths)).rstrip() for line in table)


def default_sets() -> list[str]:
    """The default ``--sets``: one set, the default tool first, then the other shipped tools by name."""
    return [TOOL_SET_SEP.join([DEFAULT_TOOL] + [t for t in shipped_tools() if t != DEFAULT_TOOL])]


def compare(seeds: list[int], work: Path, workers: int = 1, targets: str = "pipeline",
            sets: list[str] = ()) -> list[dict]:
    """Run every shipped tool, then every tool set of ``sets``, with each of :data:`SIDES` on ``seeds`` under
    ``work``; the table's rows."""
    rows = []
    for tool in [*shipped_tools(), *sets]:
        tools = load_tool_set(tool)
        for sides in SIDES:
            options = {"perception": "oracle", "robot": "panda", "targets": targets, **tool_options(tools)}
            if sides != "one":
                options["sides"] = sides
            run = work / f"{tool}-{sides}"
            run_trials(seeds, run, trial_for_seed, options=options, workers=workers, resume=run.is_dir(),
                       progress=False)
            rows.append(row(tool, sides, run, seeds))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", required=True, help="vine seeds A:B (B excluded)")
    ap.add_argument("--targets", choices=("pipeline", "ground_truth"), default="pipeline",
                    help="the pipeline's pruning points (default) or the exact ones (the robot alone)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    ap.add_argument("--work", type=Path, default=None, help="folder for the trial runs (default: a temporary one)")
    ap.add_argument("--sets", nargs="*", default=None, metavar="A+B+...",
                    help=f"tool sets to run after the single tools (default: {' '.join(default_sets())}; "
                         "--sets alone: none)")
    args = ap.parse_args()
    seeds = list(parse_seed_range(args.seeds))
    sets = default_sets() if args.sets is None else args.sets
    for text in sets:
        try:
            load_tool_set(text)
        except ToolError as exc:
            print(f"compare_tools: --sets: {exc}", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory() as tmp:
        rows = compare(seeds, args.work or Path(tmp), args.workers, args.targets, sets)
    print(format_rows(rows))
    if args.out is not None:
        write_json(args.out, {"format": FORMAT, "seeds": seeds, "targets": args.targets, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
