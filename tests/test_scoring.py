"""Per-ground-truth-cut scoring of a trial: every success rule and failure reason of issue 4, part 6."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.cutting import prune_spec, removed_by_cut
from sim.spec import VineSpec
from vinebench.scoring import ScoringParams, TrialScore, score_trial


def small_vine() -> VineSpec:
    """Cordon along x at z = 1; a spur with a cane at x = 0; a lone cane at x = 0.3."""
    return VineSpec.from_dict({"format": "vinebench.vine/1", "name": "t", "organs": [
        {"id": 0, "type": "main_cordon", "parent": None, "points": [[-0.5, 0, 1.0], [0.5, 0, 1.0]], "radius": 0.03},
        {"id": 1, "type": "spur", "parent": 0, "points": [[0, 0, 1.02], [0, 0, 1.07]], "radius": 0.008},
        {"id": 2, "type": "cane", "parent": 1, "points": [[0, 0, 1.07], [0, 0, 1.47]], "radius": 0.005,
         "nodes": [0.03, 0.07, 0.12, 0.18, 0.25]},
        {"id": 3, "type": "cane", "parent": 0, "points": [[0.3, 0, 1.02], [0.3, 0, 1.42]], "radius": 0.005,
         "nodes": [0.05, 0.10]},
    ]})


# windows worded as vinebench.evaluation.ground_truth.gt_cuts words them
GT = [
    {"window": {"organ": 2, "s_min": 0.08, "s_max": 0.11, "below": "damages bud 2", "above": "keeps bud 3"}},
    {"window": {"organ": 3, "s_min": 0.004, "s_max": 0.02, "below": "wounds the parent", "above": "leaves a long stub"}},
]


def cut(organ: int, s: float, angle: float = 5.0) -> dict:
    return {"organ": organ, "s": s, "point": [0, 0, 0], "blade_angle_deg": angle, "radius": 0.005, "time_s": 1.0}


def attempt(index: int, organ: int | None, cuts: list[dict], contacts: list[dict] | None = None,
            status: str = "executed", reason: str | None = None) -> dict:
    return {"index": index, "target": {"organ": organ, "point": None}, "status": status, "reason": reason,
            "cuts": cuts, "contacts": contacts or []}


def test_cuts_inside_windows_succeed():
    r = score_trial(small_vine(), GT, [attempt(0, 2, [cut(2, 0.095)]), attempt(1, 3, [cut(3, 0.01)])])
    assert [g["success"] for g in r.gt] == [True, True]
    m = r.metrics
    assert m.cut_success_rate == 1.0 and m.cuts_attempted == 2 and m.damaging_cuts == 0
    assert TrialScore.from_json(json.loads(json.dumps(r.to_json()))) == r


@pytest.mark.parametrize("s, side", [(0.075, "bud_damaged"), (0.13, "extra_bud_left")])
def test_outside_window_names_the_side(s, side):
    r = score_trial(small_vine(), GT[:1], [attempt(0, 2, [cut(2, s)])])
    assert r.gt[0]["reason"] == "outside_window" and r.gt[0]["side"] == side


def test_long_stub_is_outside_window_stub_too_long():
    r = score_trial(small_vine(), GT[1:], [attempt(0, 3, [cut(3, 0.04)])])
    assert r.gt[0]["side"] == "stub_too_long" and "long stub" in r.gt[0]["detail"]
    r = score_trial(small_vine(), GT[1:], [attempt(0, 3, [cut(3, 0.002)])])
    assert r.gt[0]["side"] == "parent_wounded"


def test_oblique_blade_fails_beyond_30_degrees():
    ok = score_trial(small_vine(), GT[:1], [attempt(0, 2, [cut(2, 0.09, angle=29.0)])])
    bad = score_trial(small_vine(), GT[:1], [attempt(0, 2, [cut(2, 0.09, angle=31.0)])])
    assert ok.gt[0]["success"] and bad.gt[0]["reason"] == "blade_angle"


@pytest.mark.parametrize("contact, label", [
    ({"with": "post", "organ": None, "peak_force_n": 12.0}, "post"),
    ({"with": "wire", "organ": None, "peak_force_n": 12.0}, "wire"),
    ({"with": "vine", "organ": 0, "s": 0.4, "peak_force_n": 12.0}, "cordon"),
    ({"with": "vine", "organ": 1, "s": 0.02, "peak_force_n": 12.0}, "kept_cane"),
])
def test_protected_contact_above_the_force_limit_is_a_collision(contact, label):
    r = score_trial(small_vine(), GT[1:], [attempt(0, 3, [cut(3, 0.01)], [contact])])
    assert r.gt[0]["reason"] == "collision"
    assert r.gt[0]["collided_with"][0]["with"] == label
    assert r.metrics.collisions == 1


def test_light_or_unprotected_contacts_are_allowed():
    contacts = [
        {"with": "post", "organ": None, "peak_force_n": ScoringParams().force_limit_n * 0.5},
        {"with": "vine", "organ": 3, "s": 0.2, "peak_force_n": 30.0},  # the target organ itself
        {"with": "vine", "organ": 2, "s": 0.3, "peak_force_n": 30.0},  # a part of cane 2 pruning removes
        {"with": "ground", "organ": None, "peak_force_n": 30.0},
    ]
    r = score_trial(small_vine(), GT, [attempt(0, 3, [cut(3, 0.01)], contacts)])
    assert r.gt[1]["success"] and r.metrics.collisions == 0


def test_wrong_organ_missed_and_refusals():
    vine = small_vine()
    wrong = score_trial(vine, GT[:1], [attempt(0, 2, [cut(1, 0.03)])])
    assert wrong.gt[0]["reason"] == "wrong_organ"
    missed = score_trial(vine, GT[:1], [attempt(0, 2, [])])
    assert missed.gt[0]["reason"] == "missed" and missed.gt[0]["detail"] == "the shear closed without cutting"
    withheld = score_trial(vine, GT[:1], [{**attempt(0, 2, []), "withheld": "not closed: organ(s) [3] pushed into the jaw"}])
    assert withheld.gt[0]["reason"] == "missed" and "pushed into the jaw" in withheld.gt[0]["detail"]
    note = "stalled on organ 2 (22.4 mm at 14 N/mm^2 needs 5518 N, over bypass25's 4500 N)"
    stalled = score_trial(vine, GT[:1], [{**attempt(0, 2, []), "stalled": note}])
    assert stalled.gt[0]["reason"] == "insufficient_force" and stalled.gt[0]["detail"] == f"the shear {note}"
    unplanned = score_trial(vine, GT[:1], [])
    assert unplanned.gt[0]["reason"] == "missed" and unplanned.metrics.cut_success_rate == 0.0
    for reason in ("unreachable", "insufficient_force"):
        r = score_trial(vine, GT[:1], [attempt(0, 2, [], status="refused", reason=reason)])
        assert r.gt[0]["reason"] == reason and r.metrics.cuts_attempted == 0
    assert score_trial(vine, GT[:1], [attempt(0, 2, [], status="refused", reason="unreachable")]).metrics.unreachable == 1


def test_damaging_cuts_cordon_and_kept_buds():
    vine = small_vine()
    on_cordon = score_trial(vine, GT, [attempt(0, 0, [cut(0, 0.5)])])
    assert on_cordon.metrics.damaging_cuts == 1
    # cutting the spur below its cane removes the two buds the spur cut keeps
    through_spur = score_trial(vine, GT, [attempt(0, 1, [cut(1, 0.02)])])
    assert through_spur.metrics.damaging_cuts == 1
    assert through_spur.damaging[0]["buds"] == [[2, 0], [2, 1]]
    # cutting cane 2 between its first and second bud loses one kept bud
    assert score_trial(vine, GT, [attempt(0, 2, [cut(2, 0.05)])]).metrics.damaging_cuts == 1
    # removing buds the ground truth removes anyway is not damaging
    assert score_trial(vine, GT, [attempt(0, 2, [cut(2, 0.2)])]).metrics.damaging_cuts == 0


def test_removed_by_cut_and_prune_spec_agree():
    vine = small_vine()
    organs, buds = removed_by_cut(vine, 1, 0.02)
    assert organs == {2} and buds == {(2, j) for j in range(5)}
    organs, buds = removed_by_cut(vine, 2, 0.095)
    assert organs == set() and buds == {(2, 2), (2, 3), (2, 4)}
    pruned = prune_spec(vine, [(2, 0.095), (3, 0.0005)])
    assert [o.id for o in pruned.organs] == [0, 1, 2]
    cane = pruned.organ(2)
    assert cane.length == pytest.approx(0.095) and cane.nodes == [0.03, 0.07]
    np.testing.assert_allclose(cane.endpoint, [0, 0, 1.165], atol=1e-9)


def test_refusal_of_the_organs_own_attempt_wins_over_a_neighbours_cut():
    # the attempt aimed at cane 2 was refused; a neighbour's attempt nearby cut the spur
    attempts = [attempt(0, 2, [], status="refused", reason="collision"), attempt(1, 1, [cut(1, 0.03)])]
    r = score_trial(small_vine(), GT[:1], attempts)
    assert r.gt[0]["reason"] == "collision" and r.gt[0]["attempt"] == 0


def test_a_cut_made_with_a_joint_torque_over_its_limit_fails_as_torque_limit():
    within = {**attempt(0, 2, [cut(2, 0.095)]), "peak_torque_ratio": [0.4, 1.0, 0.2]}
    over = {**attempt(1, 3, [cut(3, 0.01)]), "peak_torque_ratio": [0.4, 1.7, 0.2]}
    r = score_trial(small_vine(), GT, [within, over])
    assert [g["success"] for g in r.gt] == [True, False]
    assert r.gt[1]["reason"] == "torque_limit" and "joint 2" in r.gt[1]["detail"]
    assert r.metrics.failures == {"torque_limit": 1}


def test_a_collision_still_wins_over_a_torque_over_its_limit():
    hit = [{"with": "post", "organ": None, "s": None, "peak_force_n": 20.0}]
    r = score_trial(small_vine(), GT[:1], [{**attempt(0, 2, [cut(2, 0.095)], hit), "peak_torque_ratio": [2.0]}])
    assert r.gt[0]["reason"] == "collision"


def test_a_ground_truth_cut_beyond_the_tool_is_left_for_hand_and_counted_apart():
    """Cane 3 made 24 mm thick: over narrow_nose's 18 mm opening and, at the vine's strength, over
    bypass25's force, within the rotary cutter's reach. Beyond the tool it fails as ``beyond_tool``
    (what the attempt met kept as ``attempt_reason``), is listed in ``left_for_hand_cuts``, and
    ``cut_success_rate_within_tool`` leaves it out while ``cut_success_rate`` does not."""
    from control.tool_spec import load_tool

    doc = small_vine().to_dict()
    doc["organs"][3]["radius"] = 0.012
    doc["wood"] = {"cutting_strength_n_per_mm2": 14.0}
    vine = VineSpec.from_dict(doc)
    attempts = [attempt(0, 2, [cut(2, 0.095)]), {**attempt(1, 3, []), "stalled": "stalled on organ 3"}]
    for name, why in (("narrow_nose", "18 mm opening"), ("bypass25", "over bypass25's 4500 N")):
        r = score_trial(vine, GT, attempts, tool=load_tool(name))
        assert r.gt[0]["success"] and r.gt[1]["reason"] == "beyond_tool" and why in r.gt[1]["detail"]
        assert r.gt[1]["attempt_reason"] == "insufficient_force"
        m = r.metrics
        assert m.left_for_hand == 1 and m.left_for_hand_cuts[0]["organ"] == 3
        assert m.left_for_hand_cuts[0]["diameter_mm"] == pytest.approx(24.0)
        assert m.cut_success_rate == 0.5 and m.cut_success_rate_within_tool == 1.0 and m.failures == {"beyond_tool": 1}
        assert TrialScore.from_json(json.loads(json.dumps(r.to_json()))) == r
    rotary = score_trial(vine, GT, attempts, tool=load_tool("rotary")).metrics
    assert rotary.left_for_hand == 0 and rotary.cut_success_rate_within_tool == rotary.cut_success_rate == 0.5
    only_thick = score_trial(vine, GT[1:], attempts[1:], tool=load_tool("narrow_nose")).metrics
    assert only_thick.cut_success_rate == 0.0 and only_thick.cut_success_rate_within_tool is None
