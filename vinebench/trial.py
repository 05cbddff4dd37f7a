"""One cut trial: vine -> RGB-D view -> perception -> pruning points -> plan -> cuts in MuJoCo -> score.

Stages (wall time of each in ``metrics.stage_wall_time_s``):

1. ``scene``: the vine world with the robot on its platform (sim.scene + sim.robot).
2. ``render``: one RGB-D view from the calibrated camera (``sim.camera.camera_for_vine``),
   the robot hidden (parked out of view: a real platform images the vine with the
   arm folded away). ``camera.json`` is the calibration the controller uses.
3. ``perception``: oracle masks from the renderer, or ``perception.learned``.
4. ``pruning``: plant model, rules and placed cuts (``pruning.pipeline``), the exact
   ground truth with windows (``vinebench.evaluation.ground_truth``), their comparison.
5. ``planning``: the pruning cuts become planner targets (:mod:`vinebench.cut_targets` with what a
   robot knows from its images, :mod:`vinebench.sim_targets` with what only the simulator knows);
   targets on the main cordon are refused as damaging; the controller (``control.planner``)
   places the platform, orders cuts and refuses the rest with a reason.
6. ``execution``: every planned cut in MuJoCo (:mod:`vinebench.sim_execution`).
7. ``scoring``: per ground-truth cut (:mod:`vinebench.scoring`).
8. ``images``: before.png (the perception view), after.png (same camera, after the
   trial, robot hidden), overlay.png, robot.png (the arm at its last cut), telemetry.json
   (:mod:`vinebench.telemetry`), report.html, optional video.mp4.

All randomness comes from one seed: ``np.random.SeedSequence(seed)`` spawns one
generator per consumer, so adding draws in one stage does not shift another.
Wall times live under keys named ``wall_*`` or in ``stage_wall_time_s``; the rest of
``results.json`` is the same for the same seed.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from control.planner_params import PlannerParams
from pruning.cut_request import CutRequest
from vinebench.attempts import CutAttempt
from sim.spec import VineSpec
from vinebench.cut_targets import merge_retry, replan_targets, view_of
from vinebench.errors import UsageError
from vinebench.scoring import TrialScore
from vinebench.sim_targets import ground_truth_targets, plan_targets, removal_order, withheld_targets

FORMAT = "vinebench.trial/1"
PERCEPTIONS = ("oracle", "learned")
#: Video: one frame every this many control steps (2 ms each: 25 frames per simulated second).
VIDEO_EVERY = 20
VIDEO_SIZE = (512, 384)  # multiples of 16: H.264 macro blocks, no padding


def check_options(options: dict[str, Any]) -> None:
    """Raise :class:`UsageError` for an unknown robot or perception before any work starts."""
    from control.robots import RobotError, robot_info

    if options.get("perception", "oracle") not in PERCEPTIONS:
        raise UsageError(f"--perception {options.get('perception')!r}: choose one of {', '.join(PERCEPTIONS)}")
    try:
        robot_info(options.get("robot", "panda"))
    except RobotError as exc:
        raise UsageError(str(exc)) from None
    if options.get("tool") is not None or options.get("tool_rack"):
        options_tool(options)


def tool_options(tools) -> dict[str, Any]:
    """The options keys of a tool set (a sequence of :class:`control.tool_spec.ToolSpec`, the mounted one first),
    as :func:`options_tool` reads them back: ``tool`` (the mounted one's document) unless the set is the default
    tool alone, so older runs of the default resume; ``tool_rack`` (the spare tools' documents) with a set."""
    from control.tool_spec import as_tool

    mounted, *rack = tools
    out: dict[str, Any] = {}
    if mounted != as_tool(None) or rack:
        out["tool"] = mounted.to_json()
    if rack:
        out["tool_rack"] = [t.to_json() for t in rack]
    return out


def options_tool(options: dict[str, Any]):
    """The tool of a run's options: the :class:`control.tool_spec.ToolSpec` of its ``tool`` document (None for
    the default); with ``tool_rack`` (a tool set's spare tools' documents) the whole set, a tuple."""
    from control.tool_spec import ToolError, ToolSpec, as_tool

    try:
        mounted = ToolSpec.from_json(options["tool"], "options tool") if options.get("tool") is not None else None
        rack = [ToolSpec.from_json(d, f"options tool_rack[{i}]") for i, d in enumerate(options.get("tool_rack") or [])]
    except ToolError as exc:
        raise UsageError(str(exc)) from None
    return (as_tool(mounted), *rack) if rack else mounted


class StageClock:
    """Wall time [s] per named stage."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = round(self.times.get(name, 0.0) + time.perf_counter() - t0, 4)


@dataclasses.dataclass
class TrialScene:
    """What a trial has before perception: the simulated world, its renderer, the whole-vine camera
    and view (``before.png``, ``camera.json``) and the pruning views (cameras and renders)."""

    world: Any  # vinebench.sim_execution.SimWorld
    renderer: Any  # sim.render.SceneRenderer, open: the caller closes it
    camera: Any  # sim.camera.CameraModel of the whole-vine view
    view: Any  # its render (sim.render.RenderResult)
    cams: list  # the pruning views' cameras
    pviews: list  # their renders (RGB, noisy depth, exact COCO masks)
    x_centre: float  # [m] the platform's first stop: the cordon's mean x
    rng_plan: np.random.Generator  # the planner's stream
    #: with ``sides="both"``: the same vine world with the arm on the other (y > 0) side of the row, and
    #: its planner's stream
    other: Any = None
    rng_plan_other: np.random.Generator | None = None
    #: the tool set's spare tools (control.tool_spec.ToolSpec), in the order they are tried
    #: (:mod:`vinebench.tool_rack`); their worlds are built when needed (:func:`rack_scene`)
    rack: tuple = ()
    #: what :func:`rack_scene` builds the spare tools' worlds from (None without a rack)
    rack_source: "RackSource | None" = None


@dataclasses.dataclass(frozen=True)
class RackSource:
    """What a tool set's spare tool's world(s) are built from (:func:`rack_scene`): the vine, the robot's
    name, the scene stream as it was before the first world (each build takes a copy: the same arena
    looks), and per spare tool its planners' streams (this side, the other side)."""

    vine: VineSpec
    robot: str
    rng_scene: np.random.Generator
    rng_plans: tuple[tuple[np.random.Generator, np.random.Generator], ...]


def trial_scene(vine: VineSpec, seed: int, robot: str = "panda", views: int | str = "auto",
                clock: StageClock | None = None, sides: str = "one", tool=None, rack: tuple = ()) -> TrialScene:
    """The trial's world and views for ``seed``, from the trial's own random streams (scene looks,
    camera poses, depth noise, planner), so a benchmark sees exactly what :func:`run_trial` sees.

    ``views``, ``sides`` and ``tool`` as in :func:`run_trial` (``tool`` the mounted one; ``rack`` the tool
    set's others). Times the ``scene`` and ``render`` stages on ``clock``.
    """
    from sim.camera import camera_for_vine, row_views
    from sim.render import SceneRenderer
    from vinebench.sim_execution import hidden_robot

    clock = clock or StageClock()
    multi = views != 1
    # SeedSequence children do not depend on how many are spawned: the first four are the one-side trial's
    rng_scene, rng_camera, rng_noise, rng_plan, rng_plan_other, *rng_rack = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5 + 2 * len(rack)))
    with clock("scene"):
        x_centre = float(np.mean(vine.main_cordon.points[:, 0]))
        source = (RackSource(vine, robot, copy.deepcopy(rng_scene),
                             tuple((rng_rack[2 * k], rng_rack[2 * k + 1]) for k in range(len(rack))))
                  if rack else None)
        world, other = _side_worlds(vine, robot, rng_scene, x_centre, tool, sides == "both")
    with clock("render"):
        camera = camera_for_vine(vine, rng_camera)
        renderer = SceneRenderer(world.model, camera.width, camera.height)
        cams = row_views(vine, rng_camera, camera.width, camera.height,
                         count=None if views == "auto" else int(views), sides=sides) if multi else [camera]
        with hidden_robot(world):
            view = renderer.render(world.data, camera, vine, rng_noise)
            pviews = [renderer.render(world.data, c, vine, rng_noise) for c in cams] if multi else [view]
    return TrialScene(world, renderer, camera, view, cams, pviews, x_centre, rng_plan, other,
                      rng_plan_other if other is not None else None, tuple(rack), source)


