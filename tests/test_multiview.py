"""Row views cover the cordon; multi-view fusion keeps each region once, from its best view;
``vinebench prune --views auto`` on a generated vine meets a regression threshold."""

import json
from pathlib import Path

import numpy as np
import pytest

from perception.base import Frame
from pruning.multiview import run_multiview, view_quality
from pruning.policy import Policy
from sim.camera import ROW_OVERLAP, row_views
from sim.generator import generate
from sim.spec import load_spec
from vinebench.cli import main
from vinebench.evaluation.ground_truth import multiview_ground_truth, plant_model_from_spec, vigor_errors
from vinebench.evaluation.pruning_score import label_cuts, score
from vinebench.evaluation.synthetic import default_frame_geometry, look_at_camera, rasterize

VINES = Path(__file__).resolve().parent.parent / "assets" / "vines"


def _frame(cam) -> Frame:
    return Frame(np.zeros((cam.height, cam.width, 3), np.uint8), np.zeros((cam.height, cam.width), np.float32),
                 cam.K, cam.world_from_camera)


@pytest.mark.parametrize("seed", [1, 5, 9, 13, 21])
def test_row_views_cover_the_cordon_with_overlap_and_see_every_region_whole(seed):
    vine = generate(seed)
    cams = row_views(vine, np.random.default_rng(seed))
    cordon = vine.main_cordon.points
    y_plane = float(cordon[:, 1].mean())
    spans = []
    for cam in cams:
        d = y_plane - cam.position[1]
        assert 0.85 <= d <= 1.25  # stand-off from the vine plane (m), jitter included
        assert cam.K[0, 0] * 0.006 / d >= 3.0  # a 6 mm cane spans at least 3 px
        half = cam.width / 2 / cam.K[0, 0] * d
        spans.append((cam.position[0] - half, cam.position[0] + half))
    assert spans[0][0] <= cordon[:, 0].min() and spans[-1][1] >= cordon[:, 0].max()
    for (a0, a1), (b0, b1) in zip(spans, spans[1:]):
        assert (a1 - b0) / (a1 - a0) >= 0.3  # neighbours overlap by at least 30 % of a view
    # Every region origin (exact, world) lies in some view well inside the image: at least a
    # sixth of the width from the side borders (so its canes are whole), inside vertically.
    exact = plant_model_from_spec(vine)
    frames = [_frame(c) for c in cams]
    for r in exact.regions():
        best = 0.0
        for f in frames:
            (u, v), z = (a[0] for a in f.project(r.origin_3d[None]))
            if z > 0 and Policy.border_margin_px <= v <= f.height - 1 - Policy.border_margin_px:
                best = max(best, min(u, f.width - 1 - u))
        assert best >= 640 / 6, (seed, r.id, best)


def test_row_views_are_seeded_and_a_placed_camera_overrides():
    vine = generate(3)
    a, b = (row_views(vine, np.random.default_rng(7)) for _ in range(2))
    assert all(np.array_equal(x.world_from_camera, y.world_from_camera) for x, y in zip(a, b))
    assert len(row_views(vine, None, count=5)) == 5
    assert ROW_OVERLAP >= 0.3
    placed = load_spec(VINES / "rules_regions.json")
    placed.camera = {"position": [0.0, -1.5, 1.1], "look_at": [0.0, 0.0, 1.1]}
    assert len(row_views(placed, np.random.default_rng(0))) == 1


def _views(vine, xs, distance=0.8):
    K, _ = default_frame_geometry()
    return [rasterize(vine, K, look_at_camera(np.array([x, -distance, 1.1]), np.array([x, 0.0, 1.1]))) for x in xs]


