"""Each policy rule on a small hand-written vine (assets/vines/rules_*.json) with its expected cuts,
on the exact model (ground truth) and through the whole image pipeline on a pinhole rendering."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pruning.pipeline import run_pruning
from pruning.policy import Policy, PolicyError, load_policy, policy_from_dict
from sim.spec import load_spec
from vinebench.evaluation.ground_truth import gt_cuts, plant_model_from_spec
from vinebench.evaluation.pruning_score import label_cuts, score
from vinebench.evaluation.synthetic import add_depth_noise, default_frame_geometry, rasterize

ASSETS = sorted((Path(__file__).resolve().parent.parent / "assets" / "vines").glob("rules_*.json"))


def expected(vine) -> list[tuple]:
    return sorted((e["organ"], e["cut_type"], e["rule"]) for e in vine.extra["expected_cuts"])


@pytest.mark.parametrize("path", ASSETS, ids=[p.stem for p in ASSETS])
def test_ground_truth_cuts_are_the_expected_ones_inside_their_windows(path):
    vine = load_spec(path)
    cuts = gt_cuts(vine)
    assert sorted((c["organ"], c["cut_type"], c["rule"]) for c in cuts) == expected(vine)
    for c in cuts:
        w = c["window"]
        assert w["organ"] == c["organ"] and w["s_min"] <= c["s"] <= w["s_max"]
        assert len(c["orientation"]) == 4 and np.linalg.norm(c["orientation"]) == pytest.approx(1.0, abs=1e-5)
    assert all(c["organ"] != vine.main_cordon.id for c in cuts)  # the cordon is never cut


@pytest.mark.parametrize("path", ASSETS, ids=[p.stem for p in ASSETS])
def test_image_pipeline_finds_the_expected_cuts(path):
    vine = load_spec(path)
    K, T = default_frame_geometry()
    frame, instances = rasterize(vine, K, T)
    frame = add_depth_noise(frame, np.random.default_rng(7))
    res = run_pruning(frame, instances)
    label_cuts(res.cuts, vine)
    m = score(res.cuts, gt_cuts(vine, None, frame))
    assert m["pp_precision"] == 1.0 and m["pp_recall"] == 1.0
    assert m["matched_same_type"] == m["n_gt_cuts"] and m["pp_median_error_mm"] < 10


def test_exact_model_follows_the_spec_tree():
    vine = load_spec(ASSETS[0].parent / "rules_old.json")
    model = plant_model_from_spec(vine)
    assert [r.id for r in model.regions()] == [2, 5, 9]  # in cordon order
    assert [n.node_index for n in model.nodes(3)] == list(range(5))
    assert model.item(7).parent == 6 and model.item(6).parent == 5


def test_policy_changes_the_cuts():
    vine = load_spec(ASSETS[0].parent / "rules_regions.json")
    lax = policy_from_dict({"min_vigor_m": 0.004, "max_vigor_m": 0.02, "alpha_lateral_deg": 60.0})
    rules = {c["organ"]: c["rule"] for c in gt_cuts(vine, lax)}
    assert rules[4] == rules[5] == rules[6] == "spur:node"
    three = policy_from_dict({"keep_nodes": 3})
    c2 = next(c for c in gt_cuts(vine, three) if c["organ"] == 2)
    assert 0.105 <= c2["s"] <= 0.135  # between nodes 3 (0.10) and 4 (0.14)


def test_a_regions_other_canes_are_cut_further_from_their_parent_than_canes_on_the_cordon():
    """other_cane_distance_m (12 mm: seen at a tangle, such a cane's origin lies up to 8 mm too far
    back) places the clean cut of a cane leaving a spur; clean_cut_distance_m (8 mm) that of a cane on
    the cordon, whose origin is seen within ~4 mm. Each key moves only its own cuts."""
    from vinebench.evaluation.ground_truth import _exit_s

    def offsets(path, policy=None):
        vine = load_spec(ASSETS[0].parent / path)
        return {c["rule"]: round(c["s"] - _exit_s(vine, c["organ"]), 5) for c in gt_cuts(vine, policy)
                if c["cut_type"] == "clean"}

    assert offsets("rules_old.json")["other_cane"] == pytest.approx(0.012)
    assert offsets("rules_regions.json")["ventral"] == pytest.approx(0.008)
    moved = policy_from_dict({"other_cane_distance_m": 0.02})
    assert offsets("rules_old.json", moved)["other_cane"] == pytest.approx(0.02)
    assert offsets("rules_regions.json", moved)["ventral"] == pytest.approx(0.008)


def test_a_vigor_measured_just_under_the_minimum_keeps_the_spur_the_exact_one_does_not():
    """vigor_doubt_m: from images (nodes_complete False) a cane within the margin under
    min_vigor_m is pruned as a spur; on the exact model the threshold stays where it is."""
    from pruning.rules import plan_cuts

    vine = load_spec(ASSETS[0].parent / "rules_regions.json")
    policy = policy_from_dict({"min_vigor_m": 0.0041, "vigor_doubt_m": 0.0002})  # organ 4: 4.0 mm
    exact = {p.item: p.rule for p in plan_cuts(plant_model_from_spec(vine), policy, nodes_complete=True)[0]}
    plans, reports = plan_cuts(plant_model_from_spec(vine), policy)
    seen = {p.item: p.rule for p in plans}
    assert exact[4] == "base_bud:too_thin" and seen[4] == "spur:node"
    assert any("benefit of the doubt" in r for rep in reports for r in rep.reasons)
    strict = policy_from_dict({"min_vigor_m": 0.0041, "vigor_doubt_m": 0.0})
    assert {p.item: p.rule for p in plan_cuts(plant_model_from_spec(vine), strict)[0]}[4] == "base_bud:too_thin"

    class Sure:  # a segmenter whose vigor needs no margin
        vigor_doubt_m = 0.0

    unset = policy_from_dict({"min_vigor_m": 0.0041})  # no margin set: the default one, or the segmenter's
    assert {p.item: p.rule for p in plan_cuts(plant_model_from_spec(vine), unset)[0]}[4] == "spur:node"
    sure = unset.for_segmenter(Sure())
    assert {p.item: p.rule for p in plan_cuts(plant_model_from_spec(vine), sure)[0]}[4] == "base_bud:too_thin"


def test_policy_files_toml_and_json(tmp_path):
    (tmp_path / "p.toml").write_text("keep_nodes = 3\n[organ_connections]\nmax_iter = 4\n")
    p = load_policy(tmp_path / "p.toml")
    assert p.keep_nodes == 3 and p.organ_connections.max_iter == 4 and p.organ_connections.n_slots == 3
    (tmp_path / "p.json").write_text('{"min_region_distance_m": 0.1}')
    assert load_policy(tmp_path / "p.json").min_region_distance_m == 0.1
    for text, word in [('{"keep_node": 3}', "keep_node"), ('{"keep_nodes": -1}', "keep_nodes"),
                       ('{"min_vigor_m": 0.02}', "min_vigor_m"), ("{", "JSON")]:
        (tmp_path / "bad.json").write_text(text)
        with pytest.raises(PolicyError, match=word):
            load_policy(tmp_path / "bad.json")
    assert Policy().to_dict()["organ_connections"]["n_slots"] == 3


def test_the_documented_policy_file_loads_as_the_defaults_and_names_every_key(tmp_path):
    """docs/pruning.md, "Policy file": "any of these keys; the defaults are shown". Copied as it stands it must
    load, give Policy(), and name each key (unset ones commented out)."""
    import re

    doc = (Path(__file__).resolve().parents[1] / "docs" / "pruning.md").read_text()
    section = doc[doc.index("## Policy file"):]
    block = section[section.index("```toml") + len("```toml"):section.index("```", section.index("```toml") + 3)]
    (tmp_path / "policy.toml").write_text(block)
    assert load_policy(tmp_path / "policy.toml") == Policy()
    named = set(re.findall(r"^(?:# )?\[?([a-z_]+)\]?\s*(?:=|#|$)", block, re.M))
    assert {f.name for f in dataclasses.fields(Policy)} <= named


def _node(z: float):
    """A detected node at height z [m] on a straight vertical cane, its id z in mm."""
    from pruning.model import GrapevineItem

    p = np.array([0.0, 0.0, z])
    return GrapevineItem(id=int(round(z * 1000)), organ_type="node", origin_3d=p, endpoint_3d=p)


def test_a_bud_hidden_in_an_internode_twice_the_next_is_counted():
    """Internodes grow from the base: a gap about twice its successor holds a hidden bud."""
    from pruning.rules import _fill_missing

    policy = Policy()
    seen = [_node(z) for z in (0.02, 0.11, 0.16, 0.215)]  # the bud at ~0.065 is hidden
    filled = _fill_missing(seen, None, policy)
    assert [n.id for n in filled] == [20, -1, 110, 160, 215]
    assert filled[1].origin_3d[2] == pytest.approx(0.065)
    # the internode after a hidden bud is longer again: 1.5 times it still holds two
    longer = [_node(z) for z in (0.029, 0.077, 0.216, 0.307)]
    assert [n.id for n in _fill_missing(longer, None, policy)] == [29, 77, -1, 216, 307]
    regular = [_node(z) for z in (0.02, 0.06, 0.105, 0.155)]
    assert _fill_missing(regular, None, policy) == regular
    assert _fill_missing(seen, None, dataclasses.replace(policy, missing_node_ratio=None)) == seen


def test_a_virtual_bud_must_leave_the_internodes_growing_from_the_base():
    """A sibling's bud 2.5 cm past node 2 makes the next internode far under half the first: a bud put
    in the first would be cut off as node 2. A false bud halving the third internode, behind two long
    ones, would put one in the second. Neither is filled; without the slack check both are."""
    from pruning.rules import _fill_missing

    policy = Policy()
    sibling = [_node(z) for z in (0.02, 0.114, 0.139, 0.21)]
    third = [_node(z) for z in (0.029, 0.143, 0.257, 0.316, 0.371)]
    for seen in (sibling, third):
        assert _fill_missing(seen, None, policy) == seen
        assert -1 in [n.id for n in _fill_missing(seen, None, dataclasses.replace(policy, missing_node_slack=None))]
    # foreshortening: halves 1.25 times the next internode are still taken as a hidden bud
    assert [n.id for n in _fill_missing([_node(z) for z in (0.02, 0.12, 0.16, 0.205)], None, policy)] == [20, -1, 120, 160, 205]


def test_fallback_cut_never_lies_short_of_a_seen_node():
    """Too few nodes seen: the paper's user distance d from the origin, but at least 15 mm past the
    farthest seen bud (cutting short of it would take a bud the rule keeps)."""
    from pruning.model import GrapevineItem, PlantModel
    from pruning.rules import RegionReport, _node_cut

    def cane_with_node_at(z: float) -> tuple[PlantModel, GrapevineItem]:
        cane = GrapevineItem(id=1, organ_type="cane", origin_3d=np.zeros(3), endpoint_3d=np.array([0.0, 0.0, 0.5]))
        bud = GrapevineItem(id=2, organ_type="node", origin_3d=np.array([0.0, 0.0, z]), endpoint_3d=np.array([0.0, 0.0, z]))
        model = PlantModel({1: cane, 2: bud}, None)
        model.link(1, 2)
        return model, cane

    policy = Policy()
    model, cane = cane_with_node_at(0.03)
    plan = _node_cut(model, cane, "spur", 1, policy, RegionReport(1, "cane"))
    assert plan.rule == "spur:fallback" and plan.d == pytest.approx(policy.fallback_distance_m)
    model, cane = cane_with_node_at(0.11)
    plan = _node_cut(model, cane, "spur", 1, policy, RegionReport(1, "cane"))
    assert plan.d == pytest.approx(0.11 + Policy().fallback_past_node_m) and plan.point[2] > 0.11


def test_fallback_cut_is_dropped_when_the_cane_is_seen_shorter_than_d():
    """The pruning point would be clamped to the end of the seen cane, short of d: on a cane whose
    mask stops early that takes buds the rule keeps, so no cut, with the reason."""
    from pruning.model import GrapevineItem, PlantModel
    from pruning.rules import RegionReport, _node_cut

    policy = Policy()
    for length, cut in ((0.05, False), (policy.fallback_distance_m + 0.01, True)):
        cane = GrapevineItem(id=1, organ_type="cane", origin_3d=np.zeros(3), endpoint_3d=np.array([0.0, 0.0, length]))
        bud = GrapevineItem(id=2, organ_type="node", origin_3d=np.array([0.0, 0.0, 0.02]), endpoint_3d=np.array([0.0, 0.0, 0.02]))
        model = PlantModel({1: cane, 2: bud}, None)
        model.link(1, 2)
        rep = RegionReport(1, "cane")
        plan = _node_cut(model, cane, "spur", 1, policy, rep)
        assert (plan is not None) == cut
        if not cut:
            assert "short of the cut distance" in rep.reasons[-1] and "cut dropped" in rep.reasons[-1]


def test_a_siblings_bud_past_node_2_does_not_shift_the_count():
    """Vine 7010 organ 11 in the trial's views: a sibling's bud 2.2 cm past node 2, on the cane's path.
    Counted, it made the first internode look twice the next, a hidden bud was put in it, and the cut
    landed below node 2. Within min_internode_m (2.5 cm) of node 2 it is taken for a duplicate."""
    from pruning.model import GrapevineItem
    from pruning.rules import _count_nodes

    cane = GrapevineItem(id=1, organ_type="cane", origin_px=np.array([0.0, 0.0]), m_per_px=0.001)
    at = [29.0, 73.0, 95.0, 126.0, 257.0]  # [px] = [mm]: nodes 1, 2, the sibling's bud, nodes 3 and 4
    nodes = [GrapevineItem(id=i, organ_type="node", origin_px=np.array([0.0, v]), origin_3d=np.array([0.0, 0.0, v / 1000]))
             for i, v in enumerate(at)]
    counted, hidden = _count_nodes(cane, nodes, Policy())
    assert [n.id for n in counted] == [0, 1, 3, 4] and not hidden
    shifted, _ = _count_nodes(cane, nodes, Policy(min_internode_m=0.02))
    assert shifted[1].id == -1  # the earlier 2 cm: a virtual bud between nodes 1 and 2


def test_of_two_buds_too_close_the_one_nearer_the_canes_middle_is_counted():
    """Two canes overlap near their base: a sibling's bud lands between the cane's own two. Of the
    two too close to both be the cane's, the one nearer its main path counts."""
    from pruning.model import GrapevineItem
    from pruning.rules import _count_nodes

    cane = GrapevineItem(id=1, organ_type="cane", origin_px=np.array([0.0, 0.0]), m_per_px=0.001)

    def node(id, v, offset):
        return GrapevineItem(id=id, organ_type="node", origin_px=np.array([0.0, v]), path_offset_px=offset)

    policy = Policy()
    own, foreign = node(2, 16.0, 0.5), node(3, 30.0, 4.0)  # 14 px = 1.4 cm apart
    nodes = [own, foreign, node(4, 60.0, 0.0), node(5, 95.0, 0.3)]
    assert [n.id for n in _count_nodes(cane, nodes, policy)[0]] == [2, 4, 5]
    own, foreign = node(2, 30.0, 0.5), node(3, 16.0, 4.0)  # the sibling's bud comes first
    assert [n.id for n in _count_nodes(cane, [foreign, own, nodes[2], nodes[3]], policy)[0]] == [2, 4, 5]
    # Unmeasured offsets (no main path): the first one seen stays, as before.
    a, b = node(2, 16.0, None), node(3, 30.0, None)
    assert [n.id for n in _count_nodes(cane, [a, b, nodes[2], nodes[3]], policy)[0]] == [2, 4, 5]


