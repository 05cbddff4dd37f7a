"""Approach parameters: how the shear comes in to a cut, as one documented, JSON-loadable dataclass.

One cut (``vinebench.sim_execution.execute_in_sim``)::

    joint moves (velocity/acceleration/jerk scales) --> pre-cut pose (standoff_m back along the
      approach axis) --(approach speed, straight line; the last near_wood_m at most near_wood_speed_mps)-->
      cut pose --(dwell, close)--> open --(retreat speed, straight line; the first near_wood_m likewise)-->
      pre-cut pose

The free joint moves between cuts run at ``velocity_scale`` / ``acceleration_scale`` /
``jerk_scale`` of the arm's limits (ruckig). ``approach_tilt_deg`` turns the requested
approach direction about the organ axis before planning (the planner then searches its
+-60 deg of free rotation about that tilted pose, :func:`control.ik.cut_pose_candidates`).

File format (``vinebench trial --approach params.json``, ``best_params.json`` of ``vinebench tune``)::

    {"format": "vinebench.approach/1", "standoff_m": 0.08, "approach_speed_mps": 0.05, ...}

Keys left out take their defaults; an unknown key or a value outside its range is refused
with one line naming the key and its range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vbcommon.files import InputError, read_json_file
from vinebench.errors import UsageError
from vinebench.sim_execution import MotionParams

FORMAT = "vinebench.approach/1"

#: (low, high) of every parameter, inclusive; the tuner searches these boxes.
RANGES: dict[str, tuple[float, float]] = {
    "standoff_m": (0.03, 0.20),
    "approach_speed_mps": (0.01, 0.25),
    "approach_accel_mps2": (0.1, 2.0),
    "velocity_scale": (0.1, 1.0),
    "acceleration_scale": (0.05, 1.0),
    "jerk_scale": (0.05, 1.0),
    "approach_tilt_deg": (-30.0, 30.0),
    "close_dwell_s": (0.0, 0.5),
    "close_timeout_s": (0.1, 1.0),
    "open_time_s": (0.0, 0.5),
    "retreat_speed_mps": (0.02, 0.50),
    "retreat_accel_mps2": (0.2, 3.0),
    "near_wood_m": (0.0, 0.08),
    "near_wood_speed_mps": (0.01, 0.25),
    "settle_timeout_s": (0.0, 1.0),
}

#: ApproachParams field -> :class:`vinebench.sim_execution.MotionParams` field it sets.
MOTION_FIELDS: dict[str, str] = {
    "approach_speed_mps": "approach_speed",
    "approach_accel_mps2": "approach_accel",
    "velocity_scale": "velocity_scale",
    "acceleration_scale": "acceleration_scale",
    "jerk_scale": "jerk_scale",
    "close_dwell_s": "close_dwell_s",
    "close_timeout_s": "close_timeout_s",
    "open_time_s": "open_time_s",
    "retreat_speed_mps": "retreat_speed",
    "retreat_accel_mps2": "retreat_accel",
    "near_wood_m": "near_wood_m",
    "near_wood_speed_mps": "near_wood_speed",
    "settle_timeout_s": "settle_timeout_s",
}
#: Fields applied before execution, on the planner's side (:meth:`ApproachParams.planner_kwargs`, :meth:`tilt`).
PLANNER_FIELDS = ("standoff_m", "approach_tilt_deg")
#: Fields that may be null: the executor's own behaviour (jerk limits scaled like accelerations,
#: the retreat at the approach's speed).
NULLABLE = ("jerk_scale", "retreat_speed_mps")
def _finite(v: int | float) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an int beyond float range
        return False


def _default(name: str) -> float | None:
    """The executor's (or planner's) current default of ``name``, so ApproachParams() changes nothing."""
    if name == "standoff_m":
        import inspect

        from control.planner import Planner

        return float(inspect.signature(Planner.__init__).parameters["standoff"].default)
    if name == "approach_tilt_deg":
        return 0.0
    return getattr(MotionParams(), MOTION_FIELDS[name])


@dataclass(frozen=True)
class ApproachParams:
    """How the shear approaches, closes and retreats. Defaults are the planner's and executor's current
    values, so ``ApproachParams()`` changes nothing.

    standoff_m: pre-cut pose distance back from the cut pose along the approach axis [m];
    approach_speed_mps / approach_accel_mps2: tool speed [m/s] and acceleration [m/s^2] on the straight
        approach;
    velocity_scale / acceleration_scale / jerk_scale: fractions of the arm's joint velocity,
        acceleration and jerk limits for free joint moves [-] (null jerk_scale: jerk scaled like
        acceleration, as ``control.trajectory.Limits.of`` does);
    approach_tilt_deg: rotation of the requested approach about the organ axis [deg]
        (right-handed about the target's x axis, the organ's direction);
    close_dwell_s: hold at the cut pose before closing, letting a pushed cane settle [s];
    close_timeout_s: how long the shear may take to close [s];
    open_time_s: time given to open the shear after the cut [s];
    retreat_speed_mps / retreat_accel_mps2: tool speed [m/s] and acceleration [m/s^2] on the straight
        way back out to the pre-cut pose (null speed: the approach's, as the executor retreats on the
        reversed approach);
    near_wood_m / near_wood_speed_mps: the last near_wood_m [m] of the approach and the first of the
        retreat, where the open jaw passes the cut cane and its neighbours, run at no more than
        near_wood_speed_mps [m/s] (a guarded move; near_wood_m 0: no slow stretch);
    settle_timeout_s: when a neighbour is pushed into the open jaw at the cut pose, how long the arm may
        hold there for it to swing back out before the cut is withheld [s] (0: withheld at once).
    """

    standoff_m: float = _default("standoff_m")
    approach_speed_mps: float = _default("approach_speed_mps")
    approach_accel_mps2: float = _default("approach_accel_mps2")
    velocity_scale: float = _default("velocity_scale")
    acceleration_scale: float = _default("acceleration_scale")
    jerk_scale: float | None = _default("jerk_scale")
    approach_tilt_deg: float = _default("approach_tilt_deg")
    close_dwell_s: float = _default("close_dwell_s")
    close_timeout_s: float = _default("close_timeout_s")
    open_time_s: float = _default("open_time_s")
    retreat_speed_mps: float | None = _default("retreat_speed_mps")
    retreat_accel_mps2: float = _default("retreat_accel_mps2")
    near_wood_m: float = _default("near_wood_m")
    near_wood_speed_mps: float = _default("near_wood_speed_mps")
    settle_timeout_s: float = _default("settle_timeout_s")

    def __post_init__(self) -> None:
        for name, (lo, hi) in RANGES.items():
            v = getattr(self, name)
            if v is None and name in NULLABLE:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v):
                raise UsageError(f"approach parameter {name}: expected a number in [{lo:g}, {hi:g}], got {v!r}")
            if not lo <= float(v) <= hi:
                raise UsageError(f"approach parameter {name} = {v:g}: out of range, choose a value in [{lo:g}, {hi:g}]")
            object.__setattr__(self, name, float(v))

    # -- files ------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "approach parameters") -> "ApproachParams":
        """Parameters from a dict (``format`` optional); unknown keys are refused."""
        if not isinstance(data, dict):
            raise UsageError(f"{source}: expected a JSON object of approach parameters")
        fmt = data.get("format", FORMAT)
        if fmt != FORMAT:
            raise UsageError(f"{source}: format {fmt!r} is not {FORMAT!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        for key in data:
            if key != "format" and key not in names:
                raise UsageError(f"{source}: unknown approach parameter {key!r}; known: {', '.join(sorted(names))}")
        try:
            return cls(**{k: v for k, v in data.items() if k != "format"})
        except UsageError as exc:
            raise UsageError(f"{source}: {exc}") from None

    @classmethod
    def from_json(cls, path: str | Path) -> "ApproachParams":
        """Load a ``vinebench.approach/1`` file (``trial --approach``)."""
        path = Path(path)
        try:
            data = read_json_file(path)
        except InputError as exc:
            raise UsageError(f"--approach {path}: {exc}") from None
        return cls.from_dict(data, f"--approach {path}")

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, **dataclasses.asdict(self)}

    def to_json(self, path: str | Path) -> None:
        from vinebench.io import write_json

        write_json(path, self.to_dict())

    # -- where each parameter goes ------------------------------------------------------
    def to_motion_params(self) -> MotionParams:
        """The executor's :class:`vinebench.sim_execution.MotionParams` (a null keeps its meaning there)."""
        return MotionParams(**{theirs: getattr(self, mine) for mine, theirs in MOTION_FIELDS.items()})

    def planner_kwargs(self) -> dict[str, float]:
        """Keyword arguments for :class:`control.planner.Planner`."""
        return {"standoff": self.standoff_m}

    def tilt(self, target):
        """``target`` (:class:`control.planner.CutTarget`) with its approach turned by ``approach_tilt_deg``
        about its own x axis (the organ's axis); the cut point stays."""
        if self.approach_tilt_deg == 0.0:
            return target
        import pinocchio as pin

        from control.ik import rotate_about_x

        T = rotate_about_x(target.pose(), math.radians(self.approach_tilt_deg))
        q = pin.Quaternion(T[:3, :3])
        return dataclasses.replace(target, quaternion=np.array([q.w, q.x, q.y, q.z]))

    def vector(self, names: tuple[str, ...]) -> np.ndarray:
        """Values of ``names``; a null reads as what it means (jerk_scale: acceleration_scale,
        retreat_speed_mps: approach_speed_mps)."""
        stand_in = {"jerk_scale": "acceleration_scale", "retreat_speed_mps": "approach_speed_mps"}
        vals = [getattr(self, n) if getattr(self, n) is not None else getattr(self, stand_in[n]) for n in names]
        return np.array(vals, dtype=np.float64)

    @classmethod
    def from_vector(cls, names: tuple[str, ...], values) -> "ApproachParams":
        """Defaults with ``names`` set from ``values`` (clipped into their ranges: a Box action's float32
        rounding must not leave the range)."""
        kw = {n: float(np.clip(float(v), *RANGES[n])) for n, v in zip(names, values)}
        return cls(**kw)


def tunable() -> tuple[str, ...]:
    """The parameters the tuner and PruneVine-v0 vary, in :data:`RANGES` order: every one, as each takes
    effect (:data:`MOTION_FIELDS` on the executor's side, :data:`PLANNER_FIELDS` on the planner's)."""
    return tuple(RANGES)


__all__ = ["FORMAT", "MOTION_FIELDS", "PLANNER_FIELDS", "RANGES", "ApproachParams", "tunable"]
