"""Contracts of the learned organ segmenter: network shapes, training, resume, grouping, COCO evaluation, shipped weights."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from perception.base import CATEGORIES, CATEGORY_ID, Frame
from perception.io import encode_mask, load_frame
from perception.learned import data as data_mod
from perception.learned.evaluate import evaluate_results, ground_truth_as_results
from perception.learned.model import NUM_CLASSES, OFFSET_SCALE_PX, OrganNet, ModelConfig, load_weights
from perception.learned.postprocess import GroupingParams, group_instances
from perception.learned.train import TrainConfig, checkpoint_path, log_path, train
from vinebench.cli import main

TEST_VIEW = Path(__file__).parent / "data" / "view"
SMALL = ModelConfig(stem=4, widths=(8, 8, 16, 16))
#: Grouping by centre votes only (no line splitting/joining), the contract of the vote tests.
VOTES = GroupingParams(use_votes=True, split_lines=(), lines={})


def _draw_view(rng: np.random.Generator, h: int = 96, w: int = 128) -> tuple[np.ndarray, np.ndarray, list[tuple[str, np.ndarray]]]:
    """A drawn vine-like view: thick cordon, an arm, spurs, thin canes with node blobs, over a noisy far background."""
    rgb = rng.integers(90, 140, size=(h, w, 3)).astype(np.uint8)
    depth = np.full((h, w), 1.6, np.float32) + rng.normal(0, 0.01, (h, w)).astype(np.float32)
    masks: list[tuple[str, np.ndarray]] = []

    def organ(name: str, draw, colour) -> np.ndarray:
        m = np.zeros((h, w), np.uint8)
        draw(m)
        m = m.astype(bool)
        for prev_name, prev in masks:  # later organs do not overwrite earlier ones
            m &= ~prev
        rgb[m] = colour
        depth[m] = 1.0
        masks.append((name, m))
        return m

    yc = int(rng.integers(55, 70))
    organ("main_cordon", lambda m: cv2.line(m, (4, yc), (w - 5, yc), 1, 7), (120, 80, 40))
    xa = int(rng.integers(20, 40))
    organ("arm", lambda m: cv2.line(m, (xa, yc - 4), (xa + 8, yc - 18), 1, 5), (110, 75, 45))
    for x in (int(rng.integers(60, 75)), int(rng.integers(95, 110))):
        organ("spur", lambda m, x=x: cv2.line(m, (x, yc - 4), (x, yc - 10), 1, 4), (100, 70, 50))
        top = int(rng.integers(8, 20))
        organ("cane", lambda m, x=x, top=top: cv2.line(m, (x, yc - 11), (x + 6, top), 1, 2), (160, 120, 70))
        for t in (0.35, 0.7):
            yn = int(yc - 11 + t * (top - yc + 11))
            xn = int(x + t * 6)
            organ("node", lambda m, xn=xn, yn=yn: cv2.circle(m, (xn + 2, yn), 2, 1, -1), (60, 140, 60))
    return rgb, depth, masks


def _write_dataset(root: Path, seeds: range, val_seeds: range) -> Path:
    """A tiny dataset in the `vinebench dataset` layout (train.json/val.json COCO, rgb/, depth/)."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    cats = [{"id": CATEGORY_ID[c], "name": c} for c in CATEGORIES]
    ann_id = 1
    for split, rng_seeds in (("train", seeds), ("val", val_seeds)):
        coco = {"images": [], "annotations": [], "categories": cats}
        for s in rng_seeds:
            rgb, depth, masks = _draw_view(np.random.default_rng(s))
            name = f"{s:06d}_00.png"
            cv2.imwrite(str(root / "rgb" / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(root / "depth" / name), np.round(depth * 1000).astype(np.uint16))
            K = [[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]]
            coco["images"].append({"id": s, "file_name": f"rgb/{name}", "depth_file": f"depth/{name}",
                                   "height": rgb.shape[0], "width": rgb.shape[1], "vine_seed": s, "view": 0,
                                   "camera": {"K": K, "world_from_camera": np.eye(4).tolist(), "depth_scale": 0.001}})
            for cname, m in masks:
                coco["annotations"].append({"id": ann_id, "image_id": s, "category_id": CATEGORY_ID[cname],
                                            "segmentation": encode_mask(m), "area": int(m.sum()), "iscrowd": 0,
                                            "bbox": [0, 0, 1, 1]})
                ann_id += 1
        (root / f"{split}.json").write_text(json.dumps(coco))
    return root


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> Path:
    return _write_dataset(tmp_path_factory.mktemp("ds") / "data", range(0, 6), range(100, 102))


def test_forward_shapes_full_resolution():
    torch.manual_seed(0)
    y = OrganNet(SMALL).eval()(torch.zeros(2, 5, 64, 96))
    assert y.shape == (2, NUM_CLASSES + 2, 64, 96)


def test_targets_and_augmentation_shapes(tiny_dataset):
    coco = data_mod.read_split(tiny_dataset, "train")
    samples = data_mod.load_samples(tiny_dataset, coco)
    assert set(np.unique(samples[0].semantic)) == set(range(6))
    x, sem, off = data_mod.make_batch(samples, np.random.default_rng(0), 3, 64)
    assert x.shape == (3, 5, 64, 64) and sem.shape == (3, 64, 64) and off.shape == (3, 2, 64, 64)
    assert x.dtype == np.float32 and sem.dtype == np.int64
    # offsets point at the instance centroid: pixel + offset is constant within an instance
    inst = samples[0].instance
    o = data_mod.offset_targets(inst)
    vv, uu = np.nonzero(inst == inst.max())
    votes = np.stack([uu + o[0, vv, uu] * OFFSET_SCALE_PX, vv + o[1, vv, uu] * OFFSET_SCALE_PX], 1)
    assert np.ptp(votes, axis=0).max() < 1e-3
    # a crop's targets point at the whole-image centroids: every pixel of an instance votes for one point
    rng = np.random.default_rng(1)
    for _ in range(5):
        _, sem, off = data_mod.make_batch(samples[:1], rng, 1, 64)
        # recover the instance ids of the crop from the constancy of votes of the (unique) cordon
        cordon = sem[0] == 1
        vv, uu = np.nonzero(cordon)
        votes = np.stack([uu + off[0, 0, vv, uu] * OFFSET_SCALE_PX, vv + off[0, 1, vv, uu] * OFFSET_SCALE_PX], 1)
        assert len(vv) == 0 or np.ptp(votes, axis=0).max() < 1e-3
    given = np.array([[0.0, 0.0]] + [[10.0, 20.0]] * int(inst.max()))
    o = data_mod.offset_targets(inst, given)
    vv, uu = np.nonzero(inst > 0)
    assert np.allclose(uu + o[0, vv, uu] * OFFSET_SCALE_PX, 10.0, atol=1e-3)
    assert np.allclose(vv + o[1, vv, uu] * OFFSET_SCALE_PX, 20.0, atol=1e-3)


@pytest.mark.slow
def test_training_steps_lower_the_loss(tiny_dataset, tmp_path):
    cfg = TrainConfig(steps=40, batch=4, crop=64, lr=1e-2, warmup=5, log_every=5, checkpoint_every=1000)
    out = tmp_path / "w.pt"
    train(tiny_dataset, out, cfg, progress=False, model_config=SMALL)
    rows = [json.loads(ln) for ln in log_path(out).read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(5, 41, 5))
    assert rows[-1]["loss"] < 0.8 * rows[0]["loss"]
    model, meta = load_weights(out)
    assert meta["train"]["seed"] == 0 and meta["train"]["images"] == 6
    assert not checkpoint_path(out).exists()


def test_interrupted_training_resumes_to_the_same_weights(tiny_dataset, tmp_path, monkeypatch):
    cfg = TrainConfig(steps=6, batch=2, crop=64, warmup=2, log_every=1, checkpoint_every=3)
    ref = tmp_path / "ref.pt"
    train(tiny_dataset, ref, cfg, progress=False, model_config=SMALL)

    out = tmp_path / "cut.pt"
    calls = {"n": 0}
    real = data_mod.make_batch

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr("perception.learned.train.make_batch", flaky)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_dataset, out, cfg, progress=False, model_config=SMALL)
    assert checkpoint_path(out).exists() and not out.exists()
    monkeypatch.setattr("perception.learned.train.make_batch", real)
    train(tiny_dataset, out, cfg, progress=False, model_config=SMALL)
    a, b = load_weights(ref)[0].state_dict(), load_weights(out)[0].state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [json.loads(ln)["step"] for ln in log_path(out).read_text().splitlines()] == [1, 2, 3, 4, 5, 6]


