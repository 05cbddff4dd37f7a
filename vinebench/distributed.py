"""Ray backends (optional extra ``pip install 'vinebench[ray]'``): cut trials and tuning on a Ray cluster.

* :func:`run_trials_ray`: ``vinebench trials ... --ray [ADDRESS]``: one Ray task per vine seed
  (1 CPU each); every task writes its trial folder through the runner's atomic
  ``trials/NNNNNN/`` rule, so the folder layout, resume and ``summary.json`` are the
  embedded runner's (:mod:`vinebench.runner`). The output folder must be on storage every
  node sees (a shared file system), as with ``--workers``.
* :func:`tune_on_ray`: ``vinebench tune --backend ray``: Ray Tune with Optuna's sampler
  (``ray.tune.search.optuna.OptunaSearch``) writing into the same Optuna storage as the
  embedded backend, so resume, ``best_params.json`` and ``study.png`` work the same.

``ADDRESS``: a running cluster (``ray://host:10001`` or ``host:6379``); ``None`` or ``"local"``
starts Ray on this machine with ``workers`` CPUs.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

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
                address: str | None = None, sampler_seed: int = 0) -> None:
    """Run ``n_trials`` more trials of the study at storage ``url`` (:func:`vinebench.tune.open_study` made it)
    as Ray Tune trials, ``workers`` at a time; Optuna's TPE sampler proposes, the results land in that storage."""
    init_ray(address, workers)
    import optuna

    # Ray Tune's newer console output prints its tables whatever verbose says; the classic one honours verbose=0.
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    from ray import tune
    from ray.tune.search.optuna import OptunaSearch

    from vinebench.tune import OBJECTIVES, STUDY_NAME, search_space

    storage = optuna.storages.RDBStorage(url)
    n_before = len(optuna.load_study(study_name=STUDY_NAME, storage=storage).trials)
    searcher = OptunaSearch(space=search_space(), metric=list(OBJECTIVES), mode=["max", "min"],
                            sampler=optuna.samplers.TPESampler(seed=sampler_seed + n_before, n_startup_trials=8),
                            study_name=STUDY_NAME, storage=storage)
    fn = tune.with_parameters(_trainable, seeds=[int(s) for s in seeds], robot=robot)
    tuner = tune.Tuner(
        tune.with_resources(fn, {"cpu": 1}),
        tune_config=tune.TuneConfig(search_alg=searcher, num_samples=n_trials, max_concurrent_trials=workers),
        run_config=tune.RunConfig(storage_path=str((Path(out) / "ray").resolve()), name="tune", verbose=0),
    )
    results = tuner.fit()
    errors = [r.error for r in results if r.error is not None]
    if errors:
        raise RuntimeError(f"{len(errors)} Ray Tune trial(s) failed; first: {errors[0]}")
