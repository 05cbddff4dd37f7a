"""The 3D plant model fused from several views (pruning.fusion3d) on hand-written vines, with exact
masks rasterized from the spec (no renderer): each organ once, crossing canes apart, a bud hidden in
one view kept, and the model's files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pruning.fusion3d import class_map, fuse_views
from pruning.plant3d import PlantModel3D, check_document, write_ply
from sim.camera import look_at
from sim.spec import VineSpec, load_spec
from vinebench.evaluation.model3d import score_model3d
from vinebench.evaluation.synthetic import add_depth_noise, default_frame_geometry, rasterize

VINE = Path(__file__).resolve().parents[1] / "assets" / "vines" / "trial_small.json"
K, _ = default_frame_geometry()


def _views(vine: VineSpec, poses: list[tuple[list[float], list[float]]], noise: bool = True):
    out = []
    for k, (at, to) in enumerate(poses):
        frame, instances = rasterize(vine, K, look_at(np.array(at, float), np.array(to, float)))
        if noise:
            frame = add_depth_noise(frame, np.random.default_rng(k), hole_prob=0.05)
        out.append((frame, instances))
    return out


def _cameras(views) -> list[dict]:
    return [{"K": f.K.tolist(), "world_from_camera": f.world_from_camera.tolist(), "width": f.width,
             "height": f.height} for f, _ in views]


def _fuse(views) -> PlantModel3D:
    return fuse_views([(f, class_map(i, f.depth_m.shape)) for f, i in views])


def _small_vine(organs: list[dict]) -> VineSpec:
    cordon = {"id": 1, "type": "main_cordon", "parent": None, "radius": 0.02,
              "points": [[x, 0.0, 1.05] for x in np.linspace(-0.3, 0.3, 7).tolist()]}
    return VineSpec.from_dict({"format": "vinebench.vine/1", "name": "fusion-test", "organs": [cordon, *organs]})


def test_two_views_of_a_vine_give_each_organ_once_on_its_centreline():
    vine = load_spec(VINE)
    views = _views(vine, [([-0.15, -1.0, 1.25], [-0.15, 0.0, 1.25]), ([0.15, -1.0, 1.25], [0.15, 0.0, 1.25])])
    model = _fuse(views)
    m = score_model3d(model.to_json(), vine, _cameras(views))
    for kind, row in m["organs"].items():
        if row["spec"]:
            assert row["recall"] == 1.0 and row["precision"] == 1.0, (kind, row)
    assert m["median_centreline_error_mm"] < 3.0 and m["median_radius_error_mm"] < 2.0
    assert m["nodes"]["recall"] >= 0.9 and m["nodes"]["precision"] >= 0.9
    canes = [o for o in model.organs if o.type == "cane"]
    assert all(model.organ(o.parent).type in ("spur", "arm", "main_cordon") for o in canes if o.parent is not None)
    assert sum(o.parent is not None for o in canes) >= len(canes) - 1
    assert all(set(o.views) <= {0, 1} and 0.0 <= o.confidence <= 1.0 for o in model.organs)


def test_two_canes_that_cross_in_one_view_come_out_as_two_organs():
    """Seen from the front, the canes cross (one runs 4 cm behind the other); from the side they do not."""
    spur = {"id": 2, "type": "spur", "parent": 1, "radius": 0.008, "points": [[0.0, 0.0, 1.068], [0.0, 0.0, 1.10]]}
    a = {"id": 3, "type": "cane", "parent": 2, "radius": 0.006, "tip_radius": 0.004,
         "points": [[0.0, 0.0, 1.10], [-0.06, 0.0, 1.25], [-0.12, 0.0, 1.40]]}
    b = {"id": 4, "type": "cane", "parent": 2, "radius": 0.006, "tip_radius": 0.004,
         "points": [[0.0, 0.0, 1.10], [0.0, 0.04, 1.16], [-0.06, 0.04, 1.25], [-0.03, 0.04, 1.40]]}
    vine = _small_vine([spur, a, b])
    front = ([-0.05, -1.0, 1.25], [-0.05, 0.0, 1.25])
    views = _views(vine, [front, ([-0.9, -0.6, 1.25], [-0.05, 0.02, 1.25])])
    m = score_model3d(_fuse(views).to_json(), vine, _cameras(views))
    assert m["organs"]["cane"]["matched"] == 2 and m["organs"]["cane"]["precision"] == 1.0


def test_a_bud_hidden_in_one_view_and_seen_in_the_other_is_kept():
    """Cane 4 runs 3 cm in front of cane 3 (towards the y < 0 camera) and hides its buds; the camera on
    the other side of the row sees them."""
    spur = {"id": 2, "type": "spur", "parent": 1, "radius": 0.008, "points": [[0.0, 0.0, 1.068], [0.0, 0.0, 1.10]]}
    hidden = {"id": 3, "type": "cane", "parent": 2, "radius": 0.005, "nodes": [0.05, 0.12, 0.2],
              "points": [[0.0, 0.0, 1.10], [0.0, 0.0, 1.40]]}
    front = {"id": 4, "type": "cane", "parent": 2, "radius": 0.012,
             "points": [[0.0, 0.0, 1.10], [0.0, -0.03, 1.13], [0.0, -0.03, 1.40]]}
    vine = _small_vine([spur, hidden, front])
    near = ([0.0, -1.0, 1.25], [0.0, 0.0, 1.25])
    far = ([0.0, 1.0, 1.25], [0.0, 0.0, 1.25])
    only_near = _fuse(_views(vine, [near], noise=False))
    both = _fuse(_views(vine, [near, far], noise=False))
    buds = lambda model: sum(len(o.nodes_m) for o in model.organs)  # noqa: E731
    assert buds(only_near) < 3
    m = score_model3d(both.to_json(), vine)
    assert m["nodes"]["matched"] == 3 and m["nodes"]["precision"] == 1.0


def test_the_model_files_read_back(tmp_path):
    from plyfile import PlyData

    vine = load_spec(VINE)
    model = _fuse(_views(vine, [([0.0, -1.1, 1.25], [0.0, 0.0, 1.25])]))
    doc = json.loads(json.dumps(model.to_json()))
    check_document(doc)
    again = PlantModel3D.from_json(doc)
    assert [o.to_json() for o in again.organs] == doc["organs"]
    write_ply(tmp_path / "model3d.ply", model)
    ply = PlyData.read(str(tmp_path / "model3d.ply"))
    n_line = sum(len(o.points_m) for o in model.organs)
    assert ply["vertex"].count == len(model.cloud_m) + n_line
    assert ply["edge"].count == n_line - len(model.organs)
    xyz = np.stack([ply["vertex"][k] for k in ("x", "y", "z")], axis=1)
    assert np.allclose(xyz[: len(model.cloud_m)], model.cloud_m, atol=1e-6)
    with pytest.raises(ValueError, match="organ 1"):
        check_document({**doc, "organs": [{**doc["organs"][0], "radii": [0.01]}]})


def test_pruning_on_the_3d_model_finds_the_exact_cuts_of_a_small_vine():
    """``--model 3d``: the plant tree built on the fused organs, the rules and the cuts placed along the 3D
    centrelines; with exact masks from two views of the committed small vine the cuts are the exact ones."""
    from vinebench.api import prune_views

    vine = load_spec(VINE)
    views = _views(vine, [([-0.15, -1.0, 1.25], [-0.15, 0.0, 1.25]), ([0.15, -1.0, 1.25], [0.15, 0.0, 1.25])])
    out = prune_views(views, vine=vine, model="3d")
    m = out.document["metrics"]
    assert out.document["model"] == "3d" and len(out.document["views"]) == 2
    assert m["pp_recall"] >= 0.9 and m["pp_precision"] >= 0.9 and m["matched_in_window"] >= m["n_matched"] - 1
    for c in out.cuts:
        R = _rotation(c.orientation_wxyz)
        assert R[1, 2] > 0.9  # approaching from the arm's side of the row
        assert abs(float(R[:, 0] @ np.asarray(c.along))) > 0.99  # the blade square to the 3D centreline
        assert c.view in (0, 1) and c.diameter_m > 0
    assert {"model.json", "model3d.json"} <= set(out.files) and "overlay.png" in out.images


def _rotation(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_prune_and_trial_take_the_3d_model_from_the_command_line(tmp_path, capsys):
    from vinebench.cli import main

    assert main(["prune", "--vine", str(VINE), "--model", "3d", "--out", str(tmp_path / "p")]) == 0
    doc = json.loads((tmp_path / "p" / "pruning.json").read_text())
    assert doc["model"] == "3d" and doc["source"]["model"] == "3d" and doc["cuts"]
    assert "3D model:" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["prune", "--vine", str(VINE), "--model", "4d", "--out", str(tmp_path / "q")])
    assert exc.value.code == 2 and not (tmp_path / "q").exists()


def test_the_default_model_follows_the_masks():
    """``--model auto``: the 3D model for a network's masks of several views, the per-view 2D models for
    exact masks and for a single view; a named model is taken as it is, an unknown one refused."""
    from vinebench.api import resolve_model
    from vinebench.errors import UsageError

    assert resolve_model("auto", "learned") == "3d"
    assert resolve_model("auto", "oracle") == "2d"
    assert resolve_model("auto", "learned", multi=False) == "2d"
    assert resolve_model("2d", "learned") == "2d" and resolve_model("3d", "oracle") == "3d"
    with pytest.raises(UsageError, match="4d"):
        resolve_model("4d", "oracle")


def test_prune_with_exact_masks_decides_on_the_2d_models_by_default(tmp_path):
    from vinebench.cli import main

    assert main(["prune", "--vine", str(VINE), "--out", str(tmp_path / "p")]) == 0
    doc = json.loads((tmp_path / "p" / "pruning.json").read_text())
    assert doc["model"] == "2d" and "model" not in doc["source"]


def test_resuming_trials_with_auto_keeps_the_runs_model(tmp_path):
    """A run started before the default was auto (no "model" in options.json: 2d) resumes as 2d, one
    started on the 3D model as 3d; a fresh learned run resolves to 3d."""
    import argparse

    from vinebench.commands.trials import _model

    def args(resume: bool) -> argparse.Namespace:
        return argparse.Namespace(model="auto", perception="learned", resume=resume, out=tmp_path)

    assert _model(args(False)) == "3d" and _model(args(True)) == "3d"  # nothing stored yet
    (tmp_path / "options.json").write_text(json.dumps({"perception": "learned", "robot": "panda"}))
    assert _model(args(True)) == "2d" and _model(args(False)) == "3d"
    (tmp_path / "options.json").write_text(json.dumps({"perception": "learned", "model": "3d"}))
    assert _model(args(True)) == "3d"


@pytest.mark.slow
def test_a_trial_on_the_3d_model_cuts(tmp_path):
    from vinebench.cli import main

    assert main(["trial", "--vine", str(VINE), "--model", "3d", "--out", str(tmp_path / "t")]) == 0
    results = json.loads((tmp_path / "t" / "results.json").read_text())
    assert results["model"] == "3d" and results["metrics"]["cuts_succeeded"] >= 1
    assert results["metrics"]["damaging_cuts"] == 0


def test_a_capture_with_one_view_moved_20_cm_is_refused(tmp_path, capsys):
    """A multi-view capture whose view_1/camera.json puts the camera 20 cm from where it took the picture:
    one line naming the view, exit status 2, nothing written; the true poses pass."""
    pytest.importorskip("mujoco")
    from sim.render import write_render
    from vinebench.api import render_views
    from vinebench.cli import main

    for k, r in enumerate(render_views(load_spec(VINE), 0, None)):
        write_render(r, tmp_path / "cap" / f"view_{k}")
    assert main(["prune", "--images", str(tmp_path / "cap"), "--model", "3d", "--out", str(tmp_path / "ok")]) == 0
    assert (tmp_path / "ok" / "model3d.json").exists() and (tmp_path / "ok" / "model3d.ply").exists()
    cam_file = tmp_path / "cap" / "view_1" / "camera.json"
    cam = json.loads(cam_file.read_text())
    cam["world_from_camera"][0][3] += 0.2
    cam_file.write_text(json.dumps(cam))
    capsys.readouterr()
    assert main(["prune", "--images", str(tmp_path / "cap"), "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert "view_1's camera pose disagrees" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "bad").exists()


def test_vigor_on_the_3d_model_reads_the_taper_past_a_bad_base():
    """The mean diameter over the first 6 cm comes from the taper of the whole organ: two cross-sections at
    the base that read a sibling cane's width too do not move it."""
    from pruning.plant3d import Organ3D
    from pruning.prune3d import vigor_3d

    s = np.linspace(0.0, 0.4, 41)
    radii = 0.005 - 0.004 * s  # 5 mm at the base, tapering
    pts = np.stack([np.zeros_like(s), np.zeros_like(s), 1.1 + s], axis=1)
    true = 2 * np.mean(0.005 - 0.004 * np.linspace(0, 0.06, 7))
    bad = radii.copy()
    bad[:2] = 0.011  # two sections spanning two canes
    assert vigor_3d(Organ3D(1, "cane", pts, bad), 0.06) == pytest.approx(true, abs=2e-4)
    assert vigor_3d(Organ3D(1, "cane", pts[:3], bad[:3]), 0.06) == pytest.approx(2 * 0.011)  # too short: median


