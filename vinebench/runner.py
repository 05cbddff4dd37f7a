"""Run one trial per vine seed, in parallel workers, resumable after any interruption.

Layout of ``--out DIR``::

    DIR/trials/000012/      one trial's folder (results.json, images, report.html),
                            written through :func:`vinebench.io.atomic_output_dir`,
                            so it appears whole (one rename) or not at all
    DIR/summary.json        recomputed from every finished trial's results.json
    DIR/options.json        the trial options of the run (perception, robot, targets, ...):
                            ``--resume`` with other options is refused, so one folder
                            never mixes trials of two settings
    DIR/.vinebench          marks the folder as a trials run (vinebench.io.MARKER); a
                            non-empty folder without it is refused unless ``force``

A trial folder that exists is finished: an interruption (kill -9 included) leaves
at most hidden ``.000012.tmp-*`` folders, which ``--resume`` removes and redoes;
Ctrl-C and SIGTERM stop the workers and remove them at once.
The summary is never the source of truth, so it cannot lose or double a vine.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import shutil
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, Callable, Iterable

from tqdm import tqdm

from vbcommon.files import InputError, read_json_file
from vinebench.errors import UsageError
from vinebench.io import check_output_dir, mark_dir, output_dir, write_json

SUMMARY_FORMAT = "vinebench.trials/1"
OPTIONS_FILE = "options.json"  # the run's trial options (prepare_out)

#: A trial function: (seed, output folder to fill, options) -> results dict.
TrialFn = Callable[[int, Path, dict], dict]

#: Metrics summarised across vines, in the order the terminal table shows them.
SUMMARY_METRICS: tuple[str, ...] = (
    "cut_success_rate", "cut_success_rate_within_tool", "cuts_attempted", "cuts_succeeded", "damaging_cuts",
    "collisions", "unreachable", "left_for_hand", "limit_violations", "sim_time_s", "time_per_cut_s", "wall_time_s",
)
#: Counts summed over the vines (summary.json's ``totals``).
SUMMARY_TOTALS: tuple[str, ...] = (
    "cuts_attempted", "cuts_succeeded", "damaging_cuts", "collisions", "unreachable", "left_for_hand",
    "limit_violations",
)


def trial_dir(out: Path, seed: int) -> Path:
    return out / "trials" / f"{seed:06d}"


def finished_seeds(out: Path) -> set[int]:
    """Seeds whose trial folder holds a readable results.json."""
    done = set()
    root = out / "trials"
    if not root.is_dir():
        return done
    for d in root.iterdir():
        if d.name.isdigit() and (d / "results.json").is_file():
            done.add(int(d.name))
    return done


def _remove_partial(out: Path) -> None:
    """Delete the temporary folders an interrupted run left (``.NNNNNN.tmp-*``, ``.NNNNNN.old-*``)."""
    root = out / "trials"
    if not root.is_dir():
        return
    for d in root.iterdir():
        if d.name.startswith(".") and (".tmp-" in d.name or ".old-" in d.name):
            shutil.rmtree(d, ignore_errors=True)


#: Files that mark a folder as a trials run even without vinebench.io.MARKER (runs written before it).
RUN_FILES: tuple[str, ...] = (OPTIONS_FILE, "summary.json")


def _brief(value: Any) -> str:
    """An option's value as the mismatch message names it: a document with a ``name`` (a tool) by its name,
    a list of them by their names, anything else as it is."""
    if isinstance(value, dict) and "name" in value:
        return repr(value["name"])
    if isinstance(value, list) and value and all(isinstance(v, dict) and "name" in v for v in value):
        return repr([v["name"] for v in value])
    return repr(value)


def prepare_out(out: Path, options: dict, resume: bool, force: bool = False) -> set[int]:
    """Check ``out`` for a run with ``options`` and return its finished seeds: a folder holding trials needs
    ``resume``, and those trials must have been run with the same options (``options.json``; folders from
    before it was written are taken as they are). Leftovers of an interrupted run are removed.

    A non-empty folder that is not a trials run (no marker, no :data:`RUN_FILES`) is refused; with ``force``
    its contents are deleted first."""
    check_output_dir(out, force=force, accept=RUN_FILES)
    if force and out.is_dir() and not resume:
        shutil.rmtree(out)
    done = finished_seeds(out)
    if done and not resume:
        raise UsageError(f"--out {out}: already holds {len(done)} finished trials; pass --resume to continue them or choose another folder")
    path = out / OPTIONS_FILE
    wanted = json.loads(json.dumps(options))  # as stored: tuples become lists
    if done and path.is_file():
        try:
            stored = read_json_file(path)
        except InputError as exc:
            sep = " is " if str(exc).startswith("not ") else ": "
            raise UsageError(f"--resume: {path}{sep}{exc}; delete it to resume with this run's options") from None
        if stored != wanted:
            diff = ", ".join(f"{k} {_brief(stored.get(k))} (now {_brief(wanted.get(k))})"
                             for k in sorted(set(stored) | set(wanted)) if stored.get(k) != wanted.get(k))
            raise UsageError(f"--resume: {out} holds trials run with other options: {diff}; "
                             f"run them again with those options or choose another folder")
    _remove_partial(out)
    out.mkdir(parents=True, exist_ok=True)
    mark_dir(out, "trials")
    write_json(path, wanted)
    return done


def _run_one(trial_fn: TrialFn, seed: int, out: Path, options: dict) -> tuple[int, dict]:
    with output_dir(trial_dir(out, seed), command="trial") as tmp:
        results = trial_fn(seed, tmp, options)
        write_json(tmp / "results.json", results)
    return seed, results


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """End a pool's workers now (a SIGTERM reaches only this process; their trials are abandoned)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        if proc.is_alive():
            proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def _stats(values: list[float]) -> dict[str, float | None]:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not vals:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    mean = sum(vals) / len(vals)
    var = sum((v - mean) ** 2 for v in vals) / len(vals)
    return {"mean": mean, "std": math.sqrt(var), "min": min(vals), "max": max(vals), "n": len(vals)}


