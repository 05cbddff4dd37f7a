"""``vinebench dataset --seeds A:B --out DIR [--views-per-vine K] [--framing whole|row|mixed] [--sides one|both]``: a COCO instance dataset of rendered vines.

Seeds A..B-1 give the vines; each gets K views that differ in camera jitter,
lighting, camera response and depth noise (domain randomization; the vine's
scene draws its own clutter and textures). ``--framing row`` (default) uses the
close views along the row that pruning takes (``sim.camera.row_views``), view k
at row position k mod n; ``whole`` frames the whole vine
(``sim.camera.camera_for_vine``); ``mixed`` alternates the two. ``--sides both`` takes the row views
from both sides of the row (the y > 0 side's looking towards -y). Split by vine into train/val. Layout
and split rule: docs/dataset.md.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from perception.base import CATEGORIES
from vinebench.commands.render import add_size_args, check_size_args
from vbcommon.files import InputError, read_json_file
from vinebench.errors import UsageError
from vinebench.io import add_force, check_output_dir, output_dir, parse_seed_range, write_json

FORMAT = "vinebench.dataset/1"
FRAMINGS: tuple[str, ...] = ("whole", "row", "mixed")
#: The framing pruning and the shipped weights use (``sim.camera.row_views``).
DEFAULT_FRAMING = "row"


def view_framing(framing: str, view: int) -> str:
    """``whole`` or ``row``: the framing of view ``view`` of a dataset rendered with ``framing``."""
    if framing == "mixed":
        return "whole" if view % 2 == 0 else "row"
    return framing


def split_of(seeds: list[int], val_fraction: float) -> dict[int, str]:
    """Seed -> "train" | "val": val when sha256("vinebench.split/<seed>") as a fraction of 2**64 is below
    ``val_fraction`` (stable when the seed range grows). With 2+ seeds and ``val_fraction`` > 0 neither
    side is left empty: the lowest-hash seed moves to val, or the highest to train.
    """
    def h(s: int) -> float:
        return int(hashlib.sha256(f"vinebench.split/{s}".encode()).hexdigest()[:16], 16) / 2.0**64

    split = {s: ("val" if h(s) < val_fraction else "train") for s in seeds}
    if len(seeds) >= 2 and val_fraction > 0:
        if "val" not in split.values():
            split[min(seeds, key=h)] = "val"
        if "train" not in split.values():
            split[max(seeds, key=h)] = "train"
    return split


def view_name(seed: int, view: int) -> str:
    return f"{seed:06d}_{view:02d}"


def view_rngs(seed: int, view: int) -> np.random.Generator:
    """The generator of one view, from (seed, view) alone: views can be rendered in any order or resumed."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1, view)))


def scene_rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0,)))