def _side_worlds(vine: VineSpec, robot: str, rng_scene: np.random.Generator, x_centre: float, tool, both: bool):
    """The world of ``tool`` on the near side of the row and, with ``both``, on the far side (None otherwise):
    the same arena looks in each (the far side's drawn from a copy of ``rng_scene`` as it was)."""
    from vinebench.sim_execution import build_sim_world

    rng_other = copy.deepcopy(rng_scene)
    world = build_sim_world(vine, robot, rng_scene, x_centre, tool)
    other = build_sim_world(vine, robot, rng_other, x_centre, tool, mount=world.mount.other_side()) if both else None
    return world, other


def rack_scene(ts: TrialScene, k: int) -> TrialScene:
    """``ts`` with the world(s) of its ``k``-th spare tool instead of the mounted one's: the same vine and
    arena looks, the same sides of the row, the platform where the mounted tool's pass left it."""
    src = ts.rack_source
    tool, (rng_plan, rng_plan_other) = ts.rack[k], src.rng_plans[k]
    x = ts.world.sim.base_x()
    world, other = _side_worlds(src.vine, src.robot, copy.deepcopy(src.rng_scene), ts.x_centre, tool,
                                ts.other is not None)
    for w in (world, other):
        if w is not None:
            w.sim.reset(w.robot.q_home, x)
    return dataclasses.replace(ts, world=world, other=other, rng_plan=rng_plan,
                               rng_plan_other=rng_plan_other if other is not None else None, rack=(), rack_source=None)


@dataclasses.dataclass
class Segmentation:
    """The perception stage's output: per pruning view its frame and instance masks, plus the whole-vine
    frame of ``before.png`` (for the overlay) and the learned segmenter, which calibrates the policy."""

    frames: list  # perception.base.Frame per pruning view
    instances: list[list]  # perception.base.Instance per view
    segmenter: Any  # the learned segmenter, or None: the renderer's exact masks
    whole_frame: Any  # perception.base.Frame of the whole-vine view


@dataclasses.dataclass
class PruningStage:
    """The pruning stage's output: the pruning result (fused over views or one view), its plant models per
    view, the cuts to make (pruning's, the exact ones with ``targets_from="ground_truth"``, plus extras),
    the exact ground truth, and the ``vinebench.pruning/1`` document merged into results.json."""

    result: Any  # pruning.pipeline.PruningOutput or pruning.multiview.MultiViewResult
    models: list
    cuts: list[CutRequest]
    gt: list[dict[str, Any]]
    metrics: dict[str, Any]
    document: dict[str, Any]


@dataclasses.dataclass
class PlanningStage:
    """The planning stage's output: the planner targets, the targets refused before planning (on the
    cordon), the moves made to clear a jaw, the arm's :class:`control.planner.Plan` and its planner
    (kept for the second pass)."""

    targets: list
    refused: list[CutAttempt]
    moved: dict[str, float]
    plan: Any
    planner: Any
    requested: dict[str, np.ndarray]


