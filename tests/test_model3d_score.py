"""score_model3d: a fused 3D plant model scored against the exact vine spec (organs, nodes, errors)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from sim.camera import look_at
from sim.generator import generate
from sim.spec import Organ, VineSpec, load_spec
from pruning.plant3d import check_document
from vinebench.evaluation.model3d import score_model3d

ROOT = Path(__file__).resolve().parents[1]
TYPES = ("main_cordon", "arm", "spur", "cane")


@pytest.fixture(scope="module")
def small() -> VineSpec:
    return load_spec(ROOT / "assets/vines/trial_small.json")


def organ_entry(o: Organ, points: np.ndarray | None = None, nodes: np.ndarray | None = None) -> dict:
    """A plant3d organ from a spec organ (its own points, radii at the vertices and node centres by default)."""
    if points is None:
        points, radii = o.points, o.radii_at(o.cumulative_length)
    else:
        radii = np.full(len(points), o.radius)
    nodes = o.node_positions() if nodes is None else nodes
    return {"id": o.id, "type": o.type, "parent": o.parent, "points": np.asarray(points).tolist(),
            "radii": np.asarray(radii).tolist(), "nodes": np.asarray(nodes).reshape(-1, 3).tolist(),
            "views": [0], "confidence": 1.0}


def spec_as_model(vine: VineSpec) -> dict:
    return {"format": "vinebench.plant3d/1", "organs": [organ_entry(o) for o in vine.organs]}


def dense_points(o: Organ, s0_m: float, s1_m: float) -> np.ndarray:
    return o.points_at(np.linspace(s0_m, s1_m, max(2, int((s1_m - s0_m) / 0.001))))


@pytest.mark.parametrize("vine_source", ["trial_small", 3, 11])
def test_spec_written_as_model_scores_perfectly(vine_source, small):
    vine = small if vine_source == "trial_small" else generate(vine_source)
    out = score_model3d(spec_as_model(vine), vine)
    json.dumps(out)  # plain numbers only
    present = {o.type for o in vine.organs}
    for t in TYPES:
        r = out["organs"][t]
        assert r["spec"] == r["fused"] == sum(o.type == t for o in vine.organs)
        if t in present:
            assert r["matched"] == r["spec"] and r["recall"] == r["precision"] == 1.0, (t, r)
    assert out["nodes"]["matched"] == out["nodes"]["spec"] == sum(len(o.nodes) for o in vine.organs)
    assert out["nodes"]["recall"] == out["nodes"]["precision"] == 1.0
    assert out["median_centreline_error_mm"] < 1e-3
    assert out["median_radius_error_mm"] < 1e-3
    assert out["match_rule"] == {"max_distance_mm": 10.0, "fused_share_within": 0.5, "spec_share_covered": 0.5,
                                 "sample_step_mm": 5.0, "assignment": "hungarian"}


def test_model_shifted_two_cm_sideways_matches_nothing(small):
    model = spec_as_model(small)
    for o in model["organs"]:
        o["points"] = (np.array(o["points"]) + [0.0, 0.02, 0.0]).tolist()
        o["nodes"] = (np.array(o["nodes"]).reshape(-1, 3) + [0.0, 0.02, 0.0]).tolist()
    out = score_model3d(model, small)
    assert all(r["matched"] == 0 for r in out["organs"].values())
    assert out["organs"]["cane"]["recall"] == 0.0 and out["organs"]["cane"]["precision"] == 0.0
    assert out["nodes"]["matched"] == 0
    assert out["median_centreline_error_mm"] is None and out["median_radius_error_mm"] is None


def test_cane_split_30_70_matches_the_long_piece_only(small):
    cane = small.organ(3)
    L = cane.length
    model = spec_as_model(small)
    model["organs"] = [o for o in model["organs"] if o["id"] != 3]
    short = organ_entry(cane, dense_points(cane, 0.0, 0.3 * L), np.zeros((0, 3)))
    long = organ_entry(cane, dense_points(cane, 0.3 * L, L), cane.node_positions())
    short["id"], long["id"] = 31, 32
    model["organs"] += [short, long]
    canes = score_model3d(model, small)["organs"]["cane"]
    assert (canes["spec"], canes["fused"], canes["matched"]) == (4, 5, 4)
    assert canes["recall"] == 1.0 and canes["precision"] == 0.8

    only_pieces = {"format": "vinebench.plant3d/1", "organs": [dict(short, parent=None), dict(long, parent=None)]}
    canes = score_model3d(only_pieces, small)["organs"]["cane"]
    assert (canes["fused"], canes["matched"], canes["precision"]) == (2, 1, 0.5)


def test_two_canes_drawn_as_one_organ_match_at_most_once(small):
    a, b = small.organ(3), small.organ(4)
    model = spec_as_model(small)
    model["organs"] = [o for o in model["organs"] if o["id"] not in (3, 4)]
    for points in (np.vstack([a.points, b.points]), np.vstack([a.points, b.points[::-1]])):
        merged = organ_entry(a, points, np.vstack([a.node_positions(), b.node_positions()]))
        canes = score_model3d(dict(model, organs=model["organs"] + [merged]), small)["organs"]["cane"]
        assert (canes["spec"], canes["fused"]) == (4, 3)
        assert canes["matched"] <= 3 and canes["recall"] <= 0.75
    # Mostly along cane 3, then jumping to the tip fifth of cane 4: cane 3 matches, cane 4 does not.
    points = np.vstack([a.points, dense_points(b, 0.8 * b.length, b.length)[::-1]])
    merged = organ_entry(a, points, a.node_positions())
    canes = score_model3d(dict(model, organs=model["organs"] + [merged]), small)["organs"]["cane"]
    assert (canes["fused"], canes["matched"], canes["recall"], canes["precision"]) == (3, 3, 0.75, 1.0)


def left_camera() -> dict:
    """A camera whose image spans x in [-0.45, 0.05] m at the vine (y = 0): organs 1 (part), 2, 3 and 4."""
    f_px, width, height = 600.0, 300, 800
    K = [[f_px, 0.0, width / 2], [0.0, f_px, height / 2], [0.0, 0.0, 1.0]]
    T = look_at(np.array([-0.2, -1.0, 1.25]), np.array([-0.2, 0.0, 1.25]))
    return {"K": K, "world_from_camera": T.tolist(), "width": width, "height": height}


def test_camera_seeing_part_of_the_vine_limits_recall_to_what_it_sees(small):
    model = spec_as_model(small)
    model["organs"] = [o for o in model["organs"] if o["id"] in (1, 2, 3, 4)]
    seen = score_model3d(model, small, cameras=[left_camera()])
    assert [seen["organs"][t]["spec"] for t in TYPES] == [1, 0, 1, 2]
    assert all(seen["organs"][t]["recall"] == 1.0 == seen["organs"][t]["precision"] for t in TYPES)
    assert seen["nodes"]["spec"] == len(small.organ(3).nodes) + len(small.organ(4).nodes)
    assert seen["nodes"]["recall"] == 1.0 == seen["nodes"]["precision"]

    everything = score_model3d(model, small, cameras=None)
    assert everything["organs"]["cane"]["spec"] == 4 and everything["organs"]["cane"]["recall"] == 0.5
    assert everything["organs"]["spur"]["recall"] == 0.5
    # A camera turned away sees nothing: no spec organ is left to find.
    away = dict(left_camera(), world_from_camera=look_at(np.array([0.0, -1.0, 1.2]), np.array([0.0, -2.0, 1.2])).tolist())
    blind = score_model3d(model, small, cameras=[away])
    assert all(blind["organs"][t]["spec"] == 0 and blind["organs"][t]["recall"] == 1.0 for t in TYPES)


def test_missing_node_lowers_recall_and_extra_node_lowers_precision(small):
    n = sum(len(o.nodes) for o in small.organs)
    missing = spec_as_model(small)
    cane = next(o for o in missing["organs"] if o["id"] == 3)
    cane["nodes"] = cane["nodes"][1:]
    nodes = score_model3d(missing, small)["nodes"]
    assert (nodes["matched"], nodes["recall"], nodes["precision"]) == (n - 1, round((n - 1) / n, 4), 1.0)

    extra = spec_as_model(small)
    cane = next(o for o in extra["organs"] if o["id"] == 3)
    cane["nodes"].append((np.array(cane["nodes"][2]) + [0.0, -0.03, 0.0]).tolist())
    nodes = score_model3d(extra, small)["nodes"]
    assert (nodes["fused"], nodes["matched"], nodes["recall"]) == (n + 1, n, 1.0)
    assert nodes["precision"] == round(n / (n + 1), 4)


def _break(doc: dict, how: str) -> dict:
    doc = copy.deepcopy(doc)
    o = doc["organs"][2]
    if how == "format":
        doc["format"] = "vinebench.plant3d/0"
    elif how == "missing":
        del o["radii"]
    elif how == "flat":
        o["points"] = [p[:2] for p in o["points"]]
    elif how == "one_point":
        o["points"], o["radii"] = o["points"][:1], o["radii"][:1]
    elif how == "radii_length":
        o["radii"] = o["radii"][:-1]
    elif how == "nan":
        o["points"][1][2] = float("nan")
    elif how == "type":
        o["type"] = "trunk"
    elif how == "parent":
        o["parent"] = 99
    return doc


@pytest.mark.parametrize("how, words", [
    ("format", "format"), ("missing", "radii"), ("flat", "N x 3"), ("one_point", "N >= 2"),
    ("radii_length", "one radius per point"), ("nan", "non-finite"), ("type", "trunk"), ("parent", "parent 99"),
])
def test_check_model3d_refuses_a_bad_document_in_one_line(small, how, words):
    good = spec_as_model(small)
    check_document(good)
    with pytest.raises(ValueError) as info:
        score_model3d(_break(good, how), small)
    message = str(info.value)
    assert "\n" not in message and words in message
    if how != "format":
        assert "organ 3" in message
