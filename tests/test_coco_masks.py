"""COCO instance masks in (``vinebench prune --images DIR --masks FILE``): RLE and polygons give the same
pixels and the same cuts, suspect masks draw one warning line each, unusable ones one error line."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.io import FrameError, decode_annotation, encode_mask, instances_from_coco, read_coco_instances
from vinebench.cli import main

VIEW = Path(__file__).parent / "data" / "view"  # a real render: rgb.png, depth.png, camera.json, annotations.json
COCO = json.loads((VIEW / "annotations.json").read_text())
W, H = 640, 480
NAMES = {c["id"]: c["name"] for c in COCO["categories"]}


def traced_polygons(mask: np.ndarray, upsample: int = 4) -> list[list[float]]:
    """COCO polygons (pixel-corner units) of ``mask``'s outer outlines.

    cv2.findContours gives the boundary pixels' indices; on the mask upsampled ``upsample`` times, index
    i is the corner coordinate (i + 0.5) / upsample, an outline 0.5 / upsample px inside the mask's edge
    that keeps every pixel centre on its side (holes are filled: COCO polygons have none).
    """
    m = cv2.resize(mask.astype(np.uint8), None, fx=upsample, fy=upsample, interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [((c.reshape(-1, 2) + 0.5) / upsample).ravel().tolist() for c in contours if len(c) >= 3]


def index_polygons(mask: np.ndarray) -> list[list[float]]:
    """The naive conversion: cv2.findContours' boundary pixel indices taken as COCO coordinates."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [c.reshape(-1, 2).astype(float).ravel().tolist() for c in contours if len(c) >= 3]


def runs(mask: np.ndarray) -> list[int]:
    """Uncompressed COCO RLE counts: run lengths down the columns, starting with a run of 0s."""
    flat = mask.ravel(order="F")
    edges = np.r_[0, np.flatnonzero(flat[1:] != flat[:-1]) + 1, flat.size]
    return ([0] if flat[0] else []) + np.diff(edges).tolist()


def as_polygons(coco: dict, convert) -> dict:
    out = copy.deepcopy(coco)
    for a in out["annotations"]:
        a["segmentation"] = convert(decode_annotation(a, H, W))
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def ious_by_category(coco: dict, other: dict) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for a, b in zip(coco["annotations"], other["annotations"]):
        out.setdefault(NAMES[a["category_id"]], []).append(iou(decode_annotation(a, H, W), decode_annotation(b, H, W)))
    return out


# -- polygons and RLE agree ----------------------------------------------------------------------


def test_polygon_coordinates_are_pixel_corners_as_in_pycocotools():
    ann = {"id": 1, "segmentation": [[0, 0, 10, 0, 10, 10, 0, 10]]}
    mask = decode_annotation(ann, 20, 20)
    expect = np.zeros((20, 20), bool)
    expect[0:10, 0:10] = True
    assert np.array_equal(mask, expect)


def test_polygons_traced_from_the_renders_masks_give_its_pixels():
    polys = as_polygons(COCO, traced_polygons)
    by_class = ious_by_category(COCO, polys)
    # Measured: 1.000 for every instance of every class (the render has no holes in its masks).
    assert {c for c in by_class} == {"main_cordon", "spur", "cane", "node"}
    assert min(min(v) for v in by_class.values()) >= 0.99
    instances, warnings = read_coco_instances(polys, W, H)
    assert len(instances) == len(COCO["annotations"]) and warnings == []


def test_polygons_through_pixel_indices_lose_the_edge_and_their_areas_say_so():
    """Boundary pixel indices as COCO coordinates run through the edge pixels' centres, so about half
    of those pixels fall out: thin canes and buds lose a third of their mask. The stated areas (the
    true pixel counts) no longer match, and the reader says so."""
    polys = as_polygons(COCO, index_polygons)
    by_class = ious_by_category(COCO, polys)
    # Measured: cane mean 0.63 (min 0.19), node 0.57, spur 0.85, cordon 0.94.
    assert np.mean(by_class["cane"]) < 0.8 and np.mean(by_class["node"]) < 0.8
    _, warnings = read_coco_instances(polys, W, H)
    flagged = [w for w in warnings if "pixels, its area says" in w]
    assert len(flagged) > len(COCO["annotations"]) / 2


