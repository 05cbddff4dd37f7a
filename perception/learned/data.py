"""Reading ``vinebench dataset`` folders for OrganNet, per-image normalization, and augmentation.

A dataset folder holds ``train.json`` / ``val.json`` (COCO; each image has ``file_name``
``rgb/...png`` and ``depth_file`` ``depth/...png`` relative to the folder, 16-bit in units
of ``camera.depth_scale`` m). The generator already randomizes lighting, textures, camera
pose, clutter and depth noise per view; :func:`augment` adds photometric jitter, depth noise
and holes, scale changes and flips on top, so the model is not fitted to one renderer look.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from perception.base import CATEGORIES
from perception.io import FrameError, decode_annotation, read_json
from perception.learned.model import OFFSET_SCALE_PX, STRIDE

SPLITS: tuple[str, ...] = ("train", "val")


@dataclass
class Sample:
    """One annotated view held in memory."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32 [m], 0 = no data
    semantic: np.ndarray  # (H, W) uint8: 0 background, 1..5 = CATEGORIES
    instance: np.ndarray  # (H, W) int32: 0 none, else 1-based annotation index within the image
    centroids: np.ndarray | None = None  # (n + 1, 2) float64 [px]: (u, v) centroid of instance k in the whole image


def read_split(data_dir: str | Path, split: str | None) -> dict:
    """COCO dict of ``split`` (``train``/``val``), or both merged when ``split`` is None.

    Raises :class:`FrameError` naming the file when it is missing or malformed, or when
    merging would make image ids ambiguous.
    """
    data_dir = Path(data_dir)
    names = SPLITS if split is None else (split,)
    if split is not None and split not in SPLITS:
        raise FrameError(f"split {split!r}: expected one of {', '.join(SPLITS)}")
    parts = []
    for name in names:
        path = data_dir / f"{name}.json"
        parts.append(read_json(path, "a folder written by `vinebench dataset` holds train.json and val.json",
                               ("images", "annotations", "categories"), " (not a COCO file)"))
    if len(parts) == 1:
        return parts[0]
    image_ids = [im["id"] for p in parts for im in p["images"]]
    if len(set(image_ids)) != len(image_ids):
        raise FrameError(f"{data_dir}: train.json and val.json share image ids; name one with --split")
    ann_ids = [a["id"] for p in parts for a in p["annotations"]]
    anns = [dict(a) for p in parts for a in p["annotations"]]
    if len(set(ann_ids)) != len(ann_ids):
        for i, a in enumerate(anns, start=1):
            a["id"] = i
    return {
        "images": [im for p in parts for im in p["images"]],
        "annotations": anns,
        "categories": parts[0]["categories"],
    }


def category_index(coco: dict) -> dict[int, int]:
    """COCO category id -> semantic class index (1..5 in :data:`CATEGORIES` order); unknown names dropped."""
    return {c["id"]: CATEGORIES.index(c["name"]) + 1 for c in coco["categories"] if c["name"] in CATEGORIES}


def load_image(data_dir: str | Path, image: dict) -> tuple[np.ndarray, np.ndarray]:
    """(rgb uint8 (H, W, 3), depth float32 [m]) of one COCO image entry of a dataset folder."""
    data_dir = Path(data_dir)
    rgb_path = data_dir / image["file_name"]
    bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FrameError(f"{rgb_path}: missing or not an image")
    if "depth_file" not in image:
        raise FrameError(f"image {image['id']}: field 'depth_file' missing (RGB-D datasets from `vinebench dataset` have it)")
    depth_path = data_dir / image["depth_file"]
    raw = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
        raise FrameError(f"{depth_path}: missing or not a 16-bit single-channel image")
    if raw.shape != bgr.shape[:2]:
        raise FrameError(f"image {image['id']}: rgb and depth sizes differ")
    scale = float(image.get("camera", {}).get("depth_scale", 0.001))
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), raw.astype(np.float32) * scale


