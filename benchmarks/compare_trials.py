"""Two trial runs of the same vines, ground-truth cut by ground-truth cut: which cuts each one makes.

    python benchmarks/compare_trials.py DIR_A[,DIR...] DIR_B[,DIR...] [--names pipeline,ground_truth] [--verbose]

DIR_A and DIR_B (each one folder or several, comma separated) hold ``results.json`` files
(``vinebench.trial/1``) at any depth: the folders of ``vinebench trials --out DIR`` or of
``benchmarks/bench_trial.py --keep DIR`` (hidden folders, an interrupted run's unfinished trials, are
skipped). Vines found in both
are compared; every ground-truth cut of a vine is the same in both runs (the scoring lists them
from the vine alone), so they pair by position in ``scoring.gt``.

The usual pair is one run with the pipeline's targets and one with ``--targets ground_truth``
(exact pruning points): cuts that fail both ways are the execution's (collision, too thick, ...),
cuts that fail with the pipeline's targets alone are pruning's. Two runs of different code on the
same vines pair the same way. Prints the 2 x 2 table, the failure reasons of each cell and the
cuts made by either run.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path
from typing import Any

USAGE_EXIT = 2


class CompareError(ValueError):
    """Input that cannot be compared; the message names the folder or vine."""


def load_runs(folders: str) -> dict[int, dict[str, Any]]:
    """``results.json`` documents under the comma-separated ``folders``, by seed."""
    out: dict[int, dict[str, Any]] = {}
    paths = []
    for name in folders.split(","):
        folder = Path(name)
        if not folder.is_dir():
            raise CompareError(f"{folder}: no such folder")
        # hidden folders are unfinished trials (``.000012.tmp-*`` of an interrupted ``vinebench trials``)
        paths.extend(p for p in sorted(folder.rglob("results.json"))
                     if not any(part.startswith(".") for part in p.relative_to(folder).parts))
    for path in paths:
        try:
            doc = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise CompareError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
        if not isinstance(doc, dict) or doc.get("format") != "vinebench.trial/1" or "scoring" not in doc:
            raise CompareError(f"{path}: not a vinebench.trial/1 results file")
        seed = doc.get("seed")
        if seed in out:
            raise CompareError(f"{folders}: vine {seed} twice ({out[seed]['_path']} and {path})")
        out[seed] = {**doc, "_path": str(path)}
    if not out:
        raise CompareError(f"{folders}: no results.json under it")
    return out


def pair_cuts(a: dict[int, dict], b: dict[int, dict]) -> list[tuple[int, dict, dict]]:
    """(seed, ground-truth cut scored in A, the same cut scored in B) for every vine in both."""
    pairs = []
    for seed in sorted(set(a) & set(b), key=lambda s: (s is None, s)):
        ga, gb = a[seed]["scoring"]["gt"], b[seed]["scoring"]["gt"]
        if len(ga) != len(gb) or any(x["organ"] != y["organ"] for x, y in zip(ga, gb)):
            raise CompareError(f"vine {seed}: the two runs list different ground-truth cuts (different vines or generators)")
        pairs.extend((seed, x, y) for x, y in zip(ga, gb))
    return pairs


def tabulate(pairs: list[tuple[int, dict, dict]]) -> dict[str, Any]:
    """Counts of the 2 x 2 table and the failure reasons of each cell (A's reason where A failed, else B's)."""
    cells = {(True, True): "both", (True, False): "a_only", (False, True): "b_only", (False, False): "neither"}
    counts = collections.Counter()
    reasons: dict[str, collections.Counter] = {k: collections.Counter() for k in ("neither_a", "neither_b", "a_only", "b_only")}
    for _, x, y in pairs:
        cell = cells[(bool(x["success"]), bool(y["success"]))]
        counts[cell] += 1
        if cell == "neither":
            reasons["neither_a"][x["reason"]] += 1
            reasons["neither_b"][y["reason"]] += 1
        elif cell == "a_only":
            reasons["a_only"][y["reason"]] += 1  # B's failures where A made the cut
        elif cell == "b_only":
            reasons["b_only"][x["reason"]] += 1
    return {"cuts": len(pairs), "counts": dict(counts), "reasons": {k: dict(v.most_common()) for k, v in reasons.items()}}


def report(table: dict[str, Any], names: tuple[str, str], vines: int) -> str:
    a, b = names
    c = table["counts"]
    n = table["cuts"]
    made_a = c.get("both", 0) + c.get("a_only", 0)
    made_b = c.get("both", 0) + c.get("b_only", 0)
    either = n - c.get("neither", 0)
    r = table["reasons"]
    lines = [
        f"{vines} vines, {n} ground-truth cuts",
        f"made, pooled: {a} {made_a} / {n} ({made_a / n:.3f}); {b} {made_b} / {n} ({made_b / n:.3f}); "
        f"either: {either} / {n} ({either / n:.3f})",
        f"| | {b} made | {b} failed |",
        "|---|---|---|",
        f"| {a} made | {c.get('both', 0)} | {c.get('a_only', 0)} |",
        f"| {a} failed | {c.get('b_only', 0)} | {c.get('neither', 0)} |",
        f"failed both ways, {a}'s reasons: {r['neither_a']}",
        f"failed both ways, {b}'s reasons: {r['neither_b']}",
        f"made by {a} only, {b}'s reasons: {r['a_only']}",
        f"made by {b} only, {a}'s reasons: {r['b_only']}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="folder(s) of run A's results.json files, comma separated")
    ap.add_argument("b", help="folder(s) of run B's results.json files, comma separated")
    ap.add_argument("--names", default="A,B", help="the two runs' names in the report, comma separated")
    ap.add_argument("--verbose", action="store_true", help="list every cut that the two runs score differently")
    args = ap.parse_args(argv)
    names = tuple(args.names.split(","))
    try:
        if len(names) != 2 or not all(names):
            raise CompareError(f"--names {args.names!r}: expected two names, comma separated")
        a, b = load_runs(args.a), load_runs(args.b)
        pairs = pair_cuts(a, b)
        if not pairs:
            raise CompareError(f"{args.a} and {args.b}: no vine in both")
    except CompareError as exc:
        print(f"compare_trials: {exc}", file=sys.stderr)
        return USAGE_EXIT
    vines = len({s for s, _, _ in pairs})
    print(report(tabulate(pairs), names, vines))
    if args.verbose:
        for seed, x, y in pairs:
            if bool(x["success"]) != bool(y["success"]):
                print(f"vine {seed} organ {x['organ']}: {names[0]} {x['reason'] or 'made'} {x.get('detail') or ''}"
                      f" | {names[1]} {y['reason'] or 'made'} {y.get('detail') or ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
