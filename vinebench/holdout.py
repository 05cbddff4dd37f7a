"""Held-out check of a tuning study: the picked parameters and the defaults on vines nothing was tuned on.

:func:`run_holdout` evaluates both parameter sets on the held-out seeds, vine by vine, as :data:`VINES`
says: ``small`` (the study's own evaluation, :func:`vinebench.tune.evaluate`, one ``PruneVine-v0``
episode per small vine) or ``full`` (:func:`evaluate_full_vine`: a whole cut trial of the generated vine
as ``vinebench trials`` runs it, exact masks and the pipeline's pruning points, one platform pass). Each
vine's record is cached in ``OUT/holdout/<key>/<seed>.json`` (key: a hash of the parameters, robot and
kind of vine) so an interrupted check resumes, and ``OUT/holdout.json`` (:data:`FORMAT`),
``OUT/holdout.png`` and ``OUT/report.html`` are written.

Figures per parameter set: the mean over vines of each vine's ``cut_success_rate``; the mean over
vines of each vine's ``time_per_cut_s`` (simulated seconds per executed cut) over the *timed*
vines, those where both sets executed at least one cut (:data:`TIME_RULE`), and the pooled time per
cut over all vines; damaging cuts (total). Paired differences (pick minus defaults, vine by vine)
with percentile bootstrap 95 % intervals over vines (:data:`RESAMPLES` resamples from a generator
seeded :data:`BOOTSTRAP_SEED`).
"""

from __future__ import annotations

import hashlib
import html
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vinebench.approach import ApproachParams
from vinebench.errors import UsageError

FORMAT = "vinebench.holdout/1"
VINE_FORMAT = "vinebench.holdout-vine/1"
#: Which vines the held-out check runs: ``small`` the study's per-cut episodes (platform moved to every
#: cut's stop), ``full`` whole trials of the generated vines (what ``vinebench trials`` runs).
VINES = ("small", "full")
VINE_WORDS = {"small": "the study's per-cut episodes on small vines", "full": "whole cut trials, exact masks"}
RESAMPLES = 10000
BOOTSTRAP_SEED = 0
TIME_RULE = ("time_per_cut_s: mean over the vines where both parameter sets executed at least one cut; "
             "the other vines are counted (vines_untimed) and left out of the time figures")


def check_holdout(holdout: Sequence[int], study_seeds: Sequence[int]) -> None:
    """Refuse held-out seeds that the study was tuned on."""
    both = sorted(set(int(s) for s in holdout) & set(int(s) for s in study_seeds))
    if both:
        raise UsageError(f"--holdout {holdout[0]}:{holdout[-1] + 1}: overlaps the study's --seeds "
                         f"{study_seeds[0]}:{study_seeds[-1] + 1} (seeds {both[0]}..{both[-1]}); held-out vines must "
                         f"be ones the study was not tuned on")


def cache_key(params: ApproachParams, robot: str, vines: str = "small") -> str:
    key = {"params": params.to_dict(), "robot": robot} | ({} if vines == "small" else {"vines": vines})
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def check_vines(vines: str) -> None:
    if vines not in VINES:
        raise UsageError(f"--holdout-vines {vines!r}: choose one of {', '.join(VINES)}")


def evaluate_full_vine(params: ApproachParams, seed: int, robot: str = "panda") -> dict[str, Any]:
    """The record (:func:`vinebench.tune.vine_record`) of one whole cut trial of the generated vine of
    ``seed`` with ``params``, as ``vinebench trials --perception oracle --approach FILE`` runs it (its files
    go to a temporary folder and are dropped)."""
    import tempfile

    from vinebench.trial import trial_for_seed
    from vinebench.tune import vine_record

    with tempfile.TemporaryDirectory(prefix="vinebench-holdout-") as tmp:
        m = trial_for_seed(int(seed), Path(tmp), {"perception": "oracle", "robot": robot,
                                                   "approach": params.to_dict()})["metrics"]
    return vine_record(int(seed), int(m["gt_cuts"]), int(m["cuts_succeeded"]), int(m["cuts_attempted"]),
                       int(m["damaging_cuts"]), int(m["limit_violations"]), float(m["sim_time_s"]))


