"""``vinebench render (--seed S | --vine FILE) --out DIR [--width W --height H] [--no-noise]``.

Writes one RGB-D view with exact ground truth into DIR (atomically): rgb.png,
depth.png (16-bit mm, 0 = no data), instances.png (16-bit instance index),
annotations.json (COCO), camera.json and vine.json. See docs/camera.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vinebench.errors import UsageError
from vinebench.io import add_force, add_vine_source, check_output_dir, load_vine_source, output_dir


def add_size_args(p: argparse.ArgumentParser) -> None:
    """``--width``/``--height`` (px); unset means the spec's camera block, else 640 x 480."""
    from sim.camera import MAX_SIDE_PX

    p.add_argument("--width", type=int, default=None,
                   help=f"image width in px, 16 to {MAX_SIDE_PX}, with --height (default 640; 1280 with --height 720)")
    p.add_argument("--height", type=int, default=None, help=f"image height in px, 16 to {MAX_SIDE_PX} (default 480)")


def check_size_args(args: argparse.Namespace) -> tuple[int | None, int | None]:
    """Validate ``--width``/``--height``: both or neither, each a pixel count the camera accepts."""
    from sim.camera import check_size

    from sim.camera import MAX_SIDE_PX

    for name in ("width", "height"):
        v = getattr(args, name)
        if v is not None and not 16 <= v <= MAX_SIDE_PX:
            raise UsageError(f"--{name} {v}: expected a whole number of pixels from 16 to {MAX_SIDE_PX}")
    if (args.width is None) != (args.height is None):
        given = "--width" if args.width is not None else "--height"
        raise UsageError(f"{given} alone: --width and --height go together (e.g. --width 1280 --height 720)")
    if args.width is not None:
        try:
            check_size(args.width, args.height)
        except ValueError as exc:
            raise UsageError(f"--{exc}") from None
    return args.width, args.height


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="render one RGB-D view of a vine with exact instance ground truth",
                       description=__doc__.split("\n\n", 1)[1])
    add_vine_source(p)
    p.add_argument("--out", type=Path, required=True,
                   help="output folder, written atomically; an existing one is replaced only if vinebench wrote it")
    add_force(p)
    add_size_args(p)
    p.add_argument("--no-noise", action="store_true", help="exact depth rounded to mm (no sensor noise)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    width, height = check_size_args(args)
    check_output_dir(args.out, force=args.force)
    vine, seed = load_vine_source(args)
    from sim.render import render_vine, write_render

    result = render_vine(vine, np.random.default_rng(seed), width=width, height=height, noise=not args.no_noise)
    with output_dir(args.out, command="render", force=args.force) as tmp:
        write_render(result, tmp)
    n = len(result.coco["annotations"])
    print(f"wrote {args.out} ({result.camera.width}x{result.camera.height}, {n} instances)")
    return 0