def test_exact_instances_keep_two_touching_canes_apart():
    """Two canes that run 7 mm apart (touching in 3D, one voxel link) are one piece from the classes
    alone; the exact masks' instances, which tell them apart in the image, keep them two organs."""
    from pruning.fusion3d import instance_map

    spur = {"id": 2, "type": "spur", "parent": 1, "radius": 0.008, "points": [[0.0, 0.0, 1.068], [0.0, 0.0, 1.10]]}
    a = {"id": 3, "type": "cane", "parent": 2, "radius": 0.004, "points": [[0.0, 0.0, 1.10], [-0.004, 0.0, 1.40]]}
    b = {"id": 4, "type": "cane", "parent": 2, "radius": 0.004, "points": [[0.0, 0.0, 1.10], [0.006, 0.004, 1.20], [0.012, 0.004, 1.40]]}
    vine = _small_vine([spur, a, b])
    views = _views(vine, [([0.0, -0.6, 1.25], [0.0, 0.0, 1.25]), ([0.2, -0.6, 1.25], [0.0, 0.0, 1.25])], noise=False)
    classes = [(f, class_map(i, f.depth_m.shape)) for f, i in views]
    alone = score_model3d(fuse_views(classes).to_json(), vine, _cameras(views))
    assert alone["organs"]["cane"]["matched"] == 1  # one organ where the classes alone cannot tell them apart
    exact = fuse_views(classes, instances=[instance_map(i, f.depth_m.shape) for f, i in views])
    m = score_model3d(exact.to_json(), vine, _cameras(views))
    assert m["organs"]["cane"]["matched"] == 2 and m["organs"]["cane"]["precision"] == 1.0


