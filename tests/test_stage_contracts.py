"""The stage records: each JSON form is the file format's record, and reads back as the same value."""

import json
from pathlib import Path

import numpy as np
import pytest

from control.planner import PlanSummary, RefusalSummary, StopSummary
from pruning.cut_request import CutMatch, CutRequest, cuts_from_json, cuts_to_json
from pruning.pipeline import pruning_document, run_pruning
from pruning.policy import Policy
from sim.spec import load_spec
from vinebench.evaluation.ground_truth import gt_cuts_and_regions
from vinebench.evaluation.pruning_score import label_cuts, score
from vinebench.evaluation.synthetic import add_depth_noise, default_frame_geometry, rasterize


#: The keys every pipeline cut of pruning.json has, in its order.
PIPELINE_KEYS = ["organ", "cut_type", "position", "orientation", "image_xy", "region", "rule", "item", "item_type",
                 "region_item", "alpha_rad", "moved_px", "along"]


@pytest.fixture(scope="module")
def pruned():
    vine = load_spec(Path(__file__).resolve().parents[1] / "assets" / "vines" / "trial_small.json")
    K, T = default_frame_geometry()
    frame, instances = rasterize(vine, K, T)
    frame = add_depth_noise(frame, np.random.default_rng(7))
    res = run_pruning(frame, instances)
    gt, gt_regions = gt_cuts_and_regions(vine, Policy(), frame)
    label_cuts(res.cuts, vine)
    metrics = score(res.cuts, gt)
    return res, pruning_document(res, Policy(), {"seed": 0}, gt, gt_regions, metrics)


def test_pipeline_cuts_round_trip_through_pruning_json(pruned):
    res, doc = pruned
    assert res.cuts and doc["cuts"] == cuts_to_json(res.cuts)
    written = json.loads(json.dumps(doc))
    assert cuts_from_json(written["cuts"]) == res.cuts
    for c in written["cuts"]:
        assert list(c)[:len(PIPELINE_KEYS)] == PIPELINE_KEYS
        assert {"s", "label_distance_m", "match"} <= c.keys()  # labelled and scored


def test_a_cut_record_keeps_keys_it_does_not_model():
    d = {"position": [0.1, 0.0, 1.2], "orientation": [1, 0, 0, 0], "cut_type": "clean", "note": "mine"}
    c = CutRequest.from_json(d)
    assert c.position_m == (0.1, 0.0, 1.2) and c.extra == {"note": "mine"} and c.match is None
    assert CutRequest.from_json(c.to_json()) == c
    scored = CutRequest.from_json({**d, "match": None})
    assert scored.match == CutMatch(None) and scored.to_json()["match"] is None
    with pytest.raises(ValueError, match="position"):
        CutRequest.from_json({"orientation": [1, 0, 0, 0]})
    with pytest.raises(ValueError, match="3 numbers"):
        CutRequest.from_json({**d, "position": [0.1, 0.2]})


def test_plan_summary_round_trips():
    p = PlanSummary((StopSummary(0.25, ("cut0", "cut2")),), (RefusalSummary("cut1", "collision", "every pose"),), 0.5)
    d = json.loads(json.dumps(p.to_json()))
    assert d == {"stops": [{"x": 0.25, "cuts": ["cut0", "cut2"]}],
                 "refusals": [{"id": "cut1", "reason": "collision", "detail": "every pose"}], "base_travel_m": 0.5}
    assert PlanSummary.from_json(d) == p