def summarize(out: Path, seeds: Iterable[int]) -> dict[str, Any]:
    """Summary of the finished trials among ``seeds``, read from their results.json files."""
    rows = []
    for seed in sorted(set(seeds)):
        path = trial_dir(out, seed) / "results.json"
        if not path.is_file():
            continue
        metrics = json.loads(path.read_text()).get("metrics", {})
        rows.append({"seed": seed, **{k: metrics.get(k) for k in SUMMARY_METRICS}})
    totals = {k: sum(int(r[k] or 0) for r in rows) for k in SUMMARY_TOTALS}
    return {
        "format": SUMMARY_FORMAT,
        "seeds": sorted(set(seeds)),
        "finished": [r["seed"] for r in rows],
        "metrics": {k: _stats([r[k] for r in rows]) for k in SUMMARY_METRICS},
        "totals": totals,
        "vines": rows,
    }


def format_table(summary: dict[str, Any]) -> str:
    """A plain-text table: one row per vine, then mean / std / min / max."""
    cols = ("seed",) + SUMMARY_METRICS
    short = {"cut_success_rate": "success", "cut_success_rate_within_tool": "in_tool", "cuts_attempted": "tried",
             "cuts_succeeded": "cut_ok", "damaging_cuts": "damaging", "collisions": "collide", "unreachable": "unreach",
             "left_for_hand": "for_hand", "limit_violations": "limits",
             "sim_time_s": "sim_s", "time_per_cut_s": "s/cut", "wall_time_s": "wall_s"}
    head = [short.get(c, c) for c in cols]

    def fmt(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
        return str(v)

    lines = [[*head]]
    for r in summary["vines"]:
        lines.append([fmt(r[c]) for c in cols])
    for stat in ("mean", "std", "min", "max"):
        lines.append([stat] + [fmt(summary["metrics"][k][stat]) for k in SUMMARY_METRICS])
    widths = [max(len(row[i]) for row in lines) for i in range(len(cols))]
    text = ["  ".join(cell.rjust(w) for cell, w in zip(row, widths)) for row in lines]
    text.insert(1, "-" * len(text[0]))
    text.insert(len(summary["vines"]) + 2, "-" * len(text[0]))
    return "\n".join(text)


def run_trials(
    seeds: range | list[int],
    out: Path,
    trial_fn: TrialFn,
    *,
    options: dict | None = None,
    workers: int = 1,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Run ``trial_fn`` for every seed not yet finished, then write and return ``summary.json``.

    ``workers`` > 1 uses a process pool with the spawn start method (MuJoCo and
    torch are not fork-safe); ``trial_fn`` must then be a module-level function.
    Without ``resume``, an ``out`` that already holds trials is refused.
    """
    out = Path(out)
    options = dict(options or {})
    if workers < 1:
        raise UsageError(f"--workers {workers}: need at least 1")
    done = prepare_out(out, options, resume, force)
    todo = [s for s in seeds if s not in done]
    bar = tqdm(total=len(seeds), initial=len(seeds) - len(todo), desc="trials", unit="vine",
               file=sys.stderr, disable=not progress)
    try:
        if workers == 1 or len(todo) <= 1:
            for seed in todo:
                _run_one(trial_fn, seed, out, options)
                bar.update(1)
        else:
            ctx = multiprocessing.get_context("spawn")
            pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx)
            try:
                pending = {pool.submit(_run_one, trial_fn, s, out, options) for s in todo}
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        fut.result()  # a failed trial stops the run; finished vines stay on disk
                        bar.update(1)
            except BaseException:
                _stop_workers(pool)
                _remove_partial(out)
                raise
            pool.shutdown()
    finally:
        bar.close()
    summary = summarize(out, seeds)
    write_json(out / "summary.json", summary)
    return summary
