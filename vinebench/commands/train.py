"""``vinebench train``: train the learned organ segmenter on a ``vinebench dataset`` folder."""

from __future__ import annotations

import sys
from pathlib import Path

from vinebench.errors import UsageError


#: The network's output stride (px): perception.learned.model.CROP_MULTIPLE_PX, kept here so --help needs no torch.
CROP_MULTIPLE_PX = 32


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train the learned organ segmenter (OrganNet) on a dataset folder",
                       description="Train OrganNet on DIR/train.json; resumes from <out>.ckpt when it exists. "
                                   "Writes the weights to --out and the loss log to <out stem>.log.jsonl.")
    p.add_argument("--data", type=Path, required=True, help="folder written by `vinebench dataset`")
    p.add_argument("--out", type=Path, required=True, help="weights file to write, e.g. organs.pt")
    p.add_argument("--split", choices=("train", "val"), default="train", help="split to train on (default train)")
    p.add_argument("--steps", type=int, default=3000, help="optimizer steps (default 3000)")
    p.add_argument("--batch", type=int, default=8, help="crops per step (default 8)")
    p.add_argument("--crop", type=int, default=256,
                   help=f"square crop side in px, a positive multiple of {CROP_MULTIPLE_PX} (the network's stride; default 256)")
    p.add_argument("--lr", type=float, default=3e-3, help="peak learning rate, in (0, 1] (default 3e-3)")
    p.add_argument("--seed", type=int, default=0, help="seed of initialization and data sampling (default 0)")
    p.add_argument("--checkpoint-every", type=int, default=100, help="steps between checkpoints (default 100)")
    p.add_argument("--no-resume", action="store_true", help="ignore an existing checkpoint and start afresh")
    p.add_argument("--init", type=Path, default=None, help="weights file to start from (fine-tuning), e.g. the shipped organs.pt")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda (default auto)")
    p.add_argument("--threads", type=int, default=2, help="CPU threads for torch (default 2)")
    p.set_defaults(func=run)


def run(args) -> int:
    import torch

    from perception.io import FrameError
    from perception.learned.segmenter import pick_device
    from perception.learned.train import TrainConfig, train

    if not args.data.is_dir():
        raise UsageError(f"--data {args.data}: not a folder (write one with `vinebench dataset --seeds A:B --out DIR`)")
    from vinebench.io import check_output_file, check_seed

    if args.out.suffix != ".pt":
        raise UsageError(f"--out {args.out}: weights files end in .pt")
    check_output_file(args.out)
    if args.crop <= 0 or args.crop % CROP_MULTIPLE_PX:
        raise UsageError(f"--crop {args.crop}: must be a positive multiple of {CROP_MULTIPLE_PX} px")
    for name in ("steps", "batch", "checkpoint_every", "threads"):
        if getattr(args, name) <= 0:
            raise UsageError(f"--{name.replace('_', '-')} {getattr(args, name)}: must be positive")
    check_seed(args.seed)
    if not 0.0 < args.lr <= 1.0:
        raise UsageError(f"--lr {args.lr}: expected a learning rate in (0, 1]")
    torch.set_num_threads(args.threads)
    try:
        device = pick_device(args.device)
    except ValueError as exc:
        raise UsageError(f"--device {exc}") from None
    cfg = TrainConfig(steps=args.steps, batch=args.batch, crop=args.crop, lr=args.lr, seed=args.seed,
                      checkpoint_every=args.checkpoint_every)
    try:
        summary = train(args.data, args.out, cfg, device=device, resume=not args.no_resume, split=args.split,
                        init=args.init)
    except (FrameError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {summary['weights']} ({summary['steps']} steps, {summary['elapsed_s']:.0f} s, "
          f"{summary['parameters']} parameters)", file=sys.stderr)
    return 0
