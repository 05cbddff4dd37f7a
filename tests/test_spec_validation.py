"""Contract of the whole-spec validation (docs/vine-spec.md, "Validation" and "Limits"): every input
that once crashed or hung a command is refused by ``load_spec`` / ``VineSpec.from_dict`` in one line
naming the block or organ and the field, or is accepted and then builds and renders."""

from __future__ import annotations

import copy
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from sim import spec_limits as lim
from sim.generator import generate
from sim.spec import SpecError, VineSpec, load_spec

ROOT = Path(__file__).resolve().parents[1]
VINES = ROOT / "assets" / "vines"
FUZZ = Path(__file__).parent / "data" / "fuzz"


@pytest.fixture
def example() -> dict:
    return json.loads((VINES / "example.json").read_text())


def _refused(data: dict, field: str, where: str = "spec") -> SpecError:
    """``from_dict`` refuses ``data`` in one line that names ``where`` (``spec`` or ``organ 3``) and ``field``."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy overflow warning before the error line
        with pytest.raises(SpecError) as info:
            VineSpec.from_dict(data)
    msg = str(info.value)
    assert "\n" not in msg and len(msg) < 300, msg
    assert msg.startswith(f"{where}: field '{field}'"), msg
    return info.value


def _file_refused(path: Path, *words: str) -> str:
    with pytest.raises(SpecError) as info:
        load_spec(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path)), msg
    assert all(w in msg for w in words), msg
    return msg


def _builds_and_renders(vine: VineSpec) -> None:
    from sim.render import render_vine
    from sim.scene import build_scene

    build_scene(vine, np.random.default_rng(0))
    r = render_vine(vine, np.random.default_rng(0), width=160, height=120)
    assert np.isfinite(r.camera.world_from_camera).all()


def _with(example: dict, **top) -> dict:
    d = copy.deepcopy(example)
    d.update(top)
    return d


def _organ(example: dict, index: int, **changes) -> dict:
    d = copy.deepcopy(example)
    d["organs"][index].update(changes)
    return d


# -- top level -----------------------------------------------------------------------------------------
def test_negative_seed_is_refused(example):
    _refused(_with(example, seed=-1), "seed")


@pytest.mark.parametrize("seed", [True, 1.5, "3", None, 2**63])
def test_seed_that_is_not_an_int64_is_refused(example, seed):
    _refused(_with(example, seed=seed), "seed")


def test_largest_seed_is_accepted(example):
    assert VineSpec.from_dict(_with(example, seed=lim.MAX_SEED)).extra["seed"] == 2**63 - 1


@pytest.mark.parametrize("name", ["two\nlines", "x" * (lim.MAX_NAME_CHARS + 1)])
def test_name_that_is_not_one_short_line_is_refused(example, name):
    _refused(_with(example, name=name), "name")


# -- trellis --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("trellis, field", [
    ({"post_x": []}, "trellis.post_x"),
    ({"post_x": [0.5]}, "trellis.post_x"),
    ({"post_x": [0.5, 0.5]}, "trellis.post_x"),
    ({"post_radius": 0}, "trellis.post_radius"),
    ({"cordon_height": "a"}, "trellis.cordon_height"),
    ({"cordon_height": None}, "trellis.cordon_height"),
    ({"catch_wire_heights": [1.4, 1e9]}, "trellis.catch_wire_heights"),
    ({"post_height": 0}, "trellis.post_height"),
    ({"wire_radius": 0}, "trellis.wire_radius"),
    ({"trunk_radius": -0.03}, "trellis.trunk_radius"),
    ({"trunk_base": [0.0]}, "trellis.trunk_base"),
    ({"wire_y": math.inf}, "trellis.wire_y"),
], ids=lambda v: json.dumps(v) if isinstance(v, dict) else v)
def test_bad_trellis_key_is_refused(example, trellis, field):
    _refused(_with(example, trellis=trellis), field)


def test_unknown_trellis_keys_are_kept(example):
    # trial_small.json's older layout ("posts", "wires") is not read by the scene builder but is kept
    vine = load_spec(VINES / "trial_small.json")
    assert "posts" in vine.trellis and "wires" in vine.trellis
    VineSpec.from_dict(_with(example, trellis={"future_key": [1, 2, 3], "post_x": [-0.9, 0.9]}))


# -- scene ----------------------------------------------------------------------------------------------
def test_a_million_distractor_rows_is_refused(example):
    _refused(_with(example, scene={"distractors": {"rows": 1000000}}), "scene.distractors.rows")


@pytest.mark.parametrize("scene, field", [
    ({"light": {"dir": ["a", "b", "c"]}}, "scene.light.dir"),
    ({"light": {"dir": [0, 0, 0]}}, "scene.light.dir"),
    ({"light": {"dir": [1e308, 0, -1]}}, "scene.light.dir"),
    ({"light": {"intensity": 2}}, "scene.light.intensity"),
    ({"light": "bright"}, "scene.light"),
    ({"bark": {"cane": [0.5, 0.4]}}, "scene.bark.cane"),
    ({"texture": {"random": -0.1}}, "scene.texture.random"),
    ({"ground_rgb": [0.3, 0.3, 1.5]}, "scene.ground_rgb"),
    ({"distractors": {"vines_per_row": 2.5}}, "scene.distractors.vines_per_row"),
    ({"distractors": {"plant_spacing": 0}}, "scene.distractors.plant_spacing"),
    ({"distractors": []}, "scene.distractors"),
], ids=lambda v: json.dumps(v) if isinstance(v, dict) else v)
def test_bad_scene_key_is_refused(example, scene, field):
    _refused(_with(example, scene=scene), field)


# -- camera ---------------------------------------------------------------------------------------------
def test_nan_camera_position_is_refused(example, tmp_path):
    # it once rendered to a camera.json holding NaN and no instances
    err = _refused(_with(example, camera={"position": [math.nan, -1, 1], "look_at": [0, 0, 1]}), "camera.position[0]")
    assert "nan" in str(err)
    f = tmp_path / "nan.json"
    f.write_text(json.dumps(_with(example, camera={"position": [math.nan, -1, 1], "look_at": [0, 0, 1]})))
    _file_refused(f, "NaN")


@pytest.mark.parametrize("camera, field", [
    ({"position": [0, -1, 1e9], "look_at": [0, 0, 1]}, "camera.position"),
    ({"position": [0, -1, 1]}, "camera.look_at"),
    ({"position": [0, -1, 1], "look_at": [0, -1, 1]}, "camera.look_at"),
    ({"world_from_camera": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]}, "camera.world_from_camera"),
    ({"world_from_camera": [[2, 0, 0, 0], [0, 0, 1, -1], [0, -1, 0, 1], [0, 0, 0, 1]]}, "camera.world_from_camera"),
    ({"world_from_camera": [[-1, 0, 0, 0], [0, 0, 1, -1], [0, -1, 0, 1], [0, 0, 0, 1]]}, "camera.world_from_camera"),
    ({"world_from_camera": [[1, 0, 0, 0], [0, 0, 1, -100], [0, -1, 0, 1], [0, 0, 0, 1]]}, "camera.world_from_camera"),
    ({"width": 5}, "camera.width"),
    ({"height": 10**30}, "camera.height"),
    ({"jitter": "yes"}, "camera.jitter"),
], ids=lambda v: json.dumps(v) if isinstance(v, dict) else v)
def test_bad_camera_key_is_refused(example, camera, field):
    _refused(_with(example, camera=camera), field)


def test_placed_camera_renders(example):
    T = [[1, 0, 0, 0.0], [0, 0, 1, -1.2], [0, -1, 0, 1.2], [0, 0, 0, 1]]
    _builds_and_renders(VineSpec.from_dict(_with(example, camera={"world_from_camera": T, "jitter": True})))
    _builds_and_renders(VineSpec.from_dict(_with(example, camera={"position": [0, -1.2, 1.2], "look_at": [0, 0, 1.2]})))


# -- organs ---------------------------------------------------------------------------------------------
def test_cane_radius_of_1e308_is_refused(example):
    _refused(_organ(example, 2, radius=1e308), "radius", "organ 3")


def test_subnormal_radii_are_refused(example):
    _refused(_organ(example, 2, radius=1e-320, tip_radius=1e-320), "radius", "organ 3")
    _refused(_organ(example, 2, tip_radius=1e-320), "tip_radius", "organ 3")


@pytest.mark.parametrize("organ_id", [2**62, -1, 2**31])
def test_organ_id_out_of_range_is_refused(example, organ_id):
    _refused(_organ(example, 2, id=organ_id), "id", "organ #2")


def test_organ_id_of_2_pow_70_is_refused(example, tmp_path):
    _refused(_organ(example, 2, id=2**70), "organs[2].id")
    f = tmp_path / "id.json"
    f.write_text(json.dumps(_organ(example, 2, id=2**70)))
    _file_refused(f, "22 digits")


def test_coordinate_of_1e9_is_refused(example):
    _refused(_organ(example, 2, points=[[0.1, 0, 1.03], [0.1, 0, 1e9]]), "points", "organ 3")


def test_cordon_2000_km_long_is_refused(example):
    _refused(_organ(example, 0, points=[[-1e6, 0, 1.0], [1e6, 0, 1.0]]), "points", "organ 1")


def test_coordinates_near_1e308_are_refused_without_overflow_warnings(example):
    _refused(_organ(example, 2, points=[[0.1, 0, 1.03], [0.1, 1e308, 1e308]]), "points", "organ 3")
    _refused(_organ(example, 2, points=[[0.1, 0, 1.03], [-1.7976931348623157e308, 1e308, 1.5]]), "points", "organ 3")


@pytest.mark.parametrize("organ_index, changes, field", [
    (1, {"radius": 1e-16}, "radius"),  # MuJoCo: "mass and inertia of moving bodies must be larger than mjMINVAL"
    (2, {"radius": 3e-5, "tip_radius": 3e-5}, "radius"),  # MuJoCo: "inertia must have positive eigenvalues"
    (2, {"points": [[0.1, 0, 1.03], [0.1, 0, 1.03 + 1e-13]], "nodes": []}, "points"),  # a zero-size capsule
])
def test_what_mujoco_cannot_compile_is_refused(example, organ_index, changes, field):
    _refused(_organ(example, organ_index, **changes), field, f"organ {organ_index + 1}")


def test_organ_longer_than_the_cap_is_refused(example):
    zigzag = [[-9.0 + 0.5 * (k % 2), 0.0, 0.1 + 0.06 * k] for k in range(60)]  # 60 x ~0.5 m, inside the box
    _refused(_organ(example, 0, points=zigzag), "points", "organ 1")


def test_too_many_organs_points_and_nodes_are_refused(example):
    d = copy.deepcopy(example)
    cane = d["organs"][2]
    d["organs"] += [{**cane, "id": 10 + k} for k in range(lim.MAX_ORGANS)]
    _refused(d, "organs")
    _refused(_organ(example, 2, points=[[0.1, 0, 1.03 + 0.001 * k] for k in range(lim.MAX_POINTS_PER_ORGAN + 1)]),
             "points", "organ 3")
    _refused(_organ(example, 2, nodes=[0.1] * (lim.MAX_NODES_PER_CANE + 1)), "nodes", "organ 3")


def test_radii_at_the_limits_build_and_render(example):
    d = _organ(example, 2, radius=lim.RADIUS_M[0], tip_radius=lim.RADIUS_M[0])
    d = _organ(d, 1, radius=lim.RADIUS_M[1])
    _builds_and_renders(VineSpec.from_dict(d))


def test_shortest_segments_and_a_fold_back_build_and_render(example):
    step = lim.MIN_SEGMENT_M
    short = _organ(example, 2, points=[[0.1, 0, 1.03], [0.1, 0, 1.03 + step], [0.1, 0, 1.03 + 2 * step]], nodes=[0.0005])
    _builds_and_renders(VineSpec.from_dict(short))
    # a cane that runs up and straight back down: its segments turn by exactly 180 degrees
    fold = _organ(example, 2, points=[[0.1, 0, 1.03], [0.1, 0, 1.5], [0.1, 0, 1.2]], nodes=[0.1])
    _builds_and_renders(VineSpec.from_dict(fold))


def test_cordon_on_the_ground_above_the_trunk_builds(example):
    d = _organ(example, 0, points=[[-0.6, 0, 0.0], [0.6, 0, 0.0]])
    d = _organ(d, 1, points=[[0.1, 0, 0.016], [0.11, 0, 0.07]])
    d = _organ(d, 2, points=[[0.1, 0, 0.03], [0.1, 0, 0.5]])
    _builds_and_renders(VineSpec.from_dict(_with(d, trellis={"trunk_base": [0.0, 0.0]})))


# -- the file -------------------------------------------------------------------------------------------
def test_non_utf8_bytes_are_refused(tmp_path, example):
    f = tmp_path / "bad.json"
    f.write_bytes(json.dumps(example).encode().replace(b'"example"', b'"ex\xff\xfe"'))
    _file_refused(f, "not UTF-8")


@pytest.mark.parametrize("digits", [309, 4301, 5000])
def test_integer_literal_with_hundreds_of_digits_is_refused(tmp_path, example, digits):
    f = tmp_path / "big.json"
    f.write_text(json.dumps(example).replace('"radius": 0.018', '"radius": ' + "1" * digits))
    _file_refused(f, f"{digits} digits")


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e400"])
def test_non_finite_number_literal_is_refused(tmp_path, example, literal):
    f = tmp_path / "nan.json"
    f.write_text(json.dumps(example).replace('"radius": 0.018', f'"radius": {literal}'))
    _file_refused(f)


@pytest.mark.parametrize("depth", [lim.MAX_DEPTH + 1, 1000, 100_000])
def test_deep_nesting_is_refused(tmp_path, example, depth):
    f = tmp_path / "deep.json"
    f.write_text(json.dumps(example)[:-1] + ', "note": ' + "[" * depth + "]" * depth + "}")
    _file_refused(f, "nested deeper")


def test_deep_or_cyclic_object_is_refused_without_recursion(example):
    deep: list = []
    for _ in range(5000):
        deep = [deep]
    assert "nested deeper" in str(_refused(_with(example, note=deep), "note[0][0][0][0][0]..."))
    cyclic = _with(example)
    cyclic["note"] = cyclic
    with pytest.raises(SpecError, match="nested deeper"):
        VineSpec.from_dict(cyclic)


def test_file_larger_than_the_cap_is_refused(tmp_path):
    f = tmp_path / "huge.json"
    with open(f, "wb") as fh:
        fh.truncate(lim.MAX_FILE_BYTES + 1)  # sparse: no disk written
    _file_refused(f, "larger than")


# -- what must keep passing -----------------------------------------------------------------------------
def _is_vine_spec(path: Path) -> bool:
    try:
        return json.loads(path.read_text()).get("format") == "vinebench.vine/1"
    except (ValueError, AttributeError):
        return False


@pytest.mark.parametrize("path", [p for p in sorted(VINES.glob("*.json")) if _is_vine_spec(p)], ids=lambda p: p.name)
def test_every_shipped_vine_is_valid(path):
    load_spec(path)


def test_generated_vines_are_valid_and_round_trip_through_a_file(tmp_path):
    for seed in [*range(0, 51), 2000, 9200, 9300, lim.MAX_SEED]:
        vine = generate(seed)
        f = tmp_path / "v.json"
        f.write_text(vine.to_json())
        assert load_spec(f).to_dict() == vine.to_dict()


def test_the_wood_strength_is_optional_and_checked_against_its_limits():
    """A spec without a ``wood`` block (every committed vine written before it) has the middle of the cultivar
    range; a strength outside the limits is refused naming the field."""
    from sim.spec import DEFAULT_CUTTING_STRENGTH, SpecError

    doc = load_spec(ROOT / "assets" / "vines" / "trial_small.json").to_dict()
    assert "wood" not in doc and VineSpec.from_dict(doc).cutting_strength_n_per_mm2 == DEFAULT_CUTTING_STRENGTH == 14.0
    assert VineSpec.from_dict({**doc, "wood": {"cutting_strength_n_per_mm2": 11.5}}).cutting_strength_n_per_mm2 == 11.5
    with pytest.raises(SpecError, match="wood.cutting_strength_n_per_mm2"):
        VineSpec.from_dict({**doc, "wood": {"cutting_strength_n_per_mm2": 500.0}})


def test_documented_limits_are_those_of_spec_limits():
    doc = (ROOT / "docs" / "vine-spec.md").read_text()
    for text in [
        f"\\|x\\| <= {lim.WORLD_ABS_X_M:g} m, \\|y\\| <= {lim.WORLD_ABS_Y_M:g} m, {lim.WORLD_Z_M[0]:g} <= z <= {lim.WORLD_Z_M[1]:g} m",
        f"{lim.RADIUS_M[0] * 1000:g} mm to {lim.RADIUS_M[1]:g} m", f"at least {lim.MIN_SEGMENT_M * 1000:g} mm apart",
        f"at most {lim.MAX_ORGAN_LENGTH_M:g} m", f"at most {lim.MAX_TOTAL_LENGTH_M:g} m", f"at most {lim.MAX_ORGANS} |",
        f"at most {lim.MAX_POINTS_PER_ORGAN} |", f"at most {lim.MAX_NODES_PER_CANE} per cane, {lim.MAX_NODES} in all",
        f"at most {lim.MAX_NAME_CHARS} printable", f"at most {lim.MAX_FILE_BYTES // 2**20} MiB",
        f"nesting at most {lim.MAX_DEPTH} levels", f"integers of at most {lim.MAX_INT_DIGITS} digits",
        f"{lim.POST_RADIUS_M[0]:g} to {lim.POST_RADIUS_M[1]:g}", f"{lim.WIRE_RADIUS_M[0]:g} to {lim.WIRE_RADIUS_M[1]:g}",
        f"{lim.TRUNK_RADIUS_M[0]:g} to {lim.TRUNK_RADIUS_M[1]:g}", f"{lim.POST_HEIGHT_M[0]:g} to {lim.POST_HEIGHT_M[1]:g}",
        f"2 to {lim.MAX_POSTS} posts", f"at least {lim.MIN_WIRE_SPAN_M:g} m apart", f"at most {lim.MAX_CATCH_WIRES}, each",
        f"within +-{lim.LIGHT_DIR_MAX_ABS:g}, length at least {lim.LIGHT_DIR_MIN_NORM:g}",
        f"| {lim.DISTRACTOR_ROWS[0]} to {lim.DISTRACTOR_ROWS[1]} |",
        f"| {lim.DISTRACTOR_VINES_PER_ROW[0]} to {lim.DISTRACTOR_VINES_PER_ROW[1]} |",
        f"{lim.ROW_SPACING_M[0]:g} to {lim.ROW_SPACING_M[1]:g}", f"{lim.PLANT_SPACING_M[0]:g} to {lim.PLANT_SPACING_M[1]:g}",
        f"at least {lim.MIN_LOOK_DISTANCE_M * 1000:g} mm apart", f"orthonormal within {lim.RIGID_TOLERANCE:g}",
        f"{lim.CUTTING_STRENGTH_N_PER_MM2[0]:g} to {lim.CUTTING_STRENGTH_N_PER_MM2[1]:g} N/mm²",
    ]:
        assert text in doc, text
