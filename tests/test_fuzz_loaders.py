"""Loaders of user files accept an input or refuse it with their own one-line exception, whatever the bytes.

Property-based (Hypothesis, derandomized: the same examples every run): random bytes, random JSON
values, hand-picked awkward inputs (deep nesting, huge numbers, bad UTF-8) and mutations of valid
files; ``VINEBENCH_FUZZ_SCALE=10`` tries ten times as many. Every input that once crashed a loader is
kept in ``tests/data/fuzz/loaders/`` (the file name starts with the loader's name) and replayed by
:func:`test_saved_crash_inputs_are_accepted_or_refused`.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from perception.base import CATEGORIES
from perception.io import FrameError, encode_mask, load_camera, load_coco_instances, load_frame, read_coco_instances
from pruning.policy import Policy, PolicyError, load_policy
from vinebench.approach import ApproachParams
from vinebench.errors import UsageError

DATA = Path(__file__).parent / "data"
VIEW = DATA / "view"
SAVED = DATA / "fuzz" / "loaders"

#: Examples per loader; VINEBENCH_FUZZ_SCALE=10 runs ten times as many (and as long).
SCALE = float(os.environ.get("VINEBENCH_FUZZ_SCALE", "1"))
FUZZ = settings(deadline=None, derandomize=True, max_examples=int(250 * SCALE), database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _frame_folder(camera_json: Path, work: Path) -> Path:
    """A capture folder with the test view's rgb.png and depth.png and ``camera_json``."""
    folder = work / "frame"
    folder.mkdir(exist_ok=True)
    for name in ("rgb.png", "depth.png"):
        if not (folder / name).exists():
            shutil.copy(VIEW / name, folder / name)
    shutil.copy(camera_json, folder / "camera.json")
    return folder


def _coco(path: Path, width: int | None = None, height: int | None = None) -> None:
    """load_coco_instances, and what it accepts is masks of the image's size and one-line warnings."""
    instances, warnings = load_coco_instances(path, width, height)
    assert all(isinstance(w, str) and w and "\n" not in w for w in warnings), warnings
    shapes = {i.mask.shape for i in instances}
    assert all(i.mask.dtype == bool and i.mask.any() for i in instances) and len(shapes) <= 1
    if width is not None and shapes:
        assert shapes == {(height, width)}


#: loader name (the prefix of a saved file) -> (load(path, work folder), the exception it refuses with)
LOADERS = {
    "policy": (lambda p, work: load_policy(p), PolicyError),
    "approach": (lambda p, work: ApproachParams.from_json(p), UsageError),
    "camera": (lambda p, work: load_camera(p), FrameError),
    "frame": (lambda p, work: load_frame(_frame_folder(p, work)), FrameError),
    "coco": (lambda p, work: _coco(p), FrameError),
    "coco640": (lambda p, work: _coco(p, 640, 480), FrameError),
}


def _accept_or_refuse(loader: str, path: Path, work: Path) -> None:
    """``loader`` on ``path`` returns, or raises its own exception with a one-line message."""
    load, error = LOADERS[loader]
    try:
        load(path, work)
    except error as exc:
        message = str(exc)
        assert message and "\n" not in message, f"{loader}: refusal is not one line: {message!r}"


def _run(loader: str, data: bytes, suffix: str, work: Path) -> None:
    path = work / f"input{suffix}"
    path.write_bytes(data)
    _accept_or_refuse(loader, path, work)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


# -- inputs ------------------------------------------------------------------------------------

#: Values that have broken parsers and validators before: huge and non-finite numbers, empty
#: containers, odd strings.
AWKWARD = [0, -1, 1, 2, 0.5, -0.0, 2**31, 2**63, 10**400, -10**400, 1e308, 1e-320, math.nan, math.inf, -math.inf,
           "", "0", "a\nb", "\x00", "\udcff", "é", True, False, None, [], {}, [[]], [0, 0, 0, 0]]

awkward = st.sampled_from(AWKWARD).map(copy.deepcopy)  # a fresh [] each time: mutations edit what they insert
scalars = (st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8) | awkward)
json_values = st.recursive(scalars, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                           max_leaves=12)

