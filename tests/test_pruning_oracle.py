"""The oracle pipeline on generated, rendered vines (regression) and the ``vinebench prune`` command."""

import json
import shutil

import numpy as np
import pytest

from perception.base import Frame
from perception.oracle import OracleSegmenter
from pruning.pipeline import run_pruning
from vinebench.cli import main
from vinebench.evaluation.ground_truth import gt_cuts
from vinebench.evaluation.pruning_score import label_cuts, score

pytest.importorskip("mujoco")


@pytest.mark.parametrize("seed", [3, 11])
def test_oracle_pipeline_on_generated_vines(seed):
    from sim.generator import generate
    from sim.render import render_vine

    vine = generate(seed)
    r = render_vine(vine, np.random.default_rng(seed))
    frame = Frame(r.rgb, r.depth_m, r.camera.K, r.camera.world_from_camera)
    res = run_pruning(frame, OracleSegmenter(r.coco).segment(frame))
    gt = gt_cuts(vine, None, frame)
    label_cuts(res.cuts, vine)
    m = score(res.cuts, gt)
    # Measured 1.00 / 1.00 (seed 3) and 0.92 / 0.92 (seed 11) at 640 x 480 with depth noise:
    # thin canes are one or two pixels wide at this range (see docs/pruning.md).
    assert m["pp_precision"] >= 0.8 and m["pp_recall"] >= 0.8
    assert m["pp_median_error_mm"] <= 10
    assert m["matched_same_type"] == m["n_matched"]


def test_room_of_each_cut_lies_in_its_ground_truth_window():
    """``room_m`` (how far a cut may move along its organ) is estimated with the ground truth's
    window extents: its ends fall near the true window's ends (whole-vine view, 2-4 px per cm:
    measured median 5.5 mm, worst 17 mm, a base-bud cut whose origin the model places 2 cm out)."""
    from sim.generator import generate
    from sim.render import render_vine

    vine = generate(3)
    r = render_vine(vine, np.random.default_rng(3))
    frame = Frame(r.rgb, r.depth_m, r.camera.K, r.camera.world_from_camera)
    res = run_pruning(frame, OracleSegmenter(r.coco).segment(frame))
    gt = gt_cuts(vine, None, frame)
    label_cuts(res.cuts, vine)
    score(res.cuts, gt)
    errors = []
    for c in res.cuts:
        if c.match is None or c.match.gt_index is None or c.rule.endswith(":fallback"):
            continue
        w = gt[c.match.gt_index]["window"]
        back, on = c.room_m
        assert back <= 0.0 <= on, c
        errors += [abs(c.s_m + back - w["s_min"]), abs(c.s_m + on - w["s_max"])]
    assert len(errors) >= 10
    assert np.median(errors) <= 0.008 and np.percentile(errors, 90) <= 0.02


def test_along_of_each_cut_follows_its_organ_where_it_is_cut():
    """``along`` (the organ's direction at the cut, which a trial moves a cut along) is a unit
    vector close to the exact organ's tangent at the cut, origin cuts on curving canes included
    (whole-vine view of seed 3: measured median 3.1 deg, worst 13 deg, 14 cuts)."""
    from sim.generator import generate
    from sim.render import render_vine

    vine = generate(3)
    r = render_vine(vine, np.random.default_rng(3))
    frame = Frame(r.rgb, r.depth_m, r.camera.K, r.camera.world_from_camera)
    res = run_pruning(frame, OracleSegmenter(r.coco).segment(frame))
    label_cuts(res.cuts, vine)
    angles = []
    for c in res.cuts:
        a = np.asarray(c.along, float)
        assert abs(np.linalg.norm(a) - 1.0) < 1e-3, c
        if c.organ is None:
            continue
        organ = vine.organ(c.organ)
        t = organ.tangent_at(float(organ.project(c.position)[0]))
        angles.append(np.degrees(np.arccos(min(1.0, abs(float(a @ t))))))
    assert len(angles) >= 10
    assert np.median(angles) <= 6 and max(angles) <= 20, sorted(angles)


def _run(*argv) -> int:
    return main(list(argv))


@pytest.fixture(scope="module")
def pruned(tmp_path_factory):
    out = tmp_path_factory.mktemp("prune")
    # The single whole-vine view (the default, row views, is tested in test_multiview.py).
    assert _run("prune", "--seed", "3", "--views", "1", "--out", str(out / "a")) == 0
    assert _run("prune", "--seed", "3", "--views", "1", "--out", str(out / "b")) == 0
    return out


def test_prune_writes_the_documented_files(pruned):
    doc = json.loads((pruned / "a" / "pruning.json").read_text())
    assert doc["format"] == "vinebench.pruning/1" and doc["quaternion_order"] == "wxyz"
    assert {"cuts", "gt_cuts", "metrics", "timings_s", "regions"} <= doc.keys()
    for c in doc["gt_cuts"]:
        assert {"organ", "cut_type", "position", "orientation", "image_xy", "region", "window"} <= c.keys()
    model = json.loads((pruned / "a" / "model.json").read_text())
    assert model["format"] == "vinebench.plant_model/1" and (pruned / "a" / "overlay.png").stat().st_size > 0


def test_prune_is_deterministic_but_for_timings(pruned):
    a = json.loads((pruned / "a" / "pruning.json").read_text())
    b = json.loads((pruned / "b" / "pruning.json").read_text())
    a.pop("timings_s"), b.pop("timings_s")
    assert a == b
    for name in ("model.json", "overlay.png"):
        assert (pruned / "a" / name).read_bytes() == (pruned / "b" / name).read_bytes()


def test_prune_on_a_capture_folder_has_no_ground_truth(pruned, tmp_path):
    from sim.generator import generate
    from sim.render import render_vine, write_render

    write_render(render_vine(generate(3), np.random.default_rng(3)), tmp_path / "cap")
    masks = tmp_path / "cap" / "annotations.json"
    assert _run("prune", "--images", str(tmp_path / "cap"), "--masks", str(masks), "--out", str(tmp_path / "o")) == 0
    doc = json.loads((tmp_path / "o" / "pruning.json").read_text())
    assert "gt_cuts" not in doc and "metrics" not in doc and doc["cuts"]
    sim_doc = json.loads((pruned / "a" / "pruning.json").read_text())
    # Depth through the 16-bit PNG (mm) moves points by at most a millimetre or so.
    assert [c["cut_type"] for c in doc["cuts"]] == [c["cut_type"] for c in sim_doc["cuts"]]
    # Bad input: one line, exit 2, nothing written.
    (tmp_path / "bad.json").write_text("{")
    (tmp_path / "pol.json").write_text('{"keep_node": 2}')
    shutil.copytree(tmp_path / "cap", tmp_path / "nodepth")
    (tmp_path / "nodepth" / "depth.png").unlink()
    for argv in (
        ["--images", str(tmp_path / "missing"), "--masks", str(masks)],
        ["--images", str(tmp_path / "cap")],
        ["--images", str(tmp_path / "cap"), "--masks", str(tmp_path / "bad.json")],
        ["--images", str(tmp_path / "nodepth"), "--masks", str(masks)],
        ["--seed", "3", "--masks", str(masks)],
        ["--seed", "3", "--policy", str(tmp_path / "pol.json")],
        ["--vine", str(tmp_path / "bad.json")],
    ):
        assert _run("prune", *argv, "--out", str(tmp_path / "x")) == 2, argv
        assert not (tmp_path / "x").exists()