def rasterize_targets(anns: list[dict], cat_index: dict[int, int], height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Annotations of one image -> (semantic uint8, instance int32) maps.

    Larger masks are painted first so that nodes (small, on top of canes) keep their pixels.
    """
    semantic = np.zeros((height, width), np.uint8)
    instance = np.zeros((height, width), np.int32)
    decoded = []
    for ann in anns:
        cls = cat_index.get(ann["category_id"])
        if cls is None:
            continue
        m = decode_annotation(ann, height, width)
        decoded.append((int(m.sum()), cls, m))
    decoded.sort(key=lambda t: -t[0])
    for k, (_, cls, m) in enumerate(decoded, start=1):
        semantic[m] = cls
        instance[m] = k
    return semantic, instance


def load_samples(data_dir: str | Path, coco: dict, progress: bool = False) -> list[Sample]:
    """Every image of ``coco`` with its targets, in image order."""
    from tqdm import tqdm

    cat_index = category_index(coco)
    by_image: dict[int, list[dict]] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    out = []
    for im in tqdm(coco["images"], desc="loading", unit="img", disable=not progress):
        rgb, depth = load_image(data_dir, im)
        sem, inst = rasterize_targets(by_image.get(im["id"], []), cat_index, rgb.shape[0], rgb.shape[1])
        out.append(Sample(rgb, depth, sem, inst, instance_centroids(inst)))
    return out


def normalize_input(rgb: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 + (H, W) depth [m] -> (5, H, W) float32 network input.

    RGB and depth are standardized per image (so exposure and camera distance do not matter);
    depth holes become 0 and are flagged by the fifth (validity) channel.
    """
    x = rgb.astype(np.float32) / 255.0
    x = (x - x.reshape(-1, 3).mean(0)) / (x.reshape(-1, 3).std(0) + 1e-3)
    valid = depth_m > 0
    d = np.zeros(depth_m.shape, np.float32)
    if valid.any():
        dv = depth_m[valid]
        med = float(np.median(dv))
        spread = float(np.percentile(dv, 90) - np.percentile(dv, 10)) + 1e-2
        d[valid] = np.clip((dv - med) / spread, -5.0, 5.0)
    return np.concatenate([x.transpose(2, 0, 1), d[None], valid[None].astype(np.float32)], axis=0)


def pad_to_stride(x: np.ndarray, stride: int = STRIDE) -> np.ndarray:
    """Zero-pad (C, H, W) on the bottom/right so H and W are multiples of ``stride``."""
    _, h, w = x.shape
    ph, pw = (-h) % stride, (-w) % stride
    if ph == 0 and pw == 0:
        return x
    return np.pad(x, ((0, 0), (0, ph), (0, pw)))


def instance_centroids(instance: np.ndarray) -> np.ndarray:
    """(n + 1, 2) float64: (u, v) centroid [px] of each instance id 0..n of ``instance`` (row 0 unused)."""
    h, w = instance.shape
    ids = instance.ravel()
    vv, uu = np.mgrid[0:h, 0:w]
    n = int(ids.max()) + 1
    cnt = np.bincount(ids, minlength=n).astype(np.float64)
    cnt[cnt == 0] = 1
    return np.stack([np.bincount(ids, weights=uu.ravel(), minlength=n) / cnt,
                     np.bincount(ids, weights=vv.ravel(), minlength=n) / cnt], axis=1)


def offset_targets(instance: np.ndarray, centroids: np.ndarray | None = None) -> np.ndarray:
    """(2, H, W) float32: (du, dv) from each pixel to its instance's centroid [OFFSET_SCALE_PX px]; 0 off instances.

    ``centroids`` ((n + 1, 2) (u, v) per instance id, in this map's pixel frame): where the
    centres lie, e.g. those of the whole image for a crop, so that an organ cut by the crop
    border votes where it does at inference on the whole frame; default: of ``instance`` itself.
    """
    h, w = instance.shape
    c = instance_centroids(instance) if centroids is None else centroids
    vv, uu = np.mgrid[0:h, 0:w]
    off = np.stack([c[instance, 0] - uu, c[instance, 1] - vv])
    off[:, instance == 0] = 0
    return (off / OFFSET_SCALE_PX).astype(np.float32)


def _jitter_rgb(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    x = rgb.astype(np.float32)
    gain = rng.uniform(0.6, 1.4) * rng.uniform(0.85, 1.15, size=3)
    mean = x.mean()
    x = (x - mean) * rng.uniform(0.7, 1.3) + mean  # contrast
    x = x * gain
    if rng.random() < 0.1:
        x = np.repeat(x.mean(axis=2, keepdims=True), 3, axis=2)
    x = x + rng.normal(0.0, rng.uniform(0.0, 8.0), size=x.shape)
    return np.clip(x, 0, 255).astype(np.uint8)


def _jitter_depth(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    d = depth.copy()
    valid = d > 0
    # Axial noise grows with z^2 as on a stereo sensor (RealSense D4xx).
    sigma = rng.uniform(0.0, 0.004) * d**2
    d[valid] += (rng.normal(size=d.shape) * sigma)[valid]
    h, w = d.shape
    for _ in range(int(rng.integers(0, 6))):
        hh, ww = int(rng.integers(2, max(3, h // 6))), int(rng.integers(2, max(3, w // 6)))
        y, x = int(rng.integers(0, h)), int(rng.integers(0, w))
        d[y : y + hh, x : x + ww] = 0.0
    if rng.random() < 0.5:
        d[rng.random(d.shape) < rng.uniform(0.0, 0.05)] = 0.0
    return np.where(valid, np.maximum(d, 0.0), 0.0).astype(np.float32)


def augment(sample: Sample, rng: np.random.Generator, crop: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One random training crop: (input (5, crop, crop), semantic (crop, crop) int64, offsets (2, crop, crop)).

    ``crop`` must be a multiple of the network stride. Crops are centred on a foreground pixel
    with probability 0.7 so thin organs are not drowned out by background.
    """
    rgb, depth, sem, inst = sample.rgb, sample.depth_m, sample.semantic, sample.instance
    s = float(np.exp(rng.uniform(np.log(0.7), np.log(1.4))))
    h, w = sem.shape
    # Cut the window that becomes the crop at scale s, then resize only that window: the
    # same result as resizing the whole image first at a fraction of the cost.
    win_px = min(h, w, max(1, int(round(crop / s))))
    fg = np.flatnonzero(sem)
    if fg.size and rng.random() < 0.7:
        cy, cx = divmod(int(fg[rng.integers(fg.size)]), w)
        j = win_px // 4
        y0 = int(np.clip(cy - win_px // 2 + rng.integers(-j, j + 1), 0, h - win_px))
        x0 = int(np.clip(cx - win_px // 2 + rng.integers(-j, j + 1), 0, w - win_px))
    else:
        y0, x0 = int(rng.integers(0, h - win_px + 1)), int(rng.integers(0, w - win_px + 1))
    win = (slice(y0, y0 + win_px), slice(x0, x0 + win_px))
    rgb, depth, sem, inst = rgb[win], depth[win], sem[win], inst[win]
    if win_px != crop:
        size = (crop, crop)
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_LINEAR)
        depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        sem = cv2.resize(sem, size, interpolation=cv2.INTER_NEAREST)
        inst = cv2.resize(inst, size, interpolation=cv2.INTER_NEAREST)
    # Whole-image centroids in crop pixels: crop pixel u samples image pixel x0 + (u + 0.5) / k - 0.5.
    k = crop / win_px
    cents = None
    if sample.centroids is not None:
        cents = np.stack([(sample.centroids[:, 0] - x0 + 0.5) * k - 0.5, (sample.centroids[:, 1] - y0 + 0.5) * k - 0.5], 1)
    if rng.random() < 0.5:
        rgb, depth, sem, inst = rgb[:, ::-1], depth[:, ::-1], sem[:, ::-1], inst[:, ::-1]
        if cents is not None:
            cents[:, 0] = crop - 1 - cents[:, 0]
    x = normalize_input(_jitter_rgb(np.ascontiguousarray(rgb), rng), _jitter_depth(np.ascontiguousarray(depth), rng))
    return x, sem.astype(np.int64), offset_targets(np.ascontiguousarray(inst), cents)


def make_batch(samples: list[Sample], rng: np.random.Generator, batch: int, crop: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``batch`` augmented crops from random samples, stacked: (B,5,c,c), (B,c,c), (B,2,c,c)."""
    picks = rng.integers(0, len(samples), size=batch)
    xs, ys, os_ = zip(*(augment(samples[int(i)], rng, crop) for i in picks))
    return np.stack(xs), np.stack(ys), np.stack(os_)