#: Whole files no generator reaches in a few hundred examples.
AWKWARD_FILES = [b"", b"\xff\xfe{}", b"\xef\xbb\xbf{}", "{}".encode("utf-16"), b"[" * 5000 + b"]" * 5000,
                 b'{"a":' * 3000 + b"1" + b"}" * 3000, b"1" * 5000, b'{"x": ' + b"9" * 5000 + b"}", b"NaN", b"{\x00}",
                 b"a = " + b"[" * 3000 + b"]" * 3000, b"a = " + b"9" * 5000, b"a = 1979-05-27", b"[[a]]\nb = 1",
                 b"a = {b = {c = 1}}", b"a = nan", b"a = inf", b"a = 0x7fffffffffffffffffff"]


def _dumps(value) -> bytes:
    return json.dumps(value).encode()


def _toml(value: dict) -> bytes:
    """A dict as TOML (top-level tables for dict values); None values are left out, as TOML has no null."""
    def v(x):
        if isinstance(x, bool):
            return "true" if x else "false"
        if isinstance(x, float) and not math.isfinite(x):
            return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
        if isinstance(x, (int, float)):
            return repr(x)
        if isinstance(x, str):
            return json.dumps(x)
        if isinstance(x, list):
            return "[" + ", ".join(v(i) for i in x if i is not None) + "]"
        if isinstance(x, dict):
            return "{" + ", ".join(f"{json.dumps(k)} = {v(i)}" for k, i in x.items() if i is not None) + "}"
        raise TypeError(x)

    lines = [f"{json.dumps(k)} = {v(x)}" for k, x in value.items() if x is not None and not isinstance(x, dict)]
    for k, x in value.items():
        if isinstance(x, dict):
            lines += [f"[{json.dumps(k)}]"] + [f"{json.dumps(k2)} = {v(x2)}" for k2, x2 in x.items() if x2 is not None]
    return ("\n".join(lines) + "\n").encode()


@st.composite
def mutations(draw, doc):
    """``doc`` with one to three edits anywhere below its top level (random top-level values are
    drawn apart): a value replaced, a key or item removed or added."""
    doc = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        doc = _mutate(draw, doc, top=True)
    return doc


def _mutate(draw, node, top: bool = False):
    if isinstance(node, (dict, list)) and node:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        op = draw(st.sampled_from(["descend", "descend", "descend", "remove", "add"] + ([] if top else ["replace"])))
        if op == "descend":
            k = draw(st.sampled_from(keys))
            node[k] = _mutate(draw, node[k])
            return node
        if op == "remove":
            del node[draw(st.sampled_from(keys))]
            return node
        if op == "add":
            if isinstance(node, dict):
                node[draw(st.text(max_size=8))] = draw(json_values)
            else:
                node.insert(draw(st.integers(0, len(node))), draw(json_values | st.sampled_from(node).map(copy.deepcopy)))
            return node
    if isinstance(node, str) and node and draw(st.booleans()):
        i = draw(st.integers(0, len(node) - 1))
        return node[:i] + draw(st.text(max_size=2)) + node[i + draw(st.integers(0, 2)):]
    return draw(awkward | json_values)


@st.composite
def text_edits(draw, data: bytes):
    """``data`` with one to four byte-level edits (replace, delete, insert)."""
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(b)))
        b[i:i + draw(st.integers(0, 3))] = draw(st.text(max_size=3).map(str.encode) | st.binary(max_size=3))
    return bytes(b)


def file_bytes(valid: bytes, docs) -> st.SearchStrategy[bytes]:
    """Random bytes, random JSON, awkward files, byte edits of ``valid``, and (most often) ``docs``
    (JSON-able values)."""
    docs = docs.map(_dumps)
    return st.one_of(st.binary(max_size=64), json_values.map(_dumps), st.sampled_from(AWKWARD_FILES),
                     text_edits(valid), docs, docs, docs)


# -- pruning policy ------------------------------------------------------------------------------

POLICY = Policy().to_dict()
POLICY_TOML = _toml(POLICY)


def _write(work: Path, name: str, data: bytes) -> Path:
    (work / name).write_bytes(data)
    return work / name


def test_the_valid_files_mutated_are_valid(work):
    assert load_policy(_write(work, "p.toml", POLICY_TOML)) == Policy()
    assert load_policy(_write(work, "p.json", _dumps(POLICY))) == Policy()
    assert ApproachParams.from_json(_write(work, "a.json", _dumps(APPROACH))) == ApproachParams()
    assert load_camera(_write(work, "c.json", _dumps(CAMERA))) == CAMERA
    instances, warnings = read_coco_instances(COCO_BASE, 640, 480)
    assert len(instances) == len(COCO_BASE["annotations"]) == 12 and warnings == []