def _evaluate(params_doc: dict[str, Any], seed: int, robot: str, vines: str) -> dict[str, Any]:
    """One vine's record (a worker process's job: the parameters travel as their dict)."""
    from vinebench import tune

    params = ApproachParams.from_dict(params_doc)
    if vines == "small":
        return tune.evaluate(params, [int(seed)], robot)["per_vine"][0]
    return evaluate_full_vine(params, int(seed), robot)


def _cached(path: Path, params: ApproachParams, robot: str) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    ok = (isinstance(doc, dict) and doc.get("format") == VINE_FORMAT and doc.get("params") == params.to_dict()
          and doc.get("robot") == robot)
    return doc["record"] if ok else None


def vine_records(params: ApproachParams, seeds: Sequence[int], robot: str, cache: Path, bar=None,
                 vines: str = "small", workers: int = 1) -> list[dict]:
    """Each seed's vine record for ``params``, read from ``cache`` when it holds that seed for the same
    parameters, robot and kind of vine (:data:`VINES`), else evaluated (in ``workers`` spawned processes
    when more than one) and written there atomically as soon as it is done."""
    from vinebench.io import write_json

    folder = cache / cache_key(params, robot, vines)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {int(s): folder / f"{int(s):06d}.json" for s in seeds}
    records: dict[int, dict] = {}
    for seed, path in paths.items():
        rec = _cached(path, params, robot) if path.is_file() else None
        if rec is not None:
            records[seed] = rec
            if bar is not None:
                bar.update(1)
    todo = [s for s in paths if s not in records]

    def keep(seed: int, rec: dict) -> None:
        write_json(paths[seed], {"format": VINE_FORMAT, "params": params.to_dict(), "robot": robot, "record": rec})
        records[seed] = rec
        if bar is not None:
            bar.update(1)

    if workers <= 1 or len(todo) <= 1:
        for seed in todo:
            keep(seed, _evaluate(params.to_dict(), seed, robot, vines))
    else:
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        from vinebench.runner import _stop_workers

        pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=multiprocessing.get_context("spawn"))
        try:
            pending = {pool.submit(_evaluate, params.to_dict(), s, robot, vines): s for s in todo}
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    keep(pending.pop(fut), fut.result())
        except BaseException:
            _stop_workers(pool)
            raise
        pool.shutdown()
    return [records[int(s)] for s in seeds]


def bootstrap_mean(values: np.ndarray, rng: np.random.Generator, resamples: int = RESAMPLES) -> list[float]:
    """Percentile bootstrap 95 % interval of the mean of ``values`` (resampled with replacement)."""
    if len(values) == 0:
        return [float("nan"), float("nan")]
    means = values[rng.integers(0, len(values), size=(resamples, len(values)))].mean(axis=1)
    return [float(v) for v in np.percentile(means, [2.5, 97.5])]


def side(params: ApproachParams, trial: int, records: list[dict], timed: list[bool]) -> dict[str, Any]:
    """One parameter set's figures over the held-out vines."""
    from vinebench.tune import COUNT_KEYS

    sums = {k: sum(int(r[k]) for r in records) for k in COUNT_KEYS}
    sim_time = sum(float(r["sim_time_s"]) for r in records)
    times = [r["time_per_cut_s"] for r, t in zip(records, timed) if t]
    return {
        "trial": trial,
        "params": params.to_dict(),
        "cut_success_rate": float(np.mean([r["cut_success_rate"] for r in records])),
        "cut_success_rate_pooled": sums["cuts_succeeded"] / sums["gt_cuts"] if sums["gt_cuts"] else 0.0,
        "time_per_cut_s": float(np.mean(times)) if times else None,
        "time_per_cut_pooled_s": sim_time / sums["cuts_executed"] if sums["cuts_executed"] else None,
        **sums,
        "sim_time_s": round(sim_time, 4),
        "vines_without_cut": sum(1 for r in records if not r["cuts_executed"]),
        "per_vine": records,
    }


