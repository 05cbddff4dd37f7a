"""Contract of ``vinebench tune --holdout A:B``: holdout.json's keys, the paired bootstrap, held-out seeds apart
from the study's (one line, exit 2), an interrupted check resuming from its per-vine cache."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vinebench import holdout, tune
from vinebench.approach import ApproachParams
from vinebench.cli import main

SIDE_KEYS = {"trial", "params", "cut_success_rate", "cut_success_rate_pooled", "time_per_cut_s",
             "time_per_cut_pooled_s", "damaging_cuts", "limit_violations", "gt_cuts", "cuts_succeeded",
             "cuts_executed", "sim_time_s", "vines_without_cut", "per_vine"}


def _fake_evaluate(calls=None):
    """4 cuts a vine; a faster joint speed scale takes less time per cut; vine 12 gets no cut executed."""
    def run(params: ApproachParams, seeds, robot="panda"):
        if calls is not None:
            calls.append((params.velocity_scale, [int(s) for s in seeds]))
        return tune.totals([tune.vine_record(int(s), 4, 3 if s % 2 else 4, 0 if s == 12 else 4, 0, 0,
                                             0.0 if s == 12 else 4 * (5.0 + s % 3) / params.velocity_scale)
                            for s in seeds])
    return run


@pytest.mark.slow
def test_holdout_writes_holdout_json_with_the_issue_keys(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["tune", "--trials", "1", "--seeds", "1:2", "--holdout", "7:9", "--out", str(out)]) == 0
    doc = json.loads((out / "holdout.json").read_text())
    assert doc["format"] == "vinebench.holdout/1" and doc["seeds"] == [7, 8]
    for name in ("best", "default"):
        assert SIDE_KEYS <= set(doc[name])
        assert [v["seed"] for v in doc[name]["per_vine"]] == [7, 8]
    p = doc["paired"]
    for key in ("cut_success_rate", "time_per_cut_s", "damaging_cuts"):
        assert set(p[key]) >= {"mean", "interval95"} and len(p[key]["interval95"]) == 2
    assert set(p["time_per_cut_relative"]) == {"value", "interval95"}
    assert doc["bootstrap"]["resamples"] == holdout.RESAMPLES and doc["bootstrap"]["seed"] == holdout.BOOTSTRAP_SEED
    # one trial is the defaults: the pick is the defaults, so every paired difference is 0
    assert doc["same_params"] and p["cut_success_rate"]["mean"] == 0.0
    # the held-out vine's figures are what evaluating it gives (deterministic)
    again = tune.evaluate(ApproachParams(), [7])["per_vine"][0]
    assert doc["default"]["per_vine"][0] == again
    assert (out / "holdout.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (out / "report.html").read_text()
    assert "holdout.png" in page and "study.png" in page and "Held-out vines 7:9" in page
    assert "held-out 2 small vines" in capsys.readouterr().out


def test_holdout_alone_on_an_existing_study_with_trials_0(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tune, "evaluate", _fake_evaluate())
    out = tmp_path / "s"
    tune.run_study(2, range(0, 2), out, progress=False)
    before = (out / "study.db").stat().st_size
    assert main(["tune", "--trials", "0", "--seeds", "0:2", "--holdout", "10:14", "--out", str(out)]) == 0
    doc = json.loads((out / "holdout.json").read_text())
    assert doc["seeds"] == [10, 11, 12, 13]
    assert (out / "study.db").stat().st_size == before
    assert "held-out 4 small vines" in capsys.readouterr().out


@pytest.mark.parametrize("argv,words", [
    (["--trials", "1", "--seeds", "0:4", "--holdout", "3:6"], "overlaps the study's --seeds 0:4"),
    (["--trials", "1", "--seeds", "0:4", "--holdout", "6:5"], "--holdout 6:5: empty or reversed range"),
    (["--trials", "0", "--seeds", "0:4"], "--trials 0: need at least 1"),
    (["--trials", "0", "--seeds", "0:4", "--holdout", "5:6"], "holds no study"),
    (["--trials", "1", "--seeds", "0:4", "--success-tolerance", "1.5"], "--success-tolerance 1.5"),
    (["--trials", "1", "--seeds", "0:4", "--workers", "0"], "--workers 0"),
])
def test_bad_holdout_input_one_line_exit_2_nothing_written(tmp_path, capsys, argv, words):
    out = tmp_path / "o"
    assert main(["tune", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err
    assert not out.exists()


def test_interrupted_holdout_resumes_from_its_cache(tmp_path, monkeypatch):
    calls = []
    fake = _fake_evaluate(calls)
    monkeypatch.setattr(tune, "evaluate", fake)
    out = tmp_path / "s"
    tune.run_study(1, range(0, 2), out, progress=False)  # the defaults only: pick = defaults
    study = tune.open_study(tune.storage_url(None, out), range(0, 2), "panda")
    calls.clear()

    def flaky(params, seeds, robot="panda"):
        if len(calls) == 2:
            raise KeyboardInterrupt
        return fake(params, seeds, robot)

    monkeypatch.setattr(tune, "evaluate", flaky)
    with pytest.raises(KeyboardInterrupt):
        holdout.run_holdout(study, out, range(10, 14), "panda", progress=False)
    assert not (out / "holdout.json").exists()
    monkeypatch.setattr(tune, "evaluate", fake)
    doc = holdout.run_holdout(study, out, range(10, 14), "panda", progress=False)
    assert [s for _, seeds in calls for s in seeds] == [10, 11, 12, 13]  # 10, 11 cached, then 12, 13
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "study.json").write_text((out / "study.json").read_text())
    assert holdout.run_holdout(study, fresh, range(10, 14), "panda", progress=False) == doc


def test_a_cached_vine_of_other_parameters_is_evaluated_again(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(tune, "evaluate", _fake_evaluate(calls))
    p = ApproachParams()
    holdout.vine_records(p, [3], "panda", tmp_path)
    path = next((tmp_path / holdout.cache_key(p, "panda")).glob("*.json"))
    doc = json.loads(path.read_text())
    doc["params"]["velocity_scale"] = 0.123
    path.write_text(json.dumps(doc))
    holdout.vine_records(p, [3], "panda", tmp_path)
    assert len(calls) == 2


def test_paired_differences_and_their_bootstrap_intervals():
    fake = _fake_evaluate()
    d = fake(ApproachParams(velocity_scale=0.5), range(10, 16))["per_vine"]
    b = fake(ApproachParams(velocity_scale=1.0), range(10, 16))["per_vine"]
    b[1] = tune.vine_record(11, 4, 4, 4, 1, 0, 8.0)  # one more success and a damaging cut on vine 11
    timed = [bool(x["cuts_executed"] and y["cuts_executed"]) for x, y in zip(b, d)]
    p = holdout.paired(b, d, timed, np.random.default_rng(0), resamples=2000)
    assert p["vines"] == 6 and p["vines_untimed"] == [12] and p["vines_timed"] == 5
    assert p["cut_success_rate"]["mean"] == pytest.approx(0.25 / 6)
    assert p["damaging_cuts"] == {**p["damaging_cuts"], "total": 1, "mean": pytest.approx(1 / 6)}
    tb = [x["time_per_cut_s"] for x, t in zip(b, timed) if t]
    td = [x["time_per_cut_s"] for x, t in zip(d, timed) if t]
    assert p["time_per_cut_relative"]["value"] == pytest.approx(np.mean(tb) / np.mean(td) - 1)
    for key in ("cut_success_rate", "damaging_cuts", "time_per_cut_s"):
        lo, hi = p[key]["interval95"]
        assert lo <= p[key]["mean"] <= hi
    lo, hi = p["time_per_cut_relative"]["interval95"]
    assert lo <= p["time_per_cut_relative"]["value"] <= hi < 0
    assert holdout.paired(b, d, timed, np.random.default_rng(0), resamples=2000) == p  # one seeded generator


@pytest.mark.slow
def test_holdout_on_full_vines_runs_whole_trials_as_vinebench_trials_does(tmp_path, monkeypatch, capsys):
    """--holdout-vines full: each held-out vine is one whole cut trial (exact masks, pipeline points); its
    record is that trial's metrics, and the report and the closing line say which vines were run."""
    from vinebench.trial import trial_for_seed

    monkeypatch.setattr(tune, "evaluate", _fake_evaluate())
    out = tmp_path / "s"
    tune.run_study(1, range(0, 2), out, progress=False)  # the defaults only: one full trial a vine
    assert main(["tune", "--trials", "0", "--seeds", "0:2", "--holdout", "9980:9981", "--holdout-vines", "full",
                 "--out", str(out)]) == 0
    doc = json.loads((out / "holdout.json").read_text())
    assert doc["vines"] == "full" and doc["seeds"] == [9980]
    rec = doc["default"]["per_vine"][0]
    m = trial_for_seed(9980, tmp_path, {"perception": "oracle", "approach": ApproachParams().to_dict()})["metrics"]
    assert (rec["gt_cuts"], rec["cuts_succeeded"], rec["cuts_executed"]) == (m["gt_cuts"], m["cuts_succeeded"],
                                                                             m["cuts_attempted"])
    assert rec["gt_cuts"] > 3 and rec["time_per_cut_s"] == pytest.approx(m["time_per_cut_s"], abs=1e-3)
    assert "whole cut trials" in (out / "report.html").read_text()
    assert "held-out 1 full vines" in capsys.readouterr().out
    # the small-vine cache is apart: the same seeds on small vines are evaluated again, not read back
    calls = []
    monkeypatch.setattr(tune, "evaluate", _fake_evaluate(calls))
    holdout.run_holdout(tune.open_study(tune.storage_url(None, out), range(0, 2), "panda"), out, [9980], "panda",
                        progress=False)
    assert calls


@pytest.mark.slow
def test_held_out_vines_in_worker_processes_give_the_records_of_one_process(tmp_path):
    p = ApproachParams(velocity_scale=1.0)
    two = holdout.vine_records(p, [7, 8], "panda", tmp_path / "two", workers=2)
    one = holdout.vine_records(p, [7, 8], "panda", tmp_path / "one", workers=1)
    assert two == one and [r["seed"] for r in two] == [7, 8]
    assert len(list((tmp_path / "two" / holdout.cache_key(p, "panda")).glob("*.json"))) == 2