def test_a_trace_does_not_fold_back_where_two_canes_touch():
    # Two canes touching where they cross: the trace from one's base reaches the other at the crossing,
    # and the branch down the other cane to its own base starts there instead of carrying the first
    # cane's base as its own (a U-shaped organ over two canes).
    from pruning.fusion3d import Fusion3DParams, _trace

    s = np.arange(0.0, 0.40, 0.003)[:, None]
    upright = np.hstack([np.zeros_like(s), np.zeros_like(s), s])  # (0, 0, 0) up to (0, 0, 0.4)
    slant = np.array([0.12, 0.0, 0.05]) + s * np.array([-0.6, 0.0, 0.8])  # crosses it at z = 0.21
    centres = np.vstack([upright, slant])
    params = Fusion3DParams()
    for sections, _ in _trace(centres, 0, params, params.section_link_m["cane"]):
        line = np.array([centres[m].mean(axis=0) for m in sections])
        step = np.diff(line, axis=0)
        step = step[np.linalg.norm(step, axis=1) > 0.005]
        cos = np.einsum("ij,ij->i", step[:-1], step[1:]) / np.linalg.norm(step[:-1], axis=1) / np.linalg.norm(step[1:], axis=1)
        assert cos.min() > 0.0, "a traced branch turns back by more than 90 degrees"


