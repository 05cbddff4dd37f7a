"""The cutting tool as data: ``vinebench.tool/1`` JSON files, read into :class:`ToolSpec`.

A tool is a rigid body bolted to the arm's flange (link ``shear``), one moving part on one joint
(link ``shear_blade`` on ``shear_joint``: the moving blade of a shear, the spinning bit of a rotary
cutter) and the tool frame (link ``tool``, the cutting point). Everything is in the flange frame
(z out of the flange) [m, kg, rad]. The tool frame's axes are the flange's: x = the blade-plane
normal (the organ's axis at a cut), z = the approach direction; the moving part's edge closes
towards -y (docs/control.md, docs/tools.md).

The URDF (:func:`control.description.robot_urdf`), the collision checks (MuJoCo geoms from that
URDF), the planner and the cutting model all read one :class:`ToolSpec`. Shipped tools live as JSON
package data in ``control/tools/`` and are found by name (:func:`load_tool`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

FORMAT = "vinebench.tool/1"
DEFAULT_TOOL = "bypass25"
KINDS = ("bypass", "rotary")
#: Blade types and the factor on the wood's cutting strength each needs (docs/tools.md): a flat blade
#: 1; a serrated one 440 / 263 (Sessiz et al.: 440 N serrated against 263 N flat on the same canes);
#: a spinning bit mills the kerf, so its feed force is a fiftieth of a blade's shearing force (a model
#: choice, a router's feed of some 20 N through a 10 mm cane: the spindle's torque does the work, the
#: feed only presses the bit on, and the arm reacts all of it).
BLADE_FORCE_FACTOR = {"flat": 1.0, "serrated": 440.0 / 263.0, "bit": 0.02}
#: [N per mm^2 of cross-section, flat blade] the range of dormant canes' cutting strength k across
#: cultivars: a 10 mm cane needs 785-1,414 N, the span of the peak forces Ozdemir et al. measured
#: (982 N Tannat to 1,398 N Cabernet Franc; specific cutting energy 0.22-0.26 J/mm^2). The vine
#: generator draws each vine's k from it; the planner refuses a cut only when even the low end is
#: beyond the tool.
CULTIVAR_STRENGTH_N_PER_MM2 = (10.0, 18.0)
#: Share of the cutting force that pushes the wood (and, opposite, the tool) while the blade goes
#: through it, by tool kind. A bypass shear squeezes the wood between its blades: the fixed blade (the
#: hook) holds the wood against the moving one, so their forces cancel inside the tool and none is left
#: over for the arm or the cane (what the closing blade does to the cane before it cuts is the contact
#: the simulation models anyway). A rotary cutter has nothing behind the wood, so its whole feed force is
#: reacted through the arm and pushes the cane.
REACTION_SHARE = {"bypass": 0.0, "rotary": 1.0}
#: The most a rotary cutter's feed slows to keep its force within what the arm holds (:meth:`ToolSpec.held_feed`).
#: A spinning bit's feed force grows with its feed rate (the chip each cutting edge takes), while the energy
#: per cut stays that of the section: at 1/s of its feed rate the bit presses with 1/s of the force for s
#: times as long.
MAX_FEED_SLOWDOWN = 8.0
JOINT_TYPES = ("revolute", "prismatic")
SHAPE_TYPES = ("box", "cylinder", "capsule")
TOOLS_DIR = Path(__file__).with_name("tools")


class ToolError(ValueError):
    """A tool name or file the user can fix; the message names the file and the field."""


@dataclass(frozen=True)
class Shape:
    """One collision shape: a box (``size_m`` = full x, y, z sizes) or a cylinder / capsule along z
    (``size_m`` = radius, length of the straight part) centred at ``centre_m`` [m]."""

    type: str
    centre_m: tuple[float, float, float]
    size_m: tuple[float, ...]

    @property
    def reach_m(self) -> float:
        """[m] the farthest any point of the shape lies from its frame's origin."""
        c = math.sqrt(sum(x * x for x in self.centre_m))
        if self.type == "box":
            return c + 0.5 * math.sqrt(sum(x * x for x in self.size_m))
        r, length = self.size_m[0], self.size_m[1]
        return c + (math.hypot(r, 0.5 * length) if self.type == "cylinder" else r + 0.5 * length)

    def to_json(self) -> dict[str, Any]:
        return {"type": self.type, "centre_m": list(self.centre_m), "size_m": list(self.size_m)}


