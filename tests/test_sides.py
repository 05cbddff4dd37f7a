"""Views from both sides of the row (``--sides one|both``): the cameras, the commands, and the arm's side."""

from __future__ import annotations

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
