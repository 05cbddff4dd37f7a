"""Read frames and COCO instance masks in the format ``vinebench render`` writes.

A folder holds ``rgb.png`` (8-bit RGB), ``depth.png`` (16-bit, units of
``depth_scale`` metres, 0 = no data) and ``camera.json``::

    {"format": "vinebench.camera/1", "width": W, "height": H,
     "K": [[fx,0,cx],[0,fy,cy],[0,0,1]], "depth_scale": 0.001,
     "world_from_camera": 4x4 (OpenCV camera frame), "convention": "opencv"}

A RealSense capture saved this way goes through the same pipeline as a render. COCO instance
masks (RLE or polygons) are read and checked by :func:`read_coco_instances` (docs/pruning.md,
"Mask file").
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from perception.base import CATEGORIES, Frame, Instance
from vbcommon.files import InputError, read_json_file


class FrameError(ValueError):
    """A frame folder or mask file that cannot be used; the message says which file and why."""


CAMERA_FORMAT = "vinebench.camera/1"
#: Largest image side [px] a camera or mask file may state.
MAX_IMAGE_SIDE_PX = 16384


def read_json(path: Path, missing: str, fields: tuple[str, ...], field_hint: str = "") -> dict:
    """The JSON object in ``path``; :class:`FrameError` naming the file when it is absent
    (``missing`` says what it should be), unreadable, not UTF-8 JSON, not an object, or lacks one
    of ``fields``."""
    try:
        data = read_json_file(path)
    except InputError as exc:
        raise FrameError(f"{path}: missing ({missing})" if exc.missing else f"{path}: {exc}") from None
    if not isinstance(data, dict):
        raise FrameError(f"{path}: expected a JSON object, got {type(data).__name__}")
    for key in fields:
        if key not in data:
            raise FrameError(f"{path}: field '{key}' missing{field_hint}")
    return data


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_finite(v: Any) -> bool:
    """``v`` is a number (not a bool) within floating-point range and finite."""
    try:
        return _is_number(v) and math.isfinite(v)
    except OverflowError:  # an int beyond float range
        return False


def _is_whole(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _show(v: Any, limit: int = 40) -> str:
    """``repr(v)`` on one line, cut to ``limit`` characters."""
    try:
        text = repr(v)
    except (ValueError, RecursionError):  # an int past str()'s digit limit, a structure nested too deep
        text = f"<{type(v).__name__}>"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _matrix(value: Any, rows: int, cols: int) -> np.ndarray | None:
    """``value`` as a (rows, cols) float array if it is a list of lists of finite numbers, else None."""
    if not (isinstance(value, list) and len(value) == rows
            and all(isinstance(r, list) and len(r) == cols and all(_is_number(x) for x in r) for r in value)):
        return None
    try:
        m = np.array(value, dtype=float)
    except OverflowError:  # an int beyond float range
        return None
    return m if np.isfinite(m).all() else None


def load_camera(path: str | Path) -> dict:
    """``camera.json`` (format above), checked: whole-pixel size, K a pinhole matrix with fx, fy > 0,
    ``world_from_camera`` a rigid transform, ``depth_scale`` > 0 m; :class:`FrameError` otherwise."""
    path = Path(path)
    cam = read_json(path, "camera.json with K, width, height, depth_scale, world_from_camera",
                    ("K", "width", "height", "depth_scale", "world_from_camera"))
    if cam.get("format", CAMERA_FORMAT) != CAMERA_FORMAT:
        raise FrameError(f"{path}: format {_show(cam['format'])} is not '{CAMERA_FORMAT}'")
    if cam.get("convention", "opencv") != "opencv":
        raise FrameError(f"{path}: convention {_show(cam['convention'])}: expected 'opencv' (x right, y down, z forward)")
    for key in ("width", "height"):
        if not _is_whole(cam[key]) or not 1 <= cam[key] <= MAX_IMAGE_SIDE_PX:
            raise FrameError(f"{path}: {key} {_show(cam[key])}: expected a whole number of pixels from 1 to {MAX_IMAGE_SIDE_PX}")
    K = _matrix(cam["K"], 3, 3)
    T = _matrix(cam["world_from_camera"], 4, 4)
    if K is None or T is None:
        raise FrameError(f"{path}: K must be 3x3 and world_from_camera 4x4, of finite numbers")
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[1:, 0], 0) and np.allclose(K[2], [0, 0, 1])):
        raise FrameError(f"{path}: K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 (px)")
    R = T[:3, :3]
    if not (np.allclose(T[3], [0, 0, 0, 1]) and np.allclose(R @ R.T, np.eye(3), atol=1e-3) and np.linalg.det(R) > 0):
        raise FrameError(f"{path}: world_from_camera: expected a rigid transform (rotation, translation in m; last row 0 0 0 1)")
    scale = cam["depth_scale"]
    if not (_is_finite(scale) and scale > 0):
        raise FrameError(f"{path}: depth_scale {_show(scale)}: expected metres per depth.png count, > 0 (e.g. 0.001)")
    return cam


def load_frame(folder: str | Path) -> Frame:
    """Load ``rgb.png``, ``depth.png`` and ``camera.json`` from ``folder``."""
    folder = Path(folder)
    cam = load_camera(folder / "camera.json")
    bgr = cv2.imread(str(folder / "rgb.png"), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FrameError(f"{folder / 'rgb.png'}: missing or not an image")
    depth_raw = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED)
    if depth_raw is None:
        raise FrameError(f"{folder / 'depth.png'}: missing or not an image")
    if depth_raw.ndim != 2 or depth_raw.dtype != np.uint16:
        raise FrameError(f"{folder / 'depth.png'}: expected a 16-bit single-channel image")
    h, w = depth_raw.shape
    if bgr.shape[:2] != (h, w) or (cam["width"], cam["height"]) != (w, h):
        raise FrameError(f"{folder}: rgb.png, depth.png and camera.json disagree on the image size")
    depth_m = depth_raw.astype(np.float32) * float(cam["depth_scale"])
    return Frame(
        rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
        depth_m=depth_m,
        K=np.asarray(cam["K"], dtype=float),
        world_from_camera=np.asarray(cam["world_from_camera"], dtype=float),
    )


# -- COCO instance masks ---------------------------------------------------------------------------
#
# Segmentations are RLE ({"size": [H, W], "counts": "<compressed string>" or [run, run, ...]}) or
# polygons ([[x1, y1, x2, y2, ...], ...], merged). Polygons are rasterized by pycocotools
# (frPyObjects), which takes coordinates in pixel-corner units: pixel (col u, row v) covers
# [u, u + 1] x [v, v + 1] and is in the mask when its centre (u + 0.5, v + 0.5) lies inside, so
# [0, 0, 10, 0, 10, 10, 0, 10] is exactly the 100 pixels of columns and rows 0-9. CVAT and
# Label Studio export polygons in these units. An outline through boundary pixel *indices*
# (cv2.findContours) runs along the boundary pixels' top-left edges, or through their centres if
# shifted by +0.5, and encloses one pixel less across either way (a 3 px cane keeps 2).
# Everything pycocotools would be handed is checked first: it reads past the end of a malformed RLE
# string, leaves pixels uninitialized when the runs fall short of H x W, and allocates by the extent of
# a polygon (a vertex at 1e300 crashes the process).

#: A decoded mask whose pixel count differs from the annotation's ``area`` by more than this fraction
#: and more than :data:`AREA_TOL_PX` draws a warning (a rasterized polygon's count differs from its
#: area by a fraction of a pixel per pixel of outline, so a few pixels on a small node).
AREA_TOL_FRACTION = 0.10
AREA_TOL_PX = 5
#: A polygon with a vertex more than this fraction of the image's width (x) or height (y) outside the
#: image is dropped: its coordinates belong to another image, scale or unit.
POLYGON_OUTSIDE_FRACTION = 0.10


def _rle_runs(counts: str) -> list[int]:
    """Run lengths of a compressed COCO RLE ``counts`` string (pycocotools' rleFrString: 5 bits a
    character from '0', a continuation bit, sign-extended deltas from the run two back);
    ValueError naming the fault."""
    runs: list[int] = []
    p, n = 0, len(counts)
    while p < n:
        x = k = 0
        while True:
            if p >= n:
                raise ValueError("it ends inside a run length")
            c = ord(counts[p]) - 48
            if not 0 <= c < 64:
                raise ValueError(f"character {counts[p]!r} at {p} is not in the RLE alphabet ('0' to 'o')")
            x |= (c & 0x1F) << (5 * k)
            p, k = p + 1, k + 1
            if not c & 0x20:
                if c & 0x10:
                    x |= -1 << (5 * k)
                break
            if k > 7:
                raise ValueError(f"a run length at {p - k} is over 7 characters long")
        if len(runs) > 2:
            x += runs[-2]
        if x < 0:
            raise ValueError(f"run {len(runs)} is negative ({x})")
        runs.append(x)
    return runs


def _decode_rle(seg: dict, height: int, width: int, where: str) -> np.ndarray:
    if "counts" not in seg or "size" not in seg:
        raise FrameError(f"{where}: RLE segmentation needs 'size' [height, width] and 'counts'")
    size, counts = seg["size"], seg["counts"]
    if not (isinstance(size, list) and len(size) == 2 and all(_is_whole(v) for v in size)):
        raise FrameError(f"{where}: RLE size {_show(size)}: expected [height, width] in pixels")
    if size != [height, width]:
        raise FrameError(f"{where}: RLE size {size} ([height, width]) does not match the image's {width} x {height}")
    if isinstance(counts, str):
        try:
            runs = _rle_runs(counts)
        except ValueError as exc:
            raise FrameError(f"{where}: RLE counts string is malformed: {exc}") from None
        rle = {"size": size, "counts": counts.encode("ascii")}
    elif isinstance(counts, list):
        if not all(_is_whole(v) and v >= 0 for v in counts):
            bad = next(v for v in counts if not (_is_whole(v) and v >= 0))
            raise FrameError(f"{where}: RLE counts list holds {_show(bad)}: expected run lengths (whole numbers >= 0)")
        runs = counts
        rle = None
    else:
        raise FrameError(f"{where}: RLE counts {_show(counts)}: expected a compressed string or a list of run lengths")
    total = sum(runs)
    if total != height * width:
        raise FrameError(f"{where}: RLE counts cover {total} pixels, the {width} x {height} image has {height * width}")
    if rle is None:
        rle = mask_utils.frPyObjects({"size": size, "counts": [int(v) for v in runs]}, height, width)
    return mask_utils.decode(rle).astype(bool)


def _polygon_fault(poly: list, height: int, width: int) -> str | None:
    """Why ``poly`` (a list with at least one number) cannot be rasterized, or None."""
    bad = [v for v in poly if not _is_number(v)]
    if bad:
        return f"with a coordinate that is not a number ({_show(bad[0])})"
    try:
        xy = np.array(poly, dtype=float)
    except OverflowError:
        return "with a coordinate beyond floating-point range"
    if not np.isfinite(xy).all():
        return f"with a non-finite coordinate ({_show(float(xy[~np.isfinite(xy)][0]))})"
    if len(xy) % 2:
        return f"with an odd number of coordinates ({len(xy)})"
    if len(xy) < 6:
        return f"with {len(xy) // 2} point{'s' if len(xy) != 2 else ''}"
    x, y = xy[0::2], xy[1::2]
    mx, my = POLYGON_OUTSIDE_FRACTION * width, POLYGON_OUTSIDE_FRACTION * height
    out = (x < -mx) | (x > width + mx) | (y < -my) | (y > height + my)
    if out.any():
        i = int(np.argmax(out))
        return f"with point ({x[i]:g}, {y[i]:g}) far outside the {width} x {height} image"
    if abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) < 1e-9:
        return "with zero area"
    return None


def _decode_polygons(seg: list, height: int, width: int, where: str, warnings: list[str]) -> np.ndarray:
    if seg and all(_is_number(v) for v in seg):
        raise FrameError(f"{where}: segmentation is one flat list of numbers; COCO polygons are a list of them, "
                         "[[x1, y1, x2, y2, ...]]")
    rles = []
    for k, poly in enumerate(seg):
        name = f"polygon {k + 1} of {len(seg)}" if len(seg) > 1 else "polygon"
        if not isinstance(poly, list) or (poly and not any(_is_number(v) for v in poly)):
            pairs = isinstance(poly, list) and all(isinstance(v, list) for v in poly)
            raise FrameError(f"{where}: {name} is not a list of numbers"
                             + (" (COCO polygons are flat [x1, y1, x2, y2, ...], not [[x, y], ...])" if pairs else ""))
        fault = _polygon_fault(poly, height, width) if poly else "with 0 points"
        if fault is not None:
            warnings.append(f"{where}: {name} {fault} dropped")
            continue
        rles.append(mask_utils.frPyObjects([[float(v) for v in poly]], height, width)[0])
    if not rles:
        return np.zeros((height, width), bool)
    return mask_utils.decode(mask_utils.merge(rles)).astype(bool)


def _decode(ann: dict, height: int, width: int, where: str, warnings: list[str]) -> np.ndarray:
    if "segmentation" not in ann:
        raise FrameError(f"{where}: no 'segmentation' (RLE or polygons)")
    seg = ann["segmentation"]
    if isinstance(seg, dict):
        return _decode_rle(seg, height, width, where)
    if isinstance(seg, list):
        return _decode_polygons(seg, height, width, where, warnings)
    raise FrameError(f"{where}: segmentation {_show(seg)}: expected RLE {{\"size\": [H, W], \"counts\": ...}} "
                     "or a list of polygons")


def decode_annotation(ann: dict, height: int, width: int) -> np.ndarray:
    """A COCO annotation's segmentation (RLE or polygons) -> (H, W) bool mask; unusable polygons are
    left out (:func:`read_coco_instances` says which). :class:`FrameError` when it cannot be decoded."""
    return _decode(ann, height, width, f"annotation {_show(ann.get('id'))}", [])


def encode_mask(mask: np.ndarray) -> dict:
    """(H, W) bool mask -> COCO RLE with a JSON-friendly string ``counts``."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def _objects(coco: dict, key: str) -> list[dict]:
    items = coco.get(key)
    if not isinstance(items, list):
        raise FrameError(f"field '{key}' {'missing' if key not in coco else 'is not a list'} (COCO: images, annotations, categories)")
    for k, item in enumerate(items):
        if not isinstance(item, dict):
            raise FrameError(f"{key}[{k}]: expected an object, got {_show(item)}")
    return items


