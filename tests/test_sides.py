"""Views from both sides of the row (``--sides one|both``): the cameras, the commands, and the arm's side."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from sim.camera import camera_side, row_views
from sim.generator import generate
from vinebench.cli import main
from vinebench.cut_targets import facing_arm

VINE = Path(__file__).resolve().parents[1] / "assets" / "vines" / "trial_small.json"


def test_both_sides_add_the_far_views_and_keep_the_near_ones():
    vine = generate(3)
    one = row_views(vine, np.random.default_rng(5))
    both = row_views(vine, np.random.default_rng(5), sides="both")
    n = len(one)
    assert len(both) == 2 * n
    assert all(np.array_equal(a.world_from_camera, b.world_from_camera) for a, b in zip(one, both[:n]))
    y_plane = float(vine.main_cordon.points[:, 1].mean())
    for near, far in zip(both[:n], both[n:]):
        assert camera_side(near.world_from_camera) == "near" and camera_side(far.world_from_camera) == "far"
        assert far.position[1] > y_plane and far.world_from_camera[1, 2] < -0.9  # looking towards -y
        assert abs(far.position[0] - near.position[0]) < 0.1  # the same x positions (jitter apart)
    with pytest.raises(ValueError, match="sides"):
        row_views(vine, None, sides="left")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_cut_pose_from_the_far_side_turns_to_approach_from_the_arms_side(seed):
    q = np.random.default_rng(seed).normal(size=4)
    q /= np.linalg.norm(q)
    R = pin.Quaternion(*q).normalized().toRotationMatrix()
    f = facing_arm(q)
    R2 = pin.Quaternion(*f).normalized().toRotationMatrix()
    assert np.allclose(R2[:, 0], R[:, 0])  # the same organ axis: the blade plane is kept
    assert R2[1, 2] >= 0.0  # the approach points towards +y, away from the arm on the y < 0 side
    assert np.allclose(R2[:, 2], R[:, 2] if R[1, 2] >= 0 else -R[:, 2])
    assert np.allclose(facing_arm(facing_arm(q)), facing_arm(q))


def test_prune_with_both_sides_fuses_the_views_of_both(tmp_path, capsys):
    out = tmp_path / "both"
    assert main(["prune", "--vine", str(VINE), "--sides", "both", "--out", str(out)]) == 0
    doc = json.loads((out / "pruning.json").read_text())
    views = doc["views"]
    sides = [camera_side(np.array(v["world_from_camera"])) for v in views]
    assert doc["source"]["sides"] == "both" and sides.count("far") == sides.count("near") >= 1
    assert doc["metrics"]["pp_recall"] >= 0.8
    assert (out / f"overlay_{len(views) - 1}.png").exists()


@pytest.mark.parametrize("args, words", [
    (["--views", "1", "--sides", "both"], "--views 1 is the single whole-vine view"),
])
def test_both_sides_need_row_views(tmp_path, capsys, args, words):
    assert main(["prune", "--vine", str(VINE), *args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists()
    assert main(["trial", "--vine", str(VINE), *args, "--out", str(tmp_path / "y")]) == 2
    assert words in capsys.readouterr().err and not (tmp_path / "y").exists()


def test_a_capture_has_the_views_it_has(tmp_path, capsys):
    (tmp_path / "cap").mkdir()
    assert main(["prune", "--images", str(tmp_path / "cap"), "--perception", "learned", "--sides", "both",
                 "--out", str(tmp_path / "x")]) == 2
    assert "--sides applies to rendered vines" in capsys.readouterr().err


def test_dataset_records_each_views_side(tmp_path):
    out = tmp_path / "ds"
    assert main(["dataset", "--seeds", "0:1", "--views-per-vine", "6", "--sides", "both", "--width", "640",
                 "--height", "480", "--val-fraction", "0", "--out", str(out)]) == 0  # 3 row positions a side
    images = json.loads((out / "train.json").read_text())["images"]
    assert json.loads((out / "dataset.json").read_text())["sides"] == "both"
    assert {"near", "far"} == {im["side"] for im in images}


@pytest.mark.slow
def test_a_trial_with_both_sides_cuts_from_the_arms_side(tmp_path):
    assert main(["trial", "--vine", str(VINE), "--sides", "both", "--out", str(tmp_path / "t")]) == 0
    results = json.loads((tmp_path / "t" / "results.json").read_text())
    sides = [camera_side(np.array(v["world_from_camera"])) for v in results["views"]]
    far = {k for k, s in enumerate(sides) if s == "far"}
    assert results["source"]["sides"] == "both" and far
    assert any(c["view"] in far for c in results["cuts"])  # some cut placed in a far view ...
    assert results["metrics"]["cuts_succeeded"] >= 1 and results["metrics"]["damaging_cuts"] == 0  # ... and cuts made


def _far_cane_vine(tmp_path: Path) -> Path:
    """The small trial vine with one more cane that grows from the cordon over to y = +0.45 m and then up:
    out of the arm's reach from the y < 0 side, near it from the other."""
    doc = json.loads(VINE.read_text())
    doc["organs"].append({"id": 8, "type": "cane", "parent": 1,
                          "points": [[0.3, 0.0, 1.068], [0.3, 0.15, 1.1], [0.3, 0.35, 1.15], [0.3, 0.45, 1.25],
                                     [0.3, 0.45, 1.5]],
                          "radius": 0.006, "nodes": [0.05, 0.12, 0.2, 0.3]})
    path = tmp_path / "far_cane.json"
    path.write_text(json.dumps(doc))
    return path