def _prune(masks: Path, out: Path) -> list[dict]:
    assert main(["prune", "--images", str(VIEW), "--masks", str(masks), "--out", str(out)]) == 0
    return json.loads((out / "pruning.json").read_text())["cuts"]


def test_pruning_on_polygons_makes_the_cuts_it_makes_on_rle(tmp_path):
    poly_file = tmp_path / "polygons.json"
    poly_file.write_text(json.dumps(as_polygons(COCO, traced_polygons)))
    rle = _prune(VIEW / "annotations.json", tmp_path / "rle")
    poly = _prune(poly_file, tmp_path / "poly")
    assert len(rle) >= 5
    assert [c["cut_type"] for c in poly] == [c["cut_type"] for c in rle]
    assert max(np.linalg.norm(np.subtract(a["position"], b["position"])) for a, b in zip(rle, poly)) < 1e-3  # [m]


def test_uncompressed_rle_gives_the_compressed_masks_pixels():
    from pycocotools import mask as mask_utils

    coco = copy.deepcopy(COCO)
    for a in coco["annotations"]:
        m = decode_annotation(a, H, W)
        seg = {"size": [H, W], "counts": runs(m)}
        assert np.array_equal(mask_utils.decode(mask_utils.frPyObjects(seg, H, W)).astype(bool), m)
        a["segmentation"] = seg
    got, warnings = read_coco_instances(coco, W, H)
    want = instances_from_coco(COCO)
    assert warnings == [] and len(got) == len(want)
    assert all(np.array_equal(g.mask, w.mask) and g.category == w.category for g, w in zip(got, want))


# -- warnings ------------------------------------------------------------------------------------

SQUARE = [2.0, 2.0, 12.0, 2.0, 12.0, 12.0, 2.0, 12.0]  # 100 px


def _one(seg, category: str = "cane", **ann) -> dict:
    cats = [{"id": i + 1, "name": n} for i, n in enumerate(["main_cordon", "arm", "spur", "cane", "node"])]
    cats.append({"id": 9, "name": "trunk"})
    cid = next(c["id"] for c in cats if c["name"] == category)
    return {"images": [{"id": 1, "width": 32, "height": 24}], "categories": cats,
            "annotations": [{"id": 12, "image_id": 1, "category_id": cid, "segmentation": seg, **ann}]}


@pytest.mark.parametrize("poly,why", [
    ([3.0, 3.0, 8.0, 8.0], "polygon 2 of 2 with 2 points dropped"),
    ([3.0, 3.0, 8.0, 3.0, 8.0], "polygon 2 of 2 with an odd number of coordinates (5) dropped"),
    ([3.0, 3.0, 6.0, 6.0, 9.0, 9.0], "polygon 2 of 2 with zero area dropped"),
    ([3.0, 3.0, 8.0, 3.0, float("nan"), 8.0], "polygon 2 of 2 with a non-finite coordinate (nan) dropped"),
    ([3.0, 3.0, 8.0, 3.0, "8", 8.0], "polygon 2 of 2 with a coordinate that is not a number ('8') dropped"),
    ([3.0, 3.0, 8.0, 3.0, 3000.0, 8.0], "polygon 2 of 2 with point (3000, 8) far outside the 32 x 24 image dropped"),
    ([], "polygon 2 of 2 with 0 points dropped"),
])
def test_degenerate_polygons_are_dropped_with_a_warning(poly, why):
    instances, warnings = read_coco_instances(_one([SQUARE, poly]), 32, 24)
    assert warnings == [f"annotation 12 (image 1, cane): {why}"]
    assert len(instances) == 1 and instances[0].mask.sum() == 100  # the good polygon stays


