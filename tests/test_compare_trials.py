"""benchmarks/compare_trials.py: two runs of the same vines paired cut by cut."""

import importlib.util
import json
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "compare_trials.py"
_spec = importlib.util.spec_from_file_location("compare_trials", _PATH)
compare = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare)


def _write(folder: Path, seed: int, outcomes: list[tuple[int, str | None]]) -> None:
    """A minimal results.json: ground-truth cuts (organ, failure reason or None for made)."""
    gt = [{"organ": o, "success": r is None, "reason": r} for o, r in outcomes]
    d = folder / f"{seed:06d}"
    d.mkdir(parents=True)
    (d / "results.json").write_text(json.dumps({"format": "vinebench.trial/1", "seed": seed, "scoring": {"gt": gt}}))


def test_pairs_cuts_by_vine_and_counts_each_cell(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    _write(a, 1, [(3, None), (4, "collision"), (5, None), (6, "outside_window")])
    _write(b, 1, [(3, None), (4, "collision"), (5, "collision"), (6, None)])
    _write(a, 2, [(2, None)])  # only in A: not compared
    _write(b / ".000001.tmp-x", 1, [(3, "missed")])  # an interrupted run's unfinished trial: skipped
    pairs = compare.pair_cuts(compare.load_runs(str(a)), compare.load_runs(str(b)))
    assert [(s, x["organ"]) for s, x, _ in pairs] == [(1, 3), (1, 4), (1, 5), (1, 6)]
    table = compare.tabulate(pairs)
    assert table["counts"] == {"both": 1, "neither": 1, "a_only": 1, "b_only": 1}
    assert table["reasons"]["neither_a"] == {"collision": 1}
    assert table["reasons"]["a_only"] == {"collision": 1}  # B's reason where A made the cut
    assert table["reasons"]["b_only"] == {"outside_window": 1}  # A's reason where B made it
    assert compare.main([str(a), str(b), "--names", "pipeline,exact"]) == 0
    out = capsys.readouterr().out
    assert "1 vines, 4 ground-truth cuts" in out and "pipeline 2 / 4" in out and "either: 3 / 4" in out


def test_bad_input_is_one_line_and_status_2(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    _write(a, 1, [(3, None)])
    _write(b, 1, [(9, None)])  # another vine under the same seed
    assert compare.main([str(a), str(b)]) == 2
    assert "different ground-truth cuts" in capsys.readouterr().err
    assert compare.main([str(a), str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such folder" in err
    with pytest.raises(compare.CompareError, match="twice"):
        compare.load_runs(f"{a},{a}")
