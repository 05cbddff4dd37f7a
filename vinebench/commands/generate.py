"""``vinebench generate``: write a procedural vine spec, or ``--check`` a hand-written one."""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from vinebench.errors import UsageError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "generate",
        help="write a procedural vine (vinebench.vine/1 JSON), or validate one with --check",
        description="Generate a seeded, deterministic cordon-trained spur-pruned vine, or validate a spec file. "
        "Style keys for --set are listed in docs/vine-spec.md.",
    )
    p.add_argument("--seed", type=int, help="random seed (non-negative integer)")
    p.add_argument("--style", default="cordon-spur", help="vine style (default: cordon-spur)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a style parameter, e.g. --set p_leaning=0.5 --set cordon_height_m=1.0,1.05 (repeatable)")
    p.add_argument("--out", type=Path, help="output spec file (.json), written atomically")
    p.add_argument("--check", type=Path, metavar="FILE", help="validate FILE and print a one-line summary instead of generating")
    p.set_defaults(func=run)


def _parse_overrides(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise UsageError(f"--set {item!r}: expected KEY=VALUE, e.g. --set p_leaning=0.5")
        out[key.strip()] = value
    return out


def summary(vine) -> str:
    """``1 main_cordon, 2 arm, 7 spur, 16 cane, 160 nodes``."""
    from sim.spec import ORGAN_TYPES

    counts = Counter(o.type for o in vine.organs)
    parts = [f"{counts[t]} {t}" for t in ORGAN_TYPES]
    return ", ".join(parts) + f", {sum(len(o.nodes) for o in vine.organs)} nodes"


def run(args: argparse.Namespace) -> int:
    from sim.generator import StyleError, generate
    from sim.spec import load_spec
    from vinebench.io import check_output_file, check_seed, write_text_output

    if args.check is not None:
        if args.seed is not None or args.out is not None or args.overrides:
            raise UsageError("--check FILE validates a file; do not combine it with --seed, --set or --out")
        vine = load_spec(args.check)
        print(f"{args.check}: valid vinebench.vine/1 '{vine.name}': {summary(vine)}")
        return 0
    if args.seed is None or args.out is None:
        raise UsageError("give --seed S and --out FILE (or --check FILE to validate a spec)")
    check_seed(args.seed)
    check_output_file(args.out)
    try:
        vine = generate(args.seed, args.style, _parse_overrides(args.overrides))
    except StyleError as exc:
        raise UsageError(f"--set/--style: {exc}") from None
    write_text_output(args.out, vine.to_json())
    print(f"wrote {args.out}: {summary(vine)} (seed {args.seed}, style {args.style})")
    return 0