def _far_cut_attempt(vine, sides: str):
    """The arm's attempt at one cut on the far cane (y = +0.45 m), planned and executed as a trial does it."""
    from control.planner import CutTarget
    from control.planner_params import PlannerParams
    from vinebench.trial import PlanningStage, StageClock, execute_stage, make_planner, trial_scene

    ts = trial_scene(vine, 0, sides=sides)
    q_vertical_blade = np.array([0.5, -0.5, -0.5, -0.5])  # tool x = world z (blade plane horizontal), z = world +y
    target = CutTarget("cut0", np.array([0.3, 0.45, 1.38]), q_vertical_blade, 0.012, organ_id=8)
    planner = make_planner(ts.world, [], PlannerParams(), None, ts.rng_plan)
    planning = PlanningStage([target], [], {}, planner.plan([target], ts.x_centre), planner,
                             {"cut0": target.position.copy()})
    execution = execute_stage(ts, planning, PlannerParams(), None, None, None, StageClock())
    ts.renderer.close()
    return execution


def test_a_cut_reachable_only_from_the_far_side_is_made_with_both_sides(tmp_path):
    """``--sides both`` takes the platform along the y > 0 side too: a cut that the arm on the y < 0 side
    cannot reach is refused as unreachable with one side, and made from +y with both, its platform moves
    and time counted."""
    from sim.spec import load_spec

    vine = load_spec(_far_cane_vine(tmp_path))
    (one,) = _far_cut_attempt(vine, "one").attempts
    assert not one.executed and one.reason == "unreachable" and one.side == "-y"
    both = _far_cut_attempt(vine, "both")
    (made,) = both.attempts
    assert made.executed and made.side == "+y" and [c["organ"] for c in made.cuts] == [8]
    assert [p.mount.side for p in both.plans] == ["+y"] and both.plans[0].base_travel > 0.0
    assert both.sim_time_s >= made.sim_time_s - 1e-3 and made.sim_time_s > 0.0


def test_a_trial_with_both_sides_records_each_cuts_side(tmp_path):
    out = tmp_path / "t"
    assert main(["trial", "--vine", str(VINE), "--sides", "both", "--out", str(out)]) == 0
    r = json.loads((out / "results.json").read_text())
    executed = [a for a in r["execution"] if a["status"] == "executed"]
    assert executed and all(a["side"] in ("-y", "+y") for a in executed)
    by_side = r["metrics"]["cuts_by_side"]
    assert sum(v["executed"] for v in by_side.values()) == len(executed)
    assert sum(v["succeeded"] for v in by_side.values()) == r["metrics"]["cuts_succeeded"]
    assert [p["side"] for p in r["passes"]][0] == "-y" and r["metrics"]["damaging_cuts"] == 0