def test_fusion_keeps_a_region_seen_twice_once_from_its_best_view():
    vine = load_spec(VINES / "rules_regions.json")
    res = run_multiview(_views(vine, (-0.15, 0.15)))
    seen = [[res.views[k].model.item(r.region).organ_id for r in res.views[k].regions] for k in (0, 1)]
    assert set(seen[0]) & set(seen[1])  # some regions are in both views
    fused = [res.views[k].model.item(r.region).organ_id for r, k in zip(res.regions, res.region_views)]
    assert sorted(fused) == sorted(set(seen[0]) | set(seen[1]))  # each region once
    # Region 3 (x = -0.2 m) is near view 1's left border (50 px), mid-image in view 0.
    assert res.region_views[fused.index(3)] == 0
    assert all(c.view == res.region_views[fused.index(c.region)] for c in res.cuts)
    gt, _ = multiview_ground_truth(vine, Policy(), res)
    label_cuts(res.cuts, vine)
    m = score(res.cuts, gt)
    assert m["pp_precision"] == 1.0 and m["pp_recall"] == 1.0


def test_a_view_that_lost_a_regions_canes_gives_way_to_one_that_sees_them():
    """A learned mask can leave a region's canes orphans in one view (an arm in front of the junction,
    a spur split in two): a view with canes on the region is better than one without, though that view
    has the region's organs clear of its side borders and the other does not."""
    vine = load_spec(VINES / "trial_small.json")
    views = _views(vine, (-0.15, 0.15))
    res = run_multiview(views)
    fused = {res.views[j].model.item(r.region).organ_id: j for r, j in zip(res.regions, res.region_views)}
    assert fused[2] == 0  # spur 2: whole in view 0, a cane of it touches view 1's side border
    frame, instances = views[0]
    spur = next(r.region for r in res.views[0].regions if res.views[0].model.item(r.region).organ_id == 2)
    canes = {it.organ_id for it in res.views[0].model.subtree(spur) if it.organ_type == "cane"}
    views[0] = (frame, [i for i in instances if not (i.category == "cane" and i.organ_id in canes)])
    res = run_multiview(views)
    quality = {j: view_quality(views[j][0], res.views[j], r.region) for j in (0, 1)
               for r in res.views[j].regions if res.views[j].model.item(r.region).organ_id == 2}
    assert quality[0][2] > quality[1][2]  # view 0 still has fewer organs at a side border
    assert not quality[0][1] and quality[1][1]
    fused = {res.views[j].model.item(r.region).organ_id: (r, j) for r, j in zip(res.regions, res.region_views)}
    rep, j = fused[2]
    assert j == 1 and rep.canes_number > 0
    assert any(c.view == 1 and c.region_item == rep.region for c in res.cuts)


def test_only_the_side_borders_count_against_a_view():
    """Canes taller than the band leave the top of every row view alike; a region cut by a
    side border is whole in the next view, so only the sides tell views apart."""
    from pruning.multiview import _touches_side

    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    f = Frame(np.zeros((480, 640, 3), np.uint8), np.ones((480, 640), np.float32), K, np.eye(4))
    assert not _touches_side(f, (300, 0, 340, 300))  # a cane through the top
    assert not _touches_side(f, (300, 100, 340, 479))
    assert _touches_side(f, (0, 100, 40, 300)) and _touches_side(f, (600, 100, 639, 300))


def test_a_region_at_the_border_of_every_view_is_not_pruned():
    vine = load_spec(VINES / "rules_regions.json")
    # Region 3's origin (x = -0.2 m) is ~12 px from view 0's left border and outside view 1.
    res = run_multiview(_views(vine, (0.2, 0.5)))
    fused = [res.views[k].model.item(r.region).organ_id for r, k in zip(res.regions, res.region_views)]
    assert 3 not in fused and all(c.region != 3 for c in res.cuts)
    assert any("fragment" in msg for msg in res.issues)
    # The same view alone is today's single-view pipeline: nothing is dropped.
    single = run_multiview(_views(vine, (0.2,)))
    assert len(single.cuts) == len(single.views[0].cuts) and {c.view for c in single.cuts} == {0}