def test_points_a_little_outside_the_image_are_kept():
    instances, warnings = read_coco_instances(_one([[-1.0, -1.0, 33.0, -1.0, 33.0, 25.0]]), 32, 24)
    assert warnings == [] and instances[0].mask.any()


def test_area_that_disagrees_with_the_mask_is_a_warning():
    _, warnings = read_coco_instances(_one([SQUARE], area=150), 32, 24)
    assert warnings == ["annotation 12 (image 1, cane): the mask has 100 pixels, its area says 150"]
    for close in (100, 108, 92, 95.5):  # within 10 %
        assert read_coco_instances(_one([SQUARE], area=close), 32, 24)[1] == []
    small = [2.0, 2.0, 5.0, 2.0, 5.0, 5.0, 2.0, 5.0]  # 9 px: a few pixels off is not worth a word
    assert read_coco_instances(_one([small], area=13), 32, 24)[1] == []


def test_unknown_categories_are_counted_and_named():
    coco = _one([SQUARE], category="trunk")
    coco["annotations"] += [dict(coco["annotations"][0], id=13), dict(coco["annotations"][0], id=14, category_id=4),
                            dict(coco["annotations"][0], id=15, category_id=77)]
    instances, warnings = read_coco_instances(coco, 32, 24)
    assert [i.category for i in instances] == ["cane"]
    assert warnings == ["category 'trunk' (id 9) is not one of main_cordon, arm, spur, cane, node: 2 annotations dropped",
                        "category_id 77 is not in 'categories': 1 annotation dropped"]


def test_annotations_of_an_unlisted_image_are_counted():
    coco = _one([SQUARE])
    coco["annotations"].append(dict(coco["annotations"][0], id=13, image_id=2))
    assert read_coco_instances(coco, 32, 24)[1] == ["image_id 2 is not in 'images': 1 annotation dropped"]


def test_an_empty_mask_is_dropped_with_a_warning():
    empty = encode_mask(np.zeros((24, 32), bool))
    instances, warnings = read_coco_instances(_one(empty), 32, 24)
    assert instances == [] and warnings == ["annotation 12 (image 1, cane): empty mask dropped"]


# -- errors --------------------------------------------------------------------------------------

GOOD_RLE = encode_mask(np.pad(np.ones((4, 4), bool), ((2, 18), (2, 26))))


@pytest.mark.parametrize("coco,words", [
    (_one({"size": [48, 64], "counts": GOOD_RLE["counts"]}), "RLE size [48, 64] ([height, width]) does not match the image's 32 x 24"),
    (_one({"size": [24], "counts": GOOD_RLE["counts"]}), "RLE size [24]: expected [height, width]"),
    (_one({"counts": GOOD_RLE["counts"]}), "RLE segmentation needs 'size' [height, width] and 'counts'"),
    (_one({"size": [24, 32], "counts": "P"}), "RLE counts string is malformed: it ends inside a run length"),
    (_one({"size": [24, 32], "counts": "~~~~"}), "RLE counts string is malformed: character '~' at 0 is not in the RLE alphabet"),
    (_one({"size": [24, 32], "counts": "0 1"}), "RLE counts string is malformed: character ' ' at 1"),
    (_one({"size": [24, 32], "counts": "0"}), "RLE counts cover 0 pixels, the 32 x 24 image has 768"),
    (_one({"size": [24, 32], "counts": [3, 4]}), "RLE counts cover 7 pixels, the 32 x 24 image has 768"),
    (_one({"size": [24, 32], "counts": [800, -32]}), "RLE counts list holds -32: expected run lengths"),
    (_one({"size": [24, 32], "counts": 5}), "RLE counts 5: expected a compressed string or a list of run lengths"),
    (_one(7), "segmentation 7: expected RLE"),
    (_one(SQUARE), "segmentation is one flat list of numbers; COCO polygons are a list of them"),
    (_one([[[2, 2], [12, 2], [12, 12]]]), "polygon is not a list of numbers (COCO polygons are flat [x1, y1, x2, y2, ...]"),
    (_one(["2 2 12 2 12 12"]), "polygon is not a list of numbers"),
    (_one([SQUARE], area="100"), "area '100': expected a number of pixels"),
    (_one([SQUARE], score=None), "score None: expected a number"),
    (_one([SQUARE], organ_id=1.5), "organ_id 1.5: expected a whole number or null"),
])
def test_unusable_annotations_are_refused_in_one_line_naming_them(coco, words):
    with pytest.raises(FrameError) as exc:
        read_coco_instances(coco, 32, 24)
    assert str(exc.value).startswith("annotation 12 (image 1, cane): ") and words in str(exc.value)
    assert "\n" not in str(exc.value)