@FUZZ
@given(data=file_bytes(_dumps(POLICY), mutations(POLICY)))
def test_policy_json_is_accepted_or_refused(work, data):
    _run("policy", data, ".json", work)


@FUZZ
@given(data=st.one_of(st.binary(max_size=64), st.sampled_from(AWKWARD_FILES), text_edits(POLICY_TOML),
                      *[mutations(POLICY).filter(lambda d: isinstance(d, dict)).map(_toml)] * 3))
def test_policy_toml_is_accepted_or_refused(work, data):
    _run("policy", data, ".toml", work)


# -- approach parameters -------------------------------------------------------------------------

APPROACH = ApproachParams().to_dict()


@FUZZ
@given(data=file_bytes(_dumps(APPROACH), mutations(APPROACH)))
def test_approach_params_are_accepted_or_refused(work, data):
    _run("approach", data, ".json", work)


# -- camera.json and capture folders -------------------------------------------------------------

CAMERA = json.loads((VIEW / "camera.json").read_text())


@FUZZ
@given(data=file_bytes(_dumps(CAMERA), mutations(CAMERA)))
def test_camera_json_is_accepted_or_refused(work, data):
    _run("camera", data, ".json", work)


def _scaled(T: list, s: float) -> list:
    return [[v * s if i < 3 and j < 3 else v for j, v in enumerate(row)] for i, row in enumerate(T)]


@pytest.mark.parametrize("edit,words", [
    ({"convention": "opengl"}, "convention 'opengl': expected 'opencv'"),
    ({"format": "vinebench.camera/2"}, "format 'vinebench.camera/2' is not 'vinebench.camera/1'"),
    ({"width": 0}, "width 0: expected a whole number of pixels"),
    ({"height": 480.0}, "height 480.0: expected a whole number of pixels"),
    ({"K": [[-615.0, 0.0, 319.5], [0.0, 615.0, 239.5], [0.0, 0.0, 1.0]]}, "K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]"),
    ({"K": [[615.0, 0.0, 319.5], [0.0, 615.0, 239.5], [0.0, 0.0, "1"]]}, "K must be 3x3 and world_from_camera 4x4"),
    ({"world_from_camera": _scaled(CAMERA["world_from_camera"], 1.1)}, "world_from_camera: expected a rigid transform"),
    ({"depth_scale": 0}, "depth_scale 0: expected metres per depth.png count, > 0"),
])
def test_camera_json_that_would_misplace_points_is_refused(work, edit, words):
    with pytest.raises(FrameError) as exc:
        load_camera(_write(work, "c.json", _dumps({**CAMERA, **edit})))
    assert words in str(exc.value)


@settings(FUZZ, max_examples=int(60 * SCALE))
@given(data=st.one_of(mutations(CAMERA).map(_dumps), text_edits(_dumps(CAMERA))))
def test_capture_folder_with_any_camera_json_is_accepted_or_refused(work, data):
    _run("frame", data, ".json", work)


@settings(FUZZ, max_examples=int(40 * SCALE))
@given(name=st.sampled_from(["rgb.png", "depth.png"]), data=st.data())
def test_capture_folder_with_damaged_images_is_refused(work, name, data):
    folder = work / "damaged"
    folder.mkdir(exist_ok=True)
    for n in ("rgb.png", "depth.png", "camera.json"):
        shutil.copy(VIEW / n, folder / n)
    good = (VIEW / name).read_bytes()
    cut = data.draw(st.integers(0, len(good)))
    (folder / name).write_bytes(data.draw(st.sampled_from([good[:cut], good[:cut] + bytes(64), b"\x89PNG\r\n\x1a\n"])))
    try:
        load_frame(folder)
    except FrameError as exc:
        assert "\n" not in str(exc)


# -- COCO instance masks -------------------------------------------------------------------------


