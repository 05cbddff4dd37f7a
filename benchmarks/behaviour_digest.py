"""A digest of trial results for checking that a change leaves the behaviour as it was.

    python benchmarks/behaviour_digest.py --seeds 0:20 [--perception oracle,learned] [--workers 2] --out before.json
    python benchmarks/behaviour_digest.py --compare before.json after.json [--added KEY ...]

The first form runs ``vinebench trials`` for every perception listed on the seeds (Panda, the pipeline's
targets) and writes, for each trial, its ``results.json`` with every wall-clock figure removed (keys naming
``wall`` or ``timings``: they measure this machine, not the behaviour) and the sha256 of that document in
canonical form. The second form compares two digests trial by trial and prints, for each trial that differs,
the first paths where the documents part; it exits 0 when every trial is identical, 1 otherwise, 2 on bad input.
``--added KEY`` (a top-level key of results.json, or a dotted path such as ``policy.fuse_distance_m``)
names a key the change adds on purpose, a new record of a setting: it is dropped from the after
document wherever the before document lacks it, and every such drop is counted and printed, so a
new key cannot hide a changed value.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FORMAT = "vinebench.behaviour_digest/1"
#: Substrings of the keys dropped before hashing: wall-clock measurements.
VOLATILE = ("wall", "timings")


def strip_volatile(doc: Any) -> Any:
    """``doc`` without the keys that name :data:`VOLATILE` figures, at any depth."""
    if isinstance(doc, dict):
        return {k: strip_volatile(v) for k, v in doc.items() if not any(s in k for s in VOLATILE)}
    if isinstance(doc, list):
        return [strip_volatile(v) for v in doc]
    return doc


def canonical_sha256(doc: Any) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def differences(a: Any, b: Any, path: str = "", limit: int = 5) -> list[str]:
    """The first ``limit`` paths where ``a`` and ``b`` part."""
    out: list[str] = []

    def walk(x: Any, y: Any, p: str) -> None:
        if len(out) >= limit:
            return
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                if k not in x or k not in y:
                    out.append(f"{p}.{k}: only in {'after' if k not in x else 'before'}")
                else:
                    walk(x[k], y[k], f"{p}.{k}")
        elif isinstance(x, list) and isinstance(y, list):
            if len(x) != len(y):
                out.append(f"{p}: {len(x)} items before, {len(y)} after")
            for i, (u, v) in enumerate(zip(x, y)):
                walk(u, v, f"{p}[{i}]")
        elif x != y:
            out.append(f"{p}: {x!r} -> {y!r}")

    walk(a, b, path)
    return out


def run_digest(seeds: range, perceptions: list[str], workers: int, keep: Path | None) -> dict[str, Any]:
    from vinebench.runner import run_trials, trial_dir
    from vinebench.trial import trial_for_seed

    trials: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = keep if keep is not None else Path(tmp)
        for perception in perceptions:
            out = root / perception
            run_trials(seeds, out, trial_for_seed, options={"perception": perception, "robot": "panda",
                                                            "targets": "pipeline"},
                       workers=workers, resume=True)
            for seed in seeds:
                doc = strip_volatile(json.loads((trial_dir(out, seed) / "results.json").read_text()))
                trials[f"{perception}/{seed}"] = {"sha256": canonical_sha256(doc), "results": doc}
    return {"format": FORMAT, "seeds": [seeds.start, seeds.stop], "perceptions": perceptions, "trials": trials}


def drop_added(before: Any, after: Any, paths: list[str]) -> tuple[Any, int]:
    """``after`` without the keys at ``paths`` (dotted, from the document's top) that ``before`` lacks;
    and how many were dropped."""
    dropped = 0
    after = json.loads(json.dumps(after))
    for path in paths:
        *parents, last = path.split(".")
        x, y = before, after
        for k in parents:
            x, y = (x.get(k) if isinstance(x, dict) else None), (y.get(k) if isinstance(y, dict) else None)
        if isinstance(y, dict) and last in y and not (isinstance(x, dict) and last in x):
            del y[last]
            dropped += 1
    return after, dropped


def compare(a: dict[str, Any], b: dict[str, Any], added: list[str] | None = None) -> int:
    keys = sorted(set(a["trials"]) | set(b["trials"]))
    same = dropped = 0
    for key in keys:
        x, y = a["trials"].get(key), b["trials"].get(key)
        if x is not None and y is not None and added:
            doc, n = drop_added(x["results"], y["results"], added)
            dropped += n
            y = {"sha256": canonical_sha256(doc), "results": doc}
        if x is None or y is None:
            print(f"{key}: only in {'after' if x is None else 'before'}")
        elif x["sha256"] == y["sha256"]:
            same += 1
        else:
            print(f"{key}: differs")
            for line in differences(x["results"], y["results"]):
                print(f"    {line}")
    if added:
        print(f"added keys dropped before comparing: {dropped} ({', '.join(added)})")
    print(f"identical: {same} of {len(keys)} trials")
    return 0 if same == len(keys) else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0:20")
    ap.add_argument("--perception", default="oracle,learned", help="comma-separated: oracle, learned")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="keep the trial folders here (resumable)")
    ap.add_argument("--out", type=Path, help="digest JSON to write")
    ap.add_argument("--compare", type=Path, nargs=2, metavar=("BEFORE", "AFTER"))
    ap.add_argument("--added", nargs="+", default=[], metavar="KEY",
                    help="with --compare: keys the change adds on purpose (dotted paths), dropped where BEFORE lacks them")
    args = ap.parse_args()
    if args.compare is not None:
        try:
            a, b = (json.loads(p.read_text()) for p in args.compare)
        except (OSError, ValueError) as exc:
            print(f"behaviour_digest: error: {exc}", file=sys.stderr)
            return 2
        if a.get("format") != FORMAT or b.get("format") != FORMAT:
            print(f"behaviour_digest: error: both files must be {FORMAT} digests", file=sys.stderr)
            return 2
        return compare(a, b, args.added)
    from vinebench.errors import UsageError
    from vinebench.io import parse_seed_range, write_json

    if args.out is None:
        print("behaviour_digest: error: give --out FILE (or --compare BEFORE AFTER)", file=sys.stderr)
        return 2
    perceptions = [p for p in args.perception.split(",") if p]
    try:
        seeds = parse_seed_range(args.seeds)
        if not perceptions or set(perceptions) - {"oracle", "learned"}:
            raise UsageError(f"--perception {args.perception}: expected oracle and/or learned")
    except UsageError as exc:
        print(f"behaviour_digest: error: {exc}", file=sys.stderr)
        return 2
    digest = run_digest(seeds, perceptions, args.workers, args.keep)
    write_json(args.out, digest)
    print(f"wrote {args.out}: {len(digest['trials'])} trials; overall "
          f"{canonical_sha256({k: v['sha256'] for k, v in digest['trials'].items()})[:16]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
