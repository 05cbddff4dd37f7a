"""Contract of the procedural vine generator (``sim.generator.generate``, ``vinebench generate``)."""

from __future__ import annotations

import json
import math
from collections import Counter

import numpy as np
import pytest

from sim.generator import STYLES, CordonSpurStyle, StyleError, cane_bend_deg, cane_chord_tilt_deg, generate
from sim.geometry import exit_arc_length
from sim.spec import VineSpec, load_spec, validate_spec
from vinebench.cli import main

SEEDS = range(30)
STYLE = CordonSpurStyle()


@pytest.fixture(scope="module")
def vines() -> list[VineSpec]:
    return [generate(s) for s in SEEDS]


def _regions(vine: VineSpec):
    """Pruning regions (children of the main cordon), left to right."""
    return sorted(vine.children(vine.main_cordon.id), key=lambda o: o.origin[0])


def _tags(o) -> list[str]:
    return o.extra["tags"]


def test_same_seed_gives_identical_bytes(tmp_path):
    assert generate(11).to_json() == generate(11).to_json()
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["generate", "--seed", "11", "--out", str(a)]) == 0
    assert main(["generate", "--seed", "11", "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes() == generate(11).to_json().encode()


def test_different_seeds_differ(vines):
    texts = {v.to_json() for v in vines}
    assert len(texts) == len(vines)


def test_every_generated_vine_validates_and_survives_a_file_round_trip(vines, tmp_path):
    for v in vines:
        validate_spec(v)
        assert VineSpec.from_dict(json.loads(v.to_json())).to_json() == v.to_json()


def test_seed_and_resolved_style_are_recorded(vines):
    v = vines[3]
    assert v.extra["seed"] == 3
    assert v.extra["style"] == {"name": "cordon-spur", **json.loads(json.dumps(STYLE.to_dict()))}
    assert set(STYLES) == {"cordon-spur"}
    rebuilt = generate(v.extra["seed"], CordonSpurStyle.from_dict(v.extra["style"]))
    assert rebuilt.to_json() == v.to_json()


def test_docs_list_every_style_key():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "vine-spec.md").read_text()
    missing = [k for k in STYLE.to_dict() if f"| `{k}` |" not in doc]
    assert not missing, missing


def test_cordon_height_and_radius_ranges(vines):
    for v in vines:
        c = v.main_cordon
        z_mid = float(np.interp(0.0, c.points[:, 0], c.points[:, 2]))
        assert 0.9 - 0.01 <= z_mid <= 1.1 + 0.01  # wobble of 6 mm on the sampled height
        assert 0.015 <= c.radius <= 0.025 and c.tip_radius is None
        assert v.trellis["cordon_height"] == pytest.approx(v.trellis["cordon_height"])
        assert 0.9 <= v.trellis["cordon_height"] <= 1.1


def test_cane_lengths_diameters_and_nodes_in_range(vines):
    for v in vines:
        for o in (o for o in v.organs if o.type == "cane"):
            assert 0.3 - 1e-6 <= o.length <= 1.2 + 1e-6, (v.name, o.id, o.length)
            d = 2 * o.radius
            if "too_thin" in _tags(o):
                assert d < 0.006
            elif "too_thick" in _tags(o):
                assert d > 0.014
            else:
                assert 0.006 <= d <= 0.013, (v.name, o.id, d)
            assert o.end_radius < o.radius  # tapers
            assert 6 <= len(o.nodes) <= 15, (v.name, o.id, len(o.nodes))
            # first_node_m counts from where the cane leaves its parent (1 mm exit sampling)
            s_exit = exit_arc_length(o, v.organ(o.parent))
            assert 0.015 - 1e-6 <= o.nodes[0] - s_exit <= 0.04 + 1e-6, (v.name, o.id, o.nodes[0], s_exit)
            assert o.nodes[-1] < o.length
            inter = np.diff(o.nodes)
            assert inter.min() >= 0.03 - 1e-6 and inter.max() <= 0.12 + 1e-6, (v.name, o.id, inter)
            # internodes grow from the base: never shrink by more than a few mm, last >= first
            assert np.all(np.diff(inter) > -0.004) and inter[-1] >= inter[0]


def test_polylines_resolve_curves_and_stay_near_the_vine_plane(vines):
    for v in vines:
        for o in v.organs:
            assert np.abs(o.points[:, 1]).max() < 0.15, (v.name, o.id)
            assert o.points[:, 2].min() > 0.1, (v.name, o.id)
            if o.type == "cane":
                steps = np.linalg.norm(np.diff(o.points, axis=0), axis=1)
                assert steps.min() >= 0.04 - 1e-6 and steps.max() <= 0.06 + 1e-6


def test_spurs_and_arms_dimensions(vines):
    for v in vines:
        for o in v.organs:
            if o.type == "spur":
                canes = [c for c in v.children(o.id) if c.type == "cane"]
                assert 1 <= len(canes) <= 3
                # lengthened past the range only to fit its canes a bud apart
                assert 0.03 - 1e-6 <= o.length and (o.length <= 0.08 + 1e-6 or len(canes) > 1)
                assert 0.006 <= o.radius <= 0.009
            elif o.type == "arm":
                assert 0.08 - 1e-6 <= o.length <= 0.25 + 1e-6 and 0.008 <= o.radius <= 0.012
                assert 1 <= len(v.children(o.id)) <= 2


def test_canes_on_a_spur_are_spaced_and_leave_it(vines):
    """Siblings on a spur sit a bud apart and leave the spur at once: their first bud and
    the room for a parent cut are outside the spur's wood (else no camera sees them)."""
    n_lower = 0
    for v in vines:
        for sp in (o for o in v.organs if o.type == "spur"):
            canes = sorted((c for c in v.children(sp.id)), key=lambda c: sp.project(c.origin)[0])
            at = [sp.project(c.origin)[0] for c in canes]
            for a, b, sa, sb in zip(canes, canes[1:], at, at[1:]):
                assert sb - sa >= a.radius + b.radius + CordonSpurStyle().spur_cane_gap_m - 2e-4, (v.name, a.id, b.id, sb - sa)
            for c in canes[:-1]:  # below the tip: fanned out, so the centreline exits within a few mm
                n_lower += 1
                assert exit_arc_length(c, sp) <= 0.006, (v.name, c.id, exit_arc_length(c, sp))
    assert n_lower >= 5


def test_regions_per_side_and_spacing(vines):
    for v in vines:
        regions = _regions(v)
        left = [r for r in regions if r.origin[0] < 0]
        assert 4 <= len(left) <= 6 and 4 <= len(regions) - len(left) <= 6
        for a, b in zip(regions, regions[1:]):
            dx = b.origin[0] - a.origin[0]
            if dx < 0.08:
                assert "too_close" in _tags(a) and "too_close" in _tags(b)
                assert dx >= 0.03 - 0.002
            else:
                assert 0.10 - 0.002 <= dx <= 0.25 + 0.002, (v.name, a.id, b.id, dx)
        for i, r in enumerate(regions):
            near = [regions[j] for j in (i - 1, i + 1) if 0 <= j < len(regions)]
            close = any(np.linalg.norm(r.origin - n.origin) < 0.08 for n in near)
            assert close == ("too_close" in _tags(r))


def test_geometric_tags_match_the_geometry(vines):
    for v in vines:
        for o in (o for o in v.organs if o.type == "cane"):
            assert ("leaning" in _tags(o)) == (cane_chord_tilt_deg(o) > 35.0)
            assert ("curved" in _tags(o)) == (cane_bend_deg(o) > 30.0)
            if "ventral" in _tags(o):
                assert o.endpoint[2] < o.origin[2]
            elif o.parent == v.main_cordon.id or "leaning" not in _tags(o):
                assert o.endpoint[2] > o.origin[2]


def test_region_location_follows_the_origin_around_the_cordon(vines):
    """Dorsal origins on top of the cordon, intermediate ones on its side, ventral ones underneath."""
    for v in vines:
        c = v.main_cordon
        for r in _regions(v):
            s, _ = c.project(r.origin)
            t = c.tangent_at(s)
            radial = r.origin - c.point_at(s)
            radial -= (radial @ t) * t
            roll = math.degrees(math.acos(np.clip(radial[2] / np.linalg.norm(radial), -1, 1)))
            if "ventral" in _tags(r):
                assert roll > 150
            elif "intermediate" in _tags(r):
                assert 50 < roll < 95
            else:  # origin_roll_deg, plus what separating it from a neighbour turned it
                assert roll < STYLE.origin_roll_deg + STYLE.separation_roll_deg + 1
            for o in v.descendants(r.id):
                assert [t for t in _tags(o) if t in ("ventral", "intermediate")] == [t for t in _tags(r) if t in ("ventral", "intermediate")]


def test_crossing_canes_cross_in_the_image_but_not_in_3d(vines):
    from sim.generator import _min_distance, _projections_cross

    pairs = 0
    for v in vines:
        crossing = [o for o in v.organs if "crossing" in _tags(o)]
        assert len(crossing) % 2 == 0
        for a in crossing:
            partners = [b for b in crossing if b is not a and _projections_cross(a.points, b.points)]
            assert partners, (v.name, a.id)
            for b in partners:
                assert _min_distance(a.points, b.points) > a.radius + b.radius
        pairs += len(crossing) // 2
    assert pairs >= 3


def test_the_realistic_mix_appears_over_the_seeds(vines):
    tags = Counter(t for v in vines for o in v.organs for t in _tags(o))
    for tag in ("new_region", "ventral", "intermediate", "too_close", "too_thin", "too_thick", "leaning", "curved", "crossing"):
        assert tags[tag] >= 3, (tag, tags)
    types = Counter(o.type for v in vines for o in v.organs)
    assert types["arm"] >= 10 and types["spur"] >= 50
    spur_canes = Counter(len(v.children(o.id)) for v in vines for o in v.organs if o.type == "spur")
    assert set(spur_canes) == {1, 2, 3}


def test_segment_budget_for_physics(vines):
    for v in vines:
        segs = sum(math.ceil(o.length / 0.05 - 1e-9) for o in v.organs if o.type == "cane")
        assert segs <= 250, (v.name, segs)


def test_trellis_and_scene_blocks(vines):
    for v in vines:
        t, s = v.trellis, v.scene
        lo, hi = v.bounds()
        assert t["post_x"][0] < lo[0] and t["post_x"][1] > hi[0]
        assert 1.8 <= t["post_height"] <= 2.0
        assert 2 <= len(t["catch_wire_heights"]) <= 3
        assert all(z > t["cordon_height"] for z in t["catch_wire_heights"])
        assert np.linalg.norm(s["light"]["dir"]) == pytest.approx(1.0, abs=1e-3) and s["light"]["dir"][2] < 0
        assert set(s["bark"]) == {"main_cordon", "arm", "spur", "cane", "node"}
        assert s["distractors"]["rows"] >= 1 and 2.3 <= s["distractors"]["row_spacing"] <= 2.7
    assert len({json.dumps(v.scene) for v in vines}) == len(vines)


def test_overrides_parse_to_the_field_type():
    v = generate(5, overrides={"p_leaning": "1", "p_curved": "0", "p_crossing": "0", "cordon_height_m": "1.05",
                               "regions_per_side": "2,2"})
    assert v.extra["style"]["p_leaning"] == 1.0 and v.extra["style"]["cordon_height_m"] == [1.05, 1.05]
    assert v.trellis["cordon_height"] == pytest.approx(1.05)
    assert len(_regions(v)) == 4
    canes = [o for o in v.organs if o.type == "cane"]
    assert all("leaning" in _tags(o) for o in canes)
    style = CordonSpurStyle.with_overrides(STYLE, {"node_count": "7,9"})
    assert style.node_count == (7, 9) and isinstance(style.node_count[0], int)


@pytest.mark.parametrize("key,value,needle", [
    ("no_such_key", "1", "unknown style key 'no_such_key'"),
    ("p_leaning", "1.5", "'p_leaning'"),
    ("cane_length_m", "0.9,0.3", "'cane_length_m'"),
    ("node_count", "six", "'node_count'"),
    ("regions_per_side", "1,2,3", "'regions_per_side'"),
])
def test_bad_overrides_are_refused_naming_the_key(key, value, needle, tmp_path, capsys):
    with pytest.raises(StyleError) as info:
        generate(0, overrides={key: value})
    assert needle in str(info.value)
    out = tmp_path / "v.json"
    assert main(["generate", "--seed", "0", "--set", f"{key}={value}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err
    assert not out.exists()


def test_cli_usage_errors_exit_2(tmp_path, capsys):
    for argv in (["generate", "--seed", "-1", "--out", str(tmp_path / "v.json")],
                 ["generate", "--seed", "1"],
                 ["generate", "--seed", "1", "--set", "p_leaning", "--out", str(tmp_path / "v.json")],
                 ["generate", "--seed", "1", "--style", "guyot", "--out", str(tmp_path / "v.json")],
                 ["generate", "--seed", "1", "--out", str(tmp_path)]):
        assert main(argv) == 2, argv
        assert capsys.readouterr().err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_cli_writes_what_generate_returns(tmp_path, capsys):
    out = tmp_path / "v.json"
    assert main(["generate", "--seed", "4", "--set", "p_ventral=0.5", "--out", str(out)]) == 0
    line = capsys.readouterr().out
    assert line.count("\n") == 1 and str(out) in line and "cane" in line
    assert load_spec(out).to_json() == generate(4, overrides={"p_ventral": "0.5"}).to_json()


def _root(v: VineSpec, o) -> int:
    """The pruning region ``o`` belongs to: its last organ before the main cordon."""
    return [o, *v.ancestors(o.id)][-2].id


def _cross_region_overlaps(v: VineSpec, clearance: float = 0.0) -> list[tuple[int, int, float]]:
    """Pairs of organs of different regions whose surfaces come closer than ``clearance`` (m): (a, b, gap m)."""
    from sim.generator import _samples

    wood = [o for o in v.organs if o.type != "main_cordon"]
    samples = {o.id: _samples(o) for o in wood}
    out = []
    for i, a in enumerate(wood):
        for b in wood[i + 1:]:
            if _root(v, a) == _root(v, b):
                continue
            (pa, ra), (pb, rb) = samples[a.id], samples[b.id]
            gap = float((np.linalg.norm(pa[:, None] - pb[None], axis=2) - ra[:, None] - rb[None]).min())
            if gap < clearance:
                out.append((a.id, b.id, gap))
    return out


@pytest.mark.slow
def test_organs_of_different_regions_do_not_pass_through_one_another(vines):
    """Organs of different regions are turned apart: of 84 pairs that shared space on seeds 0-29
    with the step off (an arm leaning through its neighbour's spur, canes of regions 3-6 cm apart),
    3 are left, where neither side could turn further."""
    still = sum(len(_cross_region_overlaps(v)) for v in vines)
    before = sum(len(_cross_region_overlaps(generate(s, overrides={"separation_roll_deg": "0"}))) for s in SEEDS)
    assert before >= 60 and still <= before // 10, (before, still)


def test_a_spur_grown_through_its_neighbour_is_moved_clear_of_it():
    """Seed 9211: spur 7 (on the cordon) and spur 12 (on the arm of the next region) crossed 12 mm
    inside each other; rolled apart they clear each other by the style's clearance."""
    st = CordonSpurStyle()
    off = generate(9211, overrides={"separation_roll_deg": "0"})
    on = generate(9211)
    gap = {tuple(p[:2]): p[2] for p in _cross_region_overlaps(off)}
    assert gap[(7, 12)] < -0.01
    assert (7, 12) not in {tuple(p[:2]) for p in _cross_region_overlaps(on, st.wood_clearance_m - 1e-4)}


def test_separation_moves_organs_rigidly_and_keeps_them_attached():
    """Every organ keeps its shape, length, radii and buds; every origin stays where it was on its
    parent's surface (the same distance from the parent's axis); the cordon does not move; a vine
    that needs no separation comes out unchanged."""
    off = generate(9211, overrides={"separation_roll_deg": "0"})
    on = generate(9211)
    assert np.array_equal(off.main_cordon.points, on.main_cordon.points)
    moved = 0
    for o in off.organs:
        n = on.organ(o.id)
        a, b = o.points, n.points
        # distances inside the organ are those of a rigid motion (points are saved to the um)
        assert np.allclose(np.linalg.norm(a[:, None] - a[None], axis=2), np.linalg.norm(b[:, None] - b[None], axis=2), atol=1e-5)
        assert (n.radius, n.tip_radius) == (o.radius, o.tip_radius)
        assert n.length == pytest.approx(o.length, abs=1e-5) and n.nodes == pytest.approx(o.nodes, abs=1e-9)
        if o.parent is not None:
            assert on.organ(o.parent).project(n.origin)[1] == pytest.approx(off.organ(o.parent).project(o.origin)[1], abs=2e-4)
        moved += not np.allclose(a, b)
    assert moved >= 2
    same_off, same_on = generate(3, overrides={"separation_roll_deg": "0"}), generate(3)
    assert all(np.array_equal(a.points, b.points) for a, b in zip(same_off.organs, same_on.organs))