@dataclasses.dataclass
class Execution:
    """The execution stage's output: one attempt record per target (``results.json["execution"]``), the plans
    executed, per pass of the platform along one side of the row (the plan, then the second pass's when
    there was one), the simulated time [s] of them all, their telemetry (``telemetry.json``) and the arm's
    joints [rad], platform position [m] and side of the row at the last executed cut's cut pose (None when
    no cut was executed; ``robot.png``)."""

    attempts: list[CutAttempt]
    passes: list[list]  # control.planner.Plan: [plan, retry plan] per side pass, in execution order
    sim_time_s: float
    telemetry: Any = None  # vinebench.telemetry.Telemetry
    last_cut_pose: tuple[np.ndarray, float, str] | None = None
    tool_changes: int = 0  # with a tool set: the changes of tool made, the change back included

    @property
    def plans(self) -> list:
        return [p for ran in self.passes for p in ran]


def _check_trial_args(perception: str, robot: str, views, targets_from: str, sides: str = "one",
                      model: str = "2d") -> None:
    from sim.camera import SIDES
    from vinebench.api import MODELS

    if model not in MODELS:
        raise UsageError(f"model {model!r}: choose one of {', '.join(MODELS)}")
    check_options({"perception": perception, "robot": robot})
    if sides not in SIDES:
        raise UsageError(f"sides {sides!r}: choose one of {', '.join(SIDES)}")
    if sides == "both" and views == 1:
        raise UsageError("--sides both takes row views along the cordon; --views 1 is the single whole-vine view")
    if not (views == "auto" or (isinstance(views, int) and not isinstance(views, bool) and views >= 1)):
        raise UsageError(f"views {views!r}: a positive number of views or 'auto'")
    if targets_from not in ("pipeline", "ground_truth"):
        raise UsageError(f"targets {targets_from!r}: choose pipeline or ground_truth")


def run_trial(vine: VineSpec, seed: int, out: Path, *, perception: str = "oracle", robot: str = "panda",
              video: bool = False, extra_targets: list[dict] | None = None, motion=None,
              targets_from: str = "pipeline", planner: PlannerParams = PlannerParams(),
              approach=None, views: int | str = "auto", sides: str = "one", model: str = "auto",
              tool=None, approach_policy=None) -> dict[str, Any]:
    """Run one trial and write its files into ``out`` (an existing folder); returns the results dict.

    ``extra_targets`` (tests, experiments): cuts in ``pruning.json``'s format (at least ``position`` and
    ``orientation`` wxyz; :meth:`pruning.cut_request.CutRequest.from_json`) appended to the pipeline's. ``motion``:
    :class:`vinebench.sim_execution.MotionParams` (default speeds when None). ``targets_from``:
    ``"pipeline"`` (the pruning points) or ``"ground_truth"`` (the exact cuts, with the organ's
    true diameter and direction: what the robot alone gets right, perception and pruning aside).
    ``planner``: :class:`control.planner_params.PlannerParams`, every knob of the planner and of the
    planning passes (``--planner FILE``; the defaults are the shipped behaviour).
    ``approach``: :class:`vinebench.approach.ApproachParams` (stand-off, speeds, scaling, tilt);
    None = the defaults. ``motion``, when given, overrides its executor part.
    ``views``: the pruning views: ``"auto"`` (default) the platform camera's close views along the row
    (:func:`sim.camera.row_views`, fused by :mod:`pruning.multiview`), an int for that many row views,
    or 1 for the single whole-vine view. ``before.png``/``after.png`` are always the whole-vine view.
    ``sides``: ``"both"`` adds the row views from the other (y > 0) side of the row
    (:func:`sim.camera.row_views`); the arm still works from the y < 0 side. ``model``: ``"2d"`` the
    per-view plant models fused by region, ``"3d"`` the views fused into one 3D plant model
    (:mod:`pruning.prune3d`), ``"auto"`` (default) 3d with learned masks of several views, 2d with exact
    masks or one view (:func:`vinebench.api.resolve_model`). ``tool``: what the arm carries, a
    :class:`control.tool_spec.ToolSpec`, a shipped tool's name or a ``vinebench.tool/1`` file (None: the
    default shear, :data:`control.description.SHEAR`). ``approach_policy``: a
    :class:`vinebench.policy.LoadedPolicy` that drives each cut's approach from the pre-cut pose
    (:class:`vinebench.policy_driver.PolicyApproach`; None: the straight line); results.json then names it
    (``approach_policy``: file, sha256, algorithm, steps).
    """
    from control.tool_spec import ToolError, as_tool_set
    from vinebench.api import resolve_model
    from vinebench.scoring import score_trial

    model = resolve_model(model, perception, multi=views != 1)
    _check_trial_args(perception, robot, views, targets_from, sides, model)
    out, wall0, clock = Path(out), time.perf_counter(), StageClock()
    try:
        tools = as_tool_set(tool)
    except ToolError as exc:
        raise UsageError(str(exc)) from None
    ts = trial_scene(vine, seed, robot, views, clock, sides, tools[0], rack=tools[1:])
    with clock("render"):
        write_before(ts, out)
    with clock("perception"):
        seg = perceive(ts, perception)
    with clock("pruning"):
        pruning = prune_stage(vine, seed, seg, perception, multi=views != 1, targets_from=targets_from,
                              extra_targets=extra_targets, sides=sides, model=model)
    with clock("planning"):
        planning = plan_stage(ts, pruning, seg, planner, approach)
    recorder = VideoRecorder(ts.world, vine, out) if video else None
    if approach_policy is not None:
        from vinebench.policy_driver import PolicyApproach

        motion = dataclasses.replace(motion_params(approach, motion), approach_driver=PolicyApproach(approach_policy))
    execution = execute_stage(ts, planning, planner, approach, motion, recorder, clock, pruning.cuts)
    if recorder is not None:
        recorder.close()
    with clock("scoring"):
        scoring = score_trial(vine, pruning.gt, [a.to_json() for a in execution.attempts],
                              tool=tools if len(tools) > 1 else tools[0])
    with clock("images"):
        write_after(ts, vine, seg, pruning, execution, scoring, multi=views != 1 or model == "3d", out=out)
    metrics = trial_metrics(scoring, planning, execution, pruning, wall0, clock, [t.name for t in tools])
    results = trial_results(pruning, ts, planning, execution, scoring, metrics, seed=seed, robot=robot,
                            targets_from=targets_from, approach=approach, planner=planner)
    if approach_policy is not None:
        results["approach_policy"] = approach_policy.record()
    from vinebench.report import render_report

    (out / "report.html").write_text(render_report(results, out))
    return results


