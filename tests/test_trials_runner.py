"""Contract of the multi-vine runner behind ``vinebench trials``: resume, kill -9, workers, summary."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vinebench.cli import main
from vinebench.errors import UsageError
from vinebench.runner import finished_seeds, format_table, run_trials, trial_dir


def fake_trial(seed: int, out: Path, options: dict) -> dict:
    """Deterministic stand-in for a cut trial: metrics derived from the seed."""
    time.sleep(float(options.get("sleep", 0.0)))
    (out / "marker.txt").write_text(str(seed))
    return {"format": "fake", "seed": seed, "metrics": fake_metrics(seed)}


def fake_metrics(seed: int) -> dict:
    n = seed % 4 + 1
    ok = n - (seed % 2)
    return {"cut_success_rate": ok / n, "cuts_attempted": n, "cuts_succeeded": ok, "damaging_cuts": 0,
            "collisions": seed % 2, "unreachable": 0, "sim_time_s": 2.0 * n, "time_per_cut_s": 2.0, "wall_time_s": 0.1}


def _seed_folders(out: Path) -> list[str]:
    return sorted(p.name for p in (out / "trials").iterdir())


def test_summary_recomputed_from_result_files(tmp_path):
    summary = run_trials(range(3, 7), tmp_path, fake_trial, progress=False)
    assert summary["finished"] == [3, 4, 5, 6]
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == json.loads(json.dumps(summary))
    rates = [fake_metrics(s)["cut_success_rate"] for s in range(3, 7)]
    assert summary["metrics"]["cut_success_rate"]["mean"] == pytest.approx(sum(rates) / 4)
    assert summary["metrics"]["cut_success_rate"]["min"] == pytest.approx(min(rates))
    assert summary["totals"]["cuts_attempted"] == sum(s % 4 + 1 for s in range(3, 7))
    table = format_table(summary)
    assert "mean" in table and "success" in table and len(table.splitlines()) == 4 + 4 + 3


def test_existing_out_refused_without_resume(tmp_path):
    run_trials(range(0, 2), tmp_path, fake_trial, progress=False)
    with pytest.raises(UsageError, match="--resume"):
        run_trials(range(0, 3), tmp_path, fake_trial, progress=False)


def test_resume_runs_only_missing_seeds(tmp_path):
    run_trials(range(0, 2), tmp_path, fake_trial, progress=False)
    before = (trial_dir(tmp_path, 0) / "results.json").stat().st_mtime_ns
    summary = run_trials(range(0, 4), tmp_path, fake_trial, resume=True, progress=False)
    assert summary["finished"] == [0, 1, 2, 3]
    assert (trial_dir(tmp_path, 0) / "results.json").stat().st_mtime_ns == before


def test_workers_give_the_same_results_as_serial(tmp_path):
    a, b = tmp_path / "serial", tmp_path / "pool"
    run_trials(range(10, 14), a, fake_trial, progress=False)
    run_trials(range(10, 14), b, fake_trial, workers=2, progress=False)
    for s in range(10, 14):
        assert (trial_dir(a, s) / "results.json").read_bytes() == (trial_dir(b, s) / "results.json").read_bytes()


_KILLED_RUN = """
import sys, time
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_trials_runner import fake_trial
from vinebench.runner import run_trials
run_trials(range(0, 12), Path({out!r}), fake_trial, options={{"sleep": 0.25}}, progress=False)
"""


def test_resume_after_kill_9_loses_and_duplicates_nothing(tmp_path):
    out = tmp_path / "runs"
    code = _KILLED_RUN.format(tests=str(Path(__file__).parent), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", code], env={**os.environ})
    deadline = time.monotonic() + 60
    while len(finished_seeds(out)) < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = finished_seeds(out)
    assert 3 <= len(partial) < 12, "the run must be cut off mid-way"
    summary = run_trials(range(0, 12), out, fake_trial, options={"sleep": 0.25}, resume=True, progress=False)
    assert summary["finished"] == list(range(12))
    assert _seed_folders(out) == [f"{s:06d}" for s in range(12)]  # no leftovers, no duplicates
    for s in range(12):
        res = json.loads((trial_dir(out, s) / "results.json").read_text())
        assert res["metrics"] == fake_metrics(s)
        assert res["seed"] == s and (trial_dir(out, s) / "marker.txt").read_text() == str(s)


@pytest.mark.parametrize("argv, needle", [
    (["trials", "--seeds", "5:3"], "--seeds"),
    (["trials", "--seeds", "0:2", "--workers", "0"], "--workers"),
    (["trials", "--seeds", "0:2", "--robot", "nosuchrobot"], "--robot"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err
    assert not (tmp_path / "o").exists()


def test_resume_with_other_options_is_refused(tmp_path):
    """``options.json`` records the run's options; resuming with others would mix two settings in one folder."""
    run_trials(range(0, 2), tmp_path, fake_trial, options={"perception": "oracle"}, progress=False)
    assert json.loads((tmp_path / "options.json").read_text()) == {"perception": "oracle"}
    with pytest.raises(UsageError, match=r"perception 'oracle' \(now 'learned'\)"):
        run_trials(range(0, 3), tmp_path, fake_trial, options={"perception": "learned"}, resume=True, progress=False)
    assert finished_seeds(tmp_path) == {0, 1}  # nothing ran
    summary = run_trials(range(0, 3), tmp_path, fake_trial, options={"perception": "oracle"}, resume=True, progress=False)
    assert summary["finished"] == [0, 1, 2]
    (tmp_path / "options.json").write_text("{not json")
    with pytest.raises(UsageError, match="options.json is not valid JSON"):
        run_trials(range(0, 3), tmp_path, fake_trial, options={"perception": "oracle"}, resume=True, progress=False)
