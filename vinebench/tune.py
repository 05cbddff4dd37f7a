"""Approach-trajectory tuning: an Optuna study over :class:`vinebench.approach.ApproachParams`.

Objective (:data:`OBJECTIVE_MODES`, chosen when the study is made): ``time`` (the default) minimizes
``time_per_cut_s`` under the feasibility constraints below, which hold the success against the defaults;
``pareto`` is a two-objective study, maximize ``cut_success_rate``, minimize ``time_per_cut_s``. Either
way every trial keeps both figures:

1. ``cut_success_rate``: the mean over the study's vines of each vine's succeeded / ground-truth cuts;
2. ``time_per_cut_s``: simulated seconds per executed cut over all vines (platform moves included);
   :data:`NO_CUT_TIME_S` when nothing was executed.

One evaluation (:func:`evaluate`) runs a ``vinebench/PruneVine-v0`` episode per vine seed with
the parameters as a constant action (:func:`evaluate_vine`) and keeps each vine's record
(ground-truth, succeeded, executed and damaging cuts, limit violations, simulated time). Vines are
the generator's with one region per side (2-3 cuts each, :data:`vinebench.envs.cut_world.SMALL_VINE`).

Signal: the defaults trial runs first, on every vine; every other trial is compared with it on the
same vines. Feasibility (:func:`paired_constraints`, the TPE sampler's ``constraints_func``):
:data:`FEASIBILITY_RULE`. Successive halving on vines: a trial runs on the first quarter, the first
half, then all of the seeds (:func:`rungs`) and stops after a rung by :data:`PRUNE_RULE`
(:func:`prune_reason`; Optuna's pruners do not take multi-objective studies). Pick rule
(:func:`pick_best`): :data:`PICK_RULE`.

Storage: Optuna's RDB storage (default ``sqlite:///OUT/study.db``) commits every finished
trial, so an interrupted study loses none and a second call continues it. The study keeps
its seeds, robot, parameter list and success tolerance as user attributes; a call with other ones
is refused. A call holds ``OUT/.tune.lock`` (an OS file lock, released even by ``kill -9``): with the
default storage no other process can then be running trials, so a trial still RUNNING when the study
is opened was left by a killed call and is marked FAIL (a killed default trial is queued again). A
shared ``--storage`` relies on Optuna's heartbeat instead: a RUNNING trial without a heartbeat for
:data:`GRACE_PERIOD_S` is marked FAIL. ``workers`` > 1 runs that many spawned processes on the same
storage, each with its own sampler seed (:func:`worker_seeds`).

Outputs in ``OUT``: ``best_params.json`` (``vinebench.approach/1``, accepted by
``vinebench trial --approach``), ``study.json`` (the rules, the pick, the defaults, the feasible and
pruned trials, the Pareto front), ``study.png``; with held-out seeds :mod:`vinebench.holdout` adds
``holdout.json``, ``holdout.png`` and ``report.html``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Iterator, Sequence

from vinebench.approach import RANGES, ApproachParams, tunable
from vinebench.errors import UsageError
from vinebench.io import check_output_dir, mark_dir, written_by_vinebench

STUDY_NAME = "vinebench-approach"
FORMAT = "vinebench.tune/1"
OBJECTIVES = ("cut_success_rate", "time_per_cut_s")
#: Study objective -> (the figures Optuna optimizes, their directions). ``time`` searches the fastest
#: parameters the constraints allow; ``pareto`` spreads the search along the success-time trade-off.
OBJECTIVE_MODES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "time": (("time_per_cut_s",), ("minimize",)),
    "pareto": (OBJECTIVES, ("maximize", "minimize")),
}
DEFAULT_OBJECTIVE = "time"
#: Time per cut [s] reported when no cut was executed (Optuna needs a finite value).
NO_CUT_TIME_S = 1000.0
STORAGE_SCHEMES = ("sqlite", "postgresql", "mysql")
#: Largest cut_success_rate deficit against the defaults, paired on the same vines, that is still feasible.
SUCCESS_TOLERANCE = 0.005
#: Names of a trial's constraint values (``Trial.set_constraint``; feasible when each is <= 0).
CONSTRAINTS = ("success_deficit_minus_tolerance", "extra_damaging_cuts", "extra_limit_violations")
FEASIBILITY_RULE = ("paired with the defaults on the same vines: mean cut_success_rate at most success_tolerance "
                    "below theirs, no more damaging cuts, no more limit violations (torque, joint range, self-contact)")
PICK_RULE = ("feasible complete trials (the defaults always are): lowest time_per_cut_s, then highest "
             "cut_success_rate, then lowest trial number")
#: Successive halving on vines: a trial is evaluated on these fractions of the study's seeds in turn.
RUNG_FRACTIONS = (0.25, 0.5, 1.0)
#: A trial stops after a rung when it made more than PRUNE_SLACK_CUTS + PRUNE_CUTS_PER_VINE * n cuts fewer
#: than the defaults on its n vines so far (net), or more damaging cuts than the defaults on one of them.
#: Why this margin: a trial no better or worse than the defaults whose outcome differs on a fraction p of the
#: vines by one cut either way drifts like a random walk of standard deviation sqrt(p n) cuts; for p <= 0.3
#: the threshold is more than 2 of those at n = 10 and 20, so such a trial is rarely stopped, while one that
#: loses a cut on every fifth vine or more is stopped early. The final feasibility rule stays the strict one.
PRUNE_SLACK_CUTS = 1
PRUNE_CUTS_PER_VINE = 0.2
PRUNE_RULE = (f"after a rung short of all vines: net cuts lost against the defaults > {PRUNE_SLACK_CUTS} + "
              f"{PRUNE_CUTS_PER_VINE} per vine so far, or more damaging cuts than the defaults on one of those vines")
#: The parameters that only set a pace, and which end of their range is the fast one (:func:`fast_corner`).
FAST_END: dict[str, str] = {
    "approach_speed_mps": "high", "approach_accel_mps2": "high", "velocity_scale": "high",
    "acceleration_scale": "high", "jerk_scale": "high", "close_dwell_s": "low", "open_time_s": "low",
    "retreat_speed_mps": "high", "retreat_accel_mps2": "high",
}
#: The guards of :func:`guarded_fast_corner`: the approach's last and the retreat's first 2 cm at no more
#: than 0.15 m/s (between the defaults' approach and retreat speeds), and up to 0.3 s at the cut pose for a
#: pushed neighbour to leave the jaw.
GUARD: dict[str, float] = {"near_wood_m": 0.02, "near_wood_speed_mps": 0.15, "settle_timeout_s": 0.3}
#: Random start-up trials of the TPE sampler.
N_STARTUP_TRIALS = 8
#: How often a worker process checks that the call that started it is still alive [s].
PARENT_POLL_S = 1.0
#: How long a worker waits for SQLite's write lock [s] (several worker processes share one file).
SQLITE_TIMEOUT_S = 60.0
#: Ground-truth, succeeded, executed, damaging and limit-violating counts of a vine record, summed by totals().
COUNT_KEYS = ("gt_cuts", "cuts_succeeded", "cuts_executed", "damaging_cuts", "limit_violations")
LOCK_FILE = ".tune.lock"
#: Files that mark a folder as a study even without vinebench.io.MARKER (studies written before it).
STUDY_FILES: tuple[str, ...] = ("study.db", "study.json")
#: Optuna heartbeat of a running trial [s], and how long without one makes it stale [s] (shared storage).
HEARTBEAT_S = 30
GRACE_PERIOD_S = 120


def episode_steps(params: ApproachParams, seed: int, robot: str = "panda") -> Iterator[tuple[float, dict[str, Any]]]:
    """The (reward, info) of each step of one PruneVine-v0 episode (the small vine of ``seed``, reset with
    ``seed``) with constant ``params``: one ground-truth cut a step, its attempt in ``info["attempt"]``."""
    import numpy as np

    from vinebench.envs.prune_vine import PruneVineEnv

    env = PruneVineEnv(vine_seed=int(seed), robot=robot)
    try:
        env.reset(seed=int(seed))
        action = params.vector(env.param_names).astype(np.float32)
        done = False
        while not done:
            _, reward, done, _, info = env.step(action)
            yield reward, info
    finally:
        env.close()


def evaluate_vine(params: ApproachParams, seed: int, robot: str = "panda") -> dict[str, Any]:
    """One PruneVine-v0 episode (:func:`episode_steps`): the vine's record (:data:`VINE_KEYS`)."""
    from vinebench.attempts import CutAttempt

    gt = ok = executed = damaging = violations = 0
    sim_time = 0.0
    for reward, info in episode_steps(params, seed, robot):
        gt += 1
        ok += int(reward > 0)
        damaging += info["damaging"]
        violations += int(CutAttempt.from_json(info["attempt"]).limit_violation)
        if info["executed"]:
            executed += 1
            sim_time += info["sim_time_s"]
    return vine_record(int(seed), gt, ok, executed, damaging, violations, sim_time)