def test_grouping_splits_a_component_whose_pixels_vote_for_two_centres():
    h, w = 40, 60
    probs = np.zeros((NUM_CLASSES, h, w), np.float32)
    probs[0] = 1.0
    probs[:, 18:22, 5:55] = 0.0
    probs[CATEGORIES.index("cane") + 1, 18:22, 5:55] = 0.9  # one straight bar ...
    offsets = np.zeros((2, h, w), np.float32)
    vv, uu = np.mgrid[0:h, 0:w]
    centre_u = np.where(uu < 30, 17.0, 42.0)  # ... whose halves vote for two centres
    offsets[0] = (centre_u - uu) / OFFSET_SCALE_PX
    offsets[1] = (20.0 - vv) / OFFSET_SCALE_PX
    inst = group_instances(probs, offsets, VOTES)
    assert len(inst) == 2 and all(i.category == "cane" for i in inst)
    assert sorted(int(i.mask.sum()) for i in inst) == [100, 100]
    assert all(abs(i.score - 0.9) < 1e-6 for i in inst)


def test_ground_truth_masks_as_predictions_give_ap_1(tiny_dataset):
    coco = data_mod.read_split(tiny_dataset, None)
    m = evaluate_results(coco, ground_truth_as_results(coco))
    assert m["AP"] == pytest.approx(1.0) and m["AR"] == pytest.approx(1.0) and m["AP50"] == pytest.approx(1.0)
    assert all(v["AP"] == pytest.approx(1.0) for v in m["per_class"].values())