def paired(best: list[dict], default: list[dict], timed: list[bool], rng: np.random.Generator,
           resamples: int = RESAMPLES) -> dict[str, Any]:
    """Paired differences best - default over the vines, each with its bootstrap 95 % interval."""
    succ = np.array([b["cut_success_rate"] - d["cut_success_rate"] for b, d in zip(best, default)], float)
    dmg = np.array([b["damaging_cuts"] - d["damaging_cuts"] for b, d in zip(best, default)], float)
    tb = np.array([b["time_per_cut_s"] for b, t in zip(best, timed) if t], float)
    td = np.array([d["time_per_cut_s"] for d, t in zip(default, timed) if t], float)
    if len(tb):
        idx = rng.integers(0, len(tb), size=(resamples, len(tb)))
        ratio = tb[idx].mean(axis=1) / td[idx].mean(axis=1) - 1.0
        rel = {"value": float(tb.mean() / td.mean() - 1.0),
               "interval95": [float(v) for v in np.percentile(ratio, [2.5, 97.5])]}
    else:
        rel = {"value": None, "interval95": [None, None]}
    return {
        "difference": "best - default, vine by vine",
        "vines": len(best),
        "vines_timed": int(sum(timed)),
        "vines_untimed": [int(b["seed"]) for b, t in zip(best, timed) if not t],
        "cut_success_rate": {"mean": float(succ.mean()), "interval95": bootstrap_mean(succ, rng, resamples)},
        "time_per_cut_s": {"mean": float((tb - td).mean()) if len(tb) else None,
                           "interval95": bootstrap_mean(tb - td, rng, resamples) if len(tb) else [None, None]},
        "time_per_cut_relative": rel,
        "damaging_cuts": {"mean": float(dmg.mean()), "total": int(dmg.sum()),
                          "interval95": bootstrap_mean(dmg, rng, resamples)},
    }


def run_holdout(study, out: Path, seeds: Sequence[int], robot: str, *, vines: str = "small", workers: int = 1,
                resamples: int = RESAMPLES, bootstrap_seed: int = BOOTSTRAP_SEED, progress: bool = True) -> dict[str, Any]:
    """Evaluate the study's pick and its defaults on ``seeds`` (``vines``: :data:`VINES`; ``workers``
    processes); write holdout.json, holdout.png, report.html."""
    from tqdm import tqdm

    from vinebench import tune
    from vinebench.io import write_json

    best_t = tune.pick_best(study)
    default_t = tune.default_trial(tune.complete_trials(study))
    best_p, default_p = tune.params_of(best_t), ApproachParams()
    seeds = [int(s) for s in seeds]
    cache = out / "holdout"
    check_vines(vines)
    same = cache_key(best_p, robot) == cache_key(default_p, robot)
    bar = tqdm(total=len(seeds) * (1 if same else 2), desc="holdout", unit="vine", file=sys.stderr,
               disable=not progress)
    try:
        d_rec = vine_records(default_p, seeds, robot, cache, bar, vines, workers)
        b_rec = d_rec if same else vine_records(best_p, seeds, robot, cache, bar, vines, workers)
    finally:
        bar.close()
    timed = [bool(b["cuts_executed"] and d["cuts_executed"]) for b, d in zip(b_rec, d_rec)]
    rng = np.random.default_rng(bootstrap_seed)
    doc = {
        "format": FORMAT,
        "seeds": seeds,
        "study_seeds": study.user_attrs.get("seeds"),
        "robot": robot,
        "vines": vines,
        "same_params": same,
        "time_rule": TIME_RULE,
        "bootstrap": {"resamples": resamples, "seed": bootstrap_seed, "unit": "vine", "percentiles": [2.5, 97.5]},
        "best": side(best_p, best_t.number, b_rec, timed),
        "default": side(default_p, default_t.number, d_rec, timed),
        "paired": paired(b_rec, d_rec, timed, rng, resamples),
    }
    write_json(out / "holdout.json", doc)
    plot_holdout(doc, out / "holdout.png")
    write_report(out, json.loads((out / "study.json").read_text()), doc)
    return doc