def _seen_item(i: int, t: str, o, e, **kw):
    """A model item from its 3D origin and endpoint [m], seen in an image at 1 mm per px
    (u = 100 + 1000 x, v = 1300 - 1000 z)."""
    from pruning.model import GrapevineItem

    o, e = np.array(o, float), np.array(e, float)
    px = lambda p: np.array([100 + 1000 * p[0], 1300 - 1000 * p[2]])  # noqa: E731
    return GrapevineItem(id=i, organ_type=t, origin_3d=o, endpoint_3d=e, origin_px=px(o), endpoint_px=px(e),
                         m_per_px=0.001, **kw)


def test_a_piece_seen_under_min_basal_seen_m_is_neither_the_basal_cane_nor_cut_as_another():
    """A learned segmenter leaves a few pixels of cane where it leaves its spur, nearest the cordon
    of all: taken as the basal cane its vigor reads ~0 and draws a base-bud cut; passed over, it would be
    cut as another cane at its base, taking the basal cane's buds. It is left alone."""
    from pruning.model import PlantModel
    from pruning.rules import plan_cuts

    item = _seen_item
    items = [item(0, "main_cordon", (-0.5, 0, 0.95), (0.5, 0, 0.95), thickness_m=0.04),
             item(1, "spur", (0, 0, 0.97), (0, 0, 1.0), thickness_m=0.015),
             item(2, "cane", (0, 0, 1.0), (0, 0, 1.3), thickness_m=0.009, cordon_distance_m=0.03),
             item(3, "cane", (0.005, 0, 0.995), (0.005, 0, 1.005), thickness_m=0.0, cordon_distance_m=0.02)]
    items += [item(10 + k, "node", (0, 0, z), (0, 0, z)) for k, z in enumerate((1.02, 1.07, 1.12, 1.17))]
    model = PlantModel({it.id: it for it in items}, 0)
    for p, c in [(0, 1), (1, 2), (1, 3), (2, 10), (2, 11), (2, 12), (2, 13)]:
        model.link(p, c)
    model.sort_children()
    items[1].location = "dorsal"
    plans, reports = plan_cuts(model, Policy())
    assert reports[0].basal_cane == 2 and reports[0].decision == "spur cut above node 2"
    assert sorted((p.item, p.rule) for p in plans) == [(2, "spur:node")]
    assert any("cane 3 seen for 0.010 m only" in r for r in reports[0].reasons)
    plans, reports = plan_cuts(model, Policy(min_basal_seen_m=None))
    assert reports[0].basal_cane == 3 and any(p.item == 3 and p.rule.startswith("base_bud") for p in plans)


