"""The Python API: the command line's stages as functions (``import vinebench``; docs/api.md).

Each function is what a command does, without the files: ``generate`` is ``vinebench generate``,
``render_views`` the views ``prune`` and ``trial`` take, ``segment`` their perception, ``prune`` the
``vinebench prune`` document, ``run_trial`` ``vinebench trial``. The commands call these, so the two
cannot drift apart. Every random draw comes from the ``seed`` given (one generator per call).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pruning.cut_request import CutRequest

#: The plant models the pruning stage can decide on (``--model``).
MODELS = ("2d", "3d")
#: ``--model`` choices: a model, or ``auto`` (:func:`resolve_model`).
MODEL_CHOICES = ("auto", *MODELS)


def resolve_model(model: str, perception: str, multi: bool = True) -> str:
    """The plant model ``model`` names; ``"auto"`` picks it by where the masks come from.

    A network's masks (``perception="learned"``) of several views (``multi``) get the 3D model: their
    instances are what fails where canes touch and cross, and the fusion regroups their pixels in 3D.
    Exact masks (the renderer's, or a person's COCO file: ``"oracle"``) get the per-view 2D models, whose
    instances are right as they stand, and so does a single view (the seed paper's setting). Each is the
    one ahead on held-out vines (benchmarks/RESULTS.md, "3D plant model")."""
    if model == "auto":
        return "3d" if perception == "learned" and multi else "2d"
    if model not in MODELS:
        from vinebench.errors import UsageError

        raise UsageError(f"--model {model!r}: choose one of {', '.join(MODEL_CHOICES)}")
    return model


def generate(seed: int, style: str = "cordon-spur", **overrides: Any):
    """A procedural vine (:class:`sim.spec.VineSpec`) for ``seed``; ``overrides`` are style keys
    (docs/vine-spec.md), e.g. ``generate(7, p_leaning=0.5)``."""
    from sim.generator import generate as _generate
    from vinebench.io import check_seed

    check_seed(seed, "seed")
    return _generate(seed, style, {k: str(v) for k, v in overrides.items()})


def load_vine(path: str | os.PathLike):
    """A ``vinebench.vine/1`` file, validated (:class:`sim.spec.SpecError` names what is wrong)."""
    from sim.spec import load_spec

    return load_spec(path)


def render_views(vine, seed: int = 0, views: int | None = None, *, noise: bool = True, width: int | None = None,
                 height: int | None = None, sides: str = "one") -> list:
    """Rendered RGB-D views of ``vine`` (:class:`sim.render.RenderResult`: ``rgb``, ``depth_m``, ``camera``,
    exact ``coco`` masks), all draws from ``seed``.

    ``views``: None, the close views along the row that a platform camera takes
    (:func:`sim.camera.row_views`, as ``prune`` and ``trial`` use); N for N of them; 1 for the single
    whole-vine view of ``vinebench render``. ``sides``: ``"both"`` adds as many row views from the
    y > 0 side of the row, looking towards -y (:func:`sim.camera.row_views`).
    """
    from sim.camera import SIDES
    from vinebench.errors import UsageError

    if sides not in SIDES:
        raise UsageError(f"--sides {sides!r}: choose one of {', '.join(SIDES)}")
    if sides == "both" and views == 1:
        raise UsageError("--sides both takes row views along the cordon; --views 1 is the single whole-vine view")
    from sim import gl

    gl.ensure_backend()
    from sim.render import SceneRenderer, render_vine

    rng = np.random.default_rng(seed)
    if views == 1:
        return [render_vine(vine, rng, width=width, height=height, noise=noise)]
    import mujoco

    from sim.camera import DEFAULT_SIZE, row_views
    from sim.scene import build_scene

    scene = build_scene(vine, rng)
    block = vine.camera or {}
    w = width if width is not None else int(block.get("width", DEFAULT_SIZE[0]))
    h = height if height is not None else int(block.get("height", DEFAULT_SIZE[1]))
    cameras = row_views(vine, rng, w, h, count=views, sides=sides)
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    with SceneRenderer(scene.model, cameras[0].width, cameras[0].height) as renderer:
        return [renderer.render(data, cam, vine, rng, noise) for cam in cameras]


def learned_segmenter(weights: str | os.PathLike | None = None):
    """The learned organ segmenter (:class:`perception.learned.LearnedSegmenter`) with ``weights`` (None:
    the shipped ones); :class:`vinebench.errors.UsageError` in one line when it cannot be had."""
    from vinebench.errors import UsageError

    try:
        from perception.learned import LearnedSegmenter
    except ImportError as exc:
        raise UsageError(f"--perception learned: the learned model is not available ({exc}); "
                         f"use --perception oracle") from None
    try:
        return LearnedSegmenter(weights)
    except (OSError, ValueError, RuntimeError) as exc:
        if weights is None:
            raise UsageError(f"--perception learned: cannot load the shipped weights ({exc}); "
                             f"use --perception oracle") from None
        raise UsageError(f"--perception learned: cannot load the weights {weights} ({exc}); "
                         f"pass another --weights FILE") from None


def segment(rendered: Sequence, segmenter=None) -> list[tuple]:
    """(:class:`perception.base.Frame`, instances) per rendered view: the renderer's exact masks
    (``segmenter`` None: :class:`perception.oracle.OracleSegmenter`), or any object with
    ``segment(frame) -> list[Instance]`` (e.g. :class:`perception.learned.LearnedSegmenter`)."""
    from perception.base import Frame
    from perception.oracle import OracleSegmenter

    pairs = []
    for r in rendered:
        frame = Frame(r.rgb, r.depth_m, r.camera.K, r.camera.world_from_camera)
        pairs.append((frame, (segmenter or OracleSegmenter(r.coco)).segment(frame)))
    return pairs


@dataclass
class PruneFiles:
    """What ``vinebench prune`` writes: ``document`` (pruning.json, ``vinebench.pruning/1``), the plant
    model files (name -> JSON) and the overlays (name -> RGB image)."""

    document: dict[str, Any]
    files: dict[str, Any]
    images: dict[str, np.ndarray]
    views: int
    cuts: list[CutRequest] = field(default_factory=list)  # pruning.cut_request.CutRequest
    model3d: Any = None  # pruning.plant3d.PlantModel3D fused from the views (model3d.json, model3d.ply)


def prune_views(pairs: Sequence[tuple], policy=None, *, segmenter=None, vine=None,
                source: dict[str, Any] | None = None, timings: dict[str, float] | None = None,
                model: str = "auto") -> PruneFiles:
    """The pruning stage on (frame, instances) pairs: one view's plant model, or the views fused
    (:mod:`pruning.multiview`). With the simulated ``vine``, the exact ground truth and the scores are added.

    ``policy``: :class:`pruning.policy.Policy` (default: the defaults), calibrated for ``segmenter``.
    ``model``: ``"2d"`` the per-view plant models (the seed paper's, fused by region); ``"3d"`` the
    plant model of the views fused in 3D (:mod:`pruning.prune3d`); ``"auto"`` (default) 3d with a
    ``segmenter``'s masks of several views, 2d with exact masks or one view (:func:`resolve_model`). Either way the views are fused into
    the 3D model (``model3d``, ``files["model3d.json"]``), scored against the vine in
    ``document["metrics"]["model3d"]``.
    """
    from pruning.policy import Policy

    model = resolve_model(model, "oracle" if segmenter is None else "learned", multi=len(pairs) > 1)
    policy = (policy or Policy()).for_segmenter(segmenter)  # a learned segmenter's edge calibration
    timings = dict(timings or {})
    source = dict(source or {})
    if model == "3d":
        return _prune_views_3d(pairs, policy, vine, source, timings, exact_instances=segmenter is None)
    out = _prune_views(pairs, policy, vine, source, timings)
    out.document["model"] = "2d"
    out.model3d = _model3d(pairs, vine, out.document, timings)
    out.files["model3d.json"] = out.model3d.to_json()
    out.document["timings_s"] = {k: round(v, 4) for k, v in timings.items()}
    return out


def _prune_views_3d(pairs: Sequence[tuple], policy, vine, source: dict[str, Any],
                    timings: dict[str, float], exact_instances: bool = False) -> PruneFiles:
    """The pruning stage on the 3D model of all the views (:func:`pruning.prune3d.run_pruning_3d`); with
    ``exact_instances`` (the renderer's or hand-made masks, not a network's) the fusion keeps organs apart
    that a view tells apart."""
    from pruning.overlay import draw_overlay, mosaic
    from pruning.prune3d import pruning3d_document, run_pruning_3d

    result = run_pruning_3d(list(pairs), policy, exact_instances=exact_instances)
    timings.update(result.output.timings_s)
    frames = [f for f, _ in pairs]

    def ground_truth():
        from vinebench.evaluation.ground_truth import ground_truth_in_views

        return ground_truth_in_views(vine, policy, frames)

    gt, gt_regions, metrics = _scored(vine, result.cuts, ground_truth, timings)
    if metrics is not None:
        metrics["model3d"] = _score3d(result.model3d, vine, frames)
    doc = pruning3d_document(result, policy, source, gt, gt_regions, metrics, timings)
    files = {"model.json": result.output.model.to_dict(), "model3d.json": result.model3d.to_json()}
    images = {f"overlay_{k}.png": draw_overlay(f.rgb, None, [c for c in result.cuts if c.view == k],
                                               _rings([g for g in gt or [] if g["view"] == k]))
              for k, f in enumerate(frames)}
    images["overlay.png"] = mosaic([images[f"overlay_{k}.png"] for k in range(len(frames))]) if len(frames) > 1 \
        else images["overlay_0.png"]
    return PruneFiles(doc, files, images, len(frames), result.cuts, result.model3d)


def _score3d(model3d, vine, frames) -> dict[str, Any]:
    """``metrics.model3d``: the 3D model against the vine (:func:`vinebench.evaluation.model3d.score_model3d`)."""
    from vinebench.evaluation.model3d import score_model3d

    cameras = [{"K": f.K.tolist(), "world_from_camera": f.world_from_camera.tolist(), "width": f.width,
                "height": f.height} for f in frames]
    return score_model3d(model3d.to_json(), vine, cameras)


def _model3d(pairs: Sequence[tuple], vine, document: dict[str, Any], timings: dict[str, float]):
    """The views fused into 3D organs (:func:`pruning.fusion3d.fuse_views`, from each view's per-pixel
    classes); with the simulated ``vine``, its scores go into ``document["metrics"]["model3d"]``."""
    from pruning.fusion3d import class_map, fuse_views

    t = time.perf_counter()
    model = fuse_views([(f, class_map(inst, f.depth_m.shape)) for f, inst in pairs])
    timings["fusion3d_s"] = time.perf_counter() - t
    if vine is not None and document.get("metrics") is not None:
        document["metrics"]["model3d"] = _score3d(model, vine, [f for f, _ in pairs])
    return model


def _prune_views(pairs: Sequence[tuple], policy, vine, source: dict[str, Any], timings: dict[str, float]) -> PruneFiles:
    from pruning.overlay import draw_overlay, mosaic
    from pruning.pipeline import pruning_document, run_pruning

    if len(pairs) == 1:
        from vinebench.evaluation.ground_truth import gt_cuts_and_regions

        frame, instances = pairs[0]
        result = run_pruning(frame, instances, policy)
        timings.update(result.timings_s)
        gt, gt_regions, metrics = _scored(vine, result.cuts, lambda: gt_cuts_and_regions(vine, policy, frame), timings)
        doc = pruning_document(result, policy, source, gt, gt_regions, metrics, timings)
        files = {"model.json": result.model.to_dict()}
        images = {"overlay.png": draw_overlay(frame.rgb, result.model, result.cuts, _rings(gt))}
        return PruneFiles(doc, files, images, 1, result.cuts)
    from pruning.multiview import multiview_document, run_multiview
    from vinebench.evaluation.ground_truth import multiview_ground_truth

    result = run_multiview(list(pairs), policy)
    timings.update(result.timings_s)
    gt, gt_regions, metrics = _scored(vine, result.cuts, lambda: multiview_ground_truth(vine, policy, result), timings)
    doc = multiview_document(result, policy, source, gt, gt_regions, metrics, timings)
    files = {f"model_{k}.json": v.model.to_dict() for k, v in enumerate(result.views)}
    files["model.json"] = {"format": "vinebench.plant_model_views/1", "views": [f"model_{k}.json" for k in range(len(pairs))]}
    images = {f"overlay_{k}.png": draw_overlay(f.rgb, v.model, [c for c in result.cuts if c.view == k],
                                               _rings([g for g in gt or [] if g["view"] == k]))
              for k, (f, v) in enumerate(zip(result.frames, result.views))}
    images["overlay.png"] = mosaic([images[f"overlay_{k}.png"] for k in range(len(pairs))])
    return PruneFiles(doc, files, images, len(pairs), result.cuts)


def _rings(gt: list[dict[str, Any]] | None) -> list:
    """The ground-truth cuts' image points, drawn as rings on an overlay (none without ground truth)."""
    return [g.get("image_xy") for g in gt or []]


def _scored(vine, cuts: list, ground_truth, timings: dict[str, float]):
    """(gt_cuts, gt_regions, metrics) from ``ground_truth()`` with ``cuts`` labelled; all None without a vine."""
    if vine is None:
        return None, None, None
    from vinebench.evaluation.pruning_score import label_cuts, score

    t = time.perf_counter()
    gt, gt_regions = ground_truth()
    timings["ground_truth_s"] = time.perf_counter() - t
    t = time.perf_counter()
    label_cuts(cuts, vine)
    metrics = score(cuts, gt)
    timings["scoring_s"] = time.perf_counter() - t
    return gt, gt_regions, metrics


def prune(vine, seed: int = 0, *, views: int | None = None, segmenter=None, policy=None,
          noise: bool = True, sides: str = "one", model: str = "auto") -> PruneFiles:
    """``vinebench prune --seed S`` / ``--vine FILE`` without the files: render the views (``sides`` as
    :func:`render_views`), segment them (exact masks unless ``segmenter``), run the pruning stage and
    score it against the vine's truth. ``document["metrics"]`` holds the scores (``pp_precision``,
    ``pp_recall``, ...)."""
    t = time.perf_counter()
    rendered = render_views(vine, seed, views, noise=noise, sides=sides)
    timings = {"render_s": time.perf_counter() - t}
    t = time.perf_counter()
    pairs = segment(rendered, segmenter)
    timings["perception_s"] = time.perf_counter() - t
    source = {"seed": seed, "vine": None, "name": vine.name,
              "perception": "oracle" if segmenter is None else "learned", "depth_noise": noise}
    if len(pairs) > 1:
        source["views"] = len(pairs)
    if sides != "one":
        source["sides"] = sides
    return prune_views(pairs, policy, segmenter=segmenter, vine=vine, source=source, timings=timings, model=model)


def run_trial(vine, seed: int = 0, out: str | os.PathLike | None = None, **options: Any) -> dict[str, Any]:
    """``vinebench trial`` on ``vine``: the results dict of results.json. The trial's files (images,
    report.html) go into ``out`` (a new folder, written atomically), or are dropped when ``out`` is None.
    ``options`` as :func:`vinebench.trial.run_trial` (``perception``, ``robot``, ``targets_from``, ...)."""
    import tempfile

    from vinebench.io import output_dir, write_json
    from vinebench.trial import run_trial as _run_trial

    if out is None:
        with tempfile.TemporaryDirectory() as tmp:
            return _run_trial(vine, seed, Path(tmp), **options)
    with output_dir(out, command="trial") as tmp:
        results = _run_trial(vine, seed, tmp, **options)
        write_json(tmp / "results.json", results)
    return results
