"""``vinebench eval-seg``: COCO mask AP/AR of the learned segmenter (or of saved predictions) on a dataset."""

from __future__ import annotations

from pathlib import Path

from vinebench.errors import UsageError


def add_parser(sub) -> None:
    p = sub.add_parser("eval-seg", help="COCO mask AP/AR of organ segmentation on a dataset folder",
                       description="Evaluate with pycocotools COCOeval(segm): AP@[.50:.95], AP50, AR@100, "
                                   "overall and per class, on the row views of DIR (the framing pruning uses) "
                                   "unless --framing says otherwise, in both splits unless --split names one.")
    p.add_argument("--data", type=Path, required=True, help="folder written by `vinebench dataset`")
    p.add_argument("--split", choices=("train", "val"), default=None, help="evaluate one split only")
    p.add_argument("--framing", choices=("row", "whole", "all"), default="row",
                   help="which views to score: the close row views that pruning uses (default), the whole-vine "
                        "views, or all")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--weights", type=Path, default=None, help="OrganNet weights (default: the shipped organs.pt)")
    src.add_argument("--predictions", type=Path, default=None,
                     help="COCO results JSON (list of image_id, category_id, RLE segmentation, score) to evaluate instead")
    p.add_argument("--save-predictions", type=Path, default=None, help="also write the model's COCO results list here")
    p.add_argument("--device", default="auto", help="auto, cpu or cuda (default auto)")
    p.add_argument("--threads", type=int, default=2, help="CPU threads for torch (default 2; 1 is faster on a loaded CPU)")
    p.add_argument("--out", type=Path, required=True, help="seg.json to write")
    p.set_defaults(func=run)


def image_framing(image: dict, dataset_framing: str | None) -> str | None:
    """``row`` or ``whole`` for one COCO image of a ``vinebench dataset`` folder: its own ``framing``, else
    the dataset's ``framing`` and the image's ``view`` (datasets written before images carried it); None
    when neither says (a COCO file from elsewhere)."""
    from vinebench.commands.dataset import FRAMINGS, view_framing

    if image.get("framing") in ("row", "whole"):
        return image["framing"]
    if dataset_framing in FRAMINGS and isinstance(image.get("view"), int):
        return view_framing(dataset_framing, image["view"])
    return None


def select_framing(coco: dict, data: Path, framing: str) -> dict:
    """``coco`` with only the images of ``framing`` (``all``: every image). Images whose framing is unknown are
    kept. A selection that leaves no image is refused with the framings the folder has."""
    if framing == "all":
        return coco
    from vbcommon.files import InputError, read_json_file

    try:
        meta = read_json_file(data / "dataset.json")
    except InputError:
        meta = None
    dataset_framing = meta.get("framing") if isinstance(meta, dict) else None
    kinds = {im["id"]: image_framing(im, dataset_framing) for im in coco["images"]}
    keep = {i for i, k in kinds.items() if k in (framing, None)}
    if not keep:
        have = ", ".join(sorted({k for k in kinds.values() if k})) or "none"
        hint = (" (pruning and the shipped weights use row views: render them with `vinebench dataset --framing row`)"
                if framing == "row" else "")
        raise UsageError(f"--data {data}: no {framing} views (the folder has: {have}); pass --framing "
                         f"{'whole' if framing == 'row' else 'row'} or all{hint}")
    return {**coco, "images": [im for im in coco["images"] if im["id"] in keep],
            "annotations": [a for a in coco["annotations"] if a.get("image_id") in keep]}


def run(args) -> int:
    import time

    from perception.io import FrameError
    from perception.learned.data import read_split
    from perception.learned.evaluate import RESULT_FORMAT, evaluate_results, predict_dataset
    from vbcommon.files import InputError, read_json_file
    from vinebench.io import check_output_file, write_json

    if not args.data.is_dir():
        raise UsageError(f"--data {args.data}: not a folder (write one with `vinebench dataset --seeds A:B --out DIR`)")
    if args.threads <= 0:
        raise UsageError(f"--threads {args.threads}: must be positive")
    check_output_file(args.out)
    if args.save_predictions is not None:
        check_output_file(args.save_predictions, option="--save-predictions")
    if args.predictions is None:
        from perception.learned.segmenter import pick_device

        try:
            pick_device(None if args.device == "auto" else args.device)
        except ValueError as exc:
            raise UsageError(f"--device {exc}") from None
    try:
        full = read_split(args.data, args.split)
        coco = select_framing(full, args.data, args.framing)
        unselected = {im["id"] for im in full["images"]} - {im["id"] for im in coco["images"]}
        report: dict = {"format": RESULT_FORMAT, "data": str(args.data), "split": args.split or "all",
                        "framing": args.framing}
        if args.predictions is not None:
            try:
                results = read_json_file(args.predictions)
            except InputError as exc:
                raise UsageError(f"--predictions {args.predictions}: {exc}") from None
            if not isinstance(results, list) or not all(isinstance(r, dict) for r in results):
                raise UsageError(f"--predictions {args.predictions}: expected a COCO results list (JSON objects)")
            results = [r for r in results if r.get("image_id") not in unselected]
            report["predictions"] = str(args.predictions)
        else:
            from perception.learned import LearnedSegmenter

            try:
                seg = LearnedSegmenter(args.weights, device=None if args.device == "auto" else args.device,
                                       threads=args.threads)
            except ValueError as exc:
                raise UsageError(f"--weights: {exc}") from None
            t0 = time.perf_counter()
            results = predict_dataset(args.data, coco, seg.segment)
            report["weights"] = str(seg.weights)
            report["seconds_per_image"] = round((time.perf_counter() - t0) / max(1, len(coco["images"])), 4)
            if args.save_predictions is not None:
                write_json(args.save_predictions, results)
        report.update(evaluate_results(coco, results))
    except FrameError as exc:
        raise UsageError(str(exc)) from None
    write_json(args.out, report)
    rows = [f"{'class':<12}{'AP':>7}{'AP50':>7}{'AR':>7}{'n':>6}"]
    fmt = lambda v: f"{v:7.3f}" if v is not None else "      -"  # noqa: E731
    for name, m in report["per_class"].items():
        rows.append(f"{name:<12}{fmt(m['AP'])}{fmt(m['AP50'])}{fmt(m['AR'])}{m['instances']:6d}")
    rows.append(f"{'all':<12}{fmt(report['AP'])}{fmt(report['AP50'])}{fmt(report['AR'])}")
    print("\n".join(rows))
    return 0