def add_parser(sub) -> None:
    p = sub.add_parser("dataset", help="render a COCO instance-segmentation dataset (train/val split by vine)",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("--seeds", required=True, help="A:B renders seeds A to B-1")
    p.add_argument("--out", type=Path, required=True,
                   help="output folder, written atomically; an existing one is replaced only if vinebench wrote it")
    add_force(p)
    p.add_argument("--views-per-vine", type=int, default=1, metavar="K", help="views per vine, 1 to 99 (default 1)")
    add_size_args(p)
    p.add_argument("--framing", choices=FRAMINGS, default=DEFAULT_FRAMING,
                   help="close row views as pruning takes them (default), whole-vine views, or both alternating")
    p.add_argument("--val-fraction", type=float, default=0.2, help="share of vines in val, in [0, 1) (default 0.2)")
    p.add_argument("--no-noise", action="store_true", help="exact depth rounded to mm")
    p.add_argument("--sides", choices=("one", "both"), default="one",
                   help="row views from the y < 0 side of the row (one, default) or from both sides")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run of the same command (kept in .DIR.partial beside --out)")
    p.set_defaults(func=run)


def _params(args: argparse.Namespace, seeds: range, width: int, height: int) -> dict[str, Any]:
    return {"seeds": [seeds.start, seeds.stop], "views_per_vine": args.views_per_vine, "width": width,
            "height": height, "noise": not args.no_noise, "val_fraction": args.val_fraction,
            "framing": args.framing, **({"sides": args.sides} if args.sides != "one" else {})}


def _staging(args: argparse.Namespace, params: dict[str, Any]) -> Path:
    staging = args.out.parent / f".{args.out.name}.partial"
    if staging.exists() and args.resume:
        try:
            old = read_json_file(staging / "params.json")
        except InputError:
            old = None
        if old != params:
            raise UsageError(f"--resume: {staging} was started with other options ({old}); rerun without --resume")
        return staging
    if staging.exists():
        shutil.rmtree(staging)
    for d in ("rgb", "depth", "vines", "ann"):
        (staging / d).mkdir(parents=True)
    write_json(staging / "params.json", params)
    return staging


def view_camera(vine, framing: str, view: int, rng: np.random.Generator, width: int, height: int,
                sides: str = "one"):
    """Camera of view ``view`` (0-based) of ``vine`` under ``framing``, jittered from ``rng``.

    ``row``: position ``view mod n`` of the n row views (``sim.camera.row_views`` with ``sides``), so
    K >= n views cover the whole cordon; ``mixed``: even views whole-vine, odd views row view
    ``view // 2 mod n``.
    """
    from sim.camera import camera_for_vine, row_views

    if view_framing(framing, view) == "whole":
        return camera_for_vine(vine, rng, width, height)
    k = view if framing == "row" else view // 2
    cams = row_views(vine, rng, width, height, sides=sides)
    return cams[k % len(cams)]


def _render_vine(seed: int, views: list[int], staging: Path, width: int, height: int, noise: bool, bar,
                 framing: str = "whole", sides: str = "one") -> None:
    import cv2
    import mujoco

    from sim.camera import camera_side
    from sim.generator import generate
    from sim.render import SceneRenderer, depth_png
    from sim.scene import build_scene
    from sim.spec import save_spec

    vine = generate(seed)
    save_spec(vine, staging / "vines" / f"{seed:06d}.json")
    scene = build_scene(vine, scene_rng(seed))
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    with SceneRenderer(scene.model, width, height) as renderer:
        for view in views:
            name = view_name(seed, view)
            rng = view_rngs(seed, view)
            camera = view_camera(vine, framing, view, rng, width, height, sides)
            res = renderer.render(data, camera, vine, rng, noise, randomize_lighting=True)
            cv2.imwrite(str(staging / "rgb" / f"{name}.png"), cv2.cvtColor(res.rgb, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(staging / "depth" / f"{name}.png"), depth_png(res.depth_m, camera.depth_scale))
            cam = camera.to_json()
            image = {"file_name": f"rgb/{name}.png", "width": width, "height": height,
                     "depth_file": f"depth/{name}.png",
                     "camera": {k: cam[k] for k in ("K", "world_from_camera", "depth_scale")},
                     "vine_seed": seed, "view": view, "framing": view_framing(framing, view),
                     "side": camera_side(camera.world_from_camera)}
            # Written last: its presence marks the view complete for --resume.
            write_json(staging / "ann" / f"{name}.json", {"image": image, "annotations": res.coco["annotations"]})
            bar.update(1)


def _assemble(staging: Path, seeds: range, views: int, split: dict[int, str]) -> dict[str, Any]:
    from sim.annotate import coco_categories

    cocos = {s: {"info": {"description": "vinebench dataset", "version": "1"}, "images": [],
                 "categories": coco_categories(), "annotations": []} for s in ("train", "val")}
    image_id = 0
    for seed in seeds:
        for view in range(views):
            image_id += 1
            entry = json.loads((staging / "ann" / f"{view_name(seed, view)}.json").read_text())
            coco = cocos[split[seed]]
            coco["images"].append({"id": image_id, **entry["image"]})
            for ann in entry["annotations"]:
                coco["annotations"].append({**ann, "id": len(coco["annotations"]) + 1, "image_id": image_id})
    counts = {}
    for s, coco in cocos.items():
        per_cat = {c["name"]: 0 for c in coco["categories"]}
        for ann in coco["annotations"]:
            per_cat[CATEGORIES[ann["category_id"] - 1]] += 1
        counts[s] = {"vines": sum(1 for v in split.values() if v == s), "images": len(coco["images"]),
                     "annotations": len(coco["annotations"]), "per_category": per_cat}
        write_json(staging / f"{s}.json", coco)
    return counts


def run(args: argparse.Namespace) -> int:
    seeds = parse_seed_range(args.seeds)
    if args.views_per_vine < 1 or args.views_per_vine > 99:
        raise UsageError(f"--views-per-vine {args.views_per_vine}: expected 1 to 99")
    if not 0.0 <= args.val_fraction < 1.0:
        raise UsageError(f"--val-fraction {args.val_fraction}: expected a fraction in [0, 1)")
    width, height = check_size_args(args)
    width, height = width or 640, height or 480
    from tqdm import tqdm

    from sim import gl

    gl.ensure_backend()
    check_output_dir(args.out, force=args.force, accept=("dataset.json",))
    params = _params(args, seeds, width, height)
    staging = _staging(args, params)
    todo = {s: [v for v in range(args.views_per_vine) if not (staging / "ann" / f"{view_name(s, v)}.json").exists()]
            for s in seeds}
    total = seeds.stop - seeds.start
    with tqdm(total=total * args.views_per_vine, initial=total * args.views_per_vine - sum(map(len, todo.values())),
              desc="dataset", unit="view", file=sys.stderr) as bar:
        try:
            for seed in seeds:
                if todo[seed]:
                    _render_vine(seed, todo[seed], staging, width, height, not args.no_noise, bar, args.framing,
                                 args.sides)
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the finished views stay for --resume
            bar.close()
            print(f"vinebench dataset: {bar.n} of {bar.total} views kept in {staging}; "
                  f"run the same command with --resume to finish", file=sys.stderr)
            raise
    split = split_of(list(seeds), args.val_fraction)
    counts = _assemble(staging, seeds, args.views_per_vine, split)
    write_json(staging / "dataset.json", {
        "format": FORMAT, **params,
        "split": {s: [k for k in seeds if split[k] == s] for s in ("train", "val")},
        "split_rule": "val iff sha256('vinebench.split/<seed>')[:16 hex] / 2**64 < val_fraction "
                      "(with 2+ seeds neither side empty); views of one vine never straddle the split",
        "counts": counts,
    })
    shutil.rmtree(staging / "ann")
    os.unlink(staging / "params.json")
    with output_dir(args.out, command="dataset", force=args.force, accept=("dataset.json",)) as tmp:
        tmp.rmdir()
        os.replace(staging, tmp)
    print(f"wrote {args.out}: {counts['train']['images']} train / {counts['val']['images']} val images")
    return 0