@dataclass(frozen=True)
class Part:
    """A rigid part: its mass [kg], spread evenly over its first shape (the inertia's), and its shapes."""

    mass_kg: float
    shapes: tuple[Shape, ...]

    def to_json(self) -> dict[str, Any]:
        return {"mass_kg": self.mass_kg, "shapes": [s.to_json() for s in self.shapes]}


@dataclass(frozen=True)
class MovingPart(Part):
    """The moving blade or bit: a joint at ``origin_m`` (in the body frame) about / along ``axis``;
    position 0 is open, ``closed`` [rad or m] is closed; ``range`` [rad or m] is the joint's limit.
    Shapes are in the joint's frame at position 0."""

    joint: str = "revolute"
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    closed: float = 0.0
    range: tuple[float, float] = (0.0, 0.0)

    @property
    def travel_m(self) -> float:
        """[m] the farthest any point of the part moves from open to closed: along the joint's stroke, or
        on the arc its farthest point from the joint's origin sweeps."""
        if self.joint == "prismatic":
            return self.closed
        return self.closed * max(s.reach_m for s in self.shapes)

    def sweep(self, step_m: float) -> tuple[float, ...]:
        """Positions [rad or m] from open (excluded) to ``closed`` (included), evenly spaced, at which no
        point of the part has moved more than ``step_m`` [m] since the last: the closing sweep sampled so
        that a gap kept at each sample leaves at least the gap less half a step between them."""
        n = max(1, math.ceil(self.travel_m / step_m - 1e-9))
        return tuple(self.closed * k / n for k in range(1, n + 1))

    def to_json(self) -> dict[str, Any]:
        return {"joint": self.joint, "origin_m": list(self.origin_m), "axis": list(self.axis), "closed": self.closed,
                "range": list(self.range), **super().to_json()}