def write_before(ts: TrialScene, out: Path) -> None:
    """``before.png`` (the whole-vine view the controller is calibrated on) and ``camera.json``."""
    import cv2

    from vinebench.io import write_json

    cv2.imwrite(str(out / "before.png"), cv2.cvtColor(ts.view.rgb, cv2.COLOR_RGB2BGR))
    write_json(out / "camera.json", ts.camera.to_json())


def perceive(ts: TrialScene, perception: str) -> Segmentation:
    """Instance masks of every pruning view (:func:`vinebench.api.segment`): the renderer's (oracle) or the
    learned segmenter's, one network for every view (its weights load once)."""
    from perception.base import Frame
    from vinebench.api import learned_segmenter, segment

    learned = learned_segmenter() if perception == "learned" else None
    pairs = segment(ts.pviews, learned)
    whole = Frame(ts.view.rgb, ts.view.depth_m, ts.camera.K, ts.camera.world_from_camera)
    return Segmentation([f for f, _ in pairs], [i for _, i in pairs], learned, whole)


def prune_stage(vine: VineSpec, seed: int, seg: Segmentation, perception: str, *, multi: bool,
                targets_from: str = "pipeline", extra_targets: list[dict] | None = None, sides: str = "one",
                model: str = "2d") -> PruningStage:
    """Pruning points of the views (fused when ``multi``), the exact ground truth, and their comparison.

    Simulation-side labels (nearest spec organ) go on the pipeline's cuts: the scoring and the collision
    check's "the shear may touch its own organ" use them; the controller itself does not. Ground-truth
    targets keep their own organ (a parent cut lies within mm of its child)."""
    from pruning.multiview import multiview_document, run_multiview
    from pruning.pipeline import pruning_document, run_pruning
    from pruning.policy import Policy
    from pruning.prune3d import pruning3d_document, run_pruning_3d
    from vinebench.evaluation.ground_truth import gt_cuts_and_regions, ground_truth_in_views, multiview_ground_truth
    from vinebench.evaluation.pruning_score import label_cuts, score as score_pruning

    frames, instances = seg.frames, seg.instances
    policy = Policy().for_segmenter(seg.segmenter)
    if model == "3d":
        pr = run_pruning_3d(list(zip(frames, instances)), policy, exact_instances=seg.segmenter is None)
        gt, gt_regions = ground_truth_in_views(vine, policy, frames)
        models = [pr.output.model] * len(frames)
    elif multi:
        pr = run_multiview(list(zip(frames, instances)), policy)
        gt, gt_regions = multiview_ground_truth(vine, policy, pr)
        models = [v.model for v in pr.views]
    else:
        pr = run_pruning(frames[0], instances[0], policy)
        gt, gt_regions = gt_cuts_and_regions(vine, policy, frames[0])
        models = [pr.model]
    if targets_from == "ground_truth":
        pr.cuts[:] = ground_truth_targets(vine, gt)
    for extra in extra_targets or []:
        c = CutRequest.from_json(extra)
        k = view_of(c.position, frames)
        (uv,), _ = frames[k].project(c.position[None])
        pr.cuts.append(dataclasses.replace(c, view=k, image_xy_px=(round(float(uv[0]), 1), round(float(uv[1]), 1))))
    if targets_from == "pipeline":
        label_cuts(pr.cuts, vine)
    metrics = score_pruning(pr.cuts, gt)
    source = {"seed": seed, "name": vine.name, "perception": perception, "depth_noise": True,
              **({"sides": sides} if sides != "one" else {}), **({"model": model} if model != "2d" else {})}
    doc = (pruning3d_document(pr, policy, source, gt, gt_regions, metrics) if model == "3d"
           else multiview_document(pr, policy, source, gt, gt_regions, metrics) if multi
           else pruning_document(pr, policy, source, gt, gt_regions, metrics))
    doc.pop("timings_s")
    doc["model"] = model
    return PruningStage(pr, models, pr.cuts, gt, metrics, doc)


def plan_stage(ts: TrialScene, pruning: PruningStage, seg: Segmentation, params: PlannerParams,
               approach=None) -> PlanningStage:
    """Planner targets for the cuts (those on the cordon refused as damaging, jaws cleared), then the arm's
    plan: platform stops, poses, order; side approaches only in the last pass."""
    world, cuts = ts.world, pruning.cuts
    targets, refused, moved = plan_targets(cuts, pruning.models, seg.frames, seg.instances, world, params)
    if approach is not None:
        targets = [approach.tilt(t) for t in targets]
    arm_planner = make_planner(world, cuts, params, approach, ts.rng_plan)
    # side approaches (side_deg) in the last pass: once wood is cut away a cut refused now may have a way in
    plan = arm_planner.plan(targets, ts.x_centre, sides=not params.replan)
    requested = {t.id: np.asarray(t.position, float) for t in targets}
    return PlanningStage(targets, refused, moved, plan, arm_planner, requested)


def make_planner(world, cuts: list[CutRequest], params: PlannerParams, approach, rng: np.random.Generator):
    """The arm's :class:`control.planner.Planner` in ``world`` (a :class:`vinebench.sim_execution.SimWorld`,
    its platform on its own side of the row), its collision checks on that world's MuJoCo model."""
    from control.planner import Planner
    from vinebench.sim_execution import planner_checks

    return Planner(
        world.robot, world.mount, rng=rng, tilt_deg=params.tilt_deg, steep_tilt_deg=params.steep_tilt_deg,
        order_key=removal_order(world.scene.vine, cuts) if params.removed_first else None,
        side_deg=params.side_deg, refine_steps=params.refine_steps, shallow_m=params.shallow_m,
        n_seeds=params.ik_seeds, clear_back=params.clear_back_m, roomy_m=params.roomy_m,
        tilt_turns_deg=params.tilt_turns_deg, cut_pose_stall_iter=params.cut_pose_stall_iter,
        transfer_step_rad=params.transfer_step_rad, executed_step_rad=params.executed_step_rad,
        **planner_checks(world, params),
        **(approach.planner_kwargs() if approach is not None else {}))