def test_two_pieces_of_a_cane_whose_ends_overlap_are_joined():
    # A trace that stops where another organ touches, and goes on from there, leaves two pieces whose
    # ends lie a few mm past each other: the gap between them points backwards, yet they are one cane.
    from pruning.fusion3d import Fusion3DParams, _join_pieces
    from pruning.plant3d import Organ3D

    s = np.arange(0.0, 0.20, 0.015)[:, None]
    up = np.array([0.0, 0.0, 1.0])
    lower = Organ3D(1, "cane", s * up, np.full(len(s), 0.004))
    upper = Organ3D(2, "cane", np.array([0.003, 0.0, 0.194]) + s * up, np.full(len(s), 0.004))
    joined = _join_pieces([lower, upper], Fusion3DParams())
    assert len(joined) == 1
    assert joined[0].length_m == pytest.approx(0.40, abs=0.02)
    # two sibling canes leaving one spur side by side are not one cane
    left = Organ3D(1, "cane", s * np.array([-0.6, 0.0, 0.8]), np.full(len(s), 0.004))
    right = Organ3D(2, "cane", np.array([0.01, 0.0, 0.0]) + s * np.array([0.6, 0.0, 0.8]), np.full(len(s), 0.004))
    assert len(_join_pieces([left, right], Fusion3DParams())) == 2


