"""``vinebench train-policy``: train a learned approach policy on ApproachCut-v0 (the ``[rl]`` extra)."""

from __future__ import annotations

from pathlib import Path

#: Default training vines: development seeds, clear of the held-out sets (seeds from 9860 on).
DEFAULT_VINE_SEEDS = "0:40"


def add_parser(sub) -> None:
    from vinebench.policy import ALGOS, ENV_IDS

    p = sub.add_parser("train-policy", help="train an approach policy on ApproachCut-v0 with stable-baselines3 "
                                            "(pip install 'vinebench[rl]'); checkpoints and --resume")
    p.add_argument("--env", default=ENV_IDS[0], help=f"environment id (default {ENV_IDS[0]})")
    p.add_argument("--steps", type=int, required=True, help="environment steps to train in total (20 ms each)")
    p.add_argument("--out", type=Path, required=True,
                   help="the policy file (.zip), written at the end; checkpoints go to OUT.ckpt/ beside it")
    p.add_argument("--vine-seeds", default=DEFAULT_VINE_SEEDS, metavar="A:B",
                   help=f"train on the small generated vines of seeds A to B-1 (default {DEFAULT_VINE_SEEDS})")
    p.add_argument("--seed", type=int, default=0, help="seed of the run: network, exploration, episodes (default 0)")
    p.add_argument("--algo", choices=ALGOS, default="ppo", help="stable-baselines3 algorithm (default ppo)")
    p.add_argument("--residual", type=float, default=0.25, metavar="R",
                   help="learn a correction of R times [-1, 1] on the scripted approach's twist (default 0.25); "
                        "0 learns the twist from scratch")
    p.add_argument("--time-penalty", type=float, default=1.0, metavar="W",
                   help="reward shaping: minus W per simulated second of an episode (default 1.0; 0: the "
                        "environment's own reward)")
    p.add_argument("--checkpoint-every", type=int, default=10000, metavar="K",
                   help="write a checkpoint every K steps (default 10000)")
    p.add_argument("--select-on", default=None, metavar="A:B",
                   help="model selection: score every checkpoint on the development vines A to B-1 (apart from the "
                        "training and held-out vines) and keep the best as the policy (default: the last model)")
    p.add_argument("--select-episodes", type=int, default=40, metavar="K",
                   help="episodes per checkpoint score with --select-on (default 40)")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in OUT.ckpt/ to --steps")
    p.add_argument("--force", action="store_true",
                   help="start afresh even if OUT or OUT.ckpt/ exists (replaces the policy file and checkpoints)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    import math
    import shutil

    from vinebench.errors import UsageError
    from vinebench.io import check_output_file, check_seed, parse_seed_range
    from vinebench.policy import ENV_IDS, PolicySpec, require_sb3
    from vinebench.train_policy import checkpoint_dir, train

    require_sb3()
    if args.env not in ENV_IDS:
        raise UsageError(f"--env {args.env!r}: train-policy trains on {', '.join(ENV_IDS)}")
    if args.steps < 1:
        raise UsageError(f"--steps {args.steps}: train at least 1 step")
    if args.checkpoint_every < 1:
        raise UsageError(f"--checkpoint-every {args.checkpoint_every}: at least 1 step between checkpoints")
    if not 0.0 <= args.residual <= 1.0:
        raise UsageError(f"--residual {args.residual}: a scale in [0, 1]")
    if not (math.isfinite(args.time_penalty) and args.time_penalty >= 0):
        raise UsageError(f"--time-penalty {args.time_penalty}: a finite, non-negative penalty per second")
    seeds = parse_seed_range(args.vine_seeds, "--vine-seeds")
    select_on = parse_seed_range(args.select_on, "--select-on") if args.select_on is not None else None
    if args.select_episodes < 1:
        raise UsageError(f"--select-episodes {args.select_episodes}: at least 1 episode")
    check_seed(args.seed)
    out = check_output_file(args.out, suffix=".zip")
    ckpt = checkpoint_dir(out)
    if args.resume and args.force:
        raise UsageError("--resume and --force: choose one (continue the checkpoint, or start afresh)")
    if not args.resume and not args.force and (out.exists() or ckpt.exists()):
        raise UsageError(f"--out {out}: {'exists' if out.exists() else f'{ckpt} exists'}; "
                         "pass --resume to continue its checkpoint or --force to start afresh")
    if args.force and ckpt.exists():
        shutil.rmtree(ckpt)
    env_kwargs = {"weights": {"time": args.time_penalty}} if args.time_penalty else {}
    spec = PolicySpec(args.env, env_kwargs, (seeds.start, seeds.stop), args.algo, args.steps, args.seed, args.residual)
    summary = train(spec, out, checkpoint_every=args.checkpoint_every, resume=args.resume, progress=not args.quiet,
                    select_on=select_on, select_episodes=args.select_episodes)
    best = summary["selected"]
    print(f"{summary['steps']} steps ({args.algo}, vines {seeds.start}:{seeds.stop}"
          + (f", resumed at {summary['resumed_from']}" if summary["resumed_from"] else "")
          + f") in {summary['wall_s'] / 60:.1f} min: {out}  checkpoints: {summary['checkpoints']}")
    if best is not None:
        t = "-" if best["time_to_cut_s"] is None else f"{best['time_to_cut_s']:.2f} s"
        print(f"selected the model at {best['steps']} steps: success {best['success_rate']:.2f}, time to cut {t} "
              f"on {best['episodes']} episodes of vines {best['vine_seeds'][0]}:{best['vine_seeds'][1]}")
    return 0