def vine_record(seed: int, gt: int, ok: int, executed: int, damaging: int, violations: int,
                sim_time_s: float) -> dict[str, Any]:
    """One vine's figures with its rates: ``cut_success_rate`` (succeeded / ground-truth cuts) and
    ``time_per_cut_s`` (simulated seconds per executed cut; None when nothing was executed)."""
    return {"seed": seed, "gt_cuts": gt, "cuts_succeeded": ok, "cuts_executed": executed, "damaging_cuts": damaging,
            "limit_violations": violations, "sim_time_s": round(sim_time_s, 4),
            "cut_success_rate": ok / gt if gt else 0.0,
            "time_per_cut_s": round(sim_time_s / executed, 6) if executed else None}


def totals(per_vine: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The study's metrics of some vine records: ``cut_success_rate`` the mean of the vines' rates (each vine
    counts once, as a trial's metric does), ``time_per_cut_s`` pooled (simulated time over executed cuts, so
    a vine weighs by its cuts; :data:`NO_CUT_TIME_S` when none), the pooled success rate, the sums and
    ``per_vine``."""
    n = len(per_vine)
    s = {k: sum(int(v[k]) for v in per_vine) for k in COUNT_KEYS}
    sim_time = sum(float(v["sim_time_s"]) for v in per_vine)
    return {
        "cut_success_rate": sum(v["cut_success_rate"] for v in per_vine) / n if n else 0.0,
        "time_per_cut_s": round(sim_time / s["cuts_executed"], 6) if s["cuts_executed"] else NO_CUT_TIME_S,
        "cut_success_rate_pooled": s["cuts_succeeded"] / s["gt_cuts"] if s["gt_cuts"] else 0.0,
        **s, "sim_time_s": round(sim_time, 4), "seeds": [int(v["seed"]) for v in per_vine],
        "per_vine": list(per_vine),
    }


def evaluate(params: ApproachParams, seeds: Sequence[int], robot: str = "panda") -> dict[str, Any]:
    """:func:`totals` of :func:`evaluate_vine` over ``seeds``."""
    return totals([evaluate_vine(params, s, robot) for s in seeds])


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


# -- the paired comparison with the defaults ---------------------------------------------------
def rungs(n_vines: int) -> list[int]:
    """How many of the study's vines a trial has been evaluated on after each rung (:data:`RUNG_FRACTIONS`)."""
    return sorted({max(1, math.ceil(f * n_vines)) for f in RUNG_FRACTIONS})


def _paired(metrics: dict[str, Any], default: dict[str, Any]) -> tuple[list[dict], list[dict]]:
    """The trial's vine records and the defaults' records of the same seeds, in the trial's order."""
    by_seed = {int(v["seed"]): v for v in default["per_vine"]}
    mine = list(metrics["per_vine"])
    missing = [v["seed"] for v in mine if int(v["seed"]) not in by_seed]
    if missing:
        raise ValueError(f"the defaults were not evaluated on seeds {missing}")
    return mine, [by_seed[int(v["seed"])] for v in mine]


def paired_constraints(metrics: dict[str, Any], default: dict[str, Any], tolerance: float) -> list[float]:
    """Optuna constraint values of a trial (feasible when every one is <= 0), on the vines it was evaluated on,
    against the defaults' figures on the same vines (:data:`CONSTRAINTS`):
    success deficit minus ``tolerance``, extra damaging cuts, extra limit violations."""
    mine, base = _paired(metrics, default)
    n = len(mine)
    deficit = sum(b["cut_success_rate"] - m["cut_success_rate"] for m, b in zip(mine, base)) / n if n else 0.0
    return [deficit - tolerance,
            float(sum(m["damaging_cuts"] - b["damaging_cuts"] for m, b in zip(mine, base))),
            float(sum(m.get("limit_violations", 0) - b.get("limit_violations", 0) for m, b in zip(mine, base)))]


def prune_reason(metrics: dict[str, Any], default: dict[str, Any]) -> str | None:
    """Why a trial evaluated on some of the study's vines should stop (:data:`PRUNE_RULE`), or None."""
    mine, base = _paired(metrics, default)
    lost = sum(b["cuts_succeeded"] - m["cuts_succeeded"] for m, b in zip(mine, base))
    allowed = PRUNE_SLACK_CUTS + PRUNE_CUTS_PER_VINE * len(mine)
    if lost > allowed:
        return f"{lost} cuts fewer than the defaults on {len(mine)} vines (allowed {allowed:g})"
    extra = [m["seed"] for m, b in zip(mine, base) if m["damaging_cuts"] > b["damaging_cuts"]]
    if extra:
        return f"damaging cuts the defaults did not make on seeds {extra}"
    return None


def record_constraints(trial, values: Sequence[float]) -> None:
    """Store a trial's constraint values (:data:`CONSTRAINTS`) where the TPE sampler reads them:
    ``Trial.set_constraint`` (Optuna >= 5), and the ``constraints`` user attribute (older Optuna's
    ``constraints_func``, :func:`make_sampler`)."""
    trial.set_user_attr("constraints", [float(v) for v in values])
    if hasattr(trial, "set_constraint"):
        for name, v in zip(CONSTRAINTS, values):
            trial.set_constraint(name, float(v))


def make_sampler(seed: int):
    """TPE; it treats the trials' recorded constraints (:func:`record_constraints`) as feasibility."""
    import optuna

    if hasattr(optuna.trial.Trial, "set_constraint"):
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=N_STARTUP_TRIALS)
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=N_STARTUP_TRIALS,
                                      constraints_func=lambda t: t.user_attrs.get("constraints") or [1.0] * len(CONSTRAINTS))