@pytest.mark.parametrize("radius_m", [0.0025, 0.006])
def test_the_fused_radius_of_a_slanted_cane_is_unbiased(radius_m):
    # vigor decides the too-thin and too-thick cuts at 6 and 14 mm: a radius read half a pixel wide moves
    # thin canes over the threshold
    from vinebench.evaluation.model3d import _fused_organs, _match_organs, _spec_organs

    spur = {"id": 2, "type": "spur", "parent": 1, "radius": 0.008, "points": [[0.0, 0.0, 1.05], [0.0, 0.0, 1.10]]}
    cane = {"id": 3, "type": "cane", "parent": 2, "radius": radius_m, "tip_radius": radius_m,
            "points": [[0.0, 0.0, 1.09], [-0.15, 0.0, 1.35]]}
    vine = _small_vine([spur, cane])
    model = _fuse(_views(vine, [([-0.1, -0.7, 1.25], [-0.1, 0.0, 1.25]), ([0.1, -0.7, 1.25], [0.1, 0.0, 1.25])]))
    _, matched = _match_organs(_fused_organs(model.to_json(), 0.005), _spec_organs(vine, None, 0.005), 0.01)
    fused = [f for f, s, _ in matched if s.organ.type == "cane"]
    assert len(fused) == 1
    assert float(np.median(fused[0].radii_m)) == pytest.approx(radius_m, abs=0.00025)


def test_a_first_bud_near_a_traced_origin_is_kept_and_one_on_the_junction_is_not():
    # The junction's pixels may go to the parent's class, so a cane's traced origin can lie a centimetre
    # up it: its first bud, 1.7 cm off the parent, then lies under a centimetre from that origin.
    from pruning.fusion3d import Fusion3DParams, _attach_nodes
    from pruning.plant3d import Organ3D

    z = np.linspace(0.0, 0.06, 7)[:, None]
    spur = Organ3D(1, "spur", np.hstack([np.zeros_like(z), np.zeros_like(z), z]), np.full(7, 0.008))
    s = np.linspace(0.0, 0.30, 31)[:, None]
    start = np.array([0.008 + 0.010, 0.0, 0.04])  # 1 cm off the spur's surface
    cane = Organ3D(2, "cane", start + s * np.array([1.0, 0.0, 0.0]), np.full(31, 0.004), parent=1)
    first_bud = np.array([0.008 + 0.017, 0.0, 0.044])  # 1.7 cm off the spur, 7 mm from the traced origin
    on_junction = np.array([0.008 + 0.003, 0.0, 0.044])
    buds = np.vstack([np.repeat(first_bud[None], 5, 0), np.repeat(on_junction[None], 5, 0)])
    _attach_nodes([spur, cane], buds, np.zeros(len(buds), int), [], Fusion3DParams())
    assert len(cane.nodes_m) == 1
    assert np.linalg.norm(cane.nodes_m[0] - first_bud) < 0.006


