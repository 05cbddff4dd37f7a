"""Read frames and COCO instance masks in the format ``vinebench render`` writes.

A folder holds ``rgb.png`` (8-bit RGB), ``depth.png`` (16-bit, units of
``depth_scale`` metres, 0 = no data) and ``camera.json``::

    {"format": "vinebench.camera/1", "width": W, "height": H,
     "K": [[fx,0,cx],[0,fy,cy],[0,0,1]], "depth_scale": 0.001,
     "world_from_camera": 4x4 (OpenCV camera frame), "convention": "opencv"}

A RealSense capture saved this way goes through the same pipeline as a render.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from perception.base import CATEGORIES, Frame, Instance


class FrameError(ValueError):
    """A frame folder or mask file that cannot be used; the message says which file and why."""


def read_json(path: Path, missing: str, fields: tuple[str, ...], field_hint: str = "") -> dict:
    """The JSON object in ``path``; :class:`FrameError` naming the file when it is absent
    (``missing`` says what it should be), not JSON, or lacks one of ``fields``."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FrameError(f"{path}: missing ({missing})") from None
    except json.JSONDecodeError as exc:
        raise FrameError(f"{path}: not valid JSON ({exc.msg})") from None
    for key in fields:
        if key not in data:
            raise FrameError(f"{path}: field '{key}' missing{field_hint}")
    return data


def load_camera(path: str | Path) -> dict:
    path = Path(path)
    cam = read_json(path, "camera.json with K, width, height, depth_scale, world_from_camera",
                    ("K", "width", "height", "depth_scale", "world_from_camera"))
    K = np.asarray(cam["K"], dtype=float)
    T = np.asarray(cam["world_from_camera"], dtype=float)
    if K.shape != (3, 3) or T.shape != (4, 4):
        raise FrameError(f"{path}: K must be 3x3 and world_from_camera 4x4")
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


def decode_annotation(ann: dict, height: int, width: int) -> np.ndarray:
    """A COCO annotation's segmentation (RLE or polygons) -> (H, W) bool mask."""
    seg = ann["segmentation"]
    if isinstance(seg, list):
        rles = mask_utils.frPyObjects(seg, height, width)
        rle = mask_utils.merge(rles)
    elif isinstance(seg.get("counts"), list):
        rle = mask_utils.frPyObjects(seg, height, width)
    else:
        rle = {"size": seg["size"], "counts": seg["counts"].encode() if isinstance(seg["counts"], str) else seg["counts"]}
    return mask_utils.decode(rle).astype(bool)


def encode_mask(mask: np.ndarray) -> dict:
    """(H, W) bool mask -> COCO RLE with a JSON-friendly string ``counts``."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def instances_from_coco(coco: dict, image_id: int | None = None) -> list[Instance]:
    """COCO dict (one image, or ``image_id`` of many) -> instances.

    Category names map onto :data:`CATEGORIES`; ``organ_id``/``node_index`` are kept
    when the annotations carry them (renders do; hand annotations need not).
    """
    images = coco.get("images", [])
    if not images:
        raise FrameError("annotations: no images")
    if image_id is None:
        if len(images) != 1:
            raise FrameError("annotations: several images; say which image id")
        image_id = images[0]["id"]
    img = next((im for im in images if im["id"] == image_id), None)
    if img is None:
        raise FrameError(f"annotations: no image with id {image_id}")
    names = {c["id"]: c["name"] for c in coco.get("categories", [])}
    out = []
    for ann in coco.get("annotations", []):
        if ann.get("image_id") != image_id:
            continue
        name = names.get(ann.get("category_id"))
        if name not in CATEGORIES:
            continue  # a category this pipeline does not model
        mask = decode_annotation(ann, img["height"], img["width"])
        if not mask.any():
            continue
        out.append(Instance(name, mask, float(ann.get("score", 1.0)), ann.get("organ_id"), ann.get("node_index")))
    return out
