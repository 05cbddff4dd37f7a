"""``vinebench prune (--seed S | --vine FILE | --images DIR [--masks FILE]) [--views N|auto] [--sides one|both] [--model auto|2d|3d] --out DIR``.

Runs the pruning stage (plant model, assessments, rules, pruning points and 3D
poses; docs/pruning.md) and writes, atomically, into DIR: pruning.json
(``vinebench.pruning/1``: cuts, and with a simulated vine the exact gt_cuts and the
scores), model.json (the plant tree) and overlay.png, and the views fused into a 3D
plant model: model3d.json (``vinebench.plant3d/1``) and model3d.ply (the fused points by organ
class with the centrelines), scored against the vine in pruning.json's ``metrics.model3d``.

--seed/--vine render the vine and take masks from the oracle (the renderer's
instances) or the learned segmenter. --views auto (default) renders the close
views along the row a platform camera takes (sim.camera.row_views, ~0.9 m from the
vine) and fuses the per-view results (pruning.multiview); --views N takes N such
views; --views 1 is the single whole-vine view of ``vinebench render``. --sides both
adds as many views from the other (y > 0) side of the row, looking towards -y. --model 3d decides
the cuts on the 3D plant model of all the views (pruning.prune3d) instead of each view's own
(2d); --model auto (default) takes 3d with the learned segmenter's masks of several views and 2d
with exact masks (oracle, COCO files) or one view.
--images DIR reads a capture (rgb.png, depth.png, camera.json as ``vinebench
render`` writes them, e.g. a RealSense frame) with masks from --masks (COCO) or the
learned segmenter; a folder of view_0/, view_1/, ... subfolders is a multi-view
capture (masks: each view's annotations.json, or --perception learned). There is
no ground truth for a capture, so no gt_cuts and no scores.

With several views, pruning.json has "view" on every cut and region and a "views"
list (cameras), each view k gets model_<k>.json and overlay_<k>.png (its own
cuts and ground truth), model.json lists the views' model files, and overlay.png is
a mosaic of the per-view overlays at half size, three to a row, left to right.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from vinebench.api import MODEL_CHOICES
from vinebench.errors import UsageError
from vinebench.io import add_force, add_vine_source, check_output_dir, load_vine_source, output_dir, write_json


def add_parser(sub) -> None:
    p = sub.add_parser("prune", help="plant model and pruning points of one view, scored against exact ground truth",
                       description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    g = add_vine_source(p)
    g.add_argument("--images", type=Path, help="a capture folder: rgb.png, depth.png (16-bit), camera.json")
    p.add_argument("--masks", type=Path, help="with --images: COCO instance masks (hand annotations or any segmenter)")
    p.add_argument("--perception", choices=("oracle", "learned"), default=None,
                   help="where masks come from (default: oracle for --seed/--vine and --images with --masks)")
    p.add_argument("--weights", type=Path, default=None, help="with --perception learned: a weights file (default: shipped)")
    p.add_argument("--policy", type=Path, help="pruning policy, TOML or JSON (docs/pruning.md)")
    p.add_argument("--no-noise", action="store_true", help="with --seed/--vine: exact depth (no sensor noise)")
    p.add_argument("--views", default=None, metavar="N|auto",
                   help="with --seed/--vine: row views along the cordon, N of them or auto (default); 1 = one whole-vine view")
    p.add_argument("--model", choices=MODEL_CHOICES, default="auto",
                   help="the plant model the cuts are decided on: 2d, each view's own, fused by region (the seed "
                        "paper's); 3d, the views fused into one 3D plant model; auto (default), 3d with learned "
                        "masks of several views, else 2d")
    p.add_argument("--sides", choices=("one", "both"), default=None,
                   help="with --seed/--vine: row views from the robot's side of the row (one, default) or from both "
                        "sides (the y > 0 side's views looking towards -y)")
    p.add_argument("--out", type=Path, required=True,
                   help="output folder, written atomically; an existing one is replaced only if vinebench wrote it")
    add_force(p)
    p.set_defaults(func=run)


def _policy(path: Path | None):
    from pruning.policy import Policy, PolicyError, load_policy

    if path is None:
        return Policy()
    try:
        return load_policy(path)
    except PolicyError as exc:
        raise UsageError(str(exc)) from None


def _view_folders(images: Path) -> list[Path]:
    """``images/view_<k>/`` subfolders in k order (a multi-view capture), else []."""
    folders = [p for p in images.glob("view_*") if p.is_dir()]
    for p in folders:
        if not p.name[5:].isdigit():
            raise UsageError(f"--images {images}: subfolder {p.name}: expected view_<k> with k a whole number (view_0, view_1, ...)")
    return sorted(folders, key=lambda p: int(p.name[5:]))


def _capture(args: argparse.Namespace, folder: Path, masks: Path | None, learned=None):
    """Frame and instances of one captured view (``folder``: rgb.png, depth.png, camera.json; ``masks``: COCO).

    Suspect masks (perception.io.read_coco_instances: dropped polygons, areas that disagree, unknown
    categories, ...) are printed to stderr, one warning a line, and the run goes on."""
    import sys

    from perception.io import FrameError, load_coco_instances, load_frame

    if not folder.is_dir():
        raise UsageError(f"--images {folder}: not a folder (expected rgb.png, depth.png, camera.json)")
    try:
        frame = load_frame(folder)
    except FrameError as exc:
        raise UsageError(f"--images: {exc}") from None
    if learned is not None:
        return frame, learned.segment(frame), "learned"
    option = "--masks" if args.masks is not None else "--images"  # a view's own annotations.json
    try:
        instances, warnings = load_coco_instances(masks, frame.width, frame.height)
    except FrameError as exc:
        raise UsageError(f"{option} {exc}") from None
    for line in warnings:
        print(f"vinebench prune: warning: {option} {masks}: {line}", file=sys.stderr)
    return frame, instances, "masks"


def _captures(args: argparse.Namespace):
    """(frame, instances) per view of --images (one folder, or view_<k>/ subfolders), the perception name and
    the learned segmenter (None: the masks are given)."""
    if not args.images.is_dir():
        raise UsageError(f"--images {args.images}: not a folder (expected rgb.png, depth.png, camera.json)")
    if args.views is not None:
        raise UsageError("--views applies to rendered vines (--seed/--vine); a capture has the views it has (view_<k>/ subfolders)")
    if args.sides is not None:
        raise UsageError("--sides applies to rendered vines (--seed/--vine); a capture has the views it has (view_<k>/ subfolders)")
    folders = _view_folders(args.images)
    if args.perception == "learned" and args.masks is not None:
        raise UsageError("--masks and --perception learned exclude each other: the masks come from one or the other")
    if folders and args.masks is not None:
        raise UsageError(f"--masks: {args.images} holds view_<k>/ subfolders; each view's masks are its own annotations.json")
    perception = args.perception or ("oracle" if args.masks is not None or folders else None)
    if perception is None:
        raise UsageError("--images needs --masks FILE (COCO instance masks) or --perception learned")
    from vinebench.api import learned_segmenter

    learned = learned_segmenter(args.weights) if perception == "learned" else None
    if not folders:
        frame, instances, name = _capture(args, args.images, args.masks, learned)
        return [(frame, instances)], name, learned
    views = [_capture(args, f, f / "annotations.json", learned) for f in folders]
    pairs = [(f, i) for f, i, _ in views]
    _check_poses(args.images, folders, pairs)
    return pairs, views[0][2], learned


#: A captured view whose organ points meet the overlapping views' less often than this disagrees with them:
#: consistent poses meet nearly everywhere, exact masks or learned; a pose a few cm off along the row well under it.
MIN_VIEW_AGREEMENT = 0.8


def _check_poses(images: Path, folders: list[Path], pairs: list[tuple]) -> None:
    """One line naming the view, before any work is written, when a view's camera pose disagrees with the
    others' beyond what depth noise explains (:func:`pruning.fusion3d.view_agreement`)."""
    from pruning.fusion3d import class_map, view_agreement

    scores = view_agreement([(f, class_map(i, f.depth_m.shape)) for f, i in pairs])
    bad = [(folder, share, off) for folder, (share, off) in zip(folders, scores)
           if share is not None and share < MIN_VIEW_AGREEMENT]
    if bad:
        folder, share, off = min(bad, key=lambda b: b[1])
        raise UsageError(f"--images {images}: {folder.name}'s camera pose disagrees with the other views "
                         f"({share:.0%} of its organ pixels meet theirs within the depth noise, about "
                         f"{off * 100:.0f} cm apart): check {folder.name}/camera.json")


