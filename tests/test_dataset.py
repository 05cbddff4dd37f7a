"""Contract tests of ``vinebench dataset``: layout, split by vine, COCO validity, determinism, resume."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO

from perception.base import CATEGORIES
from vinebench.cli import main
from vinebench.commands import dataset as dataset_cmd

ARGS = ["--seeds", "0:3", "--views-per-vine", "2", "--width", "320", "--height", "240"]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "tiny"
    assert main(["dataset", *ARGS, "--out", str(out)]) == 0
    return out


def test_layout_and_split_by_vine(tiny):
    meta = json.loads((tiny / "dataset.json").read_text())
    assert meta["format"] == "vinebench.dataset/1" and meta["views_per_vine"] == 2
    train, val = meta["split"]["train"], meta["split"]["val"]
    assert sorted(train + val) == [0, 1, 2] and train and val and not set(train) & set(val)
    names = {f"{s:06d}_{v:02d}" for s in range(3) for v in range(2)}
    assert {p.stem for p in (tiny / "rgb").iterdir()} == names == {p.stem for p in (tiny / "depth").iterdir()}
    assert {p.name for p in (tiny / "vines").iterdir()} == {f"{s:06d}.json" for s in range(3)}
    assert sorted(p.name for p in tiny.iterdir()) == [".vinebench", "dataset.json", "depth", "rgb", "train.json", "val.json",
                                                      "vines"]
    seen_ids = set()
    for split, seeds in (("train", train), ("val", val)):
        coco = COCO(str(tiny / f"{split}.json"))
        assert [c["name"] for c in coco.loadCats(coco.getCatIds())] == list(CATEGORIES)
        assert coco.getCatIds() == [1, 2, 3, 4, 5]
        imgs = coco.loadImgs(coco.getImgIds())
        assert {im["vine_seed"] for im in imgs} == set(seeds) and len(imgs) == 2 * len(seeds)
        assert meta["counts"][split]["images"] == len(imgs)
        assert meta["counts"][split]["annotations"] == len(coco.getAnnIds())
        for im in imgs:
            seen_ids.add(im["id"])
            assert im["file_name"] == f"rgb/{im['vine_seed']:06d}_{im['view']:02d}.png"
            rgb = cv2.imread(str(tiny / im["file_name"]))
            depth = cv2.imread(str(tiny / im["depth_file"]), cv2.IMREAD_UNCHANGED)
            assert rgb.shape == (240, 320, 3) and depth.dtype == np.uint16 and depth.shape == (240, 320)
            assert np.asarray(im["camera"]["K"]).shape == (3, 3) and im["camera"]["depth_scale"] == 0.001
            anns = coco.loadAnns(coco.getAnnIds(imgIds=[im["id"]]))
            assert anns and all(coco.annToMask(a).sum() == a["area"] > 0 for a in anns)
            assert any(a["category_id"] == 5 and a["node_index"] is not None for a in anns)
    assert len(seen_ids) == 6


def test_views_of_one_vine_differ(tiny):
    a = cv2.imread(str(tiny / "rgb" / "000000_00.png"))
    b = cv2.imread(str(tiny / "rgb" / "000000_01.png"))
    assert a.shape == b.shape and not np.array_equal(a, b)


def test_interrupted_run_resumes_to_identical_files(tiny, tmp_path, monkeypatch, capsys):
    out = tmp_path / "again"
    real = dataset_cmd._render_vine

    def stop_at_seed_2(seed, *a, **k):
        if seed == 2:
            raise KeyboardInterrupt
        return real(seed, *a, **k)

    monkeypatch.setattr(dataset_cmd, "_render_vine", stop_at_seed_2)
    assert main(["dataset", *ARGS, "--out", str(out)]) == 130
    assert not out.exists()
    monkeypatch.setattr(dataset_cmd, "_render_vine", real)
    rendered = []
    monkeypatch.setattr(dataset_cmd, "_render_vine", lambda seed, *a, **k: (rendered.append(seed), real(seed, *a, **k)))
    assert main(["dataset", *ARGS, "--out", str(out), "--resume"]) == 0
    assert rendered == [2]  # seeds 0 and 1 were kept from the interrupted run
    assert _files(out) == _files(tiny)  # same bytes as an uninterrupted run: deterministic
    assert not (tmp_path / ".again.partial").exists()


@pytest.mark.parametrize("argv, words", [
    (["--seeds", "3:3"], "--seeds 3:3"),
    (["--seeds", "0:2", "--views-per-vine", "0"], "--views-per-vine 0"),
    (["--seeds", "0:2", "--width", "8", "--height", "8"], "--width 8"),
    (["--seeds", "0:2", "--val-fraction", "1.5"], "--val-fraction"),
])
def test_bad_input_exits_2_and_writes_nothing(argv, words, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["dataset", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err
    assert list(tmp_path.iterdir()) == []


def test_split_rule_is_per_seed_and_stable():
    small = dataset_cmd.split_of(list(range(0, 50)), 0.2)
    large = dataset_cmd.split_of(list(range(0, 500)), 0.2)
    assert all(large[s] == small[s] for s in small)
    share = sum(v == "val" for v in large.values()) / len(large)
    assert 0.15 < share < 0.25