def test_missing_segmentation_is_refused():
    coco = _one(None)
    del coco["annotations"][0]["segmentation"]
    with pytest.raises(FrameError, match=r"^annotation 12 \(image 1, cane\): no 'segmentation'"):
        read_coco_instances(coco, 32, 24)


@pytest.mark.parametrize("edit,words", [
    (lambda c: c["images"][0].update(width=64), "image 1 is 64x24, the capture is 32x24"),
    (lambda c: c["images"].append({"id": 2, "width": 32, "height": 24}), "2 images"),
    (lambda c: c.pop("images"), "field 'images' missing"),
    (lambda c: c.update(categories={"4": "cane"}), "field 'categories' is not a list"),
    (lambda c: c["categories"].append({"id": 10}), "categories[6]: expected {\"id\": number, \"name\": string}"),
    (lambda c: c["annotations"].append(3), "annotations[1]: expected an object, got 3"),
    (lambda c: c["images"][0].update(height=2.5), "image 1: width 32, height 2.5: expected whole numbers"),
])
def test_files_that_are_not_usable_coco_are_refused(edit, words):
    coco = _one([SQUARE])
    edit(coco)
    with pytest.raises(FrameError) as exc:
        read_coco_instances(coco, 32, 24)
    assert words in str(exc.value) and "\n" not in str(exc.value)


# -- the command ---------------------------------------------------------------------------------


def test_prune_prints_each_warning_on_one_line_and_goes_on(tmp_path, capsys):
    coco = copy.deepcopy(COCO)
    coco["categories"].append({"id": 6, "name": "trunk"})
    coco["annotations"][1]["category_id"] = 6
    cane = next(a for a in coco["annotations"] if a["category_id"] == 4)
    cane["segmentation"] = traced_polygons(decode_annotation(cane, H, W)) + [[5.0, 5.0, 9.0, 9.0]]
    masks = tmp_path / "masks.json"
    masks.write_text(json.dumps(coco))
    capsys.readouterr()
    assert main(["prune", "--images", str(VIEW), "--masks", str(masks), "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err.splitlines()
    n = len(cane["segmentation"])
    assert err == [
        f"vinebench prune: warning: --masks {masks}: annotation {cane['id']} (image 1, cane): polygon {n} of {n} with 2 points dropped",
        f"vinebench prune: warning: --masks {masks}: category 'trunk' (id 6) is not one of main_cordon, arm, spur, cane, node: "
        "1 annotation dropped"]


@pytest.mark.parametrize("edit,words", [
    (lambda c: c["annotations"][3]["segmentation"].update(size=[240, 320]),
     "annotation 4 (image 1, node): RLE size [240, 320] ([height, width]) does not match the image's 640 x 480"),
    (lambda c: c["images"][0].update(width=1280, height=720), "image 1 is 1280x720, the capture is 640x480"),
])
def test_prune_refuses_unusable_masks_in_one_line(tmp_path, capsys, edit, words):
    coco = copy.deepcopy(COCO)
    edit(coco)
    masks = tmp_path / "masks.json"
    masks.write_text(json.dumps(coco))
    capsys.readouterr()
    assert main(["prune", "--images", str(VIEW), "--masks", str(masks), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == f"vinebench prune: error: --masks {masks}: {words}\n"
    assert not (tmp_path / "o").exists()