def test_a_parent_cuts_room_ends_short_of_the_next_organ_by_its_half_thickness_and_the_bias():
    """Rule 5 on an arm whose basal cane leaves it 2 cm up and a second cane 5 cm up: the parent cut's
    room reaches from the basal cane's surface to the second cane's, less Policy.next_organ_bias_m (the image
    gap to the next organ runs long, see its comment); with the second cane gone, 4 cm past the surface."""
    from pruning.model import PlantModel
    from pruning.rules import WINDOWS, plan_cuts

    item = _seen_item
    def room(with_next: bool) -> tuple[float, float]:
        items = [item(0, "main_cordon", (-0.5, 0, 0.95), (0.5, 0, 0.95), thickness_m=0.04),
                 item(1, "arm", (0, 0, 0.97), (0, 0, 1.10), thickness_m=0.018),
                 item(2, "cane", (0, 0, 0.99), (0.1, 0, 1.3), thickness_m=0.009, cordon_distance_m=0.02)]
        items += [item(10 + k, "node", (0.01 * k, 0, z), (0.01 * k, 0, z)) for k, z in enumerate((1.02, 1.07, 1.12))]
        links = [(0, 1), (1, 2), (2, 10), (2, 11), (2, 12)]
        if with_next:
            items.append(item(3, "cane", (0, 0, 1.02), (-0.1, 0, 1.3), thickness_m=0.008, cordon_distance_m=0.05))
            links.append((1, 3))
        model = PlantModel({it.id: it for it in items}, 0)
        for p, c in links:
            model.link(p, c)
        model.sort_children()
        items[1].location = "dorsal"
        parent = [p for p in plan_cuts(model, Policy())[0] if p.rule.endswith(":parent")]
        assert len(parent) == 1, parent
        return parent[0].room

    back, on = room(True)
    assert back == pytest.approx(0.0045)  # the basal cane's half thickness past its axis
    assert on == pytest.approx(0.03 - 0.004 - Policy().next_organ_bias_m)  # next cane 3 cm along, less its half thickness
    assert room(False)[1] == pytest.approx(0.0045 + WINDOWS.parent_m)
