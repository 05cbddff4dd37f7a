"""Contract of the planner parameters (``--planner FILE``, ``vinebench.planner/1``): the defaults are the
shipped behaviour, a file sets any key and only known keys, bad values are one line."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest

from control.planner_params import PlannerParams, PlannerParamsError, load_planner_params
from vinebench.cli import main


def test_defaults_round_trip_through_json_and_toml(tmp_path):
    p = PlannerParams()
    (tmp_path / "p.json").write_text(json.dumps(p.to_dict()))
    assert load_planner_params(tmp_path / "p.json") == p
    (tmp_path / "p.toml").write_text('tilt_deg = [15.0]\nreplan = true\n[jaw_shifts_m]\nparent = [0.01, 0.02, 0.03]\n')
    assert load_planner_params(tmp_path / "p.toml") == p


def test_a_file_sets_some_keys_and_keeps_the_rest(tmp_path):
    (tmp_path / "p.toml").write_text("replan = false\nsoft_depth_m = 0.002\n[slides_m]\nnode = [0.004]\n")
    p = load_planner_params(tmp_path / "p.toml")
    assert (p.replan, p.soft_depth_m, p.slides_m["node"]) == (False, 0.002, (0.004,))
    assert p.slides_m["parent"] == PlannerParams().slides_m["parent"] and p.tilt_deg == PlannerParams().tilt_deg


@pytest.mark.parametrize("text, words", [
    ("tilt = [15.0]\n", "unknown key 'tilt'"),
    ("replan = 1\n", "replan: expected true or false"),
    ("refine_steps = 2.5\n", "refine_steps: expected a whole number"),
    ("refine_steps = 99\n", "expected 0 to 10"),
    ("soft_depth_m = -0.1\n", "soft_depth_m -0.1: expected 0 to 0.02 m"),
    ("tilt_deg = [120.0]\n", "angles lie in [-90, 90] deg"),
    ("tilt_deg = 15.0\n", "expected a list"),
    ("[jaw_shifts_m]\nspur = [0.01]\n", "unknown cut kind 'spur'"),
    ("[slides_m]\nnode = [0.5]\n", "within 0.05 m"),
    ("shallow_m = nan\n", "expected a finite number"),
    ("replan = \n", "not valid TOML"),
    ("ik_seeds = 64\n", "ik_seeds 64: expected 0 to 32"),
    ("cut_pose_stall_iter = 0\n", "expected 1 to 1000"),
    ("clear_back_m = [0.0]\n", "draw-backs lie in (0, 0.5] m"),
    ("transfer_step_rad = 0.0\n", "expected more than 0"),
    ("tilt_turns_deg = [100.0]\n", "angles lie in [-90, 90] deg"),
])
def test_bad_values_are_refused_in_one_line(tmp_path, text, words):
    (tmp_path / "p.toml").write_text(text)
    with pytest.raises(PlannerParamsError) as exc:
        load_planner_params(tmp_path / "p.toml")
    assert words in str(exc.value) and "\n" not in str(exc.value) and str(tmp_path / "p.toml") in str(exc.value)


def test_trial_and_trials_refuse_a_bad_planner_file_before_any_work(tmp_path, capsys):
    bad = tmp_path / "p.json"
    bad.write_text('{"format": "vinebench.planner/1", "tilts": []}')
    for argv in (["trial", "--seed", "0", "--planner", str(bad), "--out", str(tmp_path / "t")],
                 ["trials", "--seeds", "0:1", "--planner", str(bad), "--out", str(tmp_path / "ts")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "unknown key 'tilts'" in err and len(err.strip().splitlines()) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["p.json"]


def test_every_key_is_documented_with_its_default():
    """docs/control.md's "Planner parameters" table names each key, with its default."""
    doc = (Path(__file__).resolve().parents[1] / "docs" / "control.md").read_text()
    table = doc[doc.index("## Planner parameters"):]
    rows = dict(re.findall(r"^\| `([a-z_]+)` \| (.+?) \|", table, re.M))
    for f in dataclasses.fields(PlannerParams):
        assert f.name in rows, f.name
        default = getattr(PlannerParams(), f.name)
        if isinstance(default, (bool, int, float, tuple)) and not isinstance(default, dict):
            assert rows[f.name] == f"`{json.dumps(list(default) if isinstance(default, tuple) else default)}`", f.name
