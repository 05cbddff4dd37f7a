"""The tool file (vinebench.tool/1): shipped tools, strict validation through the command line, `vinebench tools`."""

from __future__ import annotations

import json

import pytest

from control.tool_spec import CULTIVAR_STRENGTH_N_PER_MM2, ToolError, ToolSpec, load_tool, shipped_tools
from vinebench.cli import main


def test_three_tools_ship_and_each_file_is_its_spec_to_json():
    assert shipped_tools() == ["bypass25", "narrow_nose", "rotary"]
    for name in shipped_tools():
        tool = load_tool(name)
        assert tool.name == name
        assert ToolSpec.from_json(json.loads(json.dumps(tool.to_json()))) == tool


def test_the_narrow_nose_is_slimmer_and_the_rotary_cutter_cuts_what_the_shears_cannot():
    bypass, narrow, rotary = (load_tool(n) for n in ("bypass25", "narrow_nose", "rotary"))
    assert narrow.jaw_opening_m < bypass.jaw_opening_m and narrow.max_force_n < bypass.max_force_n
    assert max(s.size_m[1] for s in narrow.moving.shapes) < max(s.size_m[1] for s in bypass.moving.shapes)
    assert rotary.kind == "rotary" and rotary.moving.joint == "prismatic" and len(rotary.body.shapes) == 1  # no fixed blade
    for k in CULTIVAR_STRENGTH_N_PER_MM2:
        assert narrow.largest_cut_m(k) < bypass.largest_cut_m(k) < rotary.largest_cut_m(k)


def _bypass_doc() -> dict:
    return load_tool("bypass25").to_json()


def _with(path: str, value):
    doc = _bypass_doc()
    *parents, key = path.split(".")
    node = doc
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]
    if value is KeyError:
        del node[key]
    else:
        node[key] = value
    return doc


BAD = [
    ("max_force_n", -3.0, "max_force_n must be positive"),
    ("jaw_opening_m", "25 mm", "jaw_opening_m must be a finite number"),
    ("kind", "anvil", "kind is 'anvil': choose one of bypass, rotary"),
    ("closing_time_s", KeyError, "closing_time_s is missing"),
    ("blade_sharpness", 3, "blade_sharpness is not a field"),
    ("body.shapes.0.size_m", [0.06, 0.0, 0.1], "body.shapes[0].size_m[1] must be positive"),
    ("moving.range", [0.0, 0.3], "moving.range must hold 0 (open) and closed"),
]


def test_the_closing_sweep_is_sampled_so_no_point_moves_more_than_a_step():
    """Each shipped tool's sweep ends closed, is evenly spaced, and its farthest point (the shear's blade
    tip on its arc about the pivot, the bit along its stroke) moves at most the step between samples."""
    import math

    for name in ("bypass25", "narrow_nose", "rotary"):
        moving = load_tool(name).moving
        for step in (0.002, 0.004, 0.01):
            sweep = moving.sweep(step)
            assert sweep[-1] == pytest.approx(moving.closed) and all(b > a for a, b in zip((0.0, *sweep), sweep))
            gaps = [b - a for a, b in zip((0.0, *sweep), sweep)]
            assert max(gaps) == pytest.approx(min(gaps))
            assert moving.travel_m / len(sweep) <= step + 1e-12 < moving.travel_m / max(1, len(sweep) - 1) + 1e-12
    shear, rotary = load_tool("bypass25").moving, load_tool("rotary").moving
    tip = math.hypot(math.hypot(0.0025 + 0.002, 0.0165 + 0.004), 0.0225 + 0.0225)  # the blade box's far corner
    assert shear.travel_m == pytest.approx(0.56 * tip, rel=0.05)
    assert rotary.travel_m == pytest.approx(0.048) and len(rotary.sweep(0.004)) == 12


