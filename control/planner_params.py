"""Every knob of the cut planner and of the trial's planning passes, as data (``--planner FILE``).

:class:`PlannerParams` holds the values a trial hands :class:`control.planner.Planner` and its
own search for clear cutting points; the defaults are the shipped behaviour. A file (TOML or
JSON) sets any of the keys below and nothing else: an unknown key is refused, as in
``pruning.policy.load_policy``. Reference: docs/control.md ("Planner parameters").

The approach itself (stand-off, speeds, tilt limits tuned by ``vinebench tune``) is
``vinebench.approach.ApproachParams``; these are the search rules around it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vbcommon.files import InputError, read_config_file

FORMAT = "vinebench.planner/1"
#: Kinds of cut a fallback move applies to: a cut above a basal cane on its parent, between two
#: buds, or at an organ's origin (pruning's rule names end in ``:parent``, ``:node``, else origin).
CUT_KINDS: tuple[str, ...] = ("parent", "node", "origin")


class PlannerParamsError(ValueError):
    """A planner file or value that cannot be used; the message names the key and the fix."""


@dataclass(frozen=True)
class PlannerParams:
    """Planner and planning-pass knobs; lengths [m], angles [deg]."""

    #: [deg] blade-plane tilts tried when a square cut is refused: half the scoring's 30 deg blade-angle
    #: limit, the rest is margin for a cane the approach bends.
    tilt_deg: tuple[float, ...] = (15.0,)
    #: [deg] steeper tilts, the last resort before a side approach once every square and ``tilt_deg`` pose at
    #: the point and its fallback points collides: at an acute fork a blade plane leaning 25 deg away from
    #: the neighbour meets it about 1.5 times as far from the cutting point as a square one (15 deg: 1.2
    #: times; a 30 deg fork); 5 deg are left for the axis error.
    steep_tilt_deg: tuple[float, ...] = (25.0,)
    #: [deg] rotations about the organ axis tried last, both ways, in the trial's last planning pass, when
    #: every pose within +-60 deg of the requested approach collides: the shear comes in along the row.
    side_deg: tuple[float, ...] = (90.0,)
    #: Halvings of a fallback point's move back towards the last point that collided: the least clear move
    #: keeps the cut away from the far end of its estimated room, which is a few mm off.
    refine_steps: int = 2
    #: [m] when every pose of a cut collides, the whole search again with the tool point this far back along
    #: each pose's approach axis: the organ 3 mm deeper in the jaw (its far side inside the 15 mm the blade
    #: tips reach past the cutting point, for organs up to 20 mm), the tips 3 mm less far into what lies
    #: behind. 0 turns it off.
    shallow_m: float = 0.003
    #: Of two clear straight approaches, take one that pushes through no wood the plan removes: such wood
    #: pushes back, tens of N, and bends the arm off its line by mm at the cut.
    prefer_clean_approach: bool = True
    #: Count the closing blade's gap to kept wood in a cut pose's room (the blade closes nearer it than the
    #: open one stands); applies with ``close_sweep``.
    sweep_room: bool = True
    #: Check the moving blade's closing sweep at each cut pose.
    close_sweep: bool = True
    #: [m] the closing sweep is checked at positions of the moving part no point of which moves more than
    #: this between two (``control.tool_spec.MovingPart.sweep``: 8 for the 25 mm bypass shear, 12 for the
    #: rotary cutter's 48 mm stroke).
    sweep_step_m: float = 0.004
    #: [m] at each of them the moving part keeps at least this far from what does not give way (the cordon,
    #: posts, wires, trunk): with samples ``sweep_step_m`` apart, 3 mm at each leaves at least 1 mm between
    #: them, for the arm giving about a millimetre while the blade goes through the wood. 0: touching is all
    #: that counts.
    sweep_clearance_m: float = 0.003
    #: [m] at a cut pose, another organ counts as between the blades when its centreline crosses the blade
    #: plane within the jaw (half the opening around the cutting point) or this much beyond it: between the
    #: plan and the cut the approach and the blade's push sway a neighbour by tenths of a mm, and one planned
    #: at the jaw's edge is cut with the target. 0: the cut's own jaw.
    jaw_margin_m: float = 0.002
    #: [m] how far the shear may press into canes near the target (0: any contact is a collision).
    soft_depth_m: float = 0.0
    #: After the plan, plan the targets it refused as collision again on the vine as the cuts left it, and
    #: give a withheld cut a second approach from another rotation.
    replan: bool = True
    #: Per platform stop, cuts that remove more buds first (default: the shortest joint travel).
    removed_first: bool = False
    #: Per platform stop, a cut that takes off wood another cut's approach pushes through runs before that
    #: cut (the stop's order otherwise kept): the approach then finds the way clear instead of pressing the
    #: wood, which pushes back, tens to hundreds of N, while it is still on the vine.
    clear_the_way: bool = True
    #: [m] moves along the organ (towards its tip) tried when another organ lies in the jaw at the pruning
    #: point: parent cuts may go up to their window's far end, the others stay near the point.
    jaw_shifts_m: dict[str, tuple[float, ...]] = field(default_factory=lambda: dict(
        parent=(0.01, 0.02, 0.03), node=(0.005, -0.005, 0.01, -0.01, 0.015), origin=(0.005, 0.01, 0.015)))
    #: [m] moves of the fallback cutting points when a cut has no estimated room, each inside the cut's
    #: window for a point within ~2 mm of where it should be: a node cut sits mid-internode (internodes
    #: >= 3 cm, window to 5 mm of each node), a parent cut ~13-15 mm above the basal cane, an origin cut
    #: 8-12 mm from the origin (window 30 mm). A node cut also moves back at most this far with a room.
    slides_m: dict[str, tuple[float, ...]] = field(default_factory=lambda: dict(
        parent=(0.004, 0.008), node=(0.005, -0.005, 0.01, -0.01), origin=(0.005, 0.01)))
    #: [m] kept inside each end of a cut's estimated room when the cut is moved: the room is estimated
    #: from the images, a few mm off (chosen on development vines: a wider margin found fewer clear points).
    room_margin_m: float = 0.002
    #: [deg] rotations about the organ axis tried for a tilted blade plane (fewer than for the square one:
    #: a fallback).
    tilt_turns_deg: tuple[float, ...] = (0.0, -30.0, 30.0, -60.0, 60.0)
    #: IK restart configurations drawn (from the planner's random stream) besides the home one.
    ik_seeds: int = 4
    #: [m] extra draw-backs of a pre-cut pose along its approach, used to route around the vine between cuts.
    clear_back_m: tuple[float, ...] = (0.12, 0.25)
    #: [m] cut poses whose approach passes closer than this to other wood are tried after the roomier ones.
    roomy_m: float = 0.006
    #: IK stall test (iterations without 1 % progress) of the cut-pose search, which tries 10-14 rotations
    #: from 5 starts for each pose and needs only some of them: its converging solves take few iterations,
    #: while the failing ones run to the test and take most of the search's. 20 instead of
    #: :data:`control.ik.STALL_ITER` (40, which arbitrary targets from far starts need) gives the same
    #: results on development vines apart from wall times (``benchmarks/bench_planning.py`` counts the
    #: iterations); 10 gives up on solves that converge after a plateau (tests/test_control.py).
    cut_pose_stall_iter: int = 20
    #: [rad] a joint-space segment is checked every this much travel of the joint that moves most (up to
    #: 17 mm of tool travel at the Panda's 0.85 m reach) while the planner looks for poses and routes ...
    transfer_step_rad: float = 0.02
    #: [rad] ... and every this much on the routes the arm will take (its transfers between pre-cut poses
    #: and home): about 4 mm of tool travel for one joint at full reach, under the 3 mm wire's diameter
    #: plus the blade's 4 mm thickness. At 0.02 rad (17 mm) the blade can pass through a wire between two
    #: samples.
    executed_step_rad: float = 0.005
    #: [m] on the transfers, the draw-backs and the way home, the shear keeps at least this far from what
    #: does not give way (the cordon, posts, wires, trunk): the route is checked at samples, not continuously,
    #: and the arm tracks it within about a millimetre at joint speed, so a route that only just clears the
    #: cordon at its samples grazes it. With samples at most 4 mm of tool travel apart (``executed_step_rad``),
    #: 3 mm at each sample leaves at least 1 mm between them. 0: touching is all that counts.
    transfer_clearance_m: float = 0.003

    def __post_init__(self) -> None:
        _check(self)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        out: dict[str, Any] = {"format": FORMAT}
        for k, v in d.items():
            if isinstance(v, tuple):
                v = list(v)
            elif isinstance(v, dict):
                v = {kind: list(moves) for kind, moves in v.items()}
            out[k] = v
        return out

    @classmethod
    def from_dict(cls, data: Any) -> "PlannerParams":
        """Parameters from a mapping of any of the field names (``format`` optional); unknown keys refused."""
        if not isinstance(data, dict):
            raise PlannerParamsError("a planner file is a table (TOML) or an object (JSON) of parameter names")
        if data.get("format", FORMAT) != FORMAT:
            raise PlannerParamsError(f"format {data.get('format')!r}: expected {FORMAT!r}")
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(str(k) for k in data if k not in names and k != "format")
        if unknown:
            raise PlannerParamsError(f"unknown key {unknown[0]!r}; known keys: {', '.join(names)}")
        values = {}
        for k, v in data.items():
            if k == "format":
                continue
            default = getattr(cls(), k)
            values[k] = _coerce(k, v, default)
        return cls(**values)


def _number(key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PlannerParamsError(f"{key}: expected a number, got {type(v).__name__}")
    try:
        x = float(v)
    except OverflowError:
        raise PlannerParamsError(f"{key}: number out of range") from None
    if not math.isfinite(x):
        raise PlannerParamsError(f"{key}: expected a finite number")
    return x


def _numbers(key: str, v: Any) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) > 32:
        raise PlannerParamsError(f"{key}: expected a list of at most 32 numbers")
    return tuple(_number(key, x) for x in v)


def _coerce(key: str, v: Any, default: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise PlannerParamsError(f"{key}: expected true or false")
        return v
    if isinstance(default, int):
        if isinstance(v, bool) or not isinstance(v, int):
            raise PlannerParamsError(f"{key}: expected a whole number")
        return v
    if isinstance(default, float):
        return _number(key, v)
    if isinstance(default, tuple):
        return _numbers(key, v)
    if isinstance(default, dict):
        if not isinstance(v, dict):
            raise PlannerParamsError(f"{key}: expected a table of {', '.join(CUT_KINDS)} -> list of moves [m]")
        bad = sorted(str(k) for k in v if k not in CUT_KINDS)
        if bad:
            raise PlannerParamsError(f"{key}: unknown cut kind {bad[0]!r}; expected {', '.join(CUT_KINDS)}")
        return {**default, **{kind: _numbers(f"{key}.{kind}", moves) for kind, moves in v.items()}}
    raise PlannerParamsError(f"{key}: cannot be set")  # pragma: no cover - every field is one of the above


def _check(p: PlannerParams) -> None:
    """Ranges: tilts and rotations in [-90, 90] deg, lengths within 5 cm, counts and steps as named."""
    for key in ("tilt_deg", "steep_tilt_deg", "side_deg", "tilt_turns_deg"):
        if any(not -90.0 <= a <= 90.0 for a in getattr(p, key)):
            raise PlannerParamsError(f"{key}: angles lie in [-90, 90] deg")
    if not 0 <= p.refine_steps <= 10:
        raise PlannerParamsError(f"refine_steps {p.refine_steps}: expected 0 to 10")
    for key, hi in (("shallow_m", 0.02), ("soft_depth_m", 0.02), ("room_margin_m", 0.02), ("transfer_clearance_m", 0.02),
                    ("sweep_clearance_m", 0.02), ("jaw_margin_m", 0.02)):
        if not 0.0 <= getattr(p, key) <= hi:
            raise PlannerParamsError(f"{key} {getattr(p, key)}: expected 0 to {hi} m")
    if not 0.0005 <= p.sweep_step_m <= 0.05:
        raise PlannerParamsError(f"sweep_step_m {p.sweep_step_m}: expected 0.0005 to 0.05 m")
    if not 0 <= p.ik_seeds <= 32:
        raise PlannerParamsError(f"ik_seeds {p.ik_seeds}: expected 0 to 32")
    if not 1 <= p.cut_pose_stall_iter <= 1000:
        raise PlannerParamsError(f"cut_pose_stall_iter {p.cut_pose_stall_iter}: expected 1 to 1000")
    if any(not 0.0 < b <= 0.5 for b in p.clear_back_m):
        raise PlannerParamsError("clear_back_m: draw-backs lie in (0, 0.5] m")
    if not 0.0 <= p.roomy_m <= 0.05:
        raise PlannerParamsError(f"roomy_m {p.roomy_m}: expected 0 to 0.05 m")
    for key in ("transfer_step_rad", "executed_step_rad"):
        if not 0.0 < getattr(p, key) <= 0.1:
            raise PlannerParamsError(f"{key} {getattr(p, key)}: expected more than 0, at most 0.1 rad")
    for key in ("jaw_shifts_m", "slides_m"):
        moves = getattr(p, key)
        if set(moves) != set(CUT_KINDS):
            raise PlannerParamsError(f"{key}: give the moves of each of {', '.join(CUT_KINDS)}")
        if any(abs(d) > 0.05 for m in moves.values() for d in m):
            raise PlannerParamsError(f"{key}: moves lie within 0.05 m of the pruning point")


def load_planner_params(path: str | Path) -> PlannerParams:
    """A planner file: TOML (``.toml``) or JSON; :class:`PlannerParamsError` names what is wrong."""
    path = Path(path)
    try:
        data = read_config_file(path)
    except InputError as exc:
        raise PlannerParamsError(f"--planner {path}: {exc}") from None
    try:
        return PlannerParams.from_dict(data)
    except PlannerParamsError as exc:
        raise PlannerParamsError(f"--planner {path}: {exc}") from None
