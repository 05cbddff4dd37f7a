"""Ray backends on a local Ray (2 CPUs): trials per seed as Ray tasks with the runner's layout and resume,
``vinebench tune --backend ray`` filling the same Optuna study; one clear line when Ray is missing."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from vinebench.errors import UsageError


def test_missing_ray_says_how_to_install(monkeypatch):
    from vinebench import distributed

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(UsageError, match=r"pip install 'vinebench\[ray\]'") as exc:
        distributed.require_ray()
    assert "\n" not in str(exc.value)


ray = pytest.importorskip("ray", reason="Ray is an optional extra (pip install '.[ray]'); not installed here")


@pytest.fixture(scope="module")
def local_ray():
    from vinebench.distributed import init_ray

    init_ray(None, 2)
    # Ray workers cannot import this test module by name: ship its functions by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    ray.shutdown()


def _tiny_trial(seed: int, out: Path, options: dict) -> dict:
    """A trial function with the runner's contract, cheap enough to test the backend's bookkeeping."""
    (out / "marker.txt").write_text(f"{seed} {options['tag']}")
    return {"seed": seed, "metrics": {"cut_success_rate": seed / 10, "cuts_attempted": 1, "cuts_succeeded": seed % 2,
                                      "time_per_cut_s": 2.0 + seed}}


def test_trials_on_ray_match_the_runner_layout_and_resume(tmp_path, local_ray):
    from vinebench import runner
    from vinebench.distributed import run_trials_ray

    out = tmp_path / "t"
    summary = run_trials_ray(range(3, 6), out, _tiny_trial, options={"tag": "x"}, progress=False)
    assert summary["finished"] == [3, 4, 5]
    assert all((runner.trial_dir(out, s) / "results.json").is_file() for s in (3, 4, 5))
    assert summary == json.loads((out / "summary.json").read_text()) == runner.summarize(out, range(3, 6))
    with pytest.raises(UsageError, match="--resume"):
        run_trials_ray(range(3, 6), out, _tiny_trial, options={"tag": "x"}, progress=False)
    with pytest.raises(UsageError, match="other options"):  # one folder, one setting
        run_trials_ray(range(3, 8), out, _tiny_trial, options={"tag": "y"}, resume=True, progress=False)
    before = (runner.trial_dir(out, 3) / "results.json").stat().st_mtime_ns
    more = run_trials_ray(range(3, 8), out, _tiny_trial, options={"tag": "x"}, resume=True, progress=False)
    assert more["finished"] == [3, 4, 5, 6, 7]
    assert (runner.trial_dir(out, 3) / "results.json").stat().st_mtime_ns == before  # finished vines are kept


@pytest.mark.slow
def test_tune_backend_ray_fills_the_optuna_study(tmp_path, local_ray):
    import optuna

    from vinebench import tune

    out = tmp_path / "s"
    summary = tune.run_study(2, range(1, 2), out, backend="ray", workers=2, progress=False)
    assert summary["trials_complete"] == 2 and summary["default"]["trial"] == 0
    from vinebench.approach import ApproachParams

    ApproachParams.from_json(out / "best_params.json")
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune.storage_url(None, out))
    default = next(t for t in study.trials if t.number == 0)
    assert default.params == {n: ApproachParams().vector((n,))[0] for n in default.params}
    ray_trials = [t for t in study.trials if t.number != 0]
    # each Ray trial carries its per-vine metrics and constraint values: the pick rule and the sampler read them
    assert ray_trials and all(len(t.user_attrs["metrics"]["per_vine"]) == 1 for t in ray_trials)
    assert all(set(t.constraints) == set(tune.CONSTRAINTS) for t in ray_trials)
