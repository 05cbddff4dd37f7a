"""The execution stage's record types: one attempt per cut target, as ``results.json["execution"]`` holds it.

A :class:`CutAttempt` says what the robot did for one target: executed (with the cuts it made, what it
touched and the time it spent) or refused (with the reason). :meth:`CutAttempt.to_json` writes the keys
``results.json`` has always had (``vinebench.trial/1``, docs/trials.md) and :meth:`CutAttempt.from_json`
reads them back, so a trial's file can be scored again (:func:`vinebench.scoring.score_trial` reads the
JSON form).

The cuts made (``CutEvent.to_dict``: organ, s, point, blade angle, ...) and the contacts
(``ContactRecord.to_dict``: with, organ, s, peak force, ...) stay in their own JSON record forms.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

#: An attempt's ``status``.
STATUSES = ("executed", "refused")


@dataclass
class TargetRecord:
    """The target an attempt was made at: its id, the (simulation-labelled) organ, the point [m] and the
    diameter [m] the planner was given, and how far fallbacks and jaw clearing moved it [m]."""

    id: str
    organ: int | None
    point_m: tuple[float, float, float]
    diameter_m: float
    moved_m: float | None = None

    @classmethod
    def of(cls, target) -> "TargetRecord":
        """The record of a :class:`control.planner.CutTarget`."""
        return cls(target.id, target.organ_id, tuple(round(float(v), 5) for v in target.position),
                   round(float(target.diameter), 5))

    def to_json(self) -> dict[str, Any]:
        d = {"id": self.id, "organ": self.organ, "point": list(self.point_m), "diameter": self.diameter_m}
        if self.moved_m is not None:
            d["moved_m"] = self.moved_m
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "TargetRecord":
        return cls(str(d["id"]), d.get("organ"), tuple(float(v) for v in d["point"]), float(d["diameter"]),
                   d.get("moved_m"))


@dataclass
class CutAttempt:
    """One target's attempt: ``status`` "executed" or "refused" (``reason`` in
    :data:`control.planner.REFUSAL_REASONS` or "damaging", ``detail`` one line)."""

    index: int  # the target's place in the pruning cuts (cut{index})
    target: TargetRecord
    status: str
    reason: str | None = None
    detail: str | None = None  # why it was refused
    base_x_m: float | None = None  # [m] the platform position it was made from
    angle_about_axis_rad: float | None = None  # [rad] the approach's rotation about the organ axis
    tracking_error_m: float | None = None  # [m] the tool's distance from the cut pose when the shear closed
    cuts: list[dict[str, Any]] = field(default_factory=list)  # CutEvent records, in the order they were made
    contacts: list[dict[str, Any]] = field(default_factory=list)  # ContactRecord records
    phase_time_s: dict[str, float] | None = None  # [s] simulated time per motion phase
    sim_time_s: float = 0.0  # [s] simulated time of the attempt
    withheld: str | None = None  # why the shear was not closed (a neighbour pushed into the jaw)
    stalled: str | None = None  # how the blade stalled in the wood
    retry: str | None = None  # what happened to a second approach
    #: per arm joint the largest |tau| / tau_limit [-] over the attempt, tau the torque law's demand
    #: before saturation (control.limits): above 1 the joint was asked for more than its URDF limit
    peak_torque_ratio: list[float] | None = None
    min_joint_margin_rad: float | None = None  # [rad] nearest any arm joint came to a URDF limit; < 0 outside
    self_collisions: int | None = None  # control steps in which the arm touched itself (the planner's check)
    side: str | None = None  # the side of the row the arm made it from ("-y", "+y": control.robots.ARM_SIDES)
    #: the attempt's arm motions in order, each {"phase", "motion_time_s", "time_optimal_s"} [s]
    #: (control.executor.MotionRecord: the time it ran and ruckig's bound at the arm's full limits)
    motions: list[dict[str, Any]] | None = None
    #: the tool the arm made it with (its ``name``), when the robot carries a tool set (``--tool A+B``)
    tool: str | None = None

    @property
    def executed(self) -> bool:
        return self.status == "executed"

    @property
    def over_torque(self) -> bool:
        """True when a joint's torque demand exceeded its limit (:func:`over_torque`)."""
        return over_torque(self.to_json())

    @property
    def limit_violation(self) -> bool:
        """True when an executed attempt exceeded a torque limit, left a joint range or touched itself."""
        return self.executed and (self.over_torque or (self.min_joint_margin_rad or 0.0) < 0.0
                                  or (self.self_collisions or 0) > 0)

    def to_json(self) -> dict[str, Any]:
        """The ``results.json["execution"]`` item."""
        d: dict[str, Any] = {"index": self.index, "target": self.target.to_json(), "status": self.status,
                             "reason": self.reason}
        if self.executed:
            d.update({"base_x": self.base_x_m, "angle_about_axis_rad": self.angle_about_axis_rad,
                      "tracking_error_m": self.tracking_error_m, "cuts": self.cuts, "contacts": self.contacts,
                      "phase_time_s": self.phase_time_s, "sim_time_s": self.sim_time_s})
        else:
            d.update({"detail": self.detail, "cuts": self.cuts, "contacts": self.contacts, "sim_time_s": self.sim_time_s})
        for key, value in (("withheld", self.withheld), ("stalled", self.stalled), ("retry", self.retry),
                           ("side", self.side), ("peak_torque_ratio", self.peak_torque_ratio),
                           ("min_joint_margin_rad", self.min_joint_margin_rad), ("self_collisions", self.self_collisions),
                           ("motions", self.motions), ("tool", self.tool)):
            if value is not None:
                d[key] = value
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "CutAttempt":
        status = d.get("status")
        if status not in STATUSES:
            raise ValueError(f"attempt {d.get('index')}: status {status!r} is not one of {', '.join(STATUSES)}")
        return cls(index=int(d["index"]), target=TargetRecord.from_json(d["target"]), status=status,
                   reason=d.get("reason"), detail=d.get("detail"), base_x_m=d.get("base_x"),
                   angle_about_axis_rad=d.get("angle_about_axis_rad"), tracking_error_m=d.get("tracking_error_m"),
                   cuts=list(d.get("cuts", [])), contacts=list(d.get("contacts", [])),
                   phase_time_s=d.get("phase_time_s"), sim_time_s=float(d.get("sim_time_s", 0.0)),
                   withheld=d.get("withheld"), stalled=d.get("stalled"), retry=d.get("retry"), side=d.get("side"),
                   peak_torque_ratio=d.get("peak_torque_ratio"), min_joint_margin_rad=d.get("min_joint_margin_rad"),
                   self_collisions=d.get("self_collisions"), motions=d.get("motions"), tool=d.get("tool"))

    @classmethod
    def refused(cls, index: int, target: TargetRecord, reason: str, detail: str) -> "CutAttempt":
        return cls(index, target, "refused", reason, detail)


def over_torque(attempt: Mapping[str, Any]) -> bool:
    """True when an attempt's JSON form (results.json's ``execution`` item) has a ``peak_torque_ratio`` over 1."""
    return max(attempt.get("peak_torque_ratio") or (), default=0.0) > 1.0