@dataclass(frozen=True)
class ToolSpec:
    """A cutting tool (the ``vinebench.tool/1`` file's fields; docs/tools.md).

    ``jaw_opening_m``: the open gap at the cutting point (a shear's blade edges; a rotary cutter's
    stroke across it): no wood thicker than that fits. ``max_force_n``: the largest force the blade
    applies to the wood; a cut needs ``k * blade factor * cross-section`` (:meth:`force_needed_n`).
    ``closing_time_s``: open to closed. ``tool_frame_m``: flange to cutting point along the flange axes.
    """

    name: str
    kind: str
    blade: str
    jaw_opening_m: float
    max_force_n: float
    closing_time_s: float
    tool_frame_m: tuple[float, float, float]
    body: Part
    moving: MovingPart
    description: str = ""

    @property
    def mass_kg(self) -> float:
        """[kg] the whole tool."""
        return self.body.mass_kg + self.moving.mass_kg

    @property
    def force_factor(self) -> float:
        """The blade type's factor on the wood's cutting strength (:data:`BLADE_FORCE_FACTOR`)."""
        return BLADE_FORCE_FACTOR[self.blade]

    def force_needed_n(self, diameter_m: float, strength_n_per_mm2: float) -> float:
        """[N] the force this tool's blade needs to cut wood of ``diameter_m`` whose cutting strength is
        ``strength_n_per_mm2`` (force per mm^2 of cross-section with a flat blade): F = factor k pi d^2 / 4."""
        d_mm = 1000.0 * diameter_m
        return self.force_factor * strength_n_per_mm2 * math.pi * d_mm * d_mm / 4.0

    def largest_cut_m(self, strength_n_per_mm2: float) -> float:
        """[m] the thickest wood of that strength the tool cuts: its force and its opening both cover it."""
        d_mm = math.sqrt(4.0 * self.max_force_n / (math.pi * self.force_factor * strength_n_per_mm2))
        return min(d_mm / 1000.0, self.jaw_opening_m)

    def reaction_n(self, diameter_m: float, strength_n_per_mm2: float) -> float:
        """[N] the force on the wood (and, opposite, on the tool) while the blade cuts it (:data:`REACTION_SHARE`)."""
        return REACTION_SHARE[self.kind] * self.force_needed_n(diameter_m, strength_n_per_mm2)

    def held_feed(self, diameter_m: float, strength_n_per_mm2: float, limit_n: float | None) -> tuple[float, float]:
        """(reaction [N], slowdown [-]) of a cut whose feed may press with at most ``limit_n`` [N] (None: no
        limit): the feed slows by the factor its force exceeds the limit, up to :data:`MAX_FEED_SLOWDOWN`,
        and presses with its :meth:`reaction_n` divided by that factor, for that many times as long."""
        push = self.reaction_n(diameter_m, strength_n_per_mm2)
        if limit_n is None or push <= limit_n:
            return push, 1.0
        slow = min(MAX_FEED_SLOWDOWN, push / max(limit_n, 1e-9))
        return push / slow, slow

    def traverse_time_s(self, diameter_m: float) -> float:
        """[s] how long the closing blade takes through wood of ``diameter_m``: its share of the opening."""
        return self.closing_time_s * min(1.0, diameter_m / self.jaw_opening_m)

    def can_cut(self, diameter_m: float, strength_n_per_mm2: float) -> bool:
        """Whether wood of ``diameter_m`` fits the opening and the tool's force covers what it needs."""
        return diameter_m <= self.jaw_opening_m and self.force_needed_n(diameter_m, strength_n_per_mm2) <= self.max_force_n

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "name": self.name, "kind": self.kind, "blade": self.blade,
                "description": self.description, "jaw_opening_m": self.jaw_opening_m,
                "max_force_n": self.max_force_n, "closing_time_s": self.closing_time_s,
                "tool_frame_m": list(self.tool_frame_m), "body": self.body.to_json(), "moving": self.moving.to_json()}

    @classmethod
    def from_json(cls, doc: Any, source: str = "tool") -> "ToolSpec":
        """Validate a ``vinebench.tool/1`` document strictly; :class:`ToolError` names ``source`` and the field."""
        r = _Reader(source)
        top = r.obj(doc, "", {"format", "name", "kind", "blade", "jaw_opening_m", "max_force_n", "closing_time_s",
                              "tool_frame_m", "body", "moving"}, {"description"})
        if top["format"] != FORMAT:
            r.fail("format", f"is {top['format']!r}, expected {FORMAT!r}")
        name = r.text(top["name"], "name")
        kind = r.choice(top["kind"], "kind", KINDS)
        blade = r.choice(top["blade"], "blade", tuple(BLADE_FORCE_FACTOR))
        mv = r.obj(top["moving"], "moving", {"joint", "origin_m", "axis", "closed", "range", "mass_kg", "shapes"})
        joint = r.choice(mv["joint"], "moving.joint", JOINT_TYPES)
        axis = r.vec(mv["axis"], "moving.axis", 3)
        if abs(math.sqrt(sum(a * a for a in axis)) - 1.0) > 1e-6:
            r.fail("moving.axis", "must be a unit vector")
        closed = r.positive(mv["closed"], "moving.closed")
        lo, hi = r.vec(mv["range"], "moving.range", 2)
        if not lo <= 0.0 < closed <= hi:
            r.fail("moving.range", f"must hold 0 (open) and closed ({closed:g}): lower <= 0 < closed <= upper")
        body = r.part(top["body"], "body")
        moving_part = r.part({"mass_kg": mv["mass_kg"], "shapes": mv["shapes"]}, "moving")
        return cls(
            name=name, kind=kind, blade=blade,
            jaw_opening_m=r.positive(top["jaw_opening_m"], "jaw_opening_m"),
            max_force_n=r.positive(top["max_force_n"], "max_force_n"),
            closing_time_s=r.positive(top["closing_time_s"], "closing_time_s"),
            tool_frame_m=r.vec(top["tool_frame_m"], "tool_frame_m", 3),
            body=body,
            moving=MovingPart(moving_part.mass_kg, moving_part.shapes, joint, r.vec(mv["origin_m"], "moving.origin_m", 3),
                              axis, closed, (lo, hi)),
            description=r.text(top.get("description", ""), "description", empty_ok=True),
        )


