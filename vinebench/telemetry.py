"""``telemetry.json``: the trial's control steps, downsampled, for the report's plots.

One sample every :data:`EVERY` control steps (50 Hz at the 2 ms control period), over both passes of
the execution stage::

    {"format": "vinebench.telemetry/1", "every_steps": 10, "control_dt_s": 0.002,
     "joints": ["panda_joint1", ...],
     "t_s": [...], "phase": ["to_pre", ...], "tracking_error_m": [...],
     "contact_force_n": [...], "torque_ratio": [[...per joint...], ...]}

``tracking_error_m`` [m]: the tool's distance between its pose at the measured joints and at the
reference joints (the kinematic model, at the sample's step). ``contact_force_n`` [N] and
``torque_ratio`` [-] are the largest over the sample's steps: the robot's largest contact normal force
on the vine, and per arm joint |tau| / tau_limit with tau the torque law's demand
(:class:`control.limits.JointLimits`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

FORMAT = "vinebench.telemetry/1"
#: One sample every this many control steps.
EVERY = 10


@dataclass
class Telemetry:
    """The samples so far; :meth:`step` is called every control step."""

    joints: tuple[str, ...]
    control_dt_s: float
    every_steps: int = EVERY
    t_s: list[float] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    tracking_error_m: list[float] = field(default_factory=list)
    contact_force_n: list[float] = field(default_factory=list)
    torque_ratio: list[list[float]] = field(default_factory=list)
    #: [s] added to each step's time: a second world's clock starts at 0, and the passes make one time line
    offset_s: float = 0.0
    _steps: int = 0
    _force: float = 0.0
    _ratio: np.ndarray | None = None

    def step(self, t_s: float, phase: str, tool_error_m, contact_force_n: float, torque_ratio: np.ndarray) -> None:
        """One control step at time ``t_s`` [s]; ``tool_error_m()`` [m] is called on sampled steps only."""
        self._force = max(self._force, float(contact_force_n))
        self._ratio = torque_ratio.copy() if self._ratio is None else np.maximum(self._ratio, torque_ratio)
        self._steps += 1
        if self._steps % self.every_steps:
            return
        self.t_s.append(round(float(t_s) + self.offset_s, 4))
        self.phase.append(phase)
        self.tracking_error_m.append(round(float(tool_error_m()), 6))
        self.contact_force_n.append(round(self._force, 3))
        self.torque_ratio.append([round(float(r), 4) for r in self._ratio])
        self._force, self._ratio = 0.0, None

    def pause(self, seconds: float, phase: str) -> None:
        """A stretch of ``seconds`` [s] after the last sample (after 0 when there is none) that the arm spent off
        the controller's log (a tool change), as ``phase``: a sample one period in and one at its end, with no
        tracking error, force or torque."""
        t0 = self.t_s[-1] if self.t_s else 0.0
        period = self.every_steps * self.control_dt_s
        for t in (t0 + min(period, float(seconds)), t0 + float(seconds)):
            self.t_s.append(round(t, 4))
            self.phase.append(phase)
            self.tracking_error_m.append(0.0)
            self.contact_force_n.append(0.0)
            self.torque_ratio.append([0.0] * len(self.joints))

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "every_steps": self.every_steps, "control_dt_s": self.control_dt_s,
                "joints": list(self.joints), "t_s": self.t_s, "phase": self.phase,
                "tracking_error_m": self.tracking_error_m, "contact_force_n": self.contact_force_n,
                "torque_ratio": self.torque_ratio}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "Telemetry":
        if d.get("format") != FORMAT:
            raise ValueError(f"telemetry: format {d.get('format')!r} is not {FORMAT}")
        return cls(tuple(d["joints"]), float(d["control_dt_s"]), int(d["every_steps"]), list(d["t_s"]),
                   list(d["phase"]), list(d["tracking_error_m"]), list(d["contact_force_n"]),
                   [list(r) for r in d["torque_ratio"]])

    @classmethod
    def read(cls, path: Path) -> "Telemetry":
        import json

        return cls.from_json(json.loads(Path(path).read_text()))
