"""Contract of the vine spec format ``vinebench.vine/1`` (docs/vine-spec.md): round trips and every validation rule."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from sim.spec import FORMAT, SpecError, VineSpec, load_spec, save_spec
from vinebench.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "assets" / "vines" / "example.json"


@pytest.fixture
def example() -> dict:
    return json.loads(EXAMPLE.read_text())


def test_example_asset_is_valid_and_matches_the_documented_shape(example):
    vine = load_spec(EXAMPLE)
    assert example["format"] == FORMAT
    assert [o.type for o in vine.organs] == ["main_cordon", "spur", "cane"]
    cane = vine.organ(3)
    assert cane.nodes == [0.025, 0.065, 0.115, 0.175]
    assert cane.radius_at(cane.length) == pytest.approx(0.003)
    assert [o.id for o in vine.ancestors(3)] == [2, 1]
    assert [o.id for o in vine.descendants(1)] == [2, 3]


def test_dict_round_trip_is_identical(example):
    example["organs"][2]["tags"] = ["new_region"]  # extra keys survive
    example["seed"] = 7
    example["trellis"] = {"cordon_height": 1.0, "post_x": [-0.9, 0.9]}
    example["scene"] = {"light": {"dir": [0.0, 0.5, -1.0]}}
    example["camera"] = {"position": [0.0, -1.0, 1.2], "look_at": [0.0, 0.0, 1.2]}
    spec = VineSpec.from_dict(copy.deepcopy(example))
    assert spec.to_dict() == example
    assert VineSpec.from_dict(spec.to_dict()).to_dict() == example


def test_file_round_trip_is_byte_identical(tmp_path, example):
    spec = VineSpec.from_dict(example)
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    save_spec(spec, a)
    save_spec(load_spec(a), b)
    assert a.read_bytes() == b.read_bytes()
    assert load_spec(a).to_dict() == example


def _mutate(example: dict, organ_index: int, **changes) -> dict:
    d = copy.deepcopy(example)
    d["organs"][organ_index].update(changes)
    return d


# (description, mutation, organ id the message must name, field it must name)
CASES = [
    ("unknown type", lambda e: _mutate(e, 1, type="shoot"), 2, "type"),
    ("missing parent", lambda e: _mutate(e, 2, parent=99), 3, "parent"),
    ("no parent", lambda e: _mutate(e, 1, parent=None), 2, "parent"),
    # cane -> spur is not in the paper's relationship table (spur grows on main_cordon or arm).
    ("disallowed parent", lambda e: {**e, "organs": e["organs"] + [
        {"id": 4, "type": "spur", "parent": 3, "points": [[0.1, 0, 1.2], [0.12, 0, 1.25]], "radius": 0.006}]}, 4, "parent"),
    ("zero radius", lambda e: _mutate(e, 2, radius=0.0), 3, "radius"),
    ("negative radius", lambda e: _mutate(e, 1, radius=-0.008), 2, "radius"),
    ("negative tip radius", lambda e: _mutate(e, 2, tip_radius=-0.001), 3, "tip_radius"),
    ("one point", lambda e: _mutate(e, 2, points=[[0.1, 0, 1.03]]), 3, "points"),
    ("origin 2 cm above the spur", lambda e: _mutate(e, 2, points=[[0.1, 0.0, 1.1], [0.1, 0.0, 1.5]]), 3, "points"),
    ("origin 2 cm in front of the cordon", lambda e: _mutate(e, 1, points=[[0.1, -0.05, 1.0], [0.11, -0.05, 1.07]]), 2, "points"),
    ("node beyond the tip", lambda e: _mutate(e, 2, nodes=[0.025, 0.6]), 3, "nodes"),
    ("negative node", lambda e: _mutate(e, 2, nodes=[-0.01, 0.1]), 3, "nodes"),
    ("nodes on a spur", lambda e: _mutate(e, 1, nodes=[0.01]), 2, "nodes"),
    ("duplicate id", lambda e: _mutate(e, 2, id=2), 2, "id"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_each_validation_error_names_organ_and_field(example, case):
    _, mutate, organ_id, field_name = case
    with pytest.raises(SpecError) as info:
        VineSpec.from_dict(mutate(example))
    msg = str(info.value)
    assert f"organ {organ_id}" in msg and f"'{field_name}'" in msg, msg
    assert info.value.organ_id == organ_id and info.value.field_name == field_name
    assert "\n" not in msg


@pytest.mark.parametrize("loop", ["spur-cane", "self"])
def test_cycle_is_refused_as_a_cycle(example, loop):
    d = copy.deepcopy(example)
    if loop == "spur-cane":
        d["organs"][1]["parent"] = 3  # spur 2 on cane 3, cane 3 on spur 2
    else:
        d["organs"][2]["parent"] = 3  # cane 3 on itself
    with pytest.raises(SpecError) as info:
        VineSpec.from_dict(d)
    assert "cycle" in str(info.value) and info.value.field_name == "parent"
    assert info.value.organ_id in (2, 3) and f"organ {info.value.organ_id}" in str(info.value)


def test_origin_within_one_centimetre_is_accepted(example):
    # Spur origin 9 mm above the cordon surface (r = 18 mm at z = 1.0): inside the 1 cm tolerance.
    d = _mutate(example, 1, points=[[0.1, 0, 1.027], [0.11, 0, 1.07]])
    VineSpec.from_dict(d)


def test_exactly_one_main_cordon(example):
    d = copy.deepcopy(example)
    d["organs"].append({"id": 9, "type": "main_cordon", "parent": None, "points": [[-0.6, 0, 1.3], [0.6, 0, 1.3]], "radius": 0.02})
    with pytest.raises(SpecError, match="exactly one main_cordon"):
        VineSpec.from_dict(d)


def test_bad_vine_file_exits_2_with_one_line_and_no_traceback(tmp_path, capsys):
    good = tmp_path / "vine.json"
    assert main(["generate", "--seed", "1", "--out", str(good)]) == 0
    assert main(["generate", "--check", str(good)]) == 0
    capsys.readouterr()

    data = json.loads(good.read_text())
    cane = next(o for o in data["organs"] if o["type"] == "cane")
    cane["radius"] = -0.004
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["generate", "--check", str(bad)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"organ {cane['id']}" in err and "'radius'" in err

    bad.write_text("{not json")
    assert main(["generate", "--check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not valid JSON" in err


def test_generate_leaves_no_file_when_refused(tmp_path, capsys):
    out = tmp_path / "sub" / "vine.json"
    assert main(["generate", "--seed", "1", "--set", "no_such_key=1", "--out", str(out)]) == 2
    assert not out.exists() and not (tmp_path / "sub").exists()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no_such_key" in err


def test_geometry_helpers_on_the_example(example):
    cane = VineSpec.from_dict(example).organ(3)
    assert cane.length == pytest.approx(0.47)
    np.testing.assert_allclose(cane.point_at(0.1), [0.1, 0.0, 1.13])
    s, d = cane.project(np.array([0.12, 0.0, 1.2]))
    assert s == pytest.approx(0.17) and d == pytest.approx(0.02)
    assert cane.node_positions().shape == (4, 3)



def test_points_at_interpolates_the_polyline_and_clamps_and_radii_taper():
    # exit_arc_length (and so the generator's vines) reads them; point_at / radius_at are their one-value forms
    from sim.generator import generate

    for o in generate(2000).organs[:40]:
        cum = o.cumulative_length
        np.testing.assert_allclose(o.points_at(cum), o.points, atol=1e-12)  # each vertex at its own arc length
        mid = (cum[:-1] + cum[1:]) / 2
        np.testing.assert_allclose(o.points_at(mid), (o.points[:-1] + o.points[1:]) / 2, atol=1e-12)
        assert np.array_equal(o.points_at([-1.0, cum[-1] + 1.0]), o.points_at([0.0, cum[-1]]))  # clamped to the organ
        assert np.array_equal(o.point_at(mid[0]), o.points_at(mid[:1])[0])
        np.testing.assert_allclose(o.radii_at(np.array([-1.0, 0.0, o.length / 2, o.length, 9.0])),
                                   [o.radius, o.radius, (o.radius + o.end_radius) / 2, o.end_radius, o.end_radius],
                                   atol=1e-15)
        assert o.radius_at(o.length / 2) == float(o.radii_at(o.length / 2))
