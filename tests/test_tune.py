"""Contract of ``vinebench tune`` (embedded Optuna backend): outputs, resume, the pick rule, no finished trial
lost to an interruption, bad input in one line with exit status 2."""

from __future__ import annotations

import dataclasses

import json

import optuna
import pytest

from vinebench import tune
from vinebench.approach import ApproachParams, tunable
from vinebench.cli import main


def _fake_evaluate(params: ApproachParams, seeds, robot="panda"):
    """Stand-in for the simulation (the study machinery is under test): 4 cuts a vine, of which more succeed with
    a longer stand-off; time per cut falls with the joint speed scale."""
    ok = int(round(4 * params.standoff_m / 0.2))
    return tune.totals([tune.vine_record(int(s), 4, ok, 4, 0, 0, 4 * 5.0 / params.velocity_scale) for s in seeds])


def _finished(study) -> list:
    return tune.complete_trials(study) + tune.pruned_trials(study)


def test_tune_end_to_end_writes_loadable_best_params_and_plot(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["tune", "--trials", "1", "--seeds", "1:2", "--out", str(out)]) == 0
    best = ApproachParams.from_json(out / "best_params.json")  # what `trial --approach` loads
    summary = json.loads((out / "study.json").read_text())
    assert summary["format"] == "vinebench.tune/1" and summary["trials_complete"] == 1
    assert summary["default"]["trial"] == 0  # the defaults are the study's first trial
    assert summary["best"]["params"] == best.to_dict()
    assert best == ApproachParams()  # the only trial is the defaults: the pick is them, nulls included
    assert (out / "study.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "study.png" in (out / "report.html").read_text() and not (out / "holdout.json").exists()
    # the default trial's stored metrics are what evaluating the defaults gives (deterministic evaluation)
    again = tune.evaluate(ApproachParams(), [1])
    assert {k: again[k] for k in tune.OBJECTIVES} == {k: summary["default"][k] for k in tune.OBJECTIVES}
    assert "cut success" in capsys.readouterr().out


def test_second_call_continues_the_study(tmp_path, monkeypatch):
    monkeypatch.setattr(tune, "evaluate", _fake_evaluate)
    out = tmp_path / "s"
    url = tune.storage_url(None, out)
    first = tune.run_study(3, range(0, 2), out, progress=False)
    before = [(t.params, t.values) for t in optuna.load_study(study_name=tune.STUDY_NAME, storage=url).trials]
    second = tune.run_study(2, range(0, 2), out, progress=False)
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=url)
    assert first["trials_complete"] + first["trials_pruned"] == 3
    assert second["trials_complete"] + second["trials_pruned"] == 5
    assert [(t.params, t.values) for t in study.trials[:3]] == before
    assert len({tuple(sorted(t.params.items())) for t in study.trials}) == 5  # no point drawn twice


def test_interrupted_study_keeps_every_finished_trial(tmp_path, monkeypatch):
    calls = []

    def flaky(params, seeds, robot="panda"):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return _fake_evaluate(params, seeds)

    monkeypatch.setattr(tune, "evaluate", flaky)
    out = tmp_path / "s"
    with pytest.raises(KeyboardInterrupt):
        tune.run_study(5, range(0, 1), out, progress=False)
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune.storage_url(None, out))
    assert len(_finished(study)) == 2
    monkeypatch.setattr(tune, "evaluate", _fake_evaluate)
    again = tune.run_study(1, range(0, 1), out, progress=False)
    assert again["trials_complete"] + again["trials_pruned"] == 3


@pytest.mark.parametrize("argv,words", [
    (["--seeds", "3:1"], "empty or reversed range"),
    (["--seeds", "0:0"], "empty or reversed range"),
    (["--seeds", "0:1", "--storage", "redis://localhost/0"], "unknown storage URL"),
    (["--seeds", "0:1", "--trials", "0"], "--trials 0"),
])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, argv, words):
    out = tmp_path / "o"
    args = ["tune", "--trials", "1", "--out", str(out)] + argv
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err
    assert not out.exists()


def test_resuming_with_other_seeds_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tune, "evaluate", _fake_evaluate)
    out = tmp_path / "s"
    tune.run_study(1, range(0, 2), out, progress=False)
    assert main(["tune", "--trials", "1", "--seeds", "0:3", "--out", str(out)]) == 2
    assert "was tuned with seeds = [0, 1]" in capsys.readouterr().err


def test_search_space_is_the_tunable_ranges():
    assert set(tune.search_space()) == set(tunable())


