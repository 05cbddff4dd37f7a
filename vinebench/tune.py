"""Approach-trajectory tuning: an Optuna study over :class:`vinebench.approach.ApproachParams`.

Objectives (multi-objective study, directions ``maximize``, ``minimize``):

1. ``cut_success_rate``: ground-truth cuts made successfully / ground-truth cuts, over the seeds;
2. ``time_per_cut_s``: simulated seconds per executed cut (platform moves included);
   :data:`NO_CUT_TIME_S` when nothing was executed.

One evaluation (:func:`evaluate`) runs a ``vinebench/PruneVine-v0`` episode per vine seed with
the parameters as a constant action: every ground-truth cut of the vine planned with the
parameters' stand-off and tilt, executed in MuJoCo with their speeds, scored by the trial's
rules. Vines are the generator's with one region per side (2-3 cuts each,
:data:`vinebench.envs.cut_world.SMALL_VINE`), so one evaluation takes seconds.

Storage: Optuna's RDB storage (default ``sqlite:///OUT/study.db``) commits every finished
trial, so an interrupted study loses none and a second call continues it. The study keeps
its seeds and robot as user attributes; a call with other ones is refused. A call holds
``OUT/.tune.lock`` (an OS file lock, released even by ``kill -9``): with the default
storage no other process can then be running trials, so a trial still RUNNING when the
study is opened was left by a killed call and is marked FAIL (a killed default trial is
queued again). A shared ``--storage`` relies on Optuna's heartbeat instead: a RUNNING
trial without a heartbeat for :data:`GRACE_PERIOD_S` is marked FAIL.

Outputs in ``OUT``: ``best_params.json`` (``vinebench.approach/1``, accepted by
``vinebench trial --approach``), ``study.json`` (the Pareto front, the pick, the defaults'
values), ``study.png`` (history and Pareto front).

Pick rule (:func:`pick_best`): on the Pareto front, the highest cut success rate; among
equal rates, the shortest time per cut.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import sys
import warnings
from pathlib import Path
from typing import Any, Sequence

from vinebench.approach import RANGES, ApproachParams, tunable
from vinebench.errors import UsageError
from vinebench.io import check_output_dir, mark_dir, written_by_vinebench

STUDY_NAME = "vinebench-approach"
FORMAT = "vinebench.tune/1"
OBJECTIVES = ("cut_success_rate", "time_per_cut_s")
DIRECTIONS = ("maximize", "minimize")
#: Time per cut [s] reported when no cut was executed (Optuna needs a finite value).
NO_CUT_TIME_S = 1000.0
STORAGE_SCHEMES = ("sqlite", "postgresql", "mysql")
PICK_RULE = "Pareto front; highest cut_success_rate, then lowest time_per_cut_s"
LOCK_FILE = ".tune.lock"
#: Files that mark a folder as a study even without vinebench.io.MARKER (studies written before it).
STUDY_FILES: tuple[str, ...] = ("study.db", "study.json")
#: Optuna heartbeat of a running trial [s], and how long without one makes it stale [s] (shared storage).
HEARTBEAT_S = 30
GRACE_PERIOD_S = 120


def evaluate(params: ApproachParams, seeds: Sequence[int], robot: str = "panda") -> dict[str, Any]:
    """Totals of PruneVine-v0 episodes (one per vine seed, reset with that seed) with constant ``params``."""
    import numpy as np

    from vinebench.envs.prune_vine import PruneVineEnv

    gt = ok = executed = damaging = 0
    sim_time = 0.0
    for seed in seeds:
        env = PruneVineEnv(vine_seed=int(seed), robot=robot)
        env.reset(seed=int(seed))
        action = params.vector(env.param_names).astype(np.float32)
        gt += len(env.targets)
        done = False
        while not done:
            _, reward, done, _, info = env.step(action)
            ok += int(reward > 0)
            damaging += info["damaging"]
            if info["executed"]:
                executed += 1
                sim_time += info["sim_time_s"]
        env.close()
    return {
        "cut_success_rate": ok / gt if gt else 0.0,
        "time_per_cut_s": sim_time / executed if executed else NO_CUT_TIME_S,
        "gt_cuts": gt, "cuts_succeeded": ok, "cuts_executed": executed, "damaging_cuts": damaging,
        "sim_time_s": round(sim_time, 4), "seeds": [int(s) for s in seeds],
    }


def storage_url(storage: str | None, out: Path) -> str:
    """The study's storage URL: ``storage`` if given (scheme checked), else ``sqlite:///OUT/study.db``."""
    if storage is None:
        return f"sqlite:///{(Path(out) / 'study.db').resolve()}"
    scheme = storage.split(":", 1)[0].split("+", 1)[0] if ":" in storage else ""
    if scheme not in STORAGE_SCHEMES:
        raise UsageError(f"--storage {storage!r}: unknown storage URL; use sqlite:///PATH.db "
                         f"(or a {', '.join(STORAGE_SCHEMES[1:])} URL for a shared database)")
    return storage