def worker_seeds(sampler_seed: int, n_before: int, workers: int) -> list[int]:
    """Sampler seeds of the workers of one call: drawn from one generator seeded by ``--sampler-seed`` and the
    trials already in the study (a resumed study does not redraw the first call's points)."""
    import numpy as np

    rng = np.random.default_rng([sampler_seed, n_before])
    return [int(v) for v in rng.integers(0, 2**31 - 1, size=workers)]


# -- storage ------------------------------------------------------------------------------------
def _storage(url: str):
    import optuna

    kwargs = {"connect_args": {"timeout": SQLITE_TIMEOUT_S}} if url.startswith("sqlite") else {}
    with warnings.catch_warnings():  # the heartbeat is marked experimental; it is what shared storage needs
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.storages.RDBStorage(url, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_PERIOD_S,
                                          engine_kwargs=kwargs)


def open_study(url: str, seeds: Sequence[int], robot: str, sampler_seed: int = 0,
               tolerance: float = SUCCESS_TOLERANCE, create: bool = True, mode: str | None = None):
    """Create (unless not ``create``) or load the study at ``url``; a new one gets the defaults enqueued as its
    first trial. ``mode`` (:data:`OBJECTIVE_MODES`; None: the study's own, :data:`DEFAULT_OBJECTIVE` for a
    new one) is fixed when the study is made."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        storage = _storage(url)
    except Exception as exc:  # sqlalchemy's errors for a bad path or an unreachable server
        raise UsageError(f"--storage {url}: cannot open ({type(exc).__name__}: {str(exc).splitlines()[0]})") from None
    existing = {s.study_name for s in optuna.get_all_study_summaries(storage)}
    if not create and STUDY_NAME not in existing:
        raise UsageError(f"--trials 0: no study {STUDY_NAME!r} in {url} to take the pick from; run some --trials first")
    if mode is None and STUDY_NAME in existing:
        mode = optuna.load_study(study_name=STUDY_NAME, storage=storage).user_attrs.get("objective")
    mode = mode or DEFAULT_OBJECTIVE
    if mode not in OBJECTIVE_MODES:
        raise UsageError(f"--objective {mode!r}: choose one of {', '.join(OBJECTIVE_MODES)}")
    study = optuna.create_study(storage=storage, study_name=STUDY_NAME, directions=list(OBJECTIVE_MODES[mode][1]),
                                sampler=make_sampler(sampler_seed), load_if_exists=True)
    want = {"seeds": [int(s) for s in seeds], "robot": robot, "params": list(tunable()),
            "success_tolerance": float(tolerance), "objective": mode}
    if STUDY_NAME in existing:
        have = {k: study.user_attrs.get(k) for k in want}
        for k in want:
            if have[k] != want[k]:
                raise UsageError(f"study {STUDY_NAME!r} in {url} was tuned with {k} = {have[k]}, not {want[k]}: "
                                 f"pass the same options to continue it, or choose another --out/--storage")
        study.sampler = make_sampler(worker_seeds(sampler_seed, len(study.trials), 1)[0])
    else:
        for k, v in want.items():
            study.set_user_attr(k, v)
        enqueue_defaults(study)
    return study


def enqueue_defaults(study) -> None:
    default = ApproachParams()
    study.enqueue_trial({n: default.vector((n,))[0] for n in tunable()}, user_attrs={"default": True})


def fast_corner() -> ApproachParams:
    """The defaults with every parameter that only sets a pace at the fast end of its range (:data:`FAST_END`):
    the arm's full joint limits, the fastest tool speeds and accelerations, no dwell, no wait for the shear to
    open. The geometry (stand-off, tilt), the close timeout and the guards (:data:`GUARD`) stay the defaults'."""
    return ApproachParams(**{n: RANGES[n][0 if end == "low" else 1] for n, end in FAST_END.items()})