def work_camera(vine: VineSpec, side: str = "-y"):
    """The camera of ``video.mp4`` and ``robot.png``: from the robot's ``side`` of the row, behind and above
    its shoulder (arm, shear and vine in one view), :data:`VIDEO_SIZE` pixels."""
    from sim.camera import CameraModel, look_at

    lo, hi = vine.bounds()
    c = 0.5 * (lo + hi)
    sign = 1.0 if side == "+y" else -1.0  # the other side's arm is this one turned by pi: so is its camera
    return CameraModel.d435(look_at(np.array([c[0] - 1.3 * sign, 1.3 * sign, c[2] + 0.4]),
                                    np.array([c[0], 0.0, c[2] - 0.1])), *VIDEO_SIZE)


def robot_image(world, vine: VineSpec, q: np.ndarray, base_x: float) -> np.ndarray:
    """RGB of the arm at joints ``q`` [rad] (shear open) with the platform at ``base_x`` [m], the vine as it
    is now, seen by :func:`work_camera` from ``world``'s side."""
    import mujoco

    from sim.render import SceneRenderer
    from sim.robot import _place

    scratch = mujoco.MjData(world.model)
    _place(world.sim, scratch, q, base_x)
    mujoco.mj_camlight(world.model, scratch)  # the kinematics leave the lights' directions unset
    renderer = SceneRenderer(world.model, *VIDEO_SIZE)
    try:
        return renderer.render_raw(scratch, work_camera(vine, world.side))[0]
    finally:
        renderer.close()


class VideoRecorder:
    """``video.mp4``: :func:`work_camera`'s view, one frame every :data:`VIDEO_EVERY` control steps."""

    def __init__(self, world, vine: VineSpec, out: Path) -> None:
        from vinebench.video import VideoWriter

        self.vine, self.renderer, self.world = vine, None, None
        self.follow(world)
        self.writer = VideoWriter(out / "video.mp4", fps=1.0 / (VIDEO_EVERY * world.sim.control_dt))
        self.steps = 0

    def follow(self, world) -> None:
        """Film ``world`` from here on (the arm on the other side of the row: from that side)."""
        from sim.render import SceneRenderer

        if world is self.world:
            return
        self.camera = work_camera(self.vine, world.side)
        if self.renderer is not None:
            self.renderer.close()
        self.renderer, self.world = SceneRenderer(world.model, *VIDEO_SIZE), world

    def __call__(self, data) -> None:
        if self.steps % VIDEO_EVERY == 0:
            self.writer.add(self.renderer.render_raw(data, self.camera)[0])
        self.steps += 1

    def close(self) -> None:
        self.writer.close()
        self.renderer.close()


def motion_params(approach, motion):
    """The executor's :class:`vinebench.sim_execution.MotionParams`: ``motion`` when given, else those of
    ``approach`` (:class:`vinebench.approach.ApproachParams`), else the defaults."""
    from vinebench.sim_execution import MotionParams

    if motion is not None:
        return motion
    return approach.to_motion_params() if approach is not None else MotionParams()


def execute_stage(ts: TrialScene, planning: PlanningStage, params: PlannerParams, approach, motion, on_frame,
                  clock: StageClock, cuts: list[CutRequest] = ()) -> Execution:
    """Every planned cut in MuJoCo; then, with ``params.replan``, a second pass on the vine as the first left
    it: the removed wood is inert now (sim.cutting), so cuts it blocked (jaw, shear body) may be clear, and a
    withheld cut comes in another way. With the other side's world (``ts.other``: ``--sides both``) the
    cuts are shared between the sides and what one side leaves is tried from the other
    (:mod:`vinebench.two_sides`). Attempt records in target order, with the moves each target made."""
    from vinebench.telemetry import Telemetry

    motion = motion_params(approach, motion)
    telemetry = Telemetry(ts.world.robot.joint_names, ts.world.sim.control_dt)
    attempts, passes, sim_time = _tool_passes(ts, planning, params, approach, motion, on_frame, clock, cuts, telemetry)
    last_pose = _last_cut_pose(passes, attempts, ts.world.mount)  # robot.png shows the mounted tool
    tool_changes = 0
    if ts.rack:
        attempts, more, t, tool_changes = _rack_passes(ts, planning, attempts, params, approach, motion, on_frame,
                                                       clock, cuts, telemetry)
        passes, sim_time = passes + more, sim_time + t
    with clock("execution"):
        attempts = sorted(attempts + planning.refused, key=lambda a: a.index)
        moved = dict(planning.moved)
        final = {c.target.id: c for ran in passes for plan in ran for c in plan.cuts}
        for c in final.values():
            # a fallback point (CutTarget.alternatives) counts as a move, in any pass (the last one made)
            d = float(np.linalg.norm(np.asarray(c.target.position) - planning.requested[c.target.id]))
            if d > 1e-9:
                moved[c.target.id] = round(moved.get(c.target.id, 0.0) + d, 4)
        for a in attempts:
            a.target.moved_m = moved.get(a.target.id, 0.0)
    return Execution(attempts, passes, sim_time, telemetry, last_pose, tool_changes)