def search_space() -> dict[str, Any]:
    """Optuna distributions over the tunable parameters' ranges."""
    import optuna

    return {n: optuna.distributions.FloatDistribution(*RANGES[n]) for n in tunable()}


def open_study(url: str, seeds: Sequence[int], robot: str, sampler_seed: int = 0):
    """Create or load the study at ``url``; a new one gets the defaults enqueued as its first trial."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        with warnings.catch_warnings():  # the heartbeat is marked experimental; it is what shared storage needs
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            storage = optuna.storages.RDBStorage(url, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_PERIOD_S)
    except Exception as exc:  # sqlalchemy's errors for a bad path or an unreachable server
        raise UsageError(f"--storage {url}: cannot open ({type(exc).__name__}: {str(exc).splitlines()[0]})") from None
    existing = {s.study_name for s in optuna.get_all_study_summaries(storage)}
    sampler = optuna.samplers.TPESampler(seed=sampler_seed, n_startup_trials=8)
    study = optuna.create_study(storage=storage, study_name=STUDY_NAME, directions=list(DIRECTIONS),
                                sampler=sampler, load_if_exists=True)
    want = {"seeds": [int(s) for s in seeds], "robot": robot, "params": list(tunable())}
    if STUDY_NAME in existing:
        have = {k: study.user_attrs.get(k) for k in want}
        for k in want:
            if have[k] != want[k]:
                raise UsageError(f"study {STUDY_NAME!r} in {url} was tuned with {k} = {have[k]}, not {want[k]}: "
                                 f"pass the same options to continue it, or choose another --out/--storage")
        # Vary the sampler's stream per call so a resumed study does not redraw the first call's points.
        study.sampler = optuna.samplers.TPESampler(seed=sampler_seed + len(study.trials), n_startup_trials=8)
    else:
        for k, v in want.items():
            study.set_user_attr(k, v)
        default = ApproachParams()
        study.enqueue_trial({n: default.vector((n,))[0] for n in tunable()}, user_attrs={"default": True})
    return study


@contextlib.contextmanager
def study_lock(out: Path):
    """Hold ``OUT/.tune.lock`` exclusively for the call; a second live call on the same folder is refused."""
    import fcntl

    try:
        fh = open(out / LOCK_FILE, "a+")
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write the study's lock file: {(exc.strerror or str(exc)).lower()}") from None
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UsageError(f"--out {out}: another `vinebench tune` is running on this study; "
                             f"wait for it to finish or choose another --out") from None
        yield
    finally:
        fh.close()  # closing releases the lock


def fail_stale_trials(study) -> int:
    """Mark every RUNNING trial of ``study`` FAIL (call under :func:`study_lock` with the study's own storage,
    where no live process can be running one); a failed default trial is queued again. Returns the count."""
    import optuna

    running = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    for t in running:
        study._storage.set_trial_state_values(t._trial_id, state=optuna.trial.TrialState.FAIL)
    done_default = any(t.user_attrs.get("default") for t in study.get_trials(
        deepcopy=False, states=(optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.WAITING)))
    if not done_default and any(t.user_attrs.get("default") for t in running):
        default = ApproachParams()
        study.enqueue_trial({n: default.vector((n,))[0] for n in tunable()}, user_attrs={"default": True})
    return len(running)


def objective(seeds: Sequence[int], robot: str):
    """The Optuna objective: suggest parameters, :func:`evaluate`, return (success rate, time per cut)."""

    def run(trial) -> tuple[float, float]:
        params = ApproachParams(**{n: trial.suggest_float(n, *RANGES[n]) for n in tunable()})
        metrics = evaluate(params, seeds, robot)
        trial.set_user_attr("metrics", metrics)
        return metrics["cut_success_rate"], metrics["time_per_cut_s"]

    return run


def complete_trials(study) -> list:
    import optuna

    return [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]


def pick_best(study):
    """The Pareto-front trial chosen by :data:`PICK_RULE`."""
    front = study.best_trials
    if not front:
        raise UsageError(f"study {STUDY_NAME!r} has no finished trial yet; run more --trials")
    return min(front, key=lambda t: (-t.values[0], t.values[1], t.number))


def params_of(trial) -> ApproachParams:
    return ApproachParams(**{n: trial.params[n] for n in tunable() if n in trial.params})


def write_outputs(study, out: Path, url: str) -> dict[str, Any]:
    """best_params.json, study.json, study.png in ``out``; returns the study.json content."""
    from vinebench.io import write_json

    best = pick_best(study)
    params_of(best).to_json(out / "best_params.json")
    done = complete_trials(study)
    default = next((t for t in done if t.user_attrs.get("default")), None)

    def row(t) -> dict[str, Any]:
        return {"trial": t.number, **dict(zip(OBJECTIVES, t.values)), "metrics": t.user_attrs.get("metrics")}

    summary = {
        "format": FORMAT,
        "study_name": STUDY_NAME,
        "storage": url,
        "seeds": study.user_attrs.get("seeds"),
        "robot": study.user_attrs.get("robot"),
        "objectives": dict(zip(OBJECTIVES, DIRECTIONS)),
        "trials_complete": len(done),
        "trials_total": len(study.trials),
        "rule": PICK_RULE,
        "best": {**row(best), "params": params_of(best).to_dict()},
        "default": row(default) if default is not None else None,
        "pareto": [row(t) for t in sorted(study.best_trials, key=lambda t: t.number)],
    }
    write_json(out / "study.json", summary)
    plot_study(done, best, default, out / "study.png")
    return summary


def plot_study(trials: list, best, default, path: Path) -> None:
    """History (both objectives per trial, best-so-far success) and the Pareto front, as one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nums = [t.number for t in trials]
    succ = [t.values[0] for t in trials]
    tpc = [t.values[1] if t.values[1] < NO_CUT_TIME_S else math.nan for t in trials]
    fig, (ax1, ax3) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax1.plot(nums, succ, "o", color="tab:green", label="cut success rate")
    run, best_so_far = [], -1.0
    for s in succ:
        best_so_far = max(best_so_far, s)
        run.append(best_so_far)
    ax1.step(nums, run, where="post", color="tab:green", alpha=0.6, label="best so far")
    ax1.set_xlabel("trial")
    ax1.set_ylabel("cut success rate")
    ax1.set_ylim(-0.05, 1.05)
    ax2 = ax1.twinx()
    ax2.plot(nums, tpc, "s", color="tab:blue", ms=4, label="time per cut")
    ax2.set_ylabel("simulated time per cut [s]")
    ax1.set_title("history")
    h1, l1 = ax1.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax1.legend(h1 + h2, l1 + l2, loc="lower right", fontsize=8)
    front_ids = {t.number for t in trials if _on_front(t, trials)}
    ax3.scatter(tpc, succ, c=["tab:red" if n in front_ids else "0.6" for n in nums], s=18)
    front = sorted((t for t in trials if t.number in front_ids), key=lambda t: t.values[1])
    ax3.step([t.values[1] for t in front], [t.values[0] for t in front], where="post", color="tab:red", lw=1,
             label="Pareto front")
    if default is not None:
        ax3.scatter([default.values[1]], [default.values[0]], marker="*", s=160, color="k", label="defaults")
    ax3.scatter([best.values[1]], [best.values[0]], marker="D", s=60, facecolors="none", edgecolors="tab:red",
                lw=2, label="picked (best_params.json)")
    ax3.set_xlabel("simulated time per cut [s]")
    ax3.set_ylabel("cut success rate")
    ax3.set_title("Pareto front")
    ax3.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def _on_front(t, trials: list) -> bool:
    """No other trial is at least as good in both objectives and better in one."""
    s, c = t.values
    return not any((u.values[0] >= s and u.values[1] <= c) and (u.values[0] > s or u.values[1] < c) for u in trials)