def guarded_fast_corner() -> ApproachParams:
    """:func:`fast_corner` with the guards of :data:`GUARD`: as fast in free space, but slow near the wood,
    where a fast jaw drags a kept cane, and waiting at the cut pose for a neighbour the fast approach
    pushed into the jaw to swing back out."""
    return dataclasses.replace(fast_corner(), **GUARD)


#: Queued trials after the defaults (user attribute ``anchor``), in this order: the points a time objective
#: is drawn to, so the sampler sees at once how fast a feasible cut can be instead of finding those corners of
#: a box of every parameter by chance.
ANCHORS = {"fast corner": fast_corner, "guarded fast corner": guarded_fast_corner}


def enqueue_anchors(study, limit: int | None = None) -> int:
    """Queue each of :data:`ANCHORS` the study does not have yet (a failed one is queued again) and that is
    neither the defaults nor an earlier anchor, at most ``limit`` (the trials this call still runs; a later
    call queues the rest); returns how many were queued."""
    import optuna

    have = {t.user_attrs.get("anchor") for t in study.get_trials(deepcopy=False)
            if t.state != optuna.trial.TrialState.FAIL}
    seen = [ApproachParams()]  # an anchor that is the defaults, or an earlier anchor, adds nothing
    queued = 0
    for name, make in ANCHORS.items():
        params = make()
        skip = name in have or params in seen or (limit is not None and queued >= limit)
        seen.append(params)
        if skip:
            continue
        study.enqueue_trial({n: float(params.vector((n,))[0]) for n in tunable()}, user_attrs={"anchor": name})
        queued += 1
    return queued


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
        enqueue_defaults(study)
    return len(running)