@pytest.mark.parametrize("field, value, message", BAD, ids=[b[0] for b in BAD])
def test_a_tool_file_with_a_bad_field_gets_one_line_naming_it_and_exit_status_2(tmp_path, capsys, field, value, message):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_with(field, value)))
    with pytest.raises(ToolError, match="bad.json"):
        load_tool(bad)
    assert main(["trial", "--seed", "1", "--tool", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and str(bad) in err
    assert not (tmp_path / "out").exists()


def test_an_unknown_tool_name_names_the_shipped_ones(tmp_path, capsys):
    assert main(["trials", "--seeds", "0:1", "--tool", "chainsaw", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "chainsaw" in err and "bypass25, narrow_nose, rotary" in err


def test_vinebench_tools_lists_each_shipped_tool_with_its_opening_force_and_kind(capsys):
    assert main(["tools"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == shipped_tools()
    assert lines[0].split() == ["bypass25", "25", "mm", "4500", "N", "bypass"]
    assert lines[2].split()[-1] == "rotary"


def test_a_tool_is_given_as_itself_by_name_by_file_or_as_the_default(tmp_path):
    from control.description import SHEAR
    from control.tool_spec import as_tool

    rotary = load_tool("rotary")
    mine = tmp_path / "mine.json"
    mine.write_text(json.dumps({**rotary.to_json(), "name": "mine"}))
    assert as_tool(None) == SHEAR and as_tool("rotary") == rotary and as_tool(rotary) is rotary
    assert as_tool(mine).name == "mine" and as_tool(str(mine)).moving == rotary.moving


def test_a_tool_set_is_its_tools_in_order_and_a_bad_one_is_one_line_exit_2(tmp_path, capsys):
    """``--tool A+B+...``: the mounted tool first, then the rack's; a file, even one with a + in its name,
    is one tool; an unknown member, an empty one or a tool named twice is refused before any work."""
    from control.tool_spec import as_tool_set, load_tool_set

    assert [t.name for t in load_tool_set("bypass25+narrow_nose+rotary")] == ["bypass25", "narrow_nose", "rotary"]
    assert [t.name for t in load_tool_set("rotary")] == ["rotary"]
    plus = tmp_path / "a+b.json"
    plus.write_text(json.dumps({**load_tool("rotary").to_json(), "name": "mine"}))
    assert [t.name for t in load_tool_set(str(plus))] == ["mine"]
    assert [t.name for t in load_tool_set(f"bypass25+{plus}")] == ["bypass25", "mine"]
    assert [t.name for t in as_tool_set(["rotary", None])] == ["rotary", "bypass25"]
    for bad, message in (("bypass25+chainsaw", "chainsaw"), ("bypass25++rotary", "empty"),
                         ("rotary+bypass25+rotary", "rotary named more than once")):
        with pytest.raises(ToolError, match=message):
            load_tool_set(bad)
        assert main(["trials", "--seeds", "0:1", "--tool", bad, "--out", str(tmp_path / "run")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err
        assert not (tmp_path / "run").exists()


def test_a_cut_left_by_one_tool_goes_to_the_next_and_the_records_become_one():
    """Refused for access or force, stalled, or closed on nothing harmlessly: for another tool; a cut made,
    or refused as damaging, is not. The combined record is the tool that made the cut, with the first
    tool's try in ``retry``."""
    import dataclasses

    from control.planner import target_from_axes
    from vinebench.attempts import CutAttempt, TargetRecord
    from vinebench.tool_rack import combine, for_another_tool

    target = target_from_axes("cut0", [0.0, 0.0, 1.1], [1, 0, 0], [0, 1, 0], 0.01, organ_id=3)
    rec = TargetRecord("cut0", 3, (0.0, 0.0, 1.1), 0.01)
    made = CutAttempt(0, rec, "executed", cuts=[{"organ": 3, "s": 0.05}], tool="bypass25")
    stalled = CutAttempt(0, rec, "executed", stalled="stalled on organ 3", tool="bypass25")
    nothing = CutAttempt(0, rec, "executed", tool="bypass25")
    pressed = dataclasses.replace(nothing, contacts=[{"with": "cordon", "organ": 1, "peak_force_n": 40.0, "s": 0.2}])
    refused = {r: CutAttempt.refused(0, rec, r, "why") for r in ("collision", "unreachable", "insufficient_force", "damaging")}
    limit = 5.0
    assert [for_another_tool(a, target, limit) for a in (made, stalled, nothing, pressed)] == [False, True, True, False]
    assert {r: for_another_tool(a, target, limit) for r, a in refused.items()} == \
        {"collision": True, "unreachable": True, "insufficient_force": True, "damaging": False}
    again = dataclasses.replace(made, tool="rotary")
    merged = combine(stalled, again)
    assert merged.tool == "rotary" and merged.cuts == again.cuts and merged.retry == "with bypass25: stalled on organ 3"
    first = dataclasses.replace(refused["collision"], tool="bypass25")
    taken = combine(first, again)
    assert taken.tool == "rotary" and taken.retry == "refused with bypass25: collision: why"
    kept = combine(first, dataclasses.replace(refused["unreachable"], tool="rotary"))
    assert kept.tool == "bypass25" and kept.reason == "collision" and kept.retry == "refused with rotary: unreachable: why"


def test_compare_tools_runs_the_shipped_tools_as_a_set_and_refuses_a_bad_set_in_one_line():
    import importlib.util
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("compare_tools", root / "benchmarks" / "compare_tools.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.default_sets() == ["bypass25+narrow_nose+rotary"]
    run = subprocess.run([sys.executable, str(root / "benchmarks" / "compare_tools.py"), "--seeds", "0:1",
                          "--sets", "bypass25+chainsaw"], capture_output=True, text=True)
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1 and "chainsaw" in run.stderr


def test_resuming_a_tool_set_run_with_another_tool_names_the_tools_in_one_line(tmp_path):
    """A run's tool documents stay in options.json; a resume with other tools is refused naming them by name."""
    from vinebench.errors import UsageError
    from vinebench.io import mark_dir
    from vinebench.runner import OPTIONS_FILE, prepare_out, trial_dir

    out = tmp_path / "run"
    (trial_dir(out, 0)).mkdir(parents=True)
    (trial_dir(out, 0) / "results.json").write_text("{}")
    mark_dir(out, "trials")
    stored = {"perception": "oracle", "tool": load_tool("bypass25").to_json(), "tool_rack": [load_tool("rotary").to_json()]}
    (out / OPTIONS_FILE).write_text(json.dumps(stored))
    assert prepare_out(out, stored, resume=True) == {0}
    with pytest.raises(UsageError) as err:
        prepare_out(out, {"perception": "oracle", "tool": load_tool("narrow_nose").to_json()}, resume=True)
    message = str(err.value)
    assert "tool 'bypass25' (now 'narrow_nose')" in message and "tool_rack ['rotary'] (now None)" in message
    assert "\n" not in message and "shapes" not in message


def test_a_runs_options_keep_its_tools_and_read_back_as_the_same_set(tmp_path):
    """The default tool alone stays out of options.json (older runs resume); any other tool, even a file that
    calls itself bypass25, is kept; a set keeps its rack; options_tool reads each back."""
    from control.tool_spec import as_tool
    from vinebench.trial import options_tool, tool_options

    default = as_tool(None)
    assert tool_options((default,)) == {}
    assert options_tool(tool_options((default,))) is None
    odd = tmp_path / "odd.json"
    odd.write_text(json.dumps({**default.to_json(), "max_force_n": 1000.0}))
    assert tool_options((load_tool(odd),))["tool"]["max_force_n"] == 1000.0
    rotary = load_tool("rotary")
    opts = tool_options((default, rotary))
    assert opts["tool"] == default.to_json() and opts["tool_rack"] == [rotary.to_json()]
    assert options_tool(json.loads(json.dumps(opts))) == (default, rotary)
