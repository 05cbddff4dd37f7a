"""End-to-end cut trials on the committed small vine: success, refusals, determinism, files, bad input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import imageio.v2 as imageio
import imageio_ffmpeg
import numpy as np
import pytest

from sim.spec import load_spec
from vinebench.attempts import CutAttempt, TargetRecord
from vinebench.cli import main
from vinebench.trial import run_trial, trial_scene
from vinebench.video import VideoWriter

VINE = Path(__file__).resolve().parents[1] / "assets" / "vines" / "trial_small.json"


def _extra_targets() -> list[dict]:
    """A cut planned into the main cordon, and one 1.5 m behind the row where no arm reaches."""
    vine = load_spec(VINE)
    cordon = vine.main_cordon
    q_vertical_blade = [0.5, -0.5, -0.5, -0.5]  # tool x = world z (blade plane horizontal), z = world +y
    return [
        {"position": cordon.point_at(0.5 * cordon.length).tolist(), "orientation": [0.5, 0.5, 0.5, 0.5],
         "cut_type": "clean", "note": "inside the cordon"},
        {"position": [0.0, 1.5, 1.3], "orientation": q_vertical_blade, "cut_type": "clean", "note": "out of reach"},
    ]


def _trial(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    return run_trial(load_spec(VINE), 0, out, extra_targets=_extra_targets())


@pytest.fixture(scope="module")
def trial(tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("trial")
    return _trial(out), out


def test_oracle_trial_on_small_vine_succeeds_on_every_cut(trial):
    results, _ = trial
    m = results["metrics"]
    assert results["format"] == "vinebench.trial/1"
    assert m["gt_cuts"] == len(results["gt_cuts"]) >= 3
    assert m["cut_success_rate"] == 1.0 and m["cuts_succeeded"] == m["gt_cuts"]
    assert m["damaging_cuts"] == 0 and m["collisions"] == 0
    assert all(g["success"] for g in results["scoring"]["gt"])
    assert m["time_per_cut_s"] <= 6.0


def test_computed_torque_tracking_at_the_cut_within_2_mm(trial):
    results, _ = trial
    executed = [a for a in results["execution"] if a["status"] == "executed"]
    assert executed and max(a["tracking_error_m"] for a in executed) <= 0.002


def test_every_executed_motion_records_its_time_and_the_time_optimal_bound(trial):
    results, _ = trial
    executed = [a for a in results["execution"] if a["status"] == "executed"]
    for a in executed:
        phases = [m["phase"] for m in a["motions"]]
        assert "to_pre" in phases and phases.count("approach") == 1 and "retreat" in phases
        for m in a["motions"]:
            assert 0.0 <= m["time_optimal_s"] <= m["motion_time_s"]
    assert any(m["phase"] == "home" for a in executed for m in a["motions"])


def test_the_arm_stays_inside_its_limits_on_every_executed_cut(trial):
    results, out = trial
    executed = [a for a in results["execution"] if a["status"] == "executed"]
    for a in executed:
        assert len(a["peak_torque_ratio"]) == 7 and max(a["peak_torque_ratio"]) <= 1.0
        assert a["min_joint_margin_rad"] > 0 and a["self_collisions"] == 0
    assert results["metrics"]["limit_violations"] == 0
    telemetry = json.loads((out / "telemetry.json").read_text())
    assert telemetry["format"] == "vinebench.telemetry/1" and len(telemetry["joints"]) == 7
    k = len(telemetry["t_s"])
    assert k > 10 and len(telemetry["phase"]) == len(telemetry["torque_ratio"]) == len(telemetry["contact_force_n"]) == k
    assert {"approach", "close", "retreat"} <= set(telemetry["phase"])
    assert max(telemetry["tracking_error_m"]) < 0.05


def test_a_joint_torque_over_its_limit_is_reported(tmp_path, monkeypatch):
    """The limits checked set to a tenth of the URDF's (the controller and MuJoCo keep the real ones, so the
    same cuts are made): every executed cut is over its torque limit, counts as a limit violation, and its
    ground-truth cut fails as torque_limit."""
    from control.limits import JointLimits
    from control.planner_params import PlannerParams

    real = JointLimits.of.__func__
    monkeypatch.setattr(JointLimits, "of", classmethod(lambda cls, robot: (lambda lim: cls(
        lim.effort_nm * 0.1, lim.lower_rad, lim.upper_rad))(real(cls, robot))))
    results = run_trial(load_spec(VINE), 0, tmp_path, planner=PlannerParams(replan=False))
    executed = [a for a in results["execution"] if a["status"] == "executed"]
    assert executed and all(max(a["peak_torque_ratio"]) > 1.0 for a in executed)
    assert results["metrics"]["limit_violations"] == len(executed)
    assert {g["reason"] for g in results["scoring"]["gt"]} == {"torque_limit"}
    assert results["metrics"]["failures"] == {"torque_limit": results["metrics"]["gt_cuts"]}


def test_target_inside_the_cordon_is_refused_as_damaging(trial):
    results, _ = trial
    refused = [a for a in results["execution"] if a["reason"] == "damaging"]
    assert len(refused) == 1 and refused[0]["status"] == "refused" and refused[0]["cuts"] == []
    cordon_id = load_spec(VINE).main_cordon.id
    assert all(c["organ"] != cordon_id for a in results["execution"] for c in a["cuts"])


def test_unreachable_target_is_reported_unreachable(trial):
    results, _ = trial
    far = [a for a in results["execution"] if a["target"]["point"][1] > 1.0]
    assert len(far) == 1 and far[0]["status"] == "refused" and far[0]["reason"] == "unreachable"
    assert results["metrics"]["unreachable"] == 1


def test_results_hold_the_pruning_document_and_the_files_exist(trial):
    results, out = trial
    for key in ("cuts", "gt_cuts", "regions", "issues", "policy", "plan", "execution", "camera", "camera_in_base"):
        assert key in results
    assert results["pruning_format"] == "vinebench.pruning/1"
    for k in ("cut_success_rate", "cuts_attempted", "cuts_succeeded", "damaging_cuts", "collisions", "unreachable",
              "sim_time_s", "time_per_cut_s", "wall_time_s", "stage_wall_time_s"):
        assert k in results["metrics"]
    for name in ("before.png", "after.png", "overlay.png", "report.html", "camera.json", "pruned_vine.json"):
        assert (out / name).is_file(), name
    html = (out / "report.html").read_text()
    # before, overlay, after, robot and the telemetry plot, all inlined
    assert html.count("data:image/png;base64,") == 5 and 'src="http' not in html
    assert "Cut success rate" in html and "<video" not in html
    before, after = imageio.imread(out / "before.png"), imageio.imread(out / "after.png")
    assert before.shape == after.shape and np.abs(before.astype(int) - after.astype(int)).sum() > 0


def _drop_wall(x):
    if isinstance(x, dict):
        return {k: _drop_wall(v) for k, v in x.items() if not (k.startswith("wall_") or k == "stage_wall_time_s")}
    if isinstance(x, list):
        return [_drop_wall(v) for v in x]
    return x


def test_same_seed_gives_the_same_results_apart_from_wall_times(trial, tmp_path):
    first, _ = trial
    second = _trial(tmp_path / "again")
    assert _drop_wall(second) == _drop_wall(first)


def test_trial_scene_gives_the_trials_own_views_the_same_each_time(trial):
    """What benchmarks/bench_pruning.py --trial-views renders is what the trial pruned on."""
    results, _ = trial
    a, b = (trial_scene(load_spec(VINE), 0) for _ in range(2))
    for ts in (a, b):
        ts.renderer.close()
    assert len(a.pviews) == len(results["views"]) >= 1
    for r, v in zip(a.pviews, results["views"]):
        np.testing.assert_allclose(r.camera.world_from_camera, v["world_from_camera"], atol=1e-8)
    for r, s in zip(a.pviews, b.pviews):
        assert np.array_equal(r.depth_m, s.depth_m) and np.array_equal(r.rgb, s.rgb)


def test_a_cane_needing_more_than_the_tools_force_fails_as_insufficient_force_and_stays_on_the_vine(tmp_path):
    """trial_small's ground-truth cuts lie on canes of 11.7 mm (organs 3 and 6) and 10.9 mm (4 and 7); at the
    vine's 14 N/mm^2 they need about 1,500 and 1,300 N. A shear of 1,400 N: the planner tries every cut (soft
    wood would allow each), the thick canes stall the blade (nothing cut, insufficient force, beyond the
    tool in the scoring, left for hand), the thin ones are cut; after.png and pruned_vine.json keep the
    thick canes whole and lose the thin ones' tips."""
    import cv2

    from control.description import SHEAR
    from control.planner_params import PlannerParams

    vine = load_spec(VINE)
    tool = dataclasses.replace(SHEAR, name="weak", max_force_n=1400.0)
    results = run_trial(vine, 0, tmp_path, planner=PlannerParams(replan=False), tool=tool)
    assert results["tool"]["max_force_n"] == 1400.0
    by_organ = {a["target"]["organ"]: a for a in results["execution"] if a["status"] == "executed"}
    assert sorted(by_organ) == [3, 4, 6, 7]
    for o in (3, 6):
        assert not by_organ[o]["cuts"] and "over weak's 1400 N" in by_organ[o]["stalled"]
        # the drive's stall detection opens the shear at once, instead of pressing on for its 0.5 s timeout
        assert by_organ[o]["phase_time_s"]["close"] < 0.05
    assert all(by_organ[o]["cuts"] and not by_organ[o].get("stalled") for o in (4, 7))
    gt = {g["organ"]: g for g in results["scoring"]["gt"]}
    assert {o: (g["reason"], g.get("attempt_reason")) for o, g in gt.items() if not g["success"]} == \
        {3: ("beyond_tool", "insufficient_force"), 6: ("beyond_tool", "insufficient_force")}
    m = results["metrics"]
    assert m["left_for_hand"] == 2 and sorted(c["organ"] for c in m["left_for_hand_cuts"]) == [3, 6]
    assert m["cut_success_rate"] == 0.5 and m["cut_success_rate_within_tool"] == 1.0

    pruned = load_spec(tmp_path / "pruned_vine.json")
    for o in (3, 6):
        assert pruned.organ(o).length == pytest.approx(vine.organ(o).length)
    for o in (4, 7):
        assert pruned.organ(o).length < vine.organ(o).length - 0.05
    cam = results["camera"]
    K, world_from_camera = np.asarray(cam["K"]), np.asarray(cam["world_from_camera"])
    before, after = (cv2.imread(str(tmp_path / f)).astype(float) for f in ("before.png", "after.png"))

    def change_beyond_cut(o: int) -> float:
        """Mean colour change [0-255] on a 5 x 5 px patch 4 cm beyond the cut on organ ``o``."""
        p = np.linalg.inv(world_from_camera) @ np.append(vine.organ(o).point_at(gt[o]["window"]["s_max"] + 0.04), 1.0)
        u, v = (K @ p[:3])[:2] / p[2]
        return float(np.mean(np.abs(after - before)[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3]))

    for kept, cut in ((3, 4), (6, 7)):
        assert change_beyond_cut(kept) < 10.0 < change_beyond_cut(cut)