# -- trials ------------------------------------------------------------------------------------
def default_trial(trials: Sequence):
    """The finished defaults trial among ``trials`` (the first, if a killed one was queued again), or None."""
    import optuna

    return next((t for t in sorted(trials, key=lambda t: t.number)
                 if t.user_attrs.get("default") and t.state == optuna.trial.TrialState.COMPLETE), None)


def objective(seeds: Sequence[int], robot: str, tolerance: float = SUCCESS_TOLERANCE):
    """The Optuna objective: suggest parameters, evaluate them rung by rung (:func:`rungs`) on ``seeds``,
    stop (``TrialPruned``) a trial that :func:`prune_reason` rejects, return the figures the study optimizes
    (its ``objective``, :data:`OBJECTIVE_MODES`). The defaults trial runs on every vine at once; every other
    trial needs it finished."""
    import optuna

    seeds = [int(s) for s in seeds]

    def run(trial) -> tuple[float, ...]:
        figures = OBJECTIVE_MODES[trial.study.user_attrs.get("objective", DEFAULT_OBJECTIVE)][0]
        params = ApproachParams(**{n: trial.suggest_float(n, *RANGES[n]) for n in tunable()})
        is_default = bool(trial.user_attrs.get("default"))
        base = None
        if not is_default:
            d = default_trial(trial.study.get_trials(deepcopy=False))
            if d is None:
                raise RuntimeError("the defaults trial has not finished: it must run before the sampler's trials")
            base = d.user_attrs["metrics"]
        records: list[dict[str, Any]] = []
        sizes = [len(seeds)] if is_default else rungs(len(seeds))
        for r, size in enumerate(sizes):
            records += evaluate(params, seeds[len(records):size], robot)["per_vine"]
            metrics = totals(records)
            trial.set_user_attr("metrics", metrics)
            trial.set_user_attr("rung", r)
            trial.set_user_attr("vines", size)
            why = prune_reason(metrics, base) if base is not None and size < len(seeds) else None
            if why:
                record_constraints(trial, paired_constraints(metrics, base, tolerance))
                trial.set_user_attr("pruned", why)
                raise optuna.TrialPruned(why)
        record_constraints(trial, [-tolerance, 0.0, 0.0] if base is None else paired_constraints(metrics, base, tolerance))
        return tuple(metrics[k] for k in figures)

    return run


def complete_trials(study) -> list:
    import optuna

    return [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]


def pruned_trials(study) -> list:
    import optuna

    return [t for t in study.trials if t.state == optuna.trial.TrialState.PRUNED]