_KILLED_CALL = """
import os, signal, sys
from pathlib import Path
from vinebench import tune
out = Path(sys.argv[1])
out.mkdir()
with tune.study_lock(out):
    study = tune.open_study(tune.storage_url(None, out), [1], "panda")
    study.ask()  # the enqueued defaults trial, now RUNNING
    os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_trial_left_running_by_kill_9_is_failed_on_resume_and_the_defaults_queued_again(tmp_path, monkeypatch,
                                                                                          capsys):
    import subprocess
    import sys

    out = tmp_path / "s"
    res = subprocess.run([sys.executable, "-c", _KILLED_CALL, str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == -9, res.stderr
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune.storage_url(None, out))
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.RUNNING]
    monkeypatch.setattr(tune, "evaluate", _fake_evaluate)
    tune.run_study(2, [1], out, progress=True)
    assert "1 trial(s) left RUNNING" in capsys.readouterr().err
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune.storage_url(None, out))
    states = [t.state for t in study.trials]
    assert states[0] == optuna.trial.TrialState.FAIL and states[1] == optuna.trial.TrialState.COMPLETE
    assert len(states) == 3 and states[2] != optuna.trial.TrialState.RUNNING
    assert study.trials[1].user_attrs.get("default")  # the defaults ran again
    assert json.loads((out / "study.json").read_text())["default"]["trial"] == 1


def test_a_second_live_call_on_the_same_study_is_refused(tmp_path):
    from vinebench.errors import UsageError

    with tune.study_lock(tmp_path):
        with pytest.raises(UsageError, match="another `vinebench tune` is running"):
            with tune.study_lock(tmp_path):
                pass
    with tune.study_lock(tmp_path):  # released
        pass


def test_a_new_study_minimizes_time_alone_and_pareto_is_a_choice_fixed_for_the_study(tmp_path, monkeypatch):
    """--objective time (the default): one direction, the trial's value is its time per cut, both figures kept
    in its metrics; --objective pareto: two directions; another objective on resume is refused in one line."""
    monkeypatch.setattr(tune, "evaluate", _fake_evaluate)
    url = tune.storage_url(None, tmp_path / "t")
    summary = tune.run_study(2, range(0, 2), tmp_path / "t", progress=False)
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=url)
    assert summary["objective"] == "time" and summary["objectives"] == {"time_per_cut_s": "minimize"}
    assert [len(t.values) for t in tune.complete_trials(study)] == [1] * len(tune.complete_trials(study))
    t0 = tune.complete_trials(study)[0]
    assert t0.values[0] == t0.user_attrs["metrics"]["time_per_cut_s"]
    assert tune.run_study(1, range(0, 2), tmp_path / "t", progress=False)["objective"] == "time"  # kept on resume
    pareto = tune.run_study(1, range(0, 2), tmp_path / "p", objective_mode="pareto", progress=False)
    assert pareto["objectives"] == {"cut_success_rate": "maximize", "time_per_cut_s": "minimize"}
    with pytest.raises(tune.UsageError, match="objective = time, not pareto") as exc:
        tune.run_study(1, range(0, 2), tmp_path / "t", objective_mode="pareto", progress=False)
    assert "\n" not in str(exc.value)


def test_a_new_study_tries_the_fast_corners_right_after_the_defaults(tmp_path, monkeypatch):
    """The anchors are queued after the defaults, in order, once per study; one equal to the defaults or to an
    earlier anchor is left out."""
    monkeypatch.setattr(tune, "evaluate", _fake_evaluate)
    corner = tune.fast_corner()
    assert corner.velocity_scale == 1.0 and corner.close_dwell_s == 0.0 and corner.retreat_accel_mps2 == 3.0
    assert corner.standoff_m == ApproachParams().standoff_m  # the geometry and the guards stay the defaults'
    assert {k: getattr(corner, k) for k in tune.GUARD} == {k: getattr(ApproachParams(), k) for k in tune.GUARD}
    guarded = tune.guarded_fast_corner()
    assert {k: getattr(guarded, k) for k in tune.GUARD} == tune.GUARD
    assert dataclasses.replace(guarded, **{k: getattr(ApproachParams(), k) for k in tune.GUARD}) == corner
    anchors = {"slow": lambda: ApproachParams(velocity_scale=0.3), "defaults": ApproachParams,
               "slow again": lambda: ApproachParams(velocity_scale=0.3), "fast": lambda: ApproachParams(velocity_scale=0.9)}
    monkeypatch.setattr(tune, "ANCHORS", anchors)
    tune.run_study(4, range(0, 2), tmp_path / "s", progress=False)
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune.storage_url(None, tmp_path / "s"))
    assert study.trials[0].user_attrs.get("default")
    assert [t.user_attrs.get("anchor") for t in study.trials[1:3]] == ["slow", "fast"]
    assert [tune.params_of(t).velocity_scale for t in study.trials[1:3]] == [0.3, 0.9]
    tune.run_study(1, range(0, 2), tmp_path / "s", progress=False)  # a later call queues no anchor again
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune.storage_url(None, tmp_path / "s"))
    assert [t.user_attrs.get("anchor") for t in study.trials].count("fast") == 1 and len(study.trials) == 5