def test_a_cane_whose_base_is_hidden_meets_its_parent_along_its_own_line():
    from perception.base import Frame
    from pruning.fusion3d import Fusion3DParams, _attach_parents
    from pruning.plant3d import Organ3D

    def organs():
        z = np.linspace(1.05, 1.10, 6)[:, None]
        spur = Organ3D(1, "spur", np.hstack([np.zeros_like(z), np.zeros_like(z), z]), np.full(6, 0.008))
        s = np.linspace(0.0, 0.30, 21)[:, None]
        cane = Organ3D(2, "cane", np.array([0.0, 0.0, 1.17]) + s * np.array([0.0, 0.0, 1.0]), np.full(21, 0.004))
        return spur, cane

    spur, cane = organs()  # the cane's first 6 cm hidden in every view (no view given to see through it)
    _attach_parents([spur, cane], Fusion3DParams())
    assert cane.parent == 1
    assert cane.points_m[0][2] == pytest.approx(1.108, abs=0.005)  # back to the spur's wood
    assert cane.length_m == pytest.approx(0.36, abs=0.01)
    # a camera that sees the background through that gap: nothing is there, the cane stays an orphan
    spur, cane = organs()
    frame = Frame(np.zeros((480, 640, 3), np.uint8), np.full((480, 640), 3.0, np.float32), K,
                  look_at(np.array([0.0, -0.7, 1.15]), np.array([0.0, 0.0, 1.15])))
    _attach_parents([spur, cane], Fusion3DParams(), [frame])
    assert cane.parent is None and cane.points_m[0][2] == pytest.approx(1.17)


def test_a_cane_touching_another_far_from_its_base_does_not_take_that_base():
    # A cane from elsewhere that touches a cane 15 cm up and goes on upwards beside it is no sibling
    # of it: its traced branch starts where they touch, not at the other cane's base on the spur.
    from pruning.fusion3d import Fusion3DParams, _trace

    s = np.arange(0.0, 0.40, 0.003)[:, None]
    upright = np.hstack([np.zeros_like(s), np.zeros_like(s), s])
    touching = np.array([0.0, 0.0, 0.15]) + s[s[:, 0] <= 0.25] * np.array([0.707, 0.0, 0.707])
    centres = np.vstack([upright, touching])
    params = Fusion3DParams()
    branches = [np.array([centres[m].mean(axis=0) for m in sections])
                for sections, _ in _trace(centres, 0, params, params.section_link_m["cane"])]
    leaning = [b for b in branches if b[-1][0] > 0.05]
    assert leaning, "the touching cane is traced"
    assert all(b[0][2] > 0.10 for b in leaning), "the touching cane starts where it touches, not at the base"


def test_a_cut_tangent_on_a_jittered_centreline_follows_the_organ():
    # a traced centreline jitters by about a voxel across the row, where the depth noise is: the blade
    # is set square to the tangent, so it is fitted over a few centimetres (a short spur: all of it),
    # at the organ's ends as in its middle
    from pruning.plant3d import Organ3D
    from pruning.prune3d import _point_at

    direction = np.array([0.3, 0.0, 0.954])
    for length in (0.04, 0.30):
        errors = []
        for k in range(30):
            rng = np.random.default_rng(k)
            s = np.arange(0.0, length + 1e-9, 0.005)
            pts = s[:, None] * direction + np.c_[np.zeros_like(s), rng.normal(0.0, 0.0015, len(s)), np.zeros_like(s)]
            organ = Organ3D(1, "cane", pts, np.full(len(s), 0.004))
            for at in (0.0, 0.5 * length, length):
                tangent = _point_at(organ, at)[1]
                assert tangent @ direction > 0  # from origin to tip
                errors.append(np.degrees(np.arccos(min(1.0, float(tangent @ direction)))))
        assert np.mean(errors) < 3.5, (length, np.mean(errors))


def test_distances_to_a_polyline_agree_with_the_nearest_point_one_by_one():
    from pruning.plant3d import distances_to_polyline, nearest_on_polyline

    rng = np.random.default_rng(1)
    line = np.cumsum(rng.normal(0.0, 0.01, (12, 3)), axis=0)
    points = rng.normal(0.0, 0.03, (40, 3))
    expected = [nearest_on_polyline(p, line)[0] for p in points]
    assert distances_to_polyline(points, line) == pytest.approx(expected, abs=1e-12)