def _coco_base() -> dict:
    """The test view's annotations cut to one of each category it has (no arm), in three encodings:
    compressed RLE, uncompressed RLE (list counts) and polygons."""
    import cv2
    from pycocotools import mask as mask_utils

    coco = json.loads((VIEW / "annotations.json").read_text())
    first = {}
    for a in coco["annotations"]:
        first.setdefault(a["category_id"], a)
    anns = [first[c] for c in sorted(first)]
    out = []
    for a in anns:
        m = mask_utils.decode({"size": a["segmentation"]["size"], "counts": a["segmentation"]["counts"].encode()})
        flat = m.ravel(order="F")
        edges = np.r_[0, np.flatnonzero(flat[1:] != flat[:-1]) + 1, flat.size]
        counts = ([0] if flat[0] else []) + np.diff(edges).tolist()
        out.append(a)
        out.append({**a, "id": a["id"] + 1000, "segmentation": {"size": a["segmentation"]["size"], "counts": counts}})
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        polys = [(c.reshape(-1, 2) + 0.5).ravel().tolist() for c in contours if len(c) >= 3]
        area = int(mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(polys, *m.shape))).sum())
        out.append({**a, "id": a["id"] + 2000, "segmentation": polys, "area": area})
    return {"images": coco["images"], "categories": coco["categories"] + [{"id": 6, "name": "trunk"}], "annotations": out}


COCO_BASE = _coco_base()


@st.composite
def small_coco(draw):
    """A one-image COCO file of a small image with random segmentations: polygons, RLE strings,
    RLE count lists, valid ones edited, and anything else."""
    w, h = draw(st.integers(1, 24)), draw(st.integers(1, 24))
    size = draw(st.just([h, w]) | st.lists(st.integers(-1, 30) | awkward, max_size=3) | json_values)
    coord = st.floats(-30, 60) | st.integers(-30, 60) | awkward
    mask = draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w))
    rle = encode_mask(np.array(mask, bool).reshape(h, w))
    counts_text = st.text(alphabet=[chr(c) for c in range(40, 120)], max_size=16)
    seg = draw(st.one_of(
        st.lists(st.lists(coord, max_size=12), max_size=3),
        st.lists(coord, max_size=8),
        st.fixed_dictionaries({"size": st.just(size), "counts": counts_text}),
        st.fixed_dictionaries({"size": st.just(size), "counts": st.just(rle["counts"]) | text_edits(rle["counts"].encode()).map(
            lambda b: b.decode("latin-1"))}),
        st.fixed_dictionaries({"size": st.just(size), "counts": st.lists(st.integers(-2, h * w + 2) | awkward, max_size=6)}),
        json_values))
    ann = {"id": draw(st.integers(1, 9) | scalars), "image_id": draw(st.just(1) | scalars),
           "category_id": draw(st.integers(1, 7) | scalars), "segmentation": seg}
    for key in ("area", "score", "organ_id", "node_index", "iscrowd"):
        if draw(st.booleans()):
            ann[key] = draw(st.floats(0, 600) | scalars)
    return {"images": [{"id": 1, "width": w, "height": h}], "categories": COCO_BASE["categories"], "annotations": [ann]}


@FUZZ
@given(data=st.one_of(small_coco().map(_dumps), st.binary(max_size=64), st.sampled_from(AWKWARD_FILES)))
def test_coco_masks_of_a_small_image_are_accepted_or_refused(work, data):
    _run("coco", data, ".json", work)


@settings(FUZZ, max_examples=int(150 * SCALE))
@given(data=st.one_of(json_values.map(_dumps), *[mutations(COCO_BASE).map(_dumps)] * 3))
def test_coco_masks_of_the_test_view_are_accepted_or_refused(work, data):
    _run("coco640", data, ".json", work)


# -- inputs that once crashed a loader -----------------------------------------------------------


def _saved() -> list[Path]:
    return sorted(p for p in SAVED.glob("*") if p.is_file()) if SAVED.is_dir() else []


def test_saved_crash_inputs_are_there():
    # .gitignore has data/: the folder is committed with git add -f; without it the replay below is empty.
    assert len(_saved()) >= 30, f"{SAVED}: the saved crash inputs are missing"


@pytest.mark.parametrize("path", _saved(), ids=lambda p: p.name)
def test_saved_crash_inputs_are_accepted_or_refused(path, tmp_path):
    loader = path.name.split("-", 1)[0]
    assert loader in LOADERS, f"{path.name}: name it <loader>-<what>.<ext>, loader one of {', '.join(LOADERS)}"
    _accept_or_refuse(loader, path, tmp_path)