def test_a_tool_set_cuts_with_its_next_tool_what_the_first_could_not(tmp_path):
    """The weak 1,400 N shear mounted and the default shear in the rack (``tool=(weak, SHEAR)``): the thick
    canes that stall the weak one (organs 3 and 6) are cut after a change of tool, on the vine the weak one
    left; every ground-truth cut is made and none is beyond the set. Each record names its tool, the two
    changes (there and back) count in the cycle, and the second tool's pass is in ``passes``."""
    from control.description import SHEAR
    from control.planner_params import PlannerParams
    from vinebench.tool_rack import TOOL_CHANGE_S

    vine = load_spec(VINE)
    weak = dataclasses.replace(SHEAR, name="weak", max_force_n=1400.0)
    for name in ("alone", "set"):
        (tmp_path / name).mkdir()
    alone = run_trial(vine, 0, tmp_path / "alone", planner=PlannerParams(replan=False), tool=weak)
    results = run_trial(vine, 0, tmp_path / "set", planner=PlannerParams(replan=False), tool=(weak, SHEAR))
    assert results["tool"]["name"] == "weak" and [t["name"] for t in results["tool_rack"]] == [SHEAR.name]
    by_organ = {a["target"]["organ"]: a for a in results["execution"]}
    for o in (3, 6):
        assert by_organ[o]["tool"] == SHEAR.name and by_organ[o]["cuts"]
        assert by_organ[o]["retry"].startswith("with weak: stalled on organ")
    assert all(by_organ[o]["tool"] == "weak" for o in (4, 7))
    m = results["metrics"]
    assert m["cut_success_rate"] == 1.0 and m["left_for_hand"] == 0 and m["tool_changes"] == 2
    assert m["cuts_by_tool"] == {"weak": {"executed": 2, "succeeded": 2}, SHEAR.name: {"executed": 2, "succeeded": 2}}
    assert [(p["side"], p["tool"]) for p in results["passes"]] == [("-y", "weak"), ("-y", SHEAR.name)]
    assert m["sim_time_s"] > alone["metrics"]["sim_time_s"] + 2 * TOOL_CHANGE_S
    pruned = load_spec(tmp_path / "set" / "pruned_vine.json")
    assert all(pruned.organ(o).length < vine.organ(o).length - 0.05 for o in (3, 4, 6, 7))


