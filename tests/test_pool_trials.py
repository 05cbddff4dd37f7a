"""benchmarks/pool_trials.py: trial runs taken together, per set and over all sets."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

_DIR = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(_DIR))  # pool_trials imports compare_trials from its own folder, as when run as a script
_spec = importlib.util.spec_from_file_location("pool_trials", _DIR / "pool_trials.py")
pool = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pool)


def _write(folder: Path, seed: int, made: int, gt: int, damaging: int = 0, metrics: bool = True) -> None:
    """A minimal results.json with the trial's metrics: ``made`` of ``gt`` ground-truth cuts."""
    doc = {"format": "vinebench.trial/1", "seed": seed,
           "scoring": {"gt": [{"organ": i, "success": i < made, "reason": None if i < made else "missed"} for i in range(gt)]}}
    if metrics:
        doc["metrics"] = {"cut_success_rate": made / gt, "cuts_succeeded": made, "gt_cuts": gt, "damaging_cuts": damaging}
    d = folder / f"{seed:06d}"
    d.mkdir(parents=True)
    (d / "results.json").write_text(json.dumps(doc))


def test_each_set_and_all_sets_get_mean_pooled_damaging_and_a_seeded_interval(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    _write(a, 1, 3, 4, damaging=1)
    _write(a, 2, 10, 10)
    _write(b, 3, 1, 2)
    assert pool.main([str(a), str(b), "--target", "0.75", "--resamples", "500"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3
    assert out[0].startswith(f"{a}: 2 vines, mean 0.8750") and "pooled 13 / 14 (0.9286), damaging 1, target 0.75 met" in out[0]
    assert out[1].startswith(f"{b}: 1 vines, mean 0.5000 (95 % 0.500-0.500)") and out[1].endswith("not met")
    assert out[2].startswith("all: 3 vines, mean 0.7500") and "pooled 14 / 16 (0.8750), damaging 1, target 0.75 met" in out[2]
    assert pool.main([str(a), str(b), "--target", "0.75", "--resamples", "500"]) == 0
    assert capsys.readouterr().out.splitlines() == out  # seeded generators: the same intervals
    assert pool.main([str(b), str(a), "--target", "0.75", "--resamples", "500"]) == 0
    assert capsys.readouterr().out.splitlines()[1] == out[0]  # a set's line whatever is listed before it
    s = pool.summarize(list(pool.load_runs(str(a)).values()) + list(pool.load_runs(str(b)).values()),
                       np.random.default_rng(0), 2000)
    lo, hi = s["interval"]
    assert 0.5 <= lo < s["mean"] < hi <= 1.0


def test_bad_input_is_one_line_and_status_2(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    _write(a, 1, 1, 1)
    _write(b, 1, 0, 1)  # the same vine in a second set
    assert pool.main([str(a), str(b)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "vine 1 in two sets" in err
    c = tmp_path / "c"
    _write(c, 5, 1, 2, metrics=False)
    assert pool.main([str(c)]) == 2
    assert "no metrics" in capsys.readouterr().err
    assert pool.main([str(tmp_path / "missing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert pool.main([str(a), "--resamples", "0"]) == 2