class _Reader:
    """Strict field readers: each failure is one line naming the source and the field."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, why: str):
        raise ToolError(f"{self.source}: {field or 'the document'} {why}")

    def obj(self, v: Any, field: str, required: set[str], optional: set[str] = frozenset()) -> dict:
        if not isinstance(v, dict):
            self.fail(field, "must be a JSON object")
        prefix = f"{field}." if field else ""
        for k in sorted(set(v) - required - set(optional)):
            self.fail(prefix + k, f"is not a field of {FORMAT} (fields: {', '.join(sorted(required | set(optional)))})")
        for k in sorted(required - set(v)):
            self.fail(prefix + k, "is missing")
        return v

    def number(self, v: Any, field: str) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(field, f"must be a finite number, not {v!r}")
        return float(v)

    def positive(self, v: Any, field: str) -> float:
        x = self.number(v, field)
        if x <= 0:
            self.fail(field, f"must be positive, not {v!r}")
        return x

    def vec(self, v: Any, field: str, n: int) -> tuple[float, ...]:
        if not isinstance(v, list) or len(v) != n:
            self.fail(field, f"must be a list of {n} numbers, not {v!r}")
        return tuple(self.number(a, f"{field}[{i}]") for i, a in enumerate(v))

    def text(self, v: Any, field: str, empty_ok: bool = False) -> str:
        if not isinstance(v, str) or not (v.strip() or empty_ok):
            self.fail(field, f"must be a non-empty string, not {v!r}")
        return v

    def choice(self, v: Any, field: str, choices: tuple[str, ...]) -> str:
        if v not in choices:
            self.fail(field, f"is {v!r}: choose one of {', '.join(choices)}")
        return v

    def part(self, v: Any, field: str) -> Part:
        d = self.obj(v, field, {"mass_kg", "shapes"})
        shapes = d["shapes"]
        if not isinstance(shapes, list) or not shapes:
            self.fail(f"{field}.shapes", "must be a non-empty list of shapes")
        out = []
        for i, s in enumerate(shapes):
            f = f"{field}.shapes[{i}]"
            sd = self.obj(s, f, {"type", "centre_m", "size_m"})
            kind = self.choice(sd["type"], f"{f}.type", SHAPE_TYPES)
            n = 3 if kind == "box" else 2
            size = self.vec(sd["size_m"], f"{f}.size_m", n)
            for j, a in enumerate(size):
                if a <= 0:
                    self.fail(f"{f}.size_m[{j}]", f"must be positive, not {a:g}")
            out.append(Shape(kind, self.vec(sd["centre_m"], f"{f}.centre_m", 3), size))
        return Part(self.positive(d["mass_kg"], f"{field}.mass_kg"), tuple(out))


def as_tool(tool: "ToolSpec | str | Path | None") -> ToolSpec:
    """``tool`` itself, a shipped tool by name or a ``vinebench.tool/1`` file by path (:func:`load_tool`),
    or the default tool for None."""
    if isinstance(tool, ToolSpec):
        return tool
    return load_tool(DEFAULT_TOOL if tool is None else tool)


def beyond_tool_note(tool: ToolSpec, diameter_m: float, strength_n_per_mm2: float) -> str:
    """Why ``tool`` cannot cut wood of ``diameter_m`` and strength ``strength_n_per_mm2`` (one phrase)."""
    if diameter_m > tool.jaw_opening_m:
        return f"{diameter_m * 1000:.1f} mm is thicker than {tool.name}'s {tool.jaw_opening_m * 1000:.0f} mm opening"
    need = tool.force_needed_n(diameter_m, strength_n_per_mm2)
    return (f"{diameter_m * 1000:.1f} mm at {strength_n_per_mm2:g} N/mm^2 needs {need:.0f} N, over {tool.name}'s "
            f"{tool.max_force_n:.0f} N")


def shipped_tools() -> list[str]:
    """Names of the tools that ship with vinebench (``control/tools/*.json``), sorted."""
    return sorted(p.stem for p in TOOLS_DIR.glob("*.json"))


def load_tool(name_or_file: str | Path) -> ToolSpec:
    """A shipped tool by name, or a ``vinebench.tool/1`` file by path; :class:`ToolError` if neither."""
    text = str(name_or_file)
    path = TOOLS_DIR / f"{text}.json" if text in shipped_tools() else Path(text)
    if not path.is_file():
        raise ToolError(f"tool {text!r}: neither a shipped tool ({', '.join(shipped_tools())}) nor a file")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ToolError(f"{path}: not a readable JSON file ({exc})") from None
    tool = ToolSpec.from_json(doc, str(path))
    return tool


#: Joins the tools of a tool set in ``--tool`` (``bypass25+narrow_nose+rotary``): the arm carries the first,
#: a tool changer on the platform holds the others.
TOOL_SET_SEP = "+"


def load_tool_set(text: str | Path) -> tuple[ToolSpec, ...]:
    """The tools of ``--tool NAME|FILE`` or ``--tool A+B+...`` (each a shipped name or a file), the mounted one
    first; :class:`ToolError` for an unknown one or a tool named twice. Members are read left to right, each
    the shortest run of ``+``-joined pieces that names a shipped tool or an existing file, so a file whose
    name has a ``+`` in it is one member."""
    text = str(text)
    known = set(shipped_tools())
    pieces = text.split(TOOL_SET_SEP)
    parts, start = [], 0
    for end in range(1, len(pieces) + 1):
        run = TOOL_SET_SEP.join(pieces[start:end])
        if run in known or (run and Path(run).is_file()):
            parts.append(run)
            start = end
    rest = pieces[start:]
    if rest:
        if not all(rest):
            raise ToolError(f"tool set {text!r}: an empty name between {TOOL_SET_SEP!r} signs")
        load_tool(rest[0])  # neither a shipped tool nor a file: raises, naming it
    tools = tuple(load_tool(p) for p in parts)
    names = [t.name for t in tools]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ToolError(f"tool set {text!r}: {', '.join(twice)} named more than once")
    return tools


def as_tool_set(tools) -> tuple[ToolSpec, ...]:
    """A tool set from one tool (:func:`as_tool`: a ToolSpec, a name, a file or None), a ``+`` set
    (:func:`load_tool_set`) or a sequence of those, the mounted one first."""
    if isinstance(tools, (list, tuple)):
        out = tuple(as_tool(t) for t in tools)
        if not out:
            raise ToolError("tool set: no tool")
        return out
    if isinstance(tools, (str, Path)):
        return load_tool_set(tools)
    return (as_tool(tools),)


def can_any_cut(tools, diameter_m: float, strength_n_per_mm2: float) -> bool:
    """Whether some tool of ``tools`` (a ToolSpec or a sequence of them) cuts that wood (:meth:`ToolSpec.can_cut`)."""
    return any(t.can_cut(diameter_m, strength_n_per_mm2) for t in (tools if isinstance(tools, (list, tuple)) else (tools,)))


__all__ = ["BLADE_FORCE_FACTOR", "CULTIVAR_STRENGTH_N_PER_MM2", "MAX_FEED_SLOWDOWN", "REACTION_SHARE", "DEFAULT_TOOL", "FORMAT",
           "KINDS", "MovingPart", "Part", "Shape", "TOOL_SET_SEP", "ToolError", "ToolSpec", "as_tool", "as_tool_set",
           "beyond_tool_note", "can_any_cut", "load_tool", "load_tool_set", "shipped_tools"]