def _tool_passes(ts: TrialScene, planning: PlanningStage, params: PlannerParams, approach, motion, on_frame,
                 clock: StageClock, cuts, telemetry) -> tuple[list[CutAttempt], list[list], float]:
    """The passes of ``ts.world``'s tool: along one side of the row, or both (``ts.other``)."""
    if ts.other is None:
        attempts, ran, sim_time = _side_pass(ts.world, planning.plan, planning.targets, planning.planner, params,
                                             motion, on_frame, clock, telemetry)
        return attempts, [ran], sim_time
    return _both_sides(ts, planning, params, approach, motion, on_frame, clock, cuts, telemetry)


def _rack_passes(ts: TrialScene, planning: PlanningStage, attempts: list[CutAttempt], params: PlannerParams,
                 approach, motion, on_frame, clock: StageClock, cuts,
                 telemetry) -> tuple[list[CutAttempt], list[list], float, int]:
    """After the mounted tool's passes, each spare tool's (:mod:`vinebench.tool_rack`) on what the tools so far
    left and it may make, on the vine as they left it: (one attempt per target, each naming its tool; the
    spare tools' passes; their simulated time [s], the tool changes' included; the number of changes)."""
    from vinebench.scoring import ScoringParams
    from vinebench.tool_rack import TOOL_CHANGE_S, combine, for_another_tool

    force_limit = ScoringParams().force_limit_n
    targets = {t.id: t for t in planning.targets}
    mounted = ts.world.robot.tool.name
    records = {a.target.id: dataclasses.replace(a, tool=mounted) for a in attempts}
    passes: list[list] = []
    sim_time, changes = 0.0, 0

    def made() -> list[tuple[int, float]]:
        """Every cut made so far (organ, s [m])."""
        return [(c["organ"], c["s"]) for a in records.values() for c in a.cuts]

    for k, spare in enumerate(ts.rack):
        ids = [i for i, a in records.items() if i in targets and for_another_tool(a, targets[i], force_limit)]
        if not ids:
            continue
        with clock("scene"):
            sub = rack_scene(ts, k)
        for w in (sub.world, sub.other):
            if w is not None:
                w.cutter.replay(w.model, made())
        asked = [targets[i] for i in ids]
        with clock("planning"):
            planner = make_planner(sub.world, cuts, params, approach, sub.rng_plan)
            plan = planner.plan(asked, sub.world.sim.base_x(), sides=not params.replan)
        sim_time += TOOL_CHANGE_S
        changes += 1
        if on_frame is not None:
            on_frame.follow(sub.world)  # the VideoRecorder films the spare tool's world from here on
        telemetry.pause(TOOL_CHANGE_S, "tool_change")
        # one time line: this world's clock starts anew (both sides' passes set their own offsets)
        telemetry.offset_s = telemetry.t_s[-1] - sub.world.sim.time()
        got, more, t = _tool_passes(sub, PlanningStage(asked, [], {}, plan, planner, {}), params, approach, motion,
                                    on_frame, clock, cuts, telemetry)
        passes += more
        sim_time += t
        for a in got:
            a = dataclasses.replace(a, tool=spare.name)
            records[a.target.id] = combine(records[a.target.id], a) if a.target.id in records else a
    if changes:
        sim_time += TOOL_CHANGE_S  # back to the mounted tool for the next vine
        changes += 1
    ts.world.cutter.replay(ts.world.model, made())  # after.png is rendered in the mounted tool's world
    return list(records.values()), passes, sim_time, changes


def _last_cut_pose(passes: list[list], attempts: list[CutAttempt], mount) -> tuple[np.ndarray, float, str] | None:
    """(joints [rad], platform x [m], side) of the last cut executed, in the pass that made it (``robot.png``)."""
    side_of = {a.target.id: a.side for a in attempts if a.executed}
    for ran in reversed(passes):
        side = (ran[0].mount or mount).side
        last = [c for plan in ran for c in plan.cuts if side_of.get(c.target.id) == side]
        if last:
            return np.asarray(last[-1].q_cut, float), float(last[-1].base_x), side
    return None


def _side_pass(world, plan, targets: list, planner, params: PlannerParams, motion, on_frame,
               clock: StageClock, telemetry) -> tuple[list[CutAttempt], list, float]:
    """``plan`` executed from ``world``'s side, then (``params.replan``) the second pass there: (attempt per
    target, in no order; the plans run; simulated time [s]). ``telemetry`` samples the steps."""
    from vinebench.scoring import ScoringParams
    from vinebench.sim_execution import execute_in_sim

    t_sim0 = world.sim.time()
    index_of = {t.id: int(t.id[3:]) for t in targets}
    with clock("execution"):
        attempts = execute_in_sim(world, plan, params=motion, on_frame=on_frame, index_of=index_of, telemetry=telemetry)
    retry = (replan_targets(plan) + withheld_targets(targets, plan, attempts, ScoringParams().force_limit_n)
             if params.replan else [])
    plans = [plan]
    if retry:
        with clock("planning"):
            plans.append(planner.plan(retry, world.sim.base_x()))
        with clock("execution"):
            again = {a.target.id: a for a in execute_in_sim(world, plans[-1], params=motion, on_frame=on_frame,
                                                            index_of=index_of, telemetry=telemetry)}
        firsts = {a.target.id: a for a in attempts}
        attempts = [a for a in attempts if a.target.id not in again]
        attempts += [merge_retry(firsts[i], a) if firsts[i].executed else a for i, a in again.items()]
    side = world.side
    return [dataclasses.replace(a, side=side) for a in attempts], plans, world.sim.time() - t_sim0