def test_vigor_errors_pair_regions_with_the_exact_ones_and_read_a_known_mask_edge():
    """The calibration of ``Policy.mask_edge_px``: canes' masks one pixel wider on each side read
    about 2 px wide, and taking 2 px off gives back the exact masks' vigor."""
    import dataclasses

    import cv2

    from perception.base import Instance

    vine = load_spec(VINES / "rules_regions.json")
    views = _views(vine, (-0.15, 0.15))
    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
    wide = [(f, [Instance(i.category, cv2.dilate(i.mask.astype(np.uint8), cross).astype(bool), i.score, i.organ_id,
                          i.node_index) if i.category == "cane" else i for i in inst]) for f, inst in views]

    def excess(v, edge_px):
        policy = dataclasses.replace(Policy(), mask_edge_px=edge_px)
        pairs = vigor_errors(vine, policy, run_multiview(v, policy))
        return pairs, np.array([(p["measured_m"] - p["true_m"]) / p["m_per_px"] for p in pairs])

    pairs, exact = excess(views, 0.0)
    assert len(pairs) >= 3
    regions = {r.id for r in plant_model_from_spec(vine).regions()}
    assert len({p["region"] for p in pairs}) == len(pairs) and {p["region"] for p in pairs} <= regions
    for p in pairs:
        assert 0.003 < p["true_m"] < 0.02 and 0.75 / 615 < p["m_per_px"] < 0.85 / 615  # views 0.8 m from the vine
    assert abs(np.median(exact)) < 0.5  # rasterized masks are exact to a pixel's rounding
    _, widened = excess(wide, 0.0)
    assert 1.3 < np.median(widened) - np.median(exact) < 2.2  # two pixels wider, less the lean's cosine
    _, corrected = excess(wide, 2.0)
    assert np.allclose(corrected, exact, atol=0.05)


@pytest.fixture(scope="module")
def pruned_auto(tmp_path_factory):
    pytest.importorskip("mujoco")
    out = tmp_path_factory.mktemp("prune_auto") / "a"
    assert main(["prune", "--seed", "3", "--out", str(out)]) == 0
    return out


def test_prune_views_auto_meets_the_regression_threshold(pruned_auto):
    doc = json.loads((pruned_auto / "pruning.json").read_text())
    n = len(doc["views"])
    assert n >= 2 and doc["source"]["views"] == n
    # Measured 0.93 / 0.93, 2.5 mm on seed 3 (3 views; the whole-vine view: 1.00 / 1.00, 6.2 mm).
    m = doc["metrics"]
    assert m["pp_precision"] >= 0.9 and m["pp_recall"] >= 0.9 and m["pp_median_error_mm"] <= 5
    assert all(0 <= c["view"] < n for c in doc["cuts"]) and all("view" in r for r in doc["regions"])
    assert all(0 <= g["view"] < n for g in doc["gt_cuts"])
    index = json.loads((pruned_auto / "model.json").read_text())
    assert index["views"] == [f"model_{k}.json" for k in range(n)]
    for k in range(n):
        assert json.loads((pruned_auto / f"model_{k}.json").read_text())["format"] == "vinebench.plant_model/1"
        assert (pruned_auto / f"overlay_{k}.png").stat().st_size > 0
    assert (pruned_auto / "overlay.png").stat().st_size > 0


def test_prune_on_a_multiview_capture(pruned_auto, tmp_path):
    from sim.render import write_render
    from vinebench.api import render_views

    for k, r in enumerate(render_views(generate(3), 3, None)):
        write_render(r, tmp_path / "cap" / f"view_{k}")
    assert main(["prune", "--images", str(tmp_path / "cap"), "--out", str(tmp_path / "o")]) == 0
    doc = json.loads((tmp_path / "o" / "pruning.json").read_text())
    sim_doc = json.loads((pruned_auto / "pruning.json").read_text())
    assert "gt_cuts" not in doc and len(doc["views"]) == len(sim_doc["views"])
    # Depth through the 16-bit PNG (mm) moves points by a millimetre or so: same decisions.
    assert [(c["cut_type"], c["view"]) for c in doc["cuts"]] == [(c["cut_type"], c["view"]) for c in sim_doc["cuts"]]
    for argv in (["--images", str(tmp_path / "cap"), "--views", "2"],
                 ["--images", str(tmp_path / "cap"), "--masks", str(tmp_path / "cap" / "view_0" / "annotations.json")],
                 ["--seed", "3", "--views", "0"], ["--seed", "3", "--views", "many"]):
        assert main(["prune", *argv, "--out", str(tmp_path / "x")]) == 2, argv
        assert not (tmp_path / "x").exists()
