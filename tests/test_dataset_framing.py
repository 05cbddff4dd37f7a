"""Contract tests of ``vinebench dataset --framing``: row views are the pruning stage's cameras, mixed alternates, determinism, resume guard."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim.camera import camera_for_vine, row_views
from sim.generator import generate
from vinebench.cli import main
from test_dataset import _files  # rootdir-relative import, as tests/test_trials_runner.py does
from vinebench.commands import dataset as dataset_cmd

ARGS = ["--seeds", "0:2", "--views-per-vine", "2", "--width", "320", "--height", "240"]


@pytest.fixture(scope="module")
def row(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "row"
    assert main(["dataset", *ARGS, "--framing", "row", "--out", str(out)]) == 0
    return out


def _images(root: Path) -> list[dict]:
    return [im for s in ("train", "val") for im in json.loads((root / f"{s}.json").read_text())["images"]]


def test_row_framing_uses_the_row_view_cameras(row):
    meta = json.loads((row / "dataset.json").read_text())
    assert meta["framing"] == "row"
    for im in _images(row):
        vine = generate(im["vine_seed"])
        exact = row_views(vine, None, 320, 240)
        pose = np.asarray(im["camera"]["world_from_camera"])
        # Jittered pose: within a few cm of row position view mod n, not of the whole-vine camera.
        want = exact[im["view"] % len(exact)].world_from_camera[:3, 3]
        whole = camera_for_vine(vine, None, 320, 240).world_from_camera[:3, 3]
        assert np.linalg.norm(pose[:3, 3] - want) < 0.1 < np.linalg.norm(pose[:3, 3] - whole)


def test_mixed_framing_alternates_whole_and_row_views():
    vine = generate(3)
    rng = lambda v: dataset_cmd.view_rngs(3, v)  # noqa: E731
    cams = [dataset_cmd.view_camera(vine, "mixed", v, rng(v), 320, 240) for v in range(4)]
    whole = dataset_cmd.view_camera(vine, "whole", 0, rng(0), 320, 240)
    rows = row_views(vine, rng(1), 320, 240)
    assert np.array_equal(cams[0].world_from_camera, whole.world_from_camera)
    assert np.array_equal(cams[1].world_from_camera, rows[0].world_from_camera)
    assert np.array_equal(cams[3].world_from_camera, row_views(vine, rng(3), 320, 240)[1 % len(rows)].world_from_camera)


def test_row_framing_is_byte_identical_on_rerun_and_resume_refuses_other_framing(row, tmp_path, capsys):
    again = tmp_path / "again"
    assert main(["dataset", *ARGS, "--framing", "row", "--out", str(again)]) == 0
    assert _files(again) == _files(row)
    staging = tmp_path / ".other.partial"
    staging.mkdir()
    (staging / "params.json").write_text(json.dumps({"framing": "whole"}))
    assert main(["dataset", *ARGS, "--framing", "row", "--out", str(tmp_path / "other"), "--resume"]) == 2
    assert "--resume" in capsys.readouterr().err and not (tmp_path / "other").exists()


def test_unknown_framing_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["dataset", *ARGS, "--framing", "far", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and not (tmp_path / "x").exists()


def test_dataset_defaults_to_the_row_views_pruning_uses():
    from vinebench.cli import build_parser

    args = build_parser().parse_args(["dataset", "--seeds", "0:1", "--out", "x"])
    assert args.framing == "row"
    args = build_parser().parse_args(["eval-seg", "--data", "d", "--out", "x.json"])
    assert args.framing == "row"


def test_eval_seg_scores_the_row_views_unless_told_and_says_why_when_there_are_none(tmp_path):
    from vinebench.commands.eval_seg import select_framing
    from vinebench.errors import UsageError

    coco = {"images": [{"id": 1, "view": 0, "framing": "whole"}, {"id": 2, "view": 1, "framing": "row"},
                       {"id": 3, "view": 0}],
            "annotations": [{"id": 1, "image_id": 1}, {"id": 2, "image_id": 2}, {"id": 3, "image_id": 3}],
            "categories": []}
    (tmp_path / "dataset.json").write_text(json.dumps({"framing": "mixed"}))  # image 3: view 0 of mixed = whole
    row = select_framing(coco, tmp_path, "row")
    assert [im["id"] for im in row["images"]] == [2] and [a["image_id"] for a in row["annotations"]] == [2]
    assert [im["id"] for im in select_framing(coco, tmp_path, "whole")["images"]] == [1, 3]
    assert select_framing(coco, tmp_path, "all") is coco
    whole_only = {**coco, "images": [coco["images"][0]], "annotations": [coco["annotations"][0]]}
    with pytest.raises(UsageError, match=r"no row views \(the folder has: whole\); pass --framing whole or all"):
        select_framing(whole_only, tmp_path, "row")