def test_each_cut_goes_to_the_side_that_reaches_it_and_the_first_side_keeps_what_both_reach():
    from control.planner import BaseStop, CutTarget, Plan, PlannedCut, Refusal
    from vinebench.two_sides import assign_sides

    home = np.zeros(3)
    t = {i: CutTarget(f"cut{i}", np.zeros(3), np.array([1.0, 0, 0, 0]), 0.01) for i in range(5)}

    def cut(i, x, q):
        return PlannedCut(t[i], x, np.eye(4), 0.0, np.full(3, q), None, None)

    near = Plan([BaseStop(0.0, [cut(0, 0.0, 1.0), cut(2, 0.0, 1.0), cut(3, 0.0, 1.0)])],
                [Refusal(t[1], "unreachable", ""), Refusal(t[4], "collision", "")], 0.0)
    far = Plan([BaseStop(0.3, [cut(1, 0.3, 1.0), cut(2, 0.3, 0.5)]), BaseStop(0.9, [cut(3, 0.9, 0.1)])],
               [Refusal(t[0], "collision", ""), Refusal(t[4], "collision", "")], 0.0)
    got = assign_sides({"-y": near, "+y": far}, t.values(), home)
    # 1 only the far side reaches; 2 both, and the far side stops there anyway with less travel; 3 both,
    # but the far side would stop there for it alone; 4 neither: the first side's refusal stands
    assert got == {"cut0": "-y", "cut1": "+y", "cut2": "+y", "cut3": "-y", "cut4": "-y"}


def test_what_one_side_leaves_is_tried_from_the_other_and_both_tries_make_one_record():
    from control.planner import CutTarget
    from vinebench.attempts import CutAttempt, TargetRecord
    from vinebench.two_sides import combine, left_over

    targets = {f"cut{i}": CutTarget(f"cut{i}", np.zeros(3), np.array([1.0, 0, 0, 0]), 0.01, organ_id=3)
               for i in range(4)}
    rec = {i: TargetRecord.of(t) for i, t in targets.items()}
    attempts = [
        CutAttempt.refused(0, rec["cut0"], "collision", "jaw"),
        CutAttempt(1, rec["cut1"], "executed", cuts=[{"organ": 3, "s": 0.05}], side="-y"),
        CutAttempt(2, rec["cut2"], "executed", withheld="a neighbour in the jaw", side="-y"),
        CutAttempt(3, rec["cut3"], "executed", contacts=[{"with": "post", "organ": None, "peak_force_n": 40.0}],
                   side="-y"),
    ]
    assert left_over(attempts, targets, force_limit_n=5.0) == ["cut0", "cut2"]
    again = CutAttempt(2, rec["cut2"], "executed", cuts=[{"organ": 3, "s": 0.05}], sim_time_s=3.0, side="+y")
    merged = combine(attempts[2], again)
    assert merged.side == "+y" and merged.cuts and merged.retry
    refused_twice = combine(dataclasses.replace(attempts[0], side="-y"),
                            CutAttempt(0, rec["cut0"], "refused", "unreachable", "far", side="+y"))
    assert not refused_twice.executed and refused_twice.reason == "collision" and "+y" in refused_twice.retry


def test_wood_the_tool_stalled_on_is_not_tried_again_from_the_other_side():
    from control.planner import CutTarget
    from vinebench.attempts import CutAttempt, TargetRecord
    from vinebench.two_sides import left_over

    t = CutTarget("cut0", np.zeros(3), np.array([1.0, 0, 0, 0]), 0.03, organ_id=3)
    stalled = CutAttempt(0, TargetRecord.of(t), "executed", stalled="stalled on organ 3 (over bypass25's 4500 N)")
    assert left_over([stalled], {"cut0": t}, force_limit_n=5.0) == []
