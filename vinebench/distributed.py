"""Ray backends (optional extra ``pip install 'vinebench[ray]'``): cut trials and tuning on a Ray cluster.

* :func:`run_trials_ray`: ``vinebench trials ... --ray [ADDRESS]``: one Ray task per vine seed
  (1 CPU each); every task writes its trial folder through the runner's atomic
  ``trials/NNNNNN/`` rule, so the folder layout, resume and ``summary.json`` are the
  embedded runner's (:mod:`vinebench.runner`). The output folder must be on storage every
  node sees (a shared file system), as with ``--workers``.
* :func:`tune_on_ray`: ``vinebench tune --backend ray``: Ray Tune with Optuna's sampler
  (``ray.tune.search.optuna.OptunaSearch``, with the study's feasibility constraints) writing into the
  same Optuna storage as the embedded backend, so resume, the pick, ``best_params.json``, ``study.png``
  and ``--holdout`` work the same; Ray trials run on every vine (no successive halving).

``ADDRESS``: a running cluster (``ray://host:10001`` or ``host:6379``); ``None`` or ``"local"``
starts Ray on this machine with ``workers`` CPUs.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from vinebench.errors import UsageError

INSTALL_HINT = "install the extra: pip install 'vinebench[ray]' (or pip install 'ray[tune]>=2.9')"


def require_ray():
    """The ``ray`` module, or one line saying how to get it."""
    try:
        import ray
    except ImportError:
        raise UsageError(f"Ray is not installed; {INSTALL_HINT}") from None
    return ray


def init_ray(address: str | None, workers: int):
    """Connect to ``address`` or start a local Ray with ``workers`` CPUs; returns the ray module."""
    ray = require_ray()
    if ray.is_initialized():
        return ray
    try:
        if address in (None, "", "local"):
            # address="local": a new Ray of our own, even when another one runs on this machine (its
            # /tmp/ray/ray_current_cluster would otherwise be joined, refusing num_cpus)
            ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        else:
            ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        raise UsageError(f"--ray {address}: cannot connect to a Ray cluster ({str(exc).splitlines()[0]})") from None
    return ray


def run_trials_ray(seeds: Sequence[int], out: Path, trial_fn: Callable, *, options: dict | None = None,
                   resume: bool = False, address: str | None = None, workers: int = 2,
                   force: bool = False, progress: bool = True) -> dict[str, Any]:
    """:func:`vinebench.runner.run_trials` with one Ray task per unfinished seed instead of a process pool."""
    from tqdm import tqdm

    from vinebench import runner
    from vinebench.io import write_json

    out = Path(out)
    options = dict(options or {})
    done = runner.prepare_out(out, options, resume, force)
    todo = [s for s in seeds if s not in done]
    if todo:
        ray = init_ray(address, workers)
        task = ray.remote(num_cpus=1)(runner._run_one)
        pending = [task.remote(trial_fn, s, out, options) for s in todo]
        bar = tqdm(total=len(seeds), initial=len(seeds) - len(todo), desc="trials (ray)", unit="vine",
                   file=sys.stderr, disable=not progress)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                ray.get(ready)  # a failed trial stops the run; finished vines stay on disk
                bar.update(len(ready))
        finally:
            bar.close()
    summary = runner.summarize(out, seeds)
    write_json(out / "summary.json", summary)
    return summary


def _trainable(config: dict, seeds: list[int], robot: str) -> dict[str, Any]:
    """One Ray Tune trial: evaluate the approach parameters ``config`` on ``seeds``."""
    from vinebench.approach import ApproachParams
    from vinebench.tune import evaluate

    return evaluate(ApproachParams(**config), seeds, robot)


def tune_on_ray(url: str, n_trials: int, seeds: Sequence[int], robot: str, out: Path, *, workers: int = 2,
                address: str | None = None, sampler_seed: int = 0, tolerance: float | None = None) -> None:
    """Run ``n_trials`` more trials of the study at storage ``url`` (:func:`vinebench.tune.open_study` made it, and
    its defaults trial has finished) as Ray Tune trials, ``workers`` at a time; Optuna's TPE sampler proposes with
    the study's feasibility constraints, the results land in that storage with each trial's per-vine metrics.
    A Ray trial runs on every vine (no successive halving)."""
    init_ray(address, workers)
    import optuna

    # Ray Tune's newer console output prints its tables whatever verbose says; the classic one honours verbose=0.
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    # Its result files: JSON and CSV (below), not TensorBoard's, which cannot log a trial's per-vine list and
    # warns about it on the console.
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    from ray import tune
    from ray.tune.logger import CSVLoggerCallback, JsonLoggerCallback
    from ray.tune.search.optuna import OptunaSearch

    from vinebench.tune import (
        DEFAULT_OBJECTIVE,
        OBJECTIVE_MODES,
        STUDY_NAME,
        SUCCESS_TOLERANCE,
        default_trial,
        make_sampler,
        paired_constraints,
        record_constraints,
        search_space,
        totals,
    )

    storage = optuna.storages.RDBStorage(url)
    study = optuna.load_study(study_name=STUDY_NAME, storage=storage)
    tolerance = study.user_attrs.get("success_tolerance", SUCCESS_TOLERANCE) if tolerance is None else tolerance
    base = default_trial(study.get_trials(deepcopy=False))
    if base is None:
        raise RuntimeError("the defaults trial has not finished: run it before the Ray Tune trials")
    base_metrics = base.user_attrs["metrics"]

    class _Search(OptunaSearch):
        """OptunaSearch that stores a finished trial's metrics and constraint values on its Optuna trial
        (the sampler's ``constraints_func`` and the pick rule read them) before telling the result."""

        def on_trial_complete(self, trial_id: str, result: dict | None = None, error: bool = False) -> None:
            ot_trial = self._ot_trials.get(trial_id)
            if result and ot_trial is not None and "per_vine" in result:
                metrics = totals(result["per_vine"])
                ot_trial.set_user_attr("metrics", metrics)
                ot_trial.set_user_attr("vines", len(metrics["per_vine"]))
                record_constraints(ot_trial, paired_constraints(metrics, base_metrics, tolerance))
            super().on_trial_complete(trial_id, result, error)

    figures, directions = OBJECTIVE_MODES[study.user_attrs.get("objective", DEFAULT_OBJECTIVE)]
    searcher = _Search(space=search_space(), metric=list(figures), mode=[d[:3] for d in directions],
                       sampler=make_sampler(sampler_seed), study_name=STUDY_NAME, storage=storage)
    fn = tune.with_parameters(_trainable, seeds=[int(s) for s in seeds], robot=robot)
    tuner = tune.Tuner(
        tune.with_resources(fn, {"cpu": 1}),
        tune_config=tune.TuneConfig(search_alg=searcher, num_samples=n_trials, max_concurrent_trials=workers),
        run_config=tune.RunConfig(storage_path=str((Path(out) / "ray").resolve()), name="tune", verbose=0,
                                  callbacks=[JsonLoggerCallback(), CSVLoggerCallback()]),
    )
    results = tuner.fit()
    errors = [r.error for r in results if r.error is not None]
    if errors:
        raise RuntimeError(f"{len(errors)} Ray Tune trial(s) failed; first: {errors[0]}")
