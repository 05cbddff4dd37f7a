"""``vinebench eval-policy``: a learned approach policy against the scripted approach on held-out episodes."""

from __future__ import annotations

from pathlib import Path

#: Default held-out vines: seeds no training or choice of vinebench's used.
DEFAULT_VINE_SEEDS = "9900:9940"


def add_parser(sub) -> None:
    p = sub.add_parser("eval-policy", help="score a train-policy policy against the scripted approach on held-out "
                                           "ApproachCut-v0 episodes: success, time to the cut, contact force")
    p.add_argument("--policy", type=Path, required=True, help="the policy file of vinebench train-policy (.zip)")
    p.add_argument("--vine-seeds", default=DEFAULT_VINE_SEEDS, metavar="A:B",
                   help=f"held-out small generated vines, seeds A to B-1 (default {DEFAULT_VINE_SEEDS})")
    p.add_argument("--episodes", type=int, default=100, help="episodes, each run by both controllers (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes' draw and the bootstrap (default 0)")
    p.add_argument("--out", type=Path, default=None, help="also write the evaluation as JSON (written atomically)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from vinebench.errors import UsageError
    from vinebench.eval_policy import evaluate, table
    from vinebench.io import check_output_file, check_seed, parse_seed_range, write_json
    from vinebench.policy import load_policy

    if args.episodes < 1:
        raise UsageError(f"--episodes {args.episodes}: run at least 1 episode")
    seeds = parse_seed_range(args.vine_seeds, "--vine-seeds")
    check_seed(args.seed)
    if args.out is not None:
        check_output_file(args.out, suffix=".json")
    policy = load_policy(args.policy)
    doc = evaluate(policy, seeds, args.episodes, args.seed, progress=not args.quiet)
    if args.out is not None:
        write_json(args.out, doc)
    print(f"{args.episodes} episodes on vines {seeds.start}:{seeds.stop}"
          + (f" ({doc['overlap_with_training']} of them training vines)" if doc["overlap_with_training"] else ""))
    print(table(doc))
    return 0