def feasible(trial, default, tolerance: float) -> bool:
    """The defaults, or a complete trial evaluated on every vine of the defaults whose
    :func:`paired_constraints` are all <= 0."""
    if trial.number == default.number:
        return True
    metrics = trial.user_attrs.get("metrics")
    if not metrics or "per_vine" not in metrics or len(metrics["per_vine"]) != len(default.user_attrs["metrics"]["per_vine"]):
        return False
    return all(c <= 0.0 for c in paired_constraints(metrics, default.user_attrs["metrics"], tolerance))


def pick_best(study, tolerance: float | None = None):
    """The trial chosen by :data:`PICK_RULE` (the defaults when no other trial is feasible)."""
    tolerance = study.user_attrs.get("success_tolerance", SUCCESS_TOLERANCE) if tolerance is None else tolerance
    done = complete_trials(study)
    default = default_trial(done)
    if default is None:
        raise UsageError(f"study {STUDY_NAME!r} has no finished defaults trial yet; run more --trials")
    return min((t for t in done if feasible(t, default, tolerance)),
               key=lambda t: (figure(t, "time_per_cut_s"), -figure(t, "cut_success_rate"), t.number))


def figure(trial, key: str) -> float:
    """A trial's ``cut_success_rate`` or ``time_per_cut_s`` (from its metrics, whatever the study optimizes)."""
    return float(trial.user_attrs["metrics"][key])


def pareto_front(trials: Sequence) -> list:
    """The trials no other one beats in both success (higher) and time per cut (lower)."""
    pts = [(figure(t, "cut_success_rate"), figure(t, "time_per_cut_s")) for t in trials]
    return [t for t, (s, c) in zip(trials, pts)
            if not any(u >= s and v <= c and (u > s or v < c) for u, v in pts)]


def params_of(trial) -> ApproachParams:
    """A trial's parameters; the defaults trial's are ``ApproachParams()`` itself (its nulls included, which the
    search space holds as the values they stand for)."""
    if trial.user_attrs.get("default"):
        return ApproachParams()
    return ApproachParams(**{n: trial.params[n] for n in tunable() if n in trial.params})


def _row(t) -> dict[str, Any]:
    m = t.user_attrs.get("metrics") or {}
    return {"trial": t.number, **{k: m.get(k) for k in OBJECTIVES},
            "vines": t.user_attrs.get("vines"), "metrics": {k: v for k, v in m.items() if k != "per_vine"} or None}


def write_outputs(study, out: Path, url: str) -> dict[str, Any]:
    """best_params.json, study.json, study.png and report.html (with holdout.json when it is of this pick) in
    ``out``; returns the study.json content."""
    from vinebench.io import write_json

    tolerance = study.user_attrs.get("success_tolerance", SUCCESS_TOLERANCE)
    best = pick_best(study, tolerance)
    params_of(best).to_json(out / "best_params.json")
    done = complete_trials(study)
    default = default_trial(done)
    ok = [t for t in done if feasible(t, default, tolerance)]
    pruned = pruned_trials(study)
    summary = {
        "format": FORMAT,
        "study_name": STUDY_NAME,
        "storage": url,
        "seeds": study.user_attrs.get("seeds"),
        "robot": study.user_attrs.get("robot"),
        "params": study.user_attrs.get("params"),
        "objective": study.user_attrs.get("objective"),
        "objectives": dict(zip(*OBJECTIVE_MODES[study.user_attrs.get("objective", DEFAULT_OBJECTIVE)])),
        "trials_complete": len(done),
        "trials_pruned": len(pruned),
        "trials_feasible": len(ok),
        "trials_total": len(study.trials),
        "success_tolerance": tolerance,
        "constraints": list(CONSTRAINTS),
        "feasibility_rule": FEASIBILITY_RULE,
        "rungs": rungs(len(study.user_attrs.get("seeds") or [])),
        "prune_rule": PRUNE_RULE,
        "rule": PICK_RULE,
        "best": {**_row(best), "params": params_of(best).to_dict(), "is_default": best.number == default.number},
        "default": _row(default),
        "feasible": [_row(t) for t in sorted(ok, key=lambda t: t.number)],
        "pruned": [{**_row(t), "reason": t.user_attrs.get("pruned")} for t in pruned],
        "pareto": [_row(t) for t in sorted(pareto_front(done), key=lambda t: t.number)],
    }
    write_json(out / "study.json", summary)
    plot_study(done, pruned, {t.number for t in ok}, best, default, out / "study.png")
    from vinebench.holdout import current_holdout, write_report

    write_report(out, summary, current_holdout(out, summary["best"]["params"]))
    return summary