def _key(v: Any) -> Any:
    """``v`` if it can be a dict key for an id (number or string), else None."""
    return v if isinstance(v, (int, float, str)) and not isinstance(v, bool) else None


def read_coco_instances(coco: Any, width: int | None = None, height: int | None = None,
                        image_id: Any = None) -> tuple[list[Instance], list[str]]:
    """COCO dict (one image, or ``image_id`` of several) -> (instances, warnings).

    ``width``/``height`` [px], when given, are the capture's: the image must have that size.
    Category names map onto :data:`CATEGORIES`; ``organ_id``/``node_index`` are kept when the
    annotations carry them (renders do; hand annotations need not). Input that cannot be used raises
    :class:`FrameError` with one line naming the annotation; what is usable but suspect is kept or
    dropped and said in ``warnings``, one line each: polygons dropped (fewer than 3 points, an odd
    number of coordinates, zero area, a coordinate that is not a finite number or lies far outside the
    image), a mask whose pixel count disagrees with its ``area``, empty masks (dropped), categories
    not in :data:`CATEGORIES` and annotations of no listed image (dropped, counted).
    """
    if not isinstance(coco, dict):
        raise FrameError(f"expected a COCO object with images, annotations and categories, got {_show(coco)}")
    images = _objects(coco, "images")
    if not images:
        raise FrameError("no images (field 'images' lists the annotated image)")
    if any("id" not in im for im in images):
        raise FrameError(f"images[{next(k for k, im in enumerate(images) if 'id' not in im)}]: no 'id'")
    if image_id is None:
        if len(images) != 1:
            raise FrameError(f"{len(images)} images; a capture's masks are of one image (or say which image id)")
        image_id = images[0]["id"]
    img = next((im for im in images if im["id"] == image_id), None)
    if img is None:
        raise FrameError(f"no image with id {_show(image_id)}")
    iw, ih = img.get("width"), img.get("height")
    if not (_is_whole(iw) and _is_whole(ih) and 1 <= iw <= MAX_IMAGE_SIDE_PX and 1 <= ih <= MAX_IMAGE_SIDE_PX):
        raise FrameError(f"image {_show(image_id)}: width {_show(iw)}, height {_show(ih)}: expected whole numbers of "
                         f"pixels from 1 to {MAX_IMAGE_SIDE_PX}")
    if width is not None and (iw, ih) != (width, height):
        raise FrameError(f"image {_show(image_id)} is {iw}x{ih}, the capture is {width}x{height}")
    names: dict[Any, str] = {}
    for k, c in enumerate(_objects(coco, "categories")):
        if _key(c.get("id")) is None or not isinstance(c.get("name"), str):
            raise FrameError(f"categories[{k}]: expected {{\"id\": number, \"name\": string}}, got {_show(c)}")
        names.setdefault(c["id"], c["name"])
    warnings: list[str] = []
    # Annotations dropped whole, counted: of a category not modelled here (by its id), of a category id
    # not in 'categories', of an image id not in 'images' (by what they say).
    other_category: dict[Any, int] = {}
    unlisted_category: dict[str, int] = {}
    unlisted_image: dict[str, int] = {}
    out = []
    for k, ann in enumerate(_objects(coco, "annotations")):
        if ann.get("image_id") != image_id:
            if not any(ann.get("image_id") == im["id"] for im in images):
                said = _show(ann.get("image_id"))
                unlisted_image[said] = unlisted_image.get(said, 0) + 1
            continue
        cid = _key(ann.get("category_id"))
        if cid is None or cid not in names:
            said = _show(ann.get("category_id"))
            unlisted_category[said] = unlisted_category.get(said, 0) + 1
            continue
        name = names[cid]
        if name not in CATEGORIES:
            other_category[cid] = other_category.get(cid, 0) + 1
            continue
        where = f"annotation {_show(ann['id']) if 'id' in ann else f'#{k}'} (image {_show(image_id)}, {name})"
        mask = _decode(ann, ih, iw, where, warnings)
        area = ann.get("area")
        if area is not None and not (_is_finite(area) and area >= 0):
            raise FrameError(f"{where}: area {_show(area)}: expected a number of pixels")
        score = ann.get("score", 1.0)
        if not _is_finite(score):
            raise FrameError(f"{where}: score {_show(score)}: expected a number (confidence, 0-1)")
        for field in ("organ_id", "node_index"):
            if ann.get(field) is not None and not _is_whole(ann[field]):
                raise FrameError(f"{where}: {field} {_show(ann[field])}: expected a whole number or null")
        n = int(mask.sum())
        if n == 0:
            warnings.append(f"{where}: empty mask dropped")
            continue
        if area is not None and abs(n - area) > max(AREA_TOL_FRACTION * area, AREA_TOL_PX):
            warnings.append(f"{where}: the mask has {n} pixels, its area says {area:g}")
        out.append(Instance(name, mask, float(score), ann.get("organ_id"), ann.get("node_index")))

    def count(n: int) -> str:
        return f"{n} annotation{'s' if n != 1 else ''} dropped"

    warnings += [f"category {_show(names[cid])} (id {_show(cid)}) is not one of {', '.join(CATEGORIES)}: {count(n)}"
                 for cid, n in other_category.items()]
    warnings += [f"category_id {said} is not in 'categories': {count(n)}" for said, n in unlisted_category.items()]
    warnings += [f"image_id {said} is not in 'images': {count(n)}" for said, n in unlisted_image.items()]
    return out, warnings


def instances_from_coco(coco: dict, image_id: int | None = None) -> list[Instance]:
    """The instances of :func:`read_coco_instances`, its warnings left out (the renderer's own
    annotations, which have none)."""
    return read_coco_instances(coco, image_id=image_id)[0]


def load_coco_instances(path: str | Path, width: int | None = None, height: int | None = None,
                        image_id: Any = None) -> tuple[list[Instance], list[str]]:
    """:func:`read_coco_instances` of the COCO file ``path``; errors name the file."""
    path = Path(path)
    coco = read_json(path, "COCO instance masks: images, annotations, categories", ())
    try:
        return read_coco_instances(coco, width, height, image_id)
    except FrameError as exc:
        raise FrameError(f"{path}: {exc}") from None