def _both_sides(ts: TrialScene, planning: PlanningStage, params: PlannerParams, approach, motion,
                on_frame: VideoRecorder | None, clock: StageClock, cuts: list[CutRequest],
                telemetry) -> tuple[list[CutAttempt], list[list], float]:
    """The passes of ``--sides both`` (:mod:`vinebench.two_sides`): each target planned from both sides on
    the untouched vine and given to a side (:func:`vinebench.two_sides.assign_sides`); the first side's
    pass, then the other side's with what the first left, then the first side again for what the other
    side was given and could not make. Every pass's platform moves and simulated time count."""
    from vinebench.scoring import ScoringParams
    from vinebench.two_sides import assign_sides, combine, facing_side, left_over

    worlds = {ts.world.side: ts.world, ts.other.side: ts.other}
    first, second = ts.world.side, ts.other.side
    with clock("planning"):
        planners = {first: planning.planner,
                    second: make_planner(ts.other, cuts, params, approach, ts.rng_plan_other)}
        targets = {t.id: t for t in planning.targets}
        other_plan = planners[second].plan([facing_side(t, second) for t in targets.values()], ts.x_centre,
                                           sides=not params.replan)
        owner = assign_sides({first: planning.plan, second: other_plan}, targets.values(), ts.world.robot.q_home)
    records: dict[str, CutAttempt] = {}
    passes: list[list] = []
    sim_time = 0.0
    made: list[tuple[int, float]] = []  # every cut made so far, replayed on the other world before its pass
    force_limit = ScoringParams().force_limit_n
    todo = {first: [i for i in targets if owner[i] == first], second: [i for i in targets if owner[i] == second]}
    for side, other in ((first, second), (second, first), (first, second)):
        ids, todo[side] = todo[side], []
        if not ids:
            continue
        world = worlds[side]
        world.cutter.replay(world.model, made)
        if on_frame is not None:
            on_frame.follow(world)  # the VideoRecorder
        # one time line over the passes: each world's clock runs on its own
        telemetry.offset_s = (telemetry.t_s[-1] if telemetry.t_s else 0.0) - world.sim.time()
        asked = [facing_side(targets[i], side) for i in ids]
        with clock("planning"):
            plan = (planning.plan if side == first and not passes and len(ids) == len(targets)
                    else planners[side].plan(asked, world.sim.base_x(), sides=not params.replan))
        attempts, ran, t = _side_pass(world, plan, asked, planners[side], params, motion, on_frame, clock, telemetry)
        passes.append(ran)
        sim_time += t
        for a in attempts:
            records[a.target.id] = combine(records[a.target.id], a) if a.target.id in records else a
            made += [(c["organ"], c["s"]) for c in a.cuts]
        # what this side was given and left goes to the other side; a target never comes back to a side
        todo[other] += [i for i in left_over(attempts, {i: targets[i] for i in ids}, force_limit) if owner[i] == side]
    ts.world.cutter.replay(ts.world.model, made)  # after.png is rendered in the first side's world
    return list(records.values()), passes, sim_time


def write_after(ts: TrialScene, vine: VineSpec, seg: Segmentation, pruning: PruningStage, execution: Execution,
                scoring: TrialScore, *, multi: bool, out: Path) -> None:
    """``after.png`` (the same camera after the trial, robot hidden), ``pruned_vine.json``, ``telemetry.json``,
    ``robot.png`` and ``overlay.png``."""
    import cv2

    from pruning.overlay import draw_overlay
    from sim.cutting import prune_spec
    from vinebench.io import write_json
    from vinebench.report import draw_outcomes
    from vinebench.sim_execution import hidden_robot

    world, frame, cuts, gt = ts.world, seg.whole_frame, pruning.cuts, pruning.gt
    with hidden_robot(world):
        after = ts.renderer.render(world.data, ts.camera, vine, np.random.default_rng(0), noise=False)
    ts.renderer.close()
    cv2.imwrite(str(out / "after.png"), cv2.cvtColor(after.rgb, cv2.COLOR_RGB2BGR))
    made = [(c["organ"], c["s"]) for a in execution.attempts for c in a.cuts]
    write_json(out / "pruned_vine.json", prune_spec(vine, made).to_dict())
    if execution.telemetry is not None:
        write_json(out / "telemetry.json", execution.telemetry.to_json())
    if execution.last_cut_pose is not None:
        q, base_x, side = execution.last_cut_pose
        where = ts.other if ts.other is not None and side == ts.other.side else world
        cv2.imwrite(str(out / "robot.png"), cv2.cvtColor(robot_image(where, vine, q, base_x), cv2.COLOR_RGB2BGR))
    if multi:
        # The plant models live in the row views' pixels: on the whole-vine image draw the cuts,
        # projected into it, without the per-view models.
        def here(position) -> tuple[float, float]:
            (uv,), _ = frame.project(np.asarray(position, float)[None])
            return float(uv[0]), float(uv[1])

        base = draw_overlay(ts.view.rgb, None, [dataclasses.replace(c, image_xy_px=here(c.position_m)) for c in cuts],
                            [here(g["position"]) for g in gt])
    else:
        base = draw_overlay(ts.view.rgb, pruning.result.model, cuts, [g.get("image_xy") for g in gt])
    overlay = draw_outcomes(base, frame, [a.to_json() for a in execution.attempts], scoring.to_json())
    cv2.imwrite(str(out / "overlay.png"), cv2.cvtColor(overlay, cv2.COLOR_RGB2BGR))


def trial_metrics(scoring: TrialScore, planning: PlanningStage, execution: Execution, pruning: PruningStage,
                  wall0: float, clock: StageClock, tools: list[str] | None = None) -> dict[str, Any]:
    """``results.json["metrics"]``: the scoring's, simulated time, base travel, tracking error, the executed
    cuts that broke a limit (:attr:`vinebench.attempts.CutAttempt.limit_violation`), wall times."""
    m = scoring.metrics.to_json()
    tools = tools or [planning.planner.robot.tool.name]
    executed = scoring.metrics.cuts_attempted
    plans = execution.plans or [planning.plan]
    return {
        **m,
        "sim_time_s": round(execution.sim_time_s, 4),
        "time_per_cut_s": round(execution.sim_time_s / executed, 4) if executed else None,
        "base_travel_m": round(sum(p.base_travel for p in plans), 4),
        "cuts_by_side": cuts_by_side(scoring, execution.attempts),
        "cuts_by_tool": cuts_by_tool(scoring, execution.attempts, tools),
        "tool_changes": execution.tool_changes,
        "pruning_cuts": len(pruning.cuts),
        "max_tracking_error_m": max((a.tracking_error_m or 0.0 for a in execution.attempts), default=0.0),
        "limit_violations": sum(1 for a in execution.attempts if a.limit_violation),
        "wall_time_s": round(time.perf_counter() - wall0, 3),
        "stage_wall_time_s": clock.times,
        "pruning": pruning.metrics,
    }


