"""benchmarks/behaviour_digest.py: wall times are left out, a changed value is found, and a key added on
purpose (--added) is dropped only where the before document lacks it."""

import importlib.util
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("behaviour_digest", _ROOT / "benchmarks" / "behaviour_digest.py")
digest = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(digest)


def _digest(docs: dict) -> dict:
    trials = {}
    for key, doc in docs.items():
        doc = digest.strip_volatile(doc)
        trials[key] = {"sha256": digest.canonical_sha256(doc), "results": doc}
    return {"format": digest.FORMAT, "seeds": [0, 1], "perceptions": ["oracle"], "trials": trials}


def test_wall_times_do_not_count():
    a = {"metrics": {"cut_success_rate": 1.0, "wall_time_s": 3.0, "stage_wall_time_s": {"render": 1.0}}}
    b = {"metrics": {"cut_success_rate": 1.0, "wall_time_s": 9.0, "stage_wall_time_s": {"render": 4.0}}}
    assert digest.compare(_digest({"oracle/0": a}), _digest({"oracle/0": b})) == 0


def test_a_changed_value_differs(capsys):
    a, b = {"metrics": {"cut_success_rate": 1.0}}, {"metrics": {"cut_success_rate": 0.5}}
    assert digest.compare(_digest({"oracle/0": a}), _digest({"oracle/0": b})) == 1
    assert ".metrics.cut_success_rate: 1.0 -> 0.5" in capsys.readouterr().out


def test_an_added_key_is_dropped_only_where_it_is_new(capsys):
    before = {"policy": {"keep_nodes": 2}, "metrics": {"cut_success_rate": 1.0}}
    after = {"policy": {"keep_nodes": 2, "fuse_distance_m": 0.03}, "planner": {"tilt_deg": 1.0},
             "metrics": {"cut_success_rate": 1.0}}
    a, b = _digest({"oracle/0": before}), _digest({"oracle/0": after})
    assert digest.compare(a, b) == 1
    assert digest.compare(a, b, ["planner", "policy.fuse_distance_m"]) == 0
    assert "added keys dropped before comparing: 2" in capsys.readouterr().out
    # a key the before document has is compared, --added or not
    changed = _digest({"oracle/0": {**after, "policy": {"keep_nodes": 3, "fuse_distance_m": 0.03}}})
    assert digest.compare(a, changed, ["planner", "policy.fuse_distance_m", "policy.keep_nodes"]) == 1
