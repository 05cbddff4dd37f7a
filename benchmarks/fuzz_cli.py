"""Fuzz the commands with mutated vine specs: ``generate --check``, then ``render``, ``prune`` and ``trial``.

    python benchmarks/fuzz_cli.py [--specs 10000] [--seed 0] [--render 300] [--prune 100] [--trial 30]
                                  [--jobs 1] [--out report.json] [--crashes DIR]

Writes ``--specs`` mutants of the minimal example of docs/vine-spec.md and of
``assets/vines/trial_small.json`` (``benchmarks/spec_mutants.py``, seeded by ``--seed``; one in
twenty is also mutated at the byte level), runs each through ``vinebench generate --check`` in this
process, and sends a seeded sample of the accepted ones through ``render``, ``prune`` and ``trial``,
each a subprocess (``python -m vinebench``) with a timeout, writing into a temporary folder.

Each run is one of: ``accepted`` (exit 0, and its JSON outputs hold no NaN or infinity), ``refused``
(exit 2 with one line on stderr and no traceback), ``crashed`` (anything else) or ``hung`` (past its
timeout). Prints the counts per stage, writes them with every crash to ``--out`` (JSON) and each
crashing input, with its stderr, to ``--crashes``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import io
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout, not an installed copy
sys.path.insert(0, str(Path(__file__).resolve().parent))

import spec_mutants  # noqa: E402

OUTCOMES = ("accepted", "refused", "crashed", "hung")
#: JSON outputs of each stage that must hold only finite numbers.
OUTPUTS = {"render": ("camera.json", "annotations.json"), "prune": ("pruning.json",), "trial": ("results.json",)}


def _strict_json(path: Path) -> str | None:
    """None when ``path`` is JSON with finite numbers only, else what is wrong."""
    def refuse(text: str):
        raise ValueError(f"{text} in {path.name}")

    try:
        json.loads(path.read_text(), parse_constant=refuse)
    except (OSError, ValueError) as exc:
        return str(exc)
    return None


def _classify(rc: int, stderr: str) -> str:
    if rc == 0 and "Traceback" not in stderr:
        return "accepted"
    if rc == 2 and "Traceback" not in stderr and stderr.count("\n") <= 1 and stderr.strip():
        return "refused"
    return "crashed"


class _Timeout(Exception):
    pass


def check(path: Path, timeout_s: float) -> tuple[str, str]:
    """``vinebench generate --check path`` in this process: (outcome, stderr)."""
    from vinebench.cli import main

    out, err = io.StringIO(), io.StringIO()

    def alarm(signum, frame):
        raise _Timeout

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(["generate", "--check", str(path)])
            except SystemExit as exc:
                rc = exc.code if isinstance(exc.code, int) else 1
    except _Timeout:
        return "hung", err.getvalue()
    except BaseException:  # noqa: BLE001 - any escape from main is a crash
        return "crashed", err.getvalue() + traceback.format_exc()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    return _classify(rc, err.getvalue()), err.getvalue()


def run_stage(stage: str, path: Path, timeout_s: float) -> tuple[str, str]:
    """``python -m vinebench <stage> --vine path --out TMP``: (outcome, stderr or reason)."""
    with tempfile.TemporaryDirectory(prefix=f"fuzz-{stage}-") as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "vinebench", stage, "--vine", str(path), "--out", str(out)]
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        try:
            p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout_s,
                               errors="replace")
        except subprocess.TimeoutExpired as exc:
            err = exc.stderr.decode(errors="replace") if isinstance(exc.stderr, bytes) else (exc.stderr or "")
            return "hung", err
        outcome = _classify(p.returncode, p.stderr)
        if outcome == "accepted":
            for name in OUTPUTS[stage]:
                bad = _strict_json(out / name)
                if bad:
                    return "crashed", f"exit 0 but {bad}"
        return outcome, (p.stderr if outcome != "crashed" else f"exit {p.returncode}\n{p.stderr}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--specs", type=int, default=10_000, help="mutants to check (default 10000)")
    ap.add_argument("--seed", type=int, default=0, help="mutation seed (default 0)")
    ap.add_argument("--render", type=int, default=300, help="accepted mutants sent through render (default 300)")
    ap.add_argument("--prune", type=int, default=100, help="accepted mutants sent through prune (default 100)")
    ap.add_argument("--trial", type=int, default=30, help="accepted mutants sent through trial (default 30)")
    ap.add_argument("--check-timeout", type=float, default=10.0, help="seconds per generate --check (default 10)")
    ap.add_argument("--render-timeout", type=float, default=60.0, help="seconds per render (default 60)")
    ap.add_argument("--prune-timeout", type=float, default=120.0, help="seconds per prune (default 120)")
    ap.add_argument("--trial-timeout", type=float, default=120.0, help="seconds per trial (default 120)")
    ap.add_argument("--jobs", type=int, default=1, help="render/prune/trial runs at once (default 1)")
    ap.add_argument("--out", type=Path, help="JSON report")
    ap.add_argument("--crashes", type=Path, help="folder for each crashing or hanging input and its stderr")
    args = ap.parse_args()
    sys.set_int_max_str_digits(0)  # mutants hold integers of thousands of digits

    started = time.perf_counter()
    rng = random.Random(args.seed)
    chooser = spec_mutants.RandomChooser(rng)
    bases = spec_mutants.base_specs()
    counts = {stage: Counter() for stage in ("check", "render", "prune", "trial")}
    seconds: dict[str, float] = {}
    refusals: Counter = Counter()
    crashes: list[dict] = []

    def record(stage: str, k: int, outcome: str, err: str, data: bytes) -> None:
        counts[stage][outcome] += 1
        if outcome in ("crashed", "hung"):
            entry = {"stage": stage, "mutant": k, "outcome": outcome,
                     "stderr_tail": err.strip().splitlines()[-1][:300] if err.strip() else ""}
            if args.crashes is not None:
                args.crashes.mkdir(parents=True, exist_ok=True)
                name = f"{stage}-{outcome}-{k:05d}"
                (args.crashes / f"{name}.json").write_bytes(data)
                (args.crashes / f"{name}.stderr.txt").write_text(err)
                entry["file"] = str(args.crashes / f"{name}.json")
            crashes.append(entry)

    with tempfile.TemporaryDirectory(prefix="fuzz-specs-") as tmp:
        folder = Path(tmp)
        accepted: list[tuple[int, Path]] = []
        t0 = time.perf_counter()
        for k in range(args.specs):
            data = spec_mutants.to_bytes(spec_mutants.mutate(chooser, bases[k % len(bases)]))
            if rng.random() < 0.05:
                data = spec_mutants.mutate_bytes(chooser, data)
            path = folder / f"mutant-{k:05d}.json"
            path.write_bytes(data)
            outcome, err = check(path, args.check_timeout)
            record("check", k, outcome, err, data)
            if outcome == "accepted":
                accepted.append((k, path))
            elif outcome == "refused":
                message = err.strip().split(f"{path}: ", 1)[-1]
                field = message.split("field '")[1].split("'")[0].split("[")[0] if "field '" in message else \
                    " ".join(message.split()[:3])  # a file-level refusal: "not UTF-8 text", "an integer of"
                refusals[field] += 1
        seconds["check"] = time.perf_counter() - t0
        print(f"check: {dict(counts['check'])} ({seconds['check']:.0f} s)", flush=True)

        for stage, n, timeout in (("render", args.render, args.render_timeout), ("prune", args.prune, args.prune_timeout),
                                  ("trial", args.trial, args.trial_timeout)):
            sample = rng.sample(accepted, min(n, len(accepted)))
            t0 = time.perf_counter()
            with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
                futures = {pool.submit(run_stage, stage, path, timeout): (k, path) for k, path in sample}
                for fut in concurrent.futures.as_completed(futures):
                    k, path = futures[fut]
                    outcome, err = fut.result()
                    record(stage, k, outcome, err, path.read_bytes())
            seconds[stage] = time.perf_counter() - t0
            print(f"{stage}: {dict(counts[stage])} ({seconds[stage]:.0f} s)", flush=True)

    report = {
        "command": " ".join(["python", "benchmarks/fuzz_cli.py", *sys.argv[1:]]),
        "seed": args.seed,
        "specs": args.specs,
        "stages": {stage: {**{o: counts[stage][o] for o in OUTCOMES}, "runs": sum(counts[stage].values()),
                           "seconds": round(seconds.get(stage, 0.0), 1)} for stage in counts},
        "refused_fields": dict(refusals.most_common()),
        "crashes": crashes,
        "seconds": round(time.perf_counter() - started, 1),
    }
    print(f"total {report['seconds']:.0f} s; crashed or hung: {len(crashes)}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