def test_eval_seg_cli_on_saved_predictions(tiny_dataset, tmp_path):
    coco = data_mod.read_split(tiny_dataset, "val")
    preds = ground_truth_as_results(coco)
    preds = [p for p in preds if p["category_id"] != CATEGORY_ID["node"]]  # drop every node
    (tmp_path / "p.json").write_text(json.dumps(preds))
    out = tmp_path / "seg.json"
    assert main(["eval-seg", "--data", str(tiny_dataset), "--split", "val", "--predictions", str(tmp_path / "p.json"),
                 "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["per_class"]["node"]["AP"] == 0.0 and rep["per_class"]["cane"]["AP"] == pytest.approx(1.0)
    assert 0.0 < rep["AP"] < 1.0 and set(rep) >= {"AP", "AP50", "AR", "per_class"}


def test_bad_input_exits_2_naming_the_problem(tiny_dataset, tmp_path, capsys):
    assert main(["eval-seg", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "s.json")]) == 2
    assert "--data" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text(json.dumps([{"image_id": 99999, "category_id": 1, "segmentation": {}, "score": 1}]))
    assert main(["eval-seg", "--data", str(tiny_dataset), "--predictions", str(tmp_path / "bad.json"),
                 "--out", str(tmp_path / "s.json")]) == 2
    assert "image_id 99999" in capsys.readouterr().err and not (tmp_path / "s.json").exists()
    assert main(["train", "--data", str(tiny_dataset), "--out", str(tmp_path / "w.pt"), "--crop", "100"]) == 2
    assert main(["eval-seg", "--data", str(tiny_dataset), "--weights", str(tmp_path / "bad.json"),
                 "--out", str(tmp_path / "s.json")]) == 2


def test_learned_segmenter_contract(tiny_dataset, tmp_path):
    from perception.learned import LearnedSegmenter

    out = tmp_path / "w.pt"
    train(tiny_dataset, out, TrainConfig(steps=3, batch=2, crop=64, checkpoint_every=1000), progress=False,
          model_config=SMALL)
    seg = LearnedSegmenter(out)
    rgb, depth, _ = _draw_view(np.random.default_rng(7))
    frame = Frame(rgb, depth, np.eye(3), np.eye(4))
    for inst in seg.segment(frame):
        assert inst.category in CATEGORIES and inst.mask.shape == depth.shape and inst.mask.dtype == bool
        assert 0.0 <= inst.score <= 1.0 and inst.organ_id is None


def test_the_weights_metadata_sets_the_segmenters_vigor_calibration(tmp_path):
    """``mask_edge_px`` and ``vigor_doubt_m`` in a weights file's metadata replace the shipped weights'
    figures, and a pruning policy takes them from the segmenter (``Policy.for_segmenter``)."""
    from perception.learned import LearnedSegmenter
    from perception.learned.model import save_weights
    from perception.learned.segmenter import MASK_EDGE_PX, WEIGHTS_VIGOR_DOUBT_M
    from pruning.policy import Policy

    save_weights(tmp_path / "plain.pt", OrganNet(SMALL), {})
    save_weights(tmp_path / "cal.pt", OrganNet(SMALL), {"mask_edge_px": 0.5, "vigor_doubt_m": 0.0004})
    plain, cal = LearnedSegmenter(tmp_path / "plain.pt"), LearnedSegmenter(tmp_path / "cal.pt")
    assert (plain.mask_edge_px, plain.vigor_doubt_m) == (MASK_EDGE_PX, WEIGHTS_VIGOR_DOUBT_M)
    policy = Policy().for_segmenter(cal)
    assert (policy.mask_edge_px, policy.vigor_doubt_m) == (0.5, 0.0004)


def test_shipped_weights_find_the_cordon_and_most_canes_on_the_test_view():
    from perception.learned import LearnedSegmenter

    frame = load_frame(TEST_VIEW)
    coco = json.loads((TEST_VIEW / "annotations.json").read_text())
    names = {c["id"]: c["name"] for c in coco["categories"]}
    from perception.io import decode_annotation

    h, w = frame.height, frame.width
    gt = [(names[a["category_id"]], decode_annotation(a, h, w)) for a in coco["annotations"]]
    pred = LearnedSegmenter().segment(frame)

    def best_iou(name: str, m: np.ndarray) -> float:
        ious = [(p.mask & m).sum() / (p.mask | m).sum() for p in pred if p.category == name]
        return max(ious, default=0.0)

    cordon = [m for n, m in gt if n == "main_cordon"]
    assert cordon and best_iou("main_cordon", cordon[0]) > 0.5
    canes = [m for n, m in gt if n == "cane" and m.sum() >= 50]
    found = sum(best_iou("cane", m) > 0.5 for m in canes)
    assert canes and found >= 0.6 * len(canes)


def test_grouping_rejoins_an_organ_cut_in_two_by_an_occluder():
    h, w = 40, 60
    probs = np.zeros((NUM_CLASSES, h, w), np.float32)
    probs[0] = 1.0
    cane = CATEGORIES.index("cane") + 1
    for u0, u1 in ((5, 25), (35, 55)):  # two pieces of one bar, a gap where something occludes it
        probs[:, 18:22, u0:u1] = 0.0
        probs[cane, 18:22, u0:u1] = 0.8
    vv, uu = np.mgrid[0:h, 0:w]
    offsets = np.stack([(30.0 - uu) / OFFSET_SCALE_PX, (20.0 - vv) / OFFSET_SCALE_PX]).astype(np.float32)
    inst = group_instances(probs, offsets, VOTES)
    assert len(inst) == 1 and int(inst[0].mask.sum()) == 160
    assert len(group_instances(probs, np.zeros_like(offsets), VOTES)) == 2  # without votes: two components


def _cane_probs(h: int, w: int, draw) -> np.ndarray:
    m = np.zeros((h, w), np.uint8)
    draw(m)
    probs = np.zeros((NUM_CLASSES, h, w), np.float32)
    probs[0] = 1.0
    probs[:, m > 0] = 0.0
    probs[CATEGORIES.index("cane") + 1, m > 0] = 0.9
    return probs


def test_line_grouping_parts_two_crossing_canes_and_rejoins_each():
    # An X of two 4-px canes: one component, two instances, each whole but for the crossing.
    probs = _cane_probs(160, 160, lambda m: (cv2.line(m, (10, 150), (150, 10), 1, 4), cv2.line(m, (10, 10), (150, 150), 1, 4)))
    inst = group_instances(probs, np.zeros((2, 160, 160), np.float32))
    assert len(inst) == 2
    for i in inst:
        vv, uu = np.nonzero(i.mask)
        assert np.ptp(uu) > 120 and np.ptp(vv) > 120  # spans the whole diagonal, across the crossing
        assert abs(np.corrcoef(uu, vv)[0, 1]) > 0.95  # one straight line, not both


def test_line_grouping_joins_a_cane_cut_by_an_occluder_but_not_a_parallel_one():
    probs = _cane_probs(100, 200, lambda m: (cv2.line(m, (5, 30), (80, 30), 1, 4), cv2.line(m, (110, 30), (195, 30), 1, 4),
                                            cv2.line(m, (5, 70), (195, 70), 1, 4)))
    inst = group_instances(probs, np.zeros((2, 100, 200), np.float32))
    # two instances, each spanning the image (less a few low-coherence pixels at the line ends)
    assert len(inst) == 2 and all(np.ptp(np.nonzero(i.mask)[1]) > 180 for i in inst)


def test_line_grouping_gives_low_coherence_pixels_back_to_their_cane():
    # A straight 6-px cane: the structure tensor's coherence drops towards its ends (and, on a
    # network's ragged masks, along its rim); those pixels link to no neighbour and are grown back
    # onto the cane, so its mask, and the vigor measured on it, keep the cane's pixels.
    probs = _cane_probs(120, 60, lambda m: cv2.line(m, (30, 5), (30, 115), 1, 6))
    drawn = probs[CATEGORIES.index("cane") + 1] > 0
    (cane,) = group_instances(probs, np.zeros((2, 120, 60), np.float32))
    bare = GroupingParams(lines={"cane": dataclasses.replace(GroupingParams().lines["cane"], regrow_px=0)})
    (thin,) = group_instances(probs, np.zeros((2, 120, 60), np.float32), bare)
    assert not (cane.mask & ~drawn).any() and (thin.mask & ~cane.mask).sum() == 0
    assert cane.mask.sum() >= 0.98 * drawn.sum() > thin.mask.sum()


def test_fine_tuning_starts_from_the_init_weights(tiny_dataset, tmp_path):
    first = tmp_path / "a.pt"
    train(tiny_dataset, first, TrainConfig(steps=3, batch=2, crop=64, checkpoint_every=1000), progress=False,
          model_config=SMALL)
    tuned = tmp_path / "b.pt"
    train(tiny_dataset, tuned, TrainConfig(steps=1, batch=2, crop=64, lr=1e-12, checkpoint_every=1000), progress=False,
          init=first)
    (a, _), (b, meta) = load_weights(first), load_weights(tuned)
    assert b.config == SMALL and meta["train"]["init"]["file"] == "a.pt"
    for (name, pa), pb in zip(a.named_parameters(), b.parameters()):
        assert torch.allclose(pa, pb, atol=1e-6), name