def _write_png(path: Path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: cannot write")


def parse_views(text: str) -> int | None:
    """``--views`` value: a whole number >= 1, or ``auto`` (None: :func:`sim.camera.row_views` chooses)."""
    if text == "auto":
        return None
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise UsageError(f"--views {text}: expected a whole number of views >= 1 or 'auto'")
    return n


def run(args: argparse.Namespace) -> int:
    policy = _policy(args.policy)
    check_output_dir(args.out, force=args.force)
    timings: dict[str, float] = {}
    t = time.perf_counter()
    vine = None
    if args.images is not None:
        if args.no_noise:
            raise UsageError("--no-noise applies to rendered vines (--seed/--vine), not to --images")
        pairs, perception, learned = _captures(args)
        source = {"images": str(args.images), "masks": None if args.masks is None else str(args.masks), "perception": perception}
        timings["perception_s"] = time.perf_counter() - t
    else:
        if args.masks is not None:
            raise UsageError("--masks goes with --images; with --seed/--vine the masks come from --perception")
        views = parse_views(args.views or "auto")
        vine, seed = load_vine_source(args)
        perception = args.perception or "oracle"
        from vinebench.api import learned_segmenter

        learned = learned_segmenter(args.weights) if perception == "learned" else None  # fail before rendering
        from vinebench.api import render_views, segment

        sides = args.sides or "one"
        rendered = render_views(vine, seed, views, noise=not args.no_noise, sides=sides)
        timings["render_s"] = time.perf_counter() - t
        t = time.perf_counter()
        pairs = segment(rendered, learned)
        timings["perception_s"] = time.perf_counter() - t
        source = {"seed": seed if args.seed is not None else None, "vine": None if args.vine is None else str(args.vine),
                  "name": vine.name, "perception": perception, "depth_noise": not args.no_noise}
        if len(pairs) > 1:
            source["views"] = len(pairs)
        if sides != "one":
            source["sides"] = sides
    from vinebench.api import prune_views, resolve_model

    model = resolve_model(args.model, perception, multi=len(pairs) > 1)
    if model != "2d":
        source["model"] = model
    pruned = prune_views(pairs, policy, segmenter=learned, vine=vine, source=source, timings=timings, model=model)
    doc, metrics, gt = pruned.document, pruned.document.get("metrics"), pruned.document.get("gt_cuts")
    with output_dir(args.out, command="prune", force=args.force) as tmp:
        write_json(tmp / "pruning.json", doc)
        for name, data in pruned.files.items():
            write_json(tmp / name, data)
        for name, rgb in pruned.images.items():
            _write_png(tmp / name, rgb)
        if pruned.model3d is not None:
            from pruning.plant3d import write_ply

            write_ply(tmp / "model3d.ply", pruned.model3d)
    line = f"wrote {args.out}: {len(pairs)} view{'s' if len(pairs) > 1 else ''}, {len(pruned.cuts)} cuts"
    if metrics is not None:
        err = metrics["pp_median_error_mm"]
        line += (f", {len(gt)} ground-truth cuts, precision {metrics['pp_precision']:.2f}, recall {metrics['pp_recall']:.2f}, "
                 f"median error {'n/a' if err is None else f'{err:.1f} mm'}")
    print(line)
    if pruned.model3d is not None:
        m3 = (metrics or {}).get("model3d")
        line = f"3D model: {len(pruned.model3d.organs)} organs"
        if m3 is not None:
            cane = m3["organs"]["cane"]
            line += (f"; canes recall {cane['recall']:.2f}, precision {cane['precision']:.2f}; nodes recall "
                     f"{m3['nodes']['recall']:.2f}, precision {m3['nodes']['precision']:.2f}")
        print(line)
    return 0