def run_study(n_trials: int, seeds: Sequence[int], out: Path, *, storage: str | None = None, robot: str = "panda",
              backend: str = "optuna", workers: int = 1, address: str | None = None, sampler_seed: int = 0,
              force: bool = False, progress: bool = True) -> dict[str, Any]:
    """Run ``n_trials`` more trials of the study in ``out`` (created or continued); write the outputs.

    ``out`` that is a non-empty folder holding neither a study nor vinebench's marker is refused, unless
    ``force`` (then its contents are deleted)."""
    if n_trials < 1:
        raise UsageError(f"--trials {n_trials}: need at least 1")
    if workers < 1:
        raise UsageError(f"--workers {workers}: need at least 1")
    if backend not in ("optuna", "ray"):
        raise UsageError(f"--backend {backend!r}: choose optuna or ray")
    out = check_output_dir(out, force=force, accept=STUDY_FILES)
    url = storage_url(storage, out)
    if force and out.is_dir() and not written_by_vinebench(out):
        shutil.rmtree(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create it: {(exc.strerror or str(exc)).lower()}") from None
    mark_dir(out, "tune")
    with study_lock(out):
        study = open_study(url, seeds, robot, sampler_seed)
        if storage is None:
            stale = fail_stale_trials(study)
            if stale and progress:
                print(f"vinebench tune: {stale} trial(s) left RUNNING by an interrupted call marked FAIL",
                      file=sys.stderr)
        if backend == "optuna":
            _optimize_embedded(study, n_trials, seeds, robot, progress)
        else:
            from vinebench.distributed import tune_on_ray

            tune_on_ray(url, n_trials, seeds, robot, out, workers=workers, address=address, sampler_seed=sampler_seed)
            study = open_study(url, seeds, robot, sampler_seed)
        return write_outputs(study, out, url)


def _optimize_embedded(study, n_trials: int, seeds: Sequence[int], robot: str, progress: bool) -> None:
    from tqdm import tqdm

    bar = tqdm(total=n_trials, desc="tune", unit="trial", file=sys.stderr, disable=not progress)
    try:
        study.optimize(objective(seeds, robot), n_trials=n_trials, callbacks=[lambda s, t: bar.update(1)],
                       catch=())
    finally:
        bar.close()
