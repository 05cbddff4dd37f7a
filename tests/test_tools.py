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