def save_figure(fig, path: Path) -> None:
    """Write a matplotlib figure as PNG atomically and close it."""
    import io

    import matplotlib.pyplot as plt

    from vbcommon.files import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def plot_study(trials: list, pruned: list, feasible_ids: set[int], best, default, path: Path) -> None:
    """History (both objectives per trial) and every trial in (time per cut, success): feasible trials in
    colour, infeasible ones grey, pruned ones as crosses at their last rung's values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def tpc(v: float | None) -> float:
        return v if v is not None and v < NO_CUT_TIME_S else math.nan

    nums = [t.number for t in trials]
    succ = [figure(t, "cut_success_rate") for t in trials]
    times = [tpc(figure(t, "time_per_cut_s")) for t in trials]
    p_nums = [t.number for t in pruned]
    p_succ = [(t.user_attrs.get("metrics") or {}).get("cut_success_rate", math.nan) for t in pruned]
    p_time = [tpc((t.user_attrs.get("metrics") or {}).get("time_per_cut_s")) for t in pruned]
    colour = ["tab:green" if n in feasible_ids else "0.6" for n in nums]
    fig, (ax1, ax3) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax1.scatter(nums, succ, c=colour, s=20, label="cut success rate (grey: infeasible)")
    ax1.scatter(p_nums, p_succ, marker="x", color="tab:orange", s=20, label="pruned (at its last rung)")
    ax1.set_xlabel("trial")
    ax1.set_ylabel("cut success rate")
    ax1.set_ylim(-0.05, 1.05)
    ax2 = ax1.twinx()
    ax2.plot(nums, times, "s", color="tab:blue", ms=4, label="time per cut")
    ax2.set_ylabel("simulated time per cut [s]")
    ax1.set_title("history")
    h1, l1 = ax1.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax1.legend(h1 + h2, l1 + l2, loc="lower right", fontsize=7)
    ax3.scatter(times, succ, c=colour, s=18, label="complete (grey: infeasible)")
    ax3.scatter(p_time, p_succ, marker="x", color="tab:orange", s=18, label="pruned")
    ax3.scatter([tpc(figure(default, "time_per_cut_s"))], [figure(default, "cut_success_rate")], marker="*", s=160,
                color="k", label="defaults")
    ax3.scatter([tpc(figure(best, "time_per_cut_s"))], [figure(best, "cut_success_rate")], marker="D", s=60,
                facecolors="none", edgecolors="tab:red",
                lw=2, label="picked (best_params.json)")
    ax3.set_xlabel("simulated time per cut [s]")
    ax3.set_ylabel("cut success rate")
    ax3.set_title("trials against the defaults")
    ax3.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path)


# -- a call --------------------------------------------------------------------------------------
def run_study(n_trials: int, seeds: Sequence[int], out: Path, *, storage: str | None = None, robot: str = "panda",
              backend: str = "optuna", workers: int = 1, address: str | None = None, sampler_seed: int = 0,
              tolerance: float = SUCCESS_TOLERANCE, holdout: Sequence[int] | None = None,
              objective_mode: str | None = None, force: bool = False, progress: bool = True,
              holdout_vines: str = "small") -> dict[str, Any]:
    """Run ``n_trials`` more trials of the study in ``out`` (created or continued); write the outputs; with
    ``holdout`` seeds, then evaluate the pick and the defaults on them (:func:`vinebench.holdout.run_holdout`:
    ``holdout.json``, ``holdout.png``, ``report.html``; the summary gets a ``holdout`` key), on the small
    vines or on whole trials as ``holdout_vines`` says (:data:`vinebench.holdout.VINES`).

    ``out`` that is a non-empty folder holding neither a study nor vinebench's marker is refused, unless
    ``force`` (then its contents are deleted)."""
    if n_trials < 0 or (n_trials == 0 and holdout is None):
        raise UsageError(f"--trials {n_trials}: need at least 1 (0 only with --holdout, on an existing study)")
    if workers < 1:
        raise UsageError(f"--workers {workers}: need at least 1")
    if backend not in ("optuna", "ray"):
        raise UsageError(f"--backend {backend!r}: choose optuna or ray")
    if not 0.0 <= tolerance < 1.0:
        raise UsageError(f"--success-tolerance {tolerance:g}: choose a cut success rate in [0, 1)")
    if holdout is not None:
        from vinebench.holdout import check_holdout, check_vines

        check_holdout(holdout, seeds)
        check_vines(holdout_vines)
    out = check_output_dir(out, force=force, accept=STUDY_FILES)
    url = storage_url(storage, out)
    if n_trials == 0 and storage is None and not (out / "study.db").is_file():
        raise UsageError(f"--trials 0: {out} holds no study to take the pick from; run some --trials first")
    if force and out.is_dir() and not written_by_vinebench(out):
        shutil.rmtree(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create it: {(exc.strerror or str(exc)).lower()}") from None
    mark_dir(out, "tune")
    import optuna

    with study_lock(out):
        study = open_study(url, seeds, robot, sampler_seed, tolerance, create=n_trials > 0, mode=objective_mode)
        if storage is None:
            stale = fail_stale_trials(study)
            if stale and progress:
                print(f"vinebench tune: {stale} trial(s) left RUNNING by an interrupted call marked FAIL",
                      file=sys.stderr)
        n_before = len(study.trials)
        if n_trials and default_trial(study.get_trials(deepcopy=False)) is None:
            _optimize_embedded(study, 1, seeds, robot, tolerance, progress, desc="tune (defaults)")
            n_trials -= 1
        if n_trials:
            enqueue_anchors(study, n_trials)
            # Queued trials run here, before any worker starts: two processes may pop the same queued trial.
            queued = len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.WAITING,)))
            if queued and (workers > 1 or backend == "ray"):
                k = min(n_trials, queued)
                _optimize_embedded(study, k, seeds, robot, tolerance, progress, desc="tune (queued)")
                n_trials -= k
        if n_trials and backend == "optuna" and workers == 1:
            _optimize_embedded(study, n_trials, seeds, robot, tolerance, progress)
        elif n_trials and backend == "optuna":
            _optimize_parallel(url, n_trials, seeds, robot, tolerance,
                               worker_seeds(sampler_seed, n_before, workers), progress)
        elif n_trials:
            from vinebench.distributed import tune_on_ray

            tune_on_ray(url, n_trials, seeds, robot, out, workers=workers, address=address,
                        sampler_seed=worker_seeds(sampler_seed, n_before, 1)[0], tolerance=tolerance)
        study = open_study(url, seeds, robot, sampler_seed, tolerance)
        summary = write_outputs(study, out, url)
        if holdout is not None:
            from vinebench.holdout import run_holdout

            summary["holdout"] = run_holdout(study, out, holdout, robot, vines=holdout_vines,
                                             workers=workers if backend == "optuna" else 1, progress=progress)
        return summary


def _optimize_embedded(study, n_trials: int, seeds: Sequence[int], robot: str, tolerance: float, progress: bool,
                       desc: str = "tune") -> None:
    from tqdm import tqdm

    bar = tqdm(total=n_trials, desc=desc, unit="trial", file=sys.stderr, disable=not progress)
    try:
        study.optimize(objective(seeds, robot, tolerance), n_trials=n_trials, callbacks=[lambda s, t: bar.update(1)],
                       catch=())
    finally:
        bar.close()


def _worker(url: str, n_trials: int, seeds: list[int], robot: str, tolerance: float, sampler_seed: int,
            parent: int) -> int:
    """One worker process of :func:`_optimize_parallel`: ``n_trials`` trials of the study at ``url``. It exits
    when the calling process ``parent`` is gone (killed: its lock is released, and the next call marks the
    trial this worker was running FAIL)."""
    import threading

    import optuna

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(study_name=STUDY_NAME, storage=_storage(url), sampler=make_sampler(sampler_seed))
    study.optimize(objective(seeds, robot, tolerance), n_trials=n_trials, catch=())
    return n_trials


def _optimize_parallel(url: str, n_trials: int, seeds: Sequence[int], robot: str, tolerance: float,
                       sampler_seeds: list[int], progress: bool) -> None:
    """``n_trials`` trials shared among ``len(sampler_seeds)`` spawned processes on the same storage, each with
    its own sampler seed; the bar counts the trials the storage has finished."""
    import multiprocessing
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    import optuna
    from tqdm import tqdm

    k = len(sampler_seeds)
    shares = [n_trials // k + (i < n_trials % k) for i in range(k)]
    storage = _storage(url)
    study = optuna.load_study(study_name=STUDY_NAME, storage=storage)
    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED, optuna.trial.TrialState.FAIL)
    start = len(study.get_trials(deepcopy=False, states=finished))
    bar = tqdm(total=n_trials, desc=f"tune ({k} workers)", unit="trial", file=sys.stderr, disable=not progress)
    pool = ProcessPoolExecutor(max_workers=k, mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = [pool.submit(_worker, url, n, [int(s) for s in seeds], robot, tolerance, seed, os.getpid())
                   for n, seed in zip(shares, sampler_seeds) if n]
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=2.0, return_when=FIRST_EXCEPTION)
            for f in done:
                f.result()  # a worker's error stops the call; its finished trials stay in the storage
            bar.n = min(n_trials, len(study.get_trials(deepcopy=False, states=finished)) - start)
            bar.refresh()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        bar.close()