def plot_holdout(doc: dict[str, Any], path: Path) -> None:
    """Left: the paired differences with their intervals; right: per-vine time per cut, defaults against pick,
    coloured by the vine's success difference."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vinebench.tune import save_figure

    p = doc["paired"]
    rows = [("cut success rate\n(best - default)", p["cut_success_rate"]["mean"], p["cut_success_rate"]["interval95"]),
            ("time per cut\n(best / default - 1)", p["time_per_cut_relative"]["value"],
             p["time_per_cut_relative"]["interval95"]),
            ("damaging cuts per vine\n(best - default)", p["damaging_cuts"]["mean"], p["damaging_cuts"]["interval95"])]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for y, (label, value, (lo, hi)) in enumerate(rows):
        if value is None:
            continue
        ax1.errorbar([value], [y], xerr=[[value - lo], [hi - value]], fmt="o", color="tab:red", capsize=4)
        ax1.annotate(f"{value:+.3f} [{lo:+.3f}, {hi:+.3f}]", (value, y), textcoords="offset points", xytext=(0, 8),
                     ha="center", fontsize=8)
    ax1.axvline(0.0, color="0.5", lw=1)
    ax1.set_yticks(range(len(rows)), [r[0] for r in rows], fontsize=8)
    ax1.set_ylim(len(rows) - 0.4, -0.6)  # success on top
    ax1.set_title(f"paired on {p['vines']} held-out vines (95 % bootstrap)")
    b, d = doc["best"]["per_vine"], doc["default"]["per_vine"]
    xs = [v["time_per_cut_s"] for v in d]
    ys = [v["time_per_cut_s"] for v in b]
    ok = [i for i in range(len(xs)) if xs[i] is not None and ys[i] is not None]
    diff = [b[i]["cut_success_rate"] - d[i]["cut_success_rate"] for i in ok]
    sc = ax2.scatter([xs[i] for i in ok], [ys[i] for i in ok], c=diff, cmap="RdYlGn", vmin=-1, vmax=1, s=28,
                     edgecolors="k", linewidths=0.5)
    if ok:
        lim = [0, max(max(xs[i], ys[i]) for i in ok) * 1.05]
        ax2.plot(lim, lim, color="0.5", lw=1, label="equal")
        ax2.legend(fontsize=8, loc="upper left")
    fig.colorbar(sc, ax=ax2, label="success rate, best - default")
    ax2.set_xlabel("defaults: simulated time per cut [s]")
    ax2.set_ylabel("pick: simulated time per cut [s]")
    ax2.set_title("per held-out vine")
    fig.tight_layout()
    save_figure(fig, path)


def _fmt(v: Any, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def render_report(study: dict[str, Any], hold: dict[str, Any] | None) -> str:
    """One HTML page: the pick and its rules, study.png, and (when held-out vines were run) the held-out table
    and holdout.png."""
    e = html.escape
    best, default = study["best"], study["default"]
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>vinebench tune</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:1em auto}td,th{padding:2px 8px;"
        "text-align:right}table{border-collapse:collapse}tr:nth-child(even){background:#f3f3f3}</style></head><body>",
        f"<h1>Approach tuning on seeds {e(str(study['seeds'][0]))}:{e(str(study['seeds'][-1] + 1))}</h1>",
        f"<p>{study['trials_complete']} complete trials ({study['trials_feasible']} feasible), "
        f"{study['trials_pruned']} pruned, {study['trials_total']} in all.</p>",
        "<ul>",
        f"<li><b>Feasible</b>: {e(study['feasibility_rule'])} (success tolerance {study['success_tolerance']:g}).</li>",
        f"<li><b>Pruning</b> (rungs of {e(str(study['rungs']))} vines): {e(study['prune_rule'])}.</li>",
        f"<li><b>Pick</b>: {e(study['rule'])}.</li>",
        "</ul>",
        "<table><tr><th></th><th>trial</th><th>cut success rate</th><th>time per cut [s]</th></tr>",
        f"<tr><td>pick</td><td>{best['trial']}</td><td>{_fmt(best['cut_success_rate'])}</td>"
        f"<td>{_fmt(best['time_per_cut_s'], '.2f')}</td></tr>",
        f"<tr><td>defaults</td><td>{default['trial']}</td><td>{_fmt(default['cut_success_rate'])}</td>"
        f"<td>{_fmt(default['time_per_cut_s'], '.2f')}</td></tr></table>",
        "<p><img src='study.png' alt='study' width='100%'></p>",
    ]
    if hold is not None:
        b, d, p = hold["best"], hold["default"], hold["paired"]
        rel = p["time_per_cut_relative"]
        parts += [
            f"<h2>Held-out vines {hold['seeds'][0]}:{hold['seeds'][-1] + 1} ({p['vines']} vines, "
            f"{p['vines_timed']} timed; {e(VINE_WORDS[hold.get('vines', 'small')])})</h2>",
            f"<p>{e(hold['time_rule'])}. Intervals: 95 % percentile bootstrap over vines, "
            f"{hold['bootstrap']['resamples']} resamples, seed {hold['bootstrap']['seed']}.</p>",
            "<table><tr><th></th><th>cut success rate</th><th>time per cut [s]</th><th>pooled time per cut [s]</th>"
            "<th>damaging cuts</th><th>succeeded / gt</th></tr>",
        ]
        for name, s in (("pick", b), ("defaults", d)):
            parts.append(f"<tr><td>{name}</td><td>{_fmt(s['cut_success_rate'])}</td>"
                         f"<td>{_fmt(s['time_per_cut_s'], '.2f')}</td><td>{_fmt(s['time_per_cut_pooled_s'], '.2f')}</td>"
                         f"<td>{s['damaging_cuts']}</td><td>{s['cuts_succeeded']} / {s['gt_cuts']}</td></tr>")
        cs, dc = p["cut_success_rate"], p["damaging_cuts"]
        parts += [
            f"<tr><td>pick - defaults</td><td>{_fmt(cs['mean'], '+.4f')} [{_fmt(cs['interval95'][0], '+.4f')}, "
            f"{_fmt(cs['interval95'][1], '+.4f')}]</td><td>{_fmt(rel['value'], '+.1%')} "
            f"[{_fmt(rel['interval95'][0], '+.1%')}, {_fmt(rel['interval95'][1], '+.1%')}]</td><td></td>"
            f"<td>{dc['total']:+d}</td><td></td></tr></table>",
            "<p><img src='holdout.png' alt='held-out vines' width='100%'></p>",
        ]
    parts.append("</body></html>\n")
    return "\n".join(parts)


def current_holdout(out: Path, best_params: dict[str, Any]) -> dict[str, Any] | None:
    """``out/holdout.json`` when it is there and of the parameters ``best_params`` (a later pick makes it stale)."""
    try:
        doc = json.loads((out / "holdout.json").read_text())
    except (OSError, ValueError):
        return None
    ok = isinstance(doc, dict) and doc.get("format") == FORMAT and doc.get("best", {}).get("params") == best_params
    return doc if ok else None


def write_report(out: Path, study: dict[str, Any], hold: dict[str, Any] | None) -> None:
    from vbcommon.files import atomic_write_text

    atomic_write_text(out / "report.html", render_report(study, hold))


def summary_line(hold: dict[str, Any]) -> str:
    """The command's closing line on the held-out vines."""
    b, d, p = hold["best"], hold["default"], hold["paired"]
    cs, rel = p["cut_success_rate"], p["time_per_cut_relative"]
    return (f"held-out {p['vines']} {hold.get('vines', 'small')} vines: pick success {b['cut_success_rate']:.3f}, {_fmt(b['time_per_cut_s'], '.2f')} "
            f"s/cut; defaults {d['cut_success_rate']:.3f}, {_fmt(d['time_per_cut_s'], '.2f')} s/cut; paired success "
            f"{cs['mean']:+.4f} [{_fmt(cs['interval95'][0], '+.4f')}, {_fmt(cs['interval95'][1], '+.4f')}], "
            f"time {_fmt(rel['value'], '+.1%')} [{_fmt(rel['interval95'][0], '+.1%')}, "
            f"{_fmt(rel['interval95'][1], '+.1%')}], damaging {b['damaging_cuts']} vs {d['damaging_cuts']}")