def test_video_writer_writes_a_readable_mp4(tmp_path):
    path = tmp_path / "v.mp4"
    with VideoWriter(path, fps=10) as w:
        for k in range(6):
            w.add(np.full((48, 64, 3), 40 * k, np.uint8))
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    frames = list(reader)
    assert meta["size"] == (64, 48) and len(frames) == 6


@pytest.mark.parametrize("argv, needle", [
    (["trial", "--seed", "-1"], "--seed"),
    (["trial", "--vine", "no/such/vine.json"], "no/such/vine.json"),
    (["trial", "--seed", "1", "--robot", "nosuchrobot"], "--robot"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err
    assert not (tmp_path / "o").exists()


def test_plan_removal_names_the_wood_the_planned_cuts_take_off():
    """A cut on spur 2 at 1 cm takes its cane 3 whole; a cut on cane 4 at 0.1 m takes its part beyond 0.1 m;
    a cut without an organ label removes nothing."""
    from pruning.cut_request import CutRequest
    from vinebench.sim_targets import plan_removal

    vine = load_spec(VINE)
    cuts = [CutRequest("clean", tuple(vine.organ(o).point_at(s).tolist()), (1.0, 0.0, 0.0, 0.0), organ=label)
            for o, s, label in ((2, 0.01, 2), (4, 0.1, 4), (7, 0.1, None))]
    whole, beyond = plan_removal(vine, cuts)
    assert whole == {3}
    assert set(beyond) == {2, 4}
    assert beyond[4] == pytest.approx(0.1, abs=1e-3) and beyond[2] == pytest.approx(0.01, abs=1e-3)


def test_removed_wood_starts_at_each_cuts_farthest_fallback_point():
    """A cut may be made at any of its fallback points, so the wood it removes for the other cuts' plans
    (``touch_beyond``) starts at the farthest of them: cane 4 cut at 0.1 m with a fallback at 0.12 m keeps
    0.1-0.12 m for the cut on cane 7 (else its approach may press a bud that stays). A spur cut at 1 cm
    takes cane 3 whole, and a cut without an organ label is passed on as it is."""
    from control.planner import CutTarget
    from pruning.cut_request import CutRequest
    from vinebench.sim_targets import farthest_removal

    vine = load_spec(VINE)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    cuts = [CutRequest("clean", tuple(vine.organ(o).point_at(s).tolist()), tuple(q), organ=label)
            for o, s, label in ((2, 0.01, 2), (4, 0.1, 4), (7, 0.1, 7), (7, 0.2, None))]
    targets = [CutTarget(f"cut{i}", c.position, q, 0.01, organ_id=c.organ,
                         touch_beyond=((4, 0.1),)) for i, c in enumerate(cuts)]
    targets[1] = CutTarget("cut1", targets[1].position, q, 0.01, organ_id=4,
                           alternatives=(tuple(vine.organ(4).point_at(0.12)), tuple(vine.organ(4).point_at(0.09))))
    out = farthest_removal(vine, cuts, targets)
    beyond = dict(out[2].touch_beyond)
    assert beyond[4] == pytest.approx(0.12, abs=1e-3) and beyond[3] == -1.0
    assert beyond[2] == pytest.approx(0.01, abs=1e-3)
    assert 7 not in beyond  # a cut's own organ is its own, not removed wood
    assert dict(out[1].touch_beyond)[7] == pytest.approx(0.1, abs=1e-3)
    assert out[3] is targets[3]


def test_organs_cut_clean_may_be_in_the_jaw_but_are_touched_only_beyond_their_cut():
    """An organ the plan cuts clean at its base may lie between the blades of another cut (``jaw_ok``: the
    closing cuts it too), but its stub below its farthest cut point stays, and the scoring counts pressing
    it as pressing a kept cane: the shear may touch it only beyond that point (``touch_beyond``)."""
    from control.planner import CutTarget
    from pruning.cut_request import CutRequest
    from sim.robot import touch_rule
    from vinebench.sim_execution import jaw_organs
    from vinebench.sim_targets import farthest_removal

    vine = load_spec(VINE)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    cuts = [CutRequest("clean", tuple(vine.organ(o).point_at(s).tolist()), tuple(q), organ=o) for o, s in ((4, 0.1), (7, 0.1))]
    targets = [CutTarget(f"cut{i}", c.position, q, 0.01, organ_id=c.organ) for i, c in enumerate(cuts)]
    out = farthest_removal(vine, cuts, targets)
    assert out[1].touch_ok == () and out[1].jaw_ok == (4,) and jaw_organs(out[1]) == {7, 4}
    may_touch = touch_rule(out[1])
    assert not may_touch(4, 0.05) and may_touch(4, 0.1) and may_touch(7, 0.0)


def _pose_beside(organ, s: float, offset_m: float) -> np.ndarray:
    """A tool pose (4x4, world) square to ``organ`` at arc length ``s`` [m], its x along the organ, its cutting
    point ``offset_m`` [m] beside the organ's centreline along its y (horizontal, across the organ)."""
    x = organ.tangent_at(s) / np.linalg.norm(organ.tangent_at(s))
    y = np.cross(x, [0.0, 0.0, 1.0])
    y /= np.linalg.norm(y)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    T[:3, 3] = organ.point_at(s) + offset_m * y
    return T


def test_a_cut_that_takes_off_wood_another_approach_pushes_through_is_ordered_first():
    """``clears_the_way(b, a)``: cut b takes off wood that cut a's approach touches (here a shear lying on cane 3):
    the cane cut at its base, or its spur below the cane's origin; not a cut of cane 3 beyond the touched wood,
    nor one of another organ. The stop's order then puts b first."""
    from types import SimpleNamespace

    from control.ik import cut_pose_candidates
    from control.planner import CutTarget, precedence_order
    from sim.robot import vine_touches
    from vinebench.sim_execution import build_sim_world, clears_the_way

    vine = load_spec(VINE)
    world = build_sim_world(vine, "panda", np.random.default_rng(0), 0.0)
    cane = vine.organ(3)
    T = _pose_beside(cane, 0.1, world.cutter.jaw_radius_m)  # the fixed blade across cane 3
    touches = vine_touches(world.sim, world.scene)
    poses = cut_pose_candidates(world.robot, np.linalg.inv(world.mount.world_from_base(0.0)) @ T, world.robot.q_home)
    q = next((p.ik.q for p in poses if {o for o, _ in touches(p.ik.q, 0.0)} == {3}), None)
    assert q is not None, "no pose of the shear lying on cane 3 alone"

    def cut(organ, cut_s, q=()):
        target = CutTarget(f"cut-{organ}-{cut_s}", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), 0.005, organ_id=organ, cut_s=cut_s)
        return SimpleNamespace(target=target, base_x=0.0, approach=SimpleNamespace(q=np.array(q)))

    a = cut(7, 0.05, [q])  # a cut of cane 7 whose approach lies on cane 3
    precedes = clears_the_way(world)
    assert precedes(cut(3, 0.01), a)  # cane 3 cut clean at its base
    assert precedes(cut(2, 0.0), a)  # its spur, below the cane's origin
    assert not precedes(cut(3, cane.length - 0.01), a)  # cane 3 cut beyond the wood the shear lies on
    assert not precedes(cut(6, 0.01), a)  # another cane
    assert not precedes(a, cut(3, 0.01))  # an approach that touches nothing
    first = cut(3, 0.01)
    assert precedence_order([a, first], precedes) == [first, a]


def test_a_cut_pose_with_another_organ_just_outside_the_jaw_is_refused_with_the_planners_margin():
    """The trial's jaw check counts an organ 1 mm outside the jaw (``PlannerParams.jaw_margin_m``, 2 mm):
    the approach and the blade's push sway it by tenths of a mm before the cut. Without the margin the
    same pose passes."""
    from control.planner import CutTarget
    from control.planner_params import PlannerParams
    from vinebench.sim_execution import JAW_OTHERS, MotionParams, build_sim_world, planner_checks

    vine = load_spec(VINE)
    world = build_sim_world(vine, "panda", np.random.default_rng(0), 0.0)
    T = _pose_beside(vine.organ(3), 0.1, world.cutter.jaw_radius_m + 0.001)  # the cutting point 1 mm beyond cane 3
    target = CutTarget("cut0", tuple(T[:3, 3]), (1.0, 0.0, 0.0, 0.0), 0.005, organ_id=99)
    # cane 3's contacts off: the shear's body would touch it here; the jaw's verdict reads centrelines
    geoms = [seg.geom_id for seg in world.cutter.segments if seg.organ_id == 3]
    world.model.geom_contype[geoms] = world.model.geom_conaffinity[geoms] = 0
    assert PlannerParams().jaw_margin_m == 0.002
    # the check before closing has a narrower margin: a pose planned clear is not withheld unless the vine moved
    assert 0.0 < MotionParams().close_jaw_margin_m < PlannerParams().jaw_margin_m
    assert planner_checks(world)["tool_check"](T, target).startswith(f"{JAW_OTHERS} organ(s) [3]")
    assert planner_checks(world, PlannerParams(jaw_margin_m=0.0))["tool_check"](T, target) is None


def test_the_shears_own_blocks_are_told_from_the_arms():
    """A tool pose the shear's housing, blade or jaw blocks is blocked from anywhere (the planner tries it
    from one platform position only); a block by an arm link or the arm itself depends on the joints."""
    from vinebench.sim_execution import tool_pose_blocked

    assert tool_pose_blocked("robot/shear would touch vine/o4/s0")
    assert tool_pose_blocked("robot/shear_blade would touch arena/wire/cordon")
    assert tool_pose_blocked("closing: robot/shear_blade would touch vine/o7/s1")
    assert tool_pose_blocked("closing would also cut organ(s) [26] (inside the jaw)")
    assert tool_pose_blocked("closing: robot/shear_blade would pass within 1.2 mm of vine/o1/s6")
    assert not tool_pose_blocked("robot/panda_link7 would touch vine/o4/s0")
    assert not tool_pose_blocked("self-collision: robot/shear touches robot/panda_link5")


def test_second_pass_replans_only_collision_refusals_of_a_plan_that_cut():
    from control.planner import COLLISION, INSUFFICIENT_FORCE, UNREACHABLE, BaseStop, Plan, Refusal, target_from_axes
    from vinebench.cut_targets import replan_targets

    t = [target_from_axes(f"cut{i}", [0.0, 0.0, 1.0], [1, 0, 0], [0, 1, 0], 0.01) for i in range(3)]
    refusals = [Refusal(t[0], COLLISION, "jaw"), Refusal(t[1], UNREACHABLE, "far"), Refusal(t[2], INSUFFICIENT_FORCE, "thick"),
                Refusal(t[0], COLLISION, "every reachable cut pose collides (robot/shear would touch arena/wire/cordon)")]
    assert replan_targets(Plan([], refusals, 0.0)) == []
    made = Plan([BaseStop(0.0, cuts=[object()])], refusals, 0.0)
    assert [x.id for x in replan_targets(made)] == ["cut0"]


def test_a_withheld_cut_comes_back_from_another_angle_and_both_approaches_are_scored():
    """Withheld (a neighbour pushed into the jaw) or closed on no wood, with contacts under the force
    limit: retried, with the requested target's fallback points and the first rotation about the organ
    avoided. Over the limit: failed already, not retried; an attempt that cut: not retried. The merged
    record keeps the first approach's contacts and time."""
    import dataclasses

    from control.planner import BaseStop, Plan, PlannedCut, target_from_axes
    from vinebench.cut_targets import merge_retry
    from vinebench.sim_targets import withheld_targets

    asked = [dataclasses.replace(target_from_axes(f"cut{i}", [0.0, 0.0, 1.0], [1, 0, 0], [0, 1, 0], 0.01),
                                 alternatives=((0.004, 0.0, 1.0),)) for i in range(4)]
    cuts = [PlannedCut(dataclasses.replace(t, alternatives=()), 0.0, np.eye(4), 0.7 + i, None, None, None)
            for i, t in enumerate(asked)]
    plan = Plan([BaseStop(0.0, cuts=cuts)], [], 0.0)
    soft = [{"peak_force_n": 2.5}]

    def att(i: int, **kw) -> CutAttempt:
        return CutAttempt(i, TargetRecord(f"cut{i}", None, (0.0, 0.0, 1.0), 0.01), kw.pop("status", "executed"), **kw)

    attempts = [
        att(0, contacts=soft, withheld="not closed: organ(s) [19] pushed into the jaw", phase_time_s={"approach": 1.1},
            sim_time_s=3.0),
        att(1, contacts=[{"peak_force_n": 30.0}], withheld="not closed: ..."),
        att(2, contacts=soft, cuts=[{"organ": 5}]),
        att(3, contacts=soft, sim_time_s=3.0),
    ]
    retry = withheld_targets(asked, plan, attempts, 5.0)
    assert [t.id for t in retry] == ["cut0", "cut3"]
    assert retry[0].avoid_angles == (0.7,) and retry[0].alternatives == asked[0].alternatives
    assert retry[1].avoid_angles == (3.7,)
    assert merge_retry(attempts[3], dataclasses.replace(attempts[3], cuts=[{"organ": 8}])).retry == \
        "first approach closed without cutting"
    again = att(0, contacts=[{"peak_force_n": 0.4}], phase_time_s={"approach": 1.1, "close": 0.05}, sim_time_s=2.5,
                cuts=[{"organ": 21}])
    merged = merge_retry(attempts[0], again)
    assert merged.cuts == again.cuts and merged.contacts == soft + again.contacts
    assert merged.sim_time_s == 5.5 and merged.phase_time_s == {"approach": 2.2, "close": 0.05}
    assert merged.withheld is None and "pushed into the jaw" in merged.retry
    refused = merge_retry(attempts[0], CutAttempt.refused(0, again.target, "collision", "every pose"))
    assert refused.withheld == attempts[0].withheld and refused.retry.startswith("refused: collision")
    # the JSON form is results.json's execution item, and reads back as it was
    assert CutAttempt.from_json(json.loads(json.dumps(merged.to_json()))) == merged
    assert list(refused.to_json())[:5] == ["index", "target", "status", "reason", "base_x"]
    assert list(CutAttempt.refused(0, again.target, "collision", "x").to_json()) == \
        ["index", "target", "status", "reason", "detail", "cuts", "contacts", "sim_time_s"]


def test_a_withheld_cut_that_pressed_only_wood_the_plan_removes_comes_back():
    """Pressing the target's own organ or wood the plan cuts off (touch_ok, touch_beyond) harms
    nothing; pressing kept wood or the trellis harder than the limit has failed already."""
    import dataclasses

    from control.planner import BaseStop, Plan, PlannedCut, target_from_axes
    from vinebench.sim_targets import withheld_targets

    base = dataclasses.replace(target_from_axes("t", [0.0, 0.0, 1.0], [1, 0, 0], [0, 1, 0], 0.01), organ_id=9,
                               touch_ok=(7,), touch_beyond=((8, 0.05), (6, -1.0)))
    hard = [("own", {"with": "vine", "organ": 9, "s": 0.1}, True),
            ("removed", {"with": "vine", "organ": 7, "s": 0.1}, True),
            ("whole", {"with": "vine", "organ": 6, "s": 0.0}, True),
            ("beyond", {"with": "vine", "organ": 8, "s": 0.08}, True),
            ("below", {"with": "vine", "organ": 8, "s": 0.02}, False),
            ("kept", {"with": "vine", "organ": 5, "s": 0.1}, False),
            ("wire", {"with": "wire", "organ": None}, False)]
    asked = [dataclasses.replace(base, id=name) for name, _, _ in hard]
    plan = Plan([BaseStop(0.0, cuts=[PlannedCut(t, 0.0, np.eye(4), 0.3, None, None, None) for t in asked])], [], 0.0)
    attempts = [CutAttempt(0, TargetRecord(name, 9, (0.0, 0.0, 1.0), 0.01), "executed", withheld="not closed: ...",
                           contacts=[{**c, "peak_force_n": 30.0}]) for name, c, _ in hard]
    assert [t.id for t in withheld_targets(asked, plan, attempts, 5.0)] == [name for name, _, ok in hard if ok]


def test_fallback_moves_spread_over_the_estimated_room_and_stay_inside_it():
    from control.planner_params import PlannerParams
    from vinebench.cut_targets import jaw_shifts, slides

    ROOM_MARGIN_M, SLIDES_M, JAW_SHIFTS_M = PlannerParams().room_margin_m, PlannerParams().slides_m, PlannerParams().jaw_shifts_m

    # a parent cut 12 mm above its basal cane's surface, 30 mm below the next organ
    moves = slides("parent", [-0.012, 0.030])
    assert len(moves) == 5 and moves == tuple(sorted(moves, key=abs))
    assert max(moves) == pytest.approx(0.030 - ROOM_MARGIN_M) and min(moves) == pytest.approx(-0.012 + ROOM_MARGIN_M)
    assert all(-0.012 + ROOM_MARGIN_M - 1e-12 <= d <= 0.030 - ROOM_MARGIN_M + 1e-12 for d in moves)
    on = 0.03 - ROOM_MARGIN_M
    assert slides("origin", [0.0, 0.03]) == pytest.approx((on / 3, 2 * on / 3, on))  # nothing behind an origin cut
    assert slides("node", [-0.004, 0.004]) == ()  # no room: no fallback point
    # a node cut goes back towards its kept bud at most SLIDES_M's reach, on over its whole room
    node = slides("node", [-0.03, 0.03])
    assert min(node) == pytest.approx(-max(abs(d) for d in SLIDES_M["node"]))
    assert max(node) == pytest.approx(0.03 - ROOM_MARGIN_M)
    assert slides("node", None) == SLIDES_M["node"]  # a cut without a room
    assert jaw_shifts("parent", [-0.01, 0.018]) == (0.01,)
    assert jaw_shifts("parent", None) == JAW_SHIFTS_M["parent"]


def test_ground_truth_targets_carry_their_exact_window_as_room():
    """``--targets ground_truth``: each exact cut's room is its window, so its fallback points stay in it."""
    from vinebench.evaluation.ground_truth import gt_cuts
    from vinebench.cut_targets import slides
    from vinebench.sim_targets import ground_truth_targets

    vine = load_spec(VINE)
    gt = gt_cuts(vine)
    cuts = ground_truth_targets(vine, gt)
    assert len(cuts) == len(gt) >= 3
    moved = 0
    for g, c in zip(gt, cuts):
        back, on = c.room_m
        assert g["s"] + back == pytest.approx(g["window"]["s_min"], abs=1e-5)
        assert g["s"] + on == pytest.approx(g["window"]["s_max"], abs=1e-5)
        assert c.diameter_m == pytest.approx(2 * vine.organ(g["organ"]).radius_at(g["s"]))
        assert c.organ == g["organ"] and c.window == g["window"] and c.s_m == g["s"]
        kind = "parent" if c.rule.endswith(":parent") else "node" if c.rule.endswith(":node") else "origin"
        for d in slides(kind, c.room_m):
            assert g["window"]["s_min"] < g["s"] + d < g["window"]["s_max"]
            moved += 1
    assert moved >= len(cuts)


def test_trial_command_cuts_the_exact_targets_with_targets_ground_truth(tmp_path, monkeypatch):
    """``vinebench trial --targets ground_truth``: the robot cuts the exact pruning points (each ground-truth
    cut is a target once), and the files say so; ``vinebench trials`` passes the option to each trial."""
    out = tmp_path / "exact"
    assert main(["trial", "--vine", str(VINE), "--targets", "ground_truth", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["targets_from"] == "ground_truth"
    planned = sorted((c["organ"], round(c["s"], 5)) for c in results["cuts"])
    assert planned == sorted((g["organ"], round(g["s"], 5)) for g in results["gt_cuts"])
    assert all(c.get("room_m") is not None for c in results["cuts"])
    assert results["metrics"]["cut_success_rate"] == 1.0
    assert "exact pruning points" in (out / "report.html").read_text()

    seen = {}
    monkeypatch.setattr("vinebench.runner.run_trials", lambda seeds, out, fn, options, **kw: seen.update(options) or {})
    monkeypatch.setattr("vinebench.runner.format_table", lambda summary: "")
    assert main(["trials", "--seeds", "0:1", "--targets", "ground_truth", "--out", str(tmp_path / "many")]) == 0
    assert seen["targets"] == "ground_truth"