def cuts_by_side(scoring: TrialScore, attempts: list[CutAttempt]) -> dict[str, dict[str, int]]:
    """``metrics.cuts_by_side``: per side of the row (:data:`control.robots.ARM_SIDES`) the executed attempts
    made from it and the ground-truth cuts they made."""
    from control.robots import ARM_SIDES

    return _cuts_by(scoring, attempts, ARM_SIDES, lambda a: a.side)


def cuts_by_tool(scoring: TrialScore, attempts: list[CutAttempt], tools: list[str]) -> dict[str, dict[str, int]]:
    """``metrics.cuts_by_tool``: per tool of the robot's set (``tools``, names, the mounted one first) the
    executed attempts made with it and the ground-truth cuts they made (an attempt naming no tool: the mounted one)."""
    return _cuts_by(scoring, attempts, tools, lambda a: a.tool or tools[0])


def _cuts_by(scoring: TrialScore, attempts: list[CutAttempt], names, name_of) -> dict[str, dict[str, int]]:
    """Per name of ``names`` the executed attempts whose ``name_of(attempt)`` it is, and the ground-truth cuts
    they made (:func:`cuts_by_side`, :func:`cuts_by_tool`)."""
    of = {a.index: name_of(a) for a in attempts if a.executed}
    out = {name: {"executed": 0, "succeeded": 0} for name in names}
    for name in of.values():
        if name in out:
            out[name]["executed"] += 1
    for g in scoring.gt:
        name = of.get(g.get("attempt"))
        if g.get("success") and name in out:
            out[name]["succeeded"] += 1
    return out


def _side_of(plan, ts: TrialScene) -> str:
    return (plan.mount or ts.world.mount).side


def _tool_of(plan, ts: TrialScene) -> str:
    """The name of the tool a pass's plan was made for (its cuts' targets are planned with that tool's robot)."""
    return plan.tool or ts.world.robot.tool.name


def trial_results(pruning: PruningStage, ts: TrialScene, planning: PlanningStage, execution: Execution,
                  scoring: TrialScore, metrics: dict[str, Any], *, seed: int, robot: str, targets_from: str,
                  approach=None, planner: PlannerParams = PlannerParams()) -> dict[str, Any]:
    """The ``vinebench.trial/1`` document (results.json): the pruning document, then the trial's keys."""
    from vinebench.approach import ApproachParams

    first = execution.passes[0] if execution.passes else [planning.plan]
    retry = first[1] if len(first) > 1 else None
    results = {
        **pruning.document,
        "format": FORMAT,
        "pruning_format": pruning.document["format"],
        "seed": seed,
        "robot": robot,
        "tool": ts.world.robot.tool.to_json(),
        **({"tool_rack": [t.to_json() for t in ts.rack]} if ts.rack else {}),
        "targets_from": targets_from,
        "approach": (approach if approach is not None else ApproachParams()).to_dict(),
        "planner": planner.to_dict(),
        "camera": ts.camera.to_json(),
        "camera_in_base": _camera_in_base(ts.world.robot, ts.x_centre, ts.camera.world_from_camera),
        "plan": {**first[0].summary().to_json(), "retry": retry.summary().to_json() if retry else None},
        **({"passes": [{"side": _side_of(ran[0], ts), "tool": _tool_of(ran[0], ts), "plan": ran[0].summary().to_json(),
                        "retry": ran[1].summary().to_json() if len(ran) > 1 else None} for ran in execution.passes]}
           if ts.other is not None or ts.rack else {}),
        "execution": [a.to_json() for a in execution.attempts],
        "scoring": {"gt": scoring.gt, "damaging": scoring.damaging},
        "metrics": metrics,
    }
    return json.loads(json.dumps(results, default=_plain))


def _camera_in_base(robot, base_x: float, world_from_camera: np.ndarray) -> list[list[float]]:
    """base_from_camera (4 x 4) of the calibrated camera when the platform is at ``base_x`` [m]."""
    T = np.linalg.inv(robot.info.mount.world_from_base(base_x)) @ np.asarray(world_from_camera, float)
    return [[round(float(v), 9) for v in row] for row in T]


def _plain(obj: Any) -> Any:
    """JSON-friendly form of dataclasses and numpy values."""
    import dataclasses

    if dataclasses.is_dataclass(obj):
        return {k: _plain(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def trial_for_seed(seed: int, out: Path, options: dict) -> dict[str, Any]:
    """The runner's trial function (:mod:`vinebench.runner`): a generated vine of ``seed``."""
    from sim.generator import generate
    from vinebench.approach import ApproachParams

    return run_trial(generate(seed), seed, out, perception=options.get("perception", "oracle"),
                     robot=options.get("robot", "panda"), video=bool(options.get("video", False)),
                     targets_from=options.get("targets", "pipeline"),
                     planner=PlannerParams.from_dict(options["planner"]) if options.get("planner") else PlannerParams(),
                     approach=ApproachParams.from_dict(options["approach"]) if options.get("approach") else None,
                     views=options.get("views", "auto"), sides=options.get("sides", "one"),
                     model=options.get("model", "2d"), tool=options_tool(options),
                     approach_policy=_options_policy(options))


def _options_policy(options: dict):
    """The learned approach policy an options dict names (``approach_policy``: file and sha256), or None."""
    ref = options.get("approach_policy")
    if not ref:
        return None
    from vinebench.policy import policy_of_reference

    return policy_of_reference(ref["file"], ref["sha256"])
