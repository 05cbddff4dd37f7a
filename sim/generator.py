"""Procedural spur-pruned vines: ``generate(seed) -> VineSpec``.

The default style reproduces the seed paper's potted vineyard (section
"Dataset"): a horizontal bilateral cordon on a wire, about five pruning regions
per side, each a new region (a cane straight on the cordon), a spur with 1-3
canes, or an arm carrying spurs and canes (Fig. "pruning region" and Table
"Relationships between the different types of organs"). On top of the typical
vine it mixes in the cases the paper's assessments (section "Pruning Points
Detection") must handle: ventral and intermediate regions, regions too close to each other,
canes too thin or too thick, leaning, curved and crossing canes.

Everything random comes from one ``np.random.default_rng(seed)``; the same seed
and style give the same spec, byte for byte. The world frame is the spec's:
metres, z up, x along the row, vine near y = 0, camera on the y < 0 side.

Each organ carries a ``tags`` list (extra key) naming the cases it belongs to:
``new_region``, ``ventral``, ``intermediate``, ``too_close``, ``too_thin``, ``too_thick``,
``leaning``, ``curved``, ``crossing``. The geometric tags (``too_close``,
``too_thin``, ``too_thick``, ``leaning``, ``curved``) are computed from the
final geometry with the thresholds of the style, so a tag always describes
the organ as it is.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from control.tool_spec import CULTIVAR_STRENGTH_N_PER_MM2
from sim.geometry import exit_arc_length
from sim.spec import WOOD_KEY, WOOD_STRENGTH_KEY, Organ, VineSpec, validate_spec

Range = tuple[float, float]
IntRange = tuple[int, int]


class StyleError(ValueError):
    """A bad style parameter or ``--set key=value`` override; the message names the key."""

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key

#: The wood's cutting strength per vine, from its own random stream (seed, WOOD_STREAM).
WOOD_STREAM = 1


@dataclass(frozen=True)
class CordonSpurStyle:
    """Parameters of a cordon-trained, spur-pruned vine. Ranges are (low, high), sampled uniformly.

    Lengths and radii in metres, angles in degrees, probabilities in [0, 1].
    """

    # -- cordon and trunk ---------------------------------------------------
    cordon_height_m: Range = (0.9, 1.1)
    """Height of the cordon axis above the ground [m]; the cordon wire runs just under it."""
    cordon_radius_m: Range = (0.015, 0.025)
    """Cordon radius [m] (15-25 mm radius, i.e. 30-50 mm diameter)."""
    cordon_tip_margin_m: Range = (0.04, 0.10)
    """Cordon length beyond the outermost region on each side [m]; sets the half-lengths."""
    cordon_sag_m: Range = (-0.02, 0.02)
    """Height change of the cordon from the trunk to each tip (a parabola) [m]."""
    cordon_wobble_m: float = 0.006
    """Amplitude of the slow sideways (y) and vertical waviness of the cordon [m]."""
    trunk_radius_m: Range = (0.025, 0.04)
    """Radius of the trunk [m]; the trunk is scenery in the ``trellis`` block (not an organ), rising at x = 0."""

    # -- pruning regions ----------------------------------------------------
    regions_per_side: IntRange = (4, 6)
    """Pruning regions on each side of the trunk (inclusive range)."""
    first_region_offset_m: Range = (0.05, 0.125)
    """Distance along x from the trunk to the first region on each side [m]."""
    region_spacing_m: Range = (0.10, 0.25)
    """Spacing along x between neighbouring regions [m]."""
    p_too_close: float = 0.12
    """Probability that a region is placed too close to the previous one."""
    too_close_spacing_m: Range = (0.03, 0.06)
    """Spacing along x of a too-close region from the previous one [m]."""
    too_close_distance_m: float = 0.08
    """Regions whose origins are closer than this (3D) are tagged ``too_close`` [m]."""
    region_kind_weights: tuple[float, float, float] = (0.2, 0.55, 0.25)
    """Relative weights of the region kinds: new region (cane on the cordon), spur, arm."""
    p_ventral: float = 0.1
    """Probability that a region grows from the underside of the cordon (hanging canes)."""
    origin_roll_deg: float = 20.0
    """Largest roll of a region's origin around the cordon axis, from straight up (or down) [deg]."""
    p_intermediate: float = 0.08
    """Probability that an upright region grows from the side of the cordon (paper: intermediate location)."""
    intermediate_roll_deg: Range = (55.0, 90.0)
    """Roll of an intermediate region's origin around the cordon axis from straight up [deg]; mostly towards the camera."""

    # -- spurs and arms -----------------------------------------------------
    spur_length_m: Range = (0.03, 0.08)
    """Spur (2-year wood) length [m]."""
    spur_radius_m: Range = (0.006, 0.009)
    """Spur radius [m]."""
    spur_tilt_deg: Range = (0.0, 30.0)
    """Spur tilt from vertical [deg]."""
    spur_cane_count_weights: tuple[float, float, float] = (0.45, 0.35, 0.2)
    """Relative weights of 1, 2 or 3 canes on a spur."""
    spur_cane_gap_m: float = 0.035
    """Least gap along a spur between the surfaces of neighbouring canes [m]; the spur is lengthened to fit.
    A spur is last year's cane cut to its base buds, so its canes grow an internode apart (centres
    4.5-6 cm here, within ``internode_m``), which also leaves room above the basal cane for a parent cut
    whose blades clear it (with a 12 mm gap most ground-truth parent cuts on spurs had no clear shear
    position, with 35 mm nearly all have one: benchmarks/parent_cut_room.py)."""
    spur_cane_fan_deg: Range = (25.0, 45.0)
    """Angle from the spur's axis at which a cane below the spur's tip leaves it [deg]; it curves back so its base-to-tip direction is kept."""
    arm_length_m: Range = (0.08, 0.25)
    """Arm (3+-year wood) length [m]."""
    arm_radius_m: Range = (0.008, 0.012)
    """Arm radius [m]."""
    arm_tilt_deg: Range = (20.0, 55.0)
    """Arm tilt from vertical, away from the trunk [deg]."""
    arm_child_count: IntRange = (1, 2)
    """Spurs and canes carried by an arm (inclusive range)."""
    p_arm_child_spur: float = 0.5
    """Probability that a child of an arm is a spur (else a cane)."""

    # -- canes --------------------------------------------------------------
    cane_length_m: Range = (0.3, 1.2)
    """Cane length range [m]; lengths follow a Beta law skewed towards short canes."""
    cane_length_beta: tuple[float, float] = (1.6, 2.6)
    """Beta(a, b) shape of the cane length within ``cane_length_m``."""
    cane_base_diameter_m: Range = (0.006, 0.013)
    """Base diameter of a normal cane [m] (6-13 mm)."""
    p_too_thin: float = 0.08
    """Probability that a cane is too thin."""
    too_thin_diameter_m: Range = (0.0040, 0.0056)
    """Base diameter of a too-thin cane [m]."""
    thin_threshold_m: float = 0.006
    """Canes with a base diameter below this are tagged ``too_thin`` [m] (paper: vigour threshold)."""
    p_too_thick: float = 0.08
    """Probability that a cane is too thick."""
    too_thick_diameter_m: Range = (0.0145, 0.017)
    """Base diameter of a too-thick cane [m]."""
    thick_threshold_m: float = 0.014
    """Canes with a base diameter above this are tagged ``too_thick`` [m]."""
    cutting_strength_n_per_mm2: Range = CULTIVAR_STRENGTH_N_PER_MM2
    """The cultivar's cutting strength k [N per mm^2 of cross-section, flat blade]; one k per vine, drawn
    from a stream of its own (the organs' draws are unchanged). A blade needs F = k pi d^2 / 4
    (control.tool_spec.CULTIVAR_STRENGTH_N_PER_MM2 gives the sources)."""
    cane_taper: Range = (0.45, 0.7)
    """Tip radius / base radius of a cane."""
    cane_tilt_deg: float = 15.0
    """Largest tilt from vertical (in the x-z plane) of an upright cane [deg]."""
    cane_bend_deg: float = 10.0
    """Largest total bend of a straight cane along its length [deg]."""
    cane_wiggle_deg: float = 2.5
    """Amplitude of the slow waviness of every cane [deg]."""
    cane_y_tilt_deg: float = 8.0
    """Largest tilt of a cane towards or away from the camera (y) [deg]; also kept within ``max_abs_y_m``."""
    p_leaning: float = 0.15
    """Probability that a cane leans away from vertical."""
    leaning_tilt_deg: Range = (40.0, 65.0)
    """Tilt from vertical of a leaning cane [deg]."""
    leaning_threshold_deg: float = 35.0
    """Canes whose origin-to-end chord is further than this from vertical are tagged ``leaning`` [deg]."""
    p_curved: float = 0.2
    """Probability that a cane bends smoothly (constant curvature)."""
    curved_bend_deg: Range = (35.0, 80.0)
    """Total bend of a curved cane from its base to its tip [deg]."""
    curved_threshold_deg: float = 30.0
    """Canes whose base and tip directions differ by more than this are tagged ``curved`` [deg]."""
    p_crossing: float = 0.15
    """Probability, per pair of neighbouring upright regions, that one basal cane crosses the other in the image."""
    crossing_gap_m: float = 0.012
    """Clearance in y between the surfaces of two crossing canes where they cross [m]."""
    wood_clearance_m: float = 0.004
    """Least gap between the surfaces of two organs of different regions [m]: nearer ones are turned
    apart (``separation_roll_deg``), as wood grows around wood it meets."""
    separation_roll_deg: float = 10.0
    """Largest turn a region (rolled about the cordon) or a cane (tilted about its base, in y) takes to
    clear organs of other regions by ``wood_clearance_m`` [deg]; 0 leaves every organ where it grew."""
    cane_step_m: float = 0.05
    """Target spacing of the polyline points along a cane [m] (actual spacing 4-6 cm)."""
    max_abs_y_m: float = 0.15
    """Every organ point stays within |y| < this [m]."""
    ventral_ground_clearance_m: float = 0.15
    """Hanging canes stop at least this far above the ground [m]."""

    # -- nodes --------------------------------------------------------------
    node_count: IntRange = (6, 15)
    """Nodes (buds) per cane (inclusive range)."""
    internode_m: Range = (0.03, 0.12)
    """Internode length range [m]; internodes grow linearly from the base."""
    first_node_m: Range = (0.015, 0.04)
    """Arc length of the first node from where the cane's centreline leaves its parent's surface [m]."""
    last_node_margin_m: Range = (0.02, 0.08)
    """Length of cane beyond its last node [m]."""

    # -- budget -------------------------------------------------------------
    max_cane_segments: int = 250
    """Most capsule segments over all canes, counting ceil(length / ``segment_length_m``) per cane."""
    segment_length_m: float = 0.05
    """Capsule segment length the scene builder resamples polylines to [m]."""

    # -- trellis ------------------------------------------------------------
    post_height_m: Range = (1.8, 2.0)
    """Trellis post height [m]."""
    post_radius_m: Range = (0.03, 0.045)
    """Trellis post radius [m]."""
    post_margin_m: Range = (0.1, 0.3)
    """Gap between each post and the outermost organ point on its side [m]."""
    catch_wires: IntRange = (2, 3)
    """Catch wires above the cordon (inclusive range); the scene builder draws each in the vine plane."""
    catch_wire_first_m: Range = (0.25, 0.35)
    """Height of the first catch wire above the cordon axis [m]."""
    catch_wire_spacing_m: Range = (0.25, 0.35)
    """Vertical spacing between catch wires [m]."""
    wire_radius_m: float = 0.0015
    """Radius of every wire [m]."""

    # -- scene --------------------------------------------------------------
    light_elevation_deg: Range = (25.0, 75.0)
    """Elevation of the directional light (sun) above the horizon [deg]."""
    p_backlight: float = 0.15
    """Probability that the sun may stand anywhere, behind the vine included (else on the camera side)."""
    light_intensity: Range = (0.5, 1.0)
    """Diffuse intensity of the sun (MuJoCo light ``diffuse``, 0-1)."""
    ambient: Range = (0.15, 0.4)
    """Ambient light level (MuJoCo headlight ``ambient``, 0-1)."""
    colour_jitter: float = 0.05
    """Largest change of each RGB channel of the bark, ground, sky and post colours (0-1)."""
    bark_mark_density: Range = (0.15, 0.35)
    """Fraction of bark texture pixels that are marks (MuJoCo texture ``random``)."""
    bark_mark_darkening: Range = (0.55, 0.8)
    """Colour of the bark marks relative to the bark colour."""
    row_spacing_m: Range = (2.3, 2.7)
    """Distance between rows [m]; distractor rows stand behind the vine at y = +k * row_spacing."""
    distractor_rows: int = 2
    """Neighbouring rows drawn behind the vine (k = 1..n); rows at y < 0 would be behind the camera."""
    distractor_vine_spacing_m: Range = (1.0, 1.5)
    """Spacing along x of the simplified vines in a distractor row [m]."""
    distractor_extent_m: float = 3.0
    """Distractor rows cover x in about [-this, +this] [m] (sets vines per row)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name.startswith("p_") and not 0.0 <= v <= 1.0:
                raise StyleError(f"style key '{f.name}': a probability in [0, 1], got {v}", f.name)
            if isinstance(v, tuple):
                if any(x < 0 for x in v) and f.name != "cordon_sag_m":
                    raise StyleError(f"style key '{f.name}': values must be non-negative, got {v}", f.name)
                if f.name.endswith("_weights") or f.name == "cane_length_beta":
                    if sum(v) <= 0:
                        raise StyleError(f"style key '{f.name}': weights must have a positive sum, got {v}", f.name)
                elif v[0] > v[1]:
                    raise StyleError(f"style key '{f.name}': range low > high ({v[0]} > {v[1]}); write low,high", f.name)
            elif not f.name.startswith("p_") and v < 0:
                raise StyleError(f"style key '{f.name}': must be non-negative, got {v}", f.name)
        if self.cane_length_m[0] <= 0 or self.cane_step_m <= 0 or self.segment_length_m <= 0:
            raise StyleError("style key 'cane_length_m': cane lengths and steps must be positive", "cane_length_m")
        if min(self.cane_length_beta) <= 0:
            raise StyleError(f"style key 'cane_length_beta': both shapes must be positive, got {self.cane_length_beta}", "cane_length_beta")
        if self.node_count[0] < 2:
            raise StyleError(f"style key 'node_count': at least 2 nodes per cane, got {self.node_count}", "node_count")
        if self.regions_per_side[0] < 1:
            raise StyleError(f"style key 'regions_per_side': at least 1 region per side, got {self.regions_per_side}", "regions_per_side")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "CordonSpurStyle":
        """The style recorded in a spec's ``style`` block (JSON lists back to tuples; ``name`` ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names - {"name"})
        if unknown:
            raise StyleError(f"unknown style key '{unknown[0]}'; see docs/vine-spec.md for the keys", unknown[0])
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k in names})

    @classmethod
    def with_overrides(cls, base: "CordonSpurStyle", overrides: dict[str, str]) -> "CordonSpurStyle":
        """``base`` with ``key=value`` text overrides parsed to each field's type (ranges as ``low,high``)."""
        hints = typing.get_type_hints(cls)
        names = [f.name for f in dataclasses.fields(cls)]
        changes: dict[str, Any] = {}
        for key, text in overrides.items():
            if key not in names:
                close = [n for n in names if key.split("_")[0] in n]
                hint = f" (did you mean {', '.join(close[:4])}?)" if close else ""
                raise StyleError(f"unknown style key '{key}'{hint}; see docs/vine-spec.md for the keys", key)
            changes[key] = _parse_value(key, text, hints[key], getattr(base, key))
        return dataclasses.replace(base, **changes)


STYLES: dict[str, type[CordonSpurStyle]] = {"cordon-spur": CordonSpurStyle}


def _parse_value(key: str, text: str, hint: Any, current: Any) -> Any:
    def scalar(t: type, s: str) -> Any:
        try:
            return t(s) if t is float else int(s, 10)
        except ValueError:
            raise StyleError(f"style key '{key}': expected {'a number' if t is float else 'an integer'}, got {s!r}", key) from None

    if typing.get_origin(hint) is tuple:
        types = typing.get_args(hint)
        parts = [p.strip() for p in text.split(",")]
        if len(parts) == 1 and len(types) == 2:
            parts = parts * 2  # a single value fixes a range
        if len(parts) != len(types):
            raise StyleError(f"style key '{key}': expected {len(types)} comma-separated values (like {','.join(map(str, current))}), got {text!r}", key)
        return tuple(scalar(t, p) for t, p in zip(types, parts))
    return scalar(hint, text.strip())


def resolve_style(style: str | CordonSpurStyle = "cordon-spur", overrides: dict[str, str] | None = None) -> tuple[str, CordonSpurStyle]:
    """(style name, style object) for a style name or object plus ``--set`` overrides."""
    if isinstance(style, str):
        if style not in STYLES:
            raise StyleError(f"unknown style {style!r}; choose one of {', '.join(STYLES)}", "style")
        name, obj = style, STYLES[style]()
    else:
        name = next((k for k, v in STYLES.items() if type(style) is v), type(style).__name__)
        obj = style
    if overrides:
        obj = type(obj).with_overrides(obj, overrides)
    return name, obj


# ---------------------------------------------------------------------------
# Geometry helpers
def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1]))


def _ui(rng: np.random.Generator, r: IntRange) -> int:
    return int(rng.integers(r[0], r[1] + 1))


def _choice(rng: np.random.Generator, weights: tuple[float, ...]) -> int:
    w = np.asarray(weights, dtype=float)
    return int(rng.choice(len(w), p=w / w.sum()))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _perp(t: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Unit vector perpendicular to unit ``t``, as close as possible to ``want``."""
    v = want - (want @ t) * t
    if np.linalg.norm(v) < 1e-9:
        v = np.array([1.0, 0.0, 0.0]) - t[0] * t
    return _unit(v)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(_unit(a) @ _unit(b), -1.0, 1.0))))


@dataclass
class _CanePlan:
    """A cane's sampled attributes before its geometry (lengths [m], angles [deg])."""

    length: float
    base_radius: float
    tip_radius: float
    tilt: float  # x-z tilt at the base from the growth vertical, + towards +x
    bend: float  # total change of the x-z tilt from base to tip
    y_tilt: float  # tilt towards +y
    wiggle_phase: float
    wiggle_amp: float
    nodes: list[float]


def _grow(origin: np.ndarray, plan: _CanePlan, up: float, step: float, y_max: float) -> np.ndarray:
    """Centreline of a cane (N x 3, m): constant-curvature arc in x-z plus a y drift, points every ~``step`` m.

    ``up`` is +1 for canes growing upwards (dorsal) and -1 for hanging (ventral) ones.
    The y drift is capped so that |y| stays below ``y_max``.
    """
    n = max(1, math.ceil(plan.length / step - 1e-9))
    h = plan.length / n
    ty = math.radians(plan.y_tilt)
    pts = [np.asarray(origin, dtype=float)]
    for k in range(n):
        t = (k + 0.5) / n
        th = math.radians(plan.tilt + plan.bend * t + plan.wiggle_amp * math.sin(2 * math.pi * t + plan.wiggle_phase))
        p = pts[-1]
        dy = math.sin(ty)
        if abs(p[1] + h * dy) > y_max:
            dy = 0.0
        d = np.array([math.sin(th) * math.cos(ty), dy, up * math.cos(th) * math.cos(ty)])
        pts.append(p + h * _unit(d))
    return np.array(pts)


def _nodes(rng: np.random.Generator, length: float, st: CordonSpurStyle) -> list[float]:
    """Arc lengths (m) of the buds: first node a few cm up, internodes growing linearly from the base."""
    lo, hi = st.internode_m
    s0 = _u(rng, st.first_node_m)
    span = length - s0 - _u(rng, st.last_node_margin_m)
    # Keep a 4% margin inside the internode range for the jitter below.
    lo_i, hi_i = lo * 1.04, hi * 0.96
    k_min = max(st.node_count[0] - 1, math.ceil(span / hi_i))
    k_max = min(st.node_count[1] - 1, math.floor(span / lo_i))
    if k_max < k_min:
        # Too short (or too long) for the node law: the nearest feasible count, span trimmed to fit.
        k = min(max(k_min, st.node_count[0] - 1), st.node_count[1] - 1)
        span = min(max(span, k * lo_i), k * hi_i, length - s0 - 1e-3)
    else:
        k = int(rng.integers(k_min, k_max + 1))
    mean = span / k
    g_max = max(0.0, min((mean - lo_i) / mean, (hi_i - mean) / mean))
    g = float(rng.uniform(0.3 * g_max, g_max))
    t = np.linspace(0.0, 1.0, k) if k > 1 else np.zeros(1)
    d = mean * (1.0 + g * (2.0 * t - 1.0)) * (1.0 + rng.uniform(-0.015, 0.015, size=k))
    d = np.sort(d) * (span / d.sum())  # jitter must not break the growth from the base
    return [float(s) for s in s0 + np.concatenate([[0.0], np.cumsum(d)])]


# ---------------------------------------------------------------------------
class _Builder:
    """Accumulates organs with sequential ids."""

    def __init__(self) -> None:
        self.organs: list[Organ] = []

    def add(self, otype: str, parent: int | None, points: np.ndarray, radius: float,
            tip_radius: float | None = None, nodes: list[float] | None = None, tags: list[str] | None = None) -> Organ:
        o = Organ(len(self.organs) + 1, otype, parent, np.asarray(points, dtype=float), float(radius),
                  tip_radius, list(nodes or []), {"tags": list(tags or [])})
        self.organs.append(o)
        return o


def _cordon(rng: np.random.Generator, st: CordonSpurStyle, x_left: float, x_right: float) -> tuple[np.ndarray, float, float]:
    """Cordon centreline from the left tip to the right tip (m), its radius (m) and height at the trunk (m)."""
    z0 = _u(rng, st.cordon_height_m)
    r = _u(rng, st.cordon_radius_m)
    sag_l, sag_r = _u(rng, st.cordon_sag_m), _u(rng, st.cordon_sag_m)
    n = max(2, math.ceil((x_right - x_left) / 0.05)) + 1
    x = np.linspace(x_left, x_right, n)
    ph = rng.uniform(0, 2 * math.pi, size=2)
    wav = st.cordon_wobble_m
    z = z0 + np.where(x < 0, sag_l * (x / x_left) ** 2, sag_r * (x / x_right) ** 2) + wav * np.sin(2 * math.pi * x / 0.9 + ph[0])
    y = wav * np.sin(2 * math.pi * x / 1.3 + ph[1])
    return np.stack([x, y, z], axis=1), r, z0


def _plan_cane(rng: np.random.Generator, st: CordonSpurStyle, up: float, side: float, z_origin: float) -> _CanePlan:
    """Sample a cane's attributes; ``side`` is +1 / -1 for the x side of the trunk (leaning goes outwards mostly)."""
    a, b = st.cane_length_beta
    length = st.cane_length_m[0] + float(rng.beta(a, b)) * (st.cane_length_m[1] - st.cane_length_m[0])
    if up < 0:
        length = min(length, max(st.cane_length_m[0], z_origin - st.ventral_ground_clearance_m))
    u = rng.random()
    if u < st.p_too_thin:
        diam = _u(rng, st.too_thin_diameter_m)
    elif u < st.p_too_thin + st.p_too_thick:
        diam = _u(rng, st.too_thick_diameter_m)
    else:
        diam = _u(rng, st.cane_base_diameter_m)
    leaning = rng.random() < st.p_leaning
    curved = rng.random() < st.p_curved
    sign = side if rng.random() < 0.7 else -side
    if leaning:
        tilt = sign * _u(rng, st.leaning_tilt_deg)
    else:
        tilt = float(rng.uniform(-st.cane_tilt_deg, st.cane_tilt_deg))
    if curved:
        bend = _u(rng, st.curved_bend_deg)
        if leaning:
            bend *= math.copysign(1.0, tilt)  # a leaning cane bends further over (droops)
            bend = math.copysign(min(abs(bend), 110.0 - abs(tilt)), bend)  # the tip droops at most 20 deg below horizontal
        else:
            bend *= 1.0 if rng.random() < 0.5 else -1.0
            tilt = -bend / 2.0 + float(rng.uniform(-8.0, 8.0))  # an arc whose chord stays near vertical
    else:
        bend = float(rng.uniform(-st.cane_bend_deg, st.cane_bend_deg))
    y_lim = math.degrees(math.asin(min(1.0, 0.8 * st.max_abs_y_m / length)))
    y_tilt = float(rng.uniform(-1.0, 1.0)) * min(st.cane_y_tilt_deg, y_lim)
    r0 = diam / 2.0
    return _CanePlan(
        length=length, base_radius=r0, tip_radius=r0 * _u(rng, st.cane_taper), tilt=tilt, bend=bend,
        y_tilt=y_tilt, wiggle_phase=float(rng.uniform(0, 2 * math.pi)),
        wiggle_amp=float(rng.uniform(0.3, 1.0)) * st.cane_wiggle_deg, nodes=[],
    )


def _attach(parent: Organ, s: float, want: np.ndarray, inset: float = 0.9) -> np.ndarray:
    """A point on the surface of ``parent`` at arc length ``s`` (m), on the side nearest ``want``, ``inset`` x radius out."""
    c = parent.point_at(s)
    if s >= parent.length - 1e-9 and parent.type != "main_cordon":
        return c.copy()  # the tip of a spur or arm: on the centreline, inside the parent
    return c + inset * parent.radius_at(s) * _perp(parent.tangent_at(s), want)


def _fan_out(rng: np.random.Generator, st: CordonSpurStyle, plan: _CanePlan, spur_tilt: float, side: float) -> float:
    """Make a cane below a spur's tip leave the spur at an angle (in place); return its x side (+1/-1).

    The base tilt moves ``spur_cane_fan_deg`` away from the spur's axis, towards
    ``side`` unless the other side keeps the cane's curvature smaller; the bend is
    changed so that the chord (base-to-tip direction, tilt + bend / 2 for a
    constant-curvature arc) stays what the cane's plan drew.
    """
    delta = _u(rng, st.spur_cane_fan_deg)
    chord = plan.tilt + plan.bend / 2.0
    tilts = {side: spur_tilt + side * delta, -side: spur_tilt - side * delta}
    if abs(tilts[side] - chord) > 45.0 and abs(tilts[-side] - chord) < abs(tilts[side] - chord):
        side = -side
    plan.tilt = tilts[side]
    plan.bend = 2.0 * (chord - plan.tilt)
    return side


def _shift_nodes(nodes: list[float], offset: float, length: float) -> list[float]:
    """Nodes moved ``offset`` m along the cane; squeezed (first node kept) if the last would pass ``length`` - 1 cm."""
    if not nodes or offset == 0:
        return list(nodes)
    out = np.asarray(nodes, float) + offset
    top = length - 0.01
    if out[-1] > top and len(out) > 1:
        out = out[0] + (out - out[0]) * max(top - out[0], 0.0) / (out[-1] - out[0])
    return [float(x) for x in out]


def _rigid_organ(origin: np.ndarray, length: float, tilt_x_deg: float, tilt_y_deg: float, up: float, step: float) -> np.ndarray:
    """Straight polyline (N x 3, m) from ``origin`` with the given tilts from the growth vertical."""
    tx, ty = math.radians(tilt_x_deg), math.radians(tilt_y_deg)
    d = _unit(np.array([math.sin(tx) * math.cos(ty), math.sin(ty), up * math.cos(tx) * math.cos(ty)]))
    n = max(1, math.ceil(length / step - 1e-9))
    return origin + np.outer(np.linspace(0.0, length, n + 1), d)


def _segments(length: float, seg: float) -> int:
    return max(1, math.ceil(length / seg - 1e-9))


def _fit_budget(plans: list[_CanePlan], st: CordonSpurStyle) -> None:
    """Shorten all canes towards the minimum length until the segment budget holds (in place)."""
    lo = st.cane_length_m[0]
    base = [p.length for p in plans]
    alpha = 1.0
    while sum(_segments(p.length, st.segment_length_m) for p in plans) > st.max_cane_segments and alpha > 0:
        alpha = max(0.0, alpha - 0.05)
        for p, L in zip(plans, base):
            p.length = lo + alpha * (L - lo)


# ---------------------------------------------------------------------------
def generate(seed: int, style: str | CordonSpurStyle = "cordon-spur", overrides: dict[str, str] | None = None) -> VineSpec:
    """A procedural vine for ``seed`` (deterministic), validated.

    ``style`` is a name in :data:`STYLES` or a style object; ``overrides`` maps style
    keys to text values as given to ``--set key=value`` (ranges as ``low,high``).
    Raises :class:`StyleError` naming the key for a bad override.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise StyleError(f"seed {seed!r}: expected a non-negative integer", "seed")
    name, st = resolve_style(style, overrides)
    rng = np.random.default_rng(int(seed))

    # Region layout along x: both sides outward from the trunk at x = 0.
    regions: list[dict[str, Any]] = []
    for side in (-1.0, 1.0):
        x = _u(rng, st.first_region_offset_m)
        for k in range(_ui(rng, st.regions_per_side)):
            if k > 0:
                close = rng.random() < st.p_too_close
                x += _u(rng, st.too_close_spacing_m if close else st.region_spacing_m)
            regions.append({"x": side * x, "side": side})
    regions.sort(key=lambda r: r["x"])
    x_left = regions[0]["x"] - _u(rng, st.cordon_tip_margin_m)
    x_right = regions[-1]["x"] + _u(rng, st.cordon_tip_margin_m)
    cpts, cr, cz = _cordon(rng, st, x_left, x_right)

    b = _Builder()
    cordon = b.add("main_cordon", None, cpts, cr)

    # Plan: kind, orientation and child structure of each region; cane attributes.
    plans: list[_CanePlan] = []
    z_low = cz - cr - st.spur_length_m[1]  # lowest origin a hanging cane can have (under a ventral spur) [m]
    for reg in regions:
        reg["ventral"] = rng.random() < st.p_ventral
        kind = _choice(rng, st.region_kind_weights)
        if reg["ventral"] and kind == 2:
            kind = 1  # arms hang down rarely; a ventral region is a cane or a spur
        reg["kind"] = ("new", "spur", "arm")[kind]
        up = -1.0 if reg["ventral"] else 1.0
        reg["up"] = up
        reg["intermediate"] = not reg["ventral"] and rng.random() < st.p_intermediate
        if reg["intermediate"]:
            roll = math.radians(_u(rng, st.intermediate_roll_deg) * (-1.0 if rng.random() < 0.7 else 1.0))
        else:
            roll = math.radians(float(rng.uniform(-st.origin_roll_deg, st.origin_roll_deg)))
        reg["want"] = np.array([0.0, math.sin(roll), up * math.cos(roll)])
        if reg["kind"] == "new":
            reg["canes"] = [_plan_cane(rng, st, up, reg["side"], z_low)]
        elif reg["kind"] == "spur":
            reg["spur"] = (_u(rng, st.spur_length_m), _u(rng, st.spur_radius_m), _u(rng, st.spur_tilt_deg) * (1 if rng.random() < 0.5 else -1))
            reg["canes"] = [_plan_cane(rng, st, up, reg["side"], z_low) for _ in range(_choice(rng, st.spur_cane_count_weights) + 1)]
        else:
            reg["arm"] = (_u(rng, st.arm_length_m), _u(rng, st.arm_radius_m), reg["side"] * _u(rng, st.arm_tilt_deg))
            children = []
            for _ in range(_ui(rng, st.arm_child_count)):
                if rng.random() < st.p_arm_child_spur:
                    spur = (_u(rng, st.spur_length_m), _u(rng, st.spur_radius_m), _u(rng, st.spur_tilt_deg) * (1 if rng.random() < 0.5 else -1))
                    children.append(("spur", spur, [_plan_cane(rng, st, up, reg["side"], z_low) for _ in range(_choice(rng, st.spur_cane_count_weights) + 1)]))
                else:
                    children.append(("cane", None, [_plan_cane(rng, st, up, reg["side"], z_low)]))
            reg["children"] = children
            reg["canes"] = [c for ch in children for c in ch[2]]
        plans.extend(reg["canes"])
    _fit_budget(plans, st)
    for p in plans:
        p.nodes = _nodes(rng, p.length, st)

    def add_cane(parent: Organ, s: float, want: np.ndarray, plan: _CanePlan, up: float, tags: list[str]) -> Organ:
        origin = _attach(parent, s, want)
        pts = _grow(origin, plan, up, st.cane_step_m, st.max_abs_y_m)
        o = b.add("cane", parent.id, pts, plan.base_radius, plan.tip_radius, plan.nodes, tags)
        # Buds grow on the cane's own wood: count them from where it leaves the parent.
        o.nodes = _shift_nodes(o.nodes, exit_arc_length(o, parent), o.length)
        return o

    def add_spur(parent: Organ, s: float, want: np.ndarray, spur: tuple[float, float, float], canes: list[_CanePlan], up: float, tags: list[str]) -> list[Organ]:
        length, radius, tilt = spur
        n = len(canes)
        # Canes along the spur, the basal one lowest (closest to the cordon), the last at the tip,
        # spaced evenly over the outer 65 % but never closer than their radii plus a gap (one bud each).
        step = max([canes[i].base_radius + canes[i + 1].base_radius + st.spur_cane_gap_m for i in range(n - 1)], default=0.0)
        length = max(length, (n - 1) * step / 0.65)
        step = max(step, 0.65 * length / n)
        origin = _attach(parent, s, want)
        so = b.add("spur", parent.id, _rigid_organ(origin, length, tilt, 0.0, up, st.cane_step_m), radius, tags=tags)
        out = []
        for i, plan in enumerate(canes):
            s_c = so.length - (n - 1 - i) * step
            side = -1.0 if i % 2 == 0 else 1.0
            if i < n - 1:
                side = _fan_out(rng, st, plan, tilt, side)
            out.append(add_cane(so, s_c, np.array([side, 0.0, 0.3 * up]), plan, up, tags))
        return [so, *out]

    roots: list[Organ] = []
    basal: dict[int, Organ] = {}  # region index -> basal cane
    for ri, reg in enumerate(regions):
        s_cordon, _ = cordon.project(np.array([reg["x"], 0.0, cz]))
        up, want = reg["up"], reg["want"]
        tags = ["ventral"] if reg["ventral"] else ["intermediate"] if reg["intermediate"] else []
        if reg["kind"] == "new":
            o = add_cane(cordon, s_cordon, want, reg["canes"][0], up, ["new_region", *tags])
            roots.append(o)
            basal[ri] = o
        elif reg["kind"] == "spur":
            organs = add_spur(cordon, s_cordon, want, reg["spur"], reg["canes"], up, tags)
            roots.append(organs[0])
            basal[ri] = organs[1]
        else:
            length, radius, tilt = reg["arm"]
            arm = b.add("arm", cordon.id, _rigid_organ(_attach(cordon, s_cordon, want), length, tilt, 0.0, up, st.cane_step_m), radius, tags=list(tags))
            roots.append(arm)
            n = len(reg["children"])
            first = None
            for i, (ctype, spur, canes) in enumerate(reg["children"]):
                s_a = arm.length * ((0.35 + 0.65 * i / (n - 1)) if n > 1 else 1.0)
                w = np.array([-reg["side"], 0.0, up])  # the upper (inner) side of the outward-leaning arm
                if ctype == "spur":
                    organs = add_spur(arm, s_a, w, spur, canes, up, tags)
                    c = organs[1]
                else:
                    c = add_cane(arm, s_a, w, canes[0], up, tags)
                first = first or c
            basal[ri] = first

    _make_crossings(rng, st, b, regions, basal)
    _separate_regions(st, b.organs, roots)
    _geometric_tags(st, b.organs, roots)

    trellis, scene = _trellis(rng, st, b.organs, cz), _scene(rng, st)
    wood = {WOOD_STRENGTH_KEY: round(_u(np.random.default_rng((int(seed), WOOD_STREAM)), st.cutting_strength_n_per_mm2), 3)}
    extra = {"seed": int(seed), "style": {"name": name, **st.to_dict()}, WOOD_KEY: wood}
    spec = VineSpec(f"{name}-{int(seed):06d}", b.organs, trellis=trellis, scene=scene, extra=extra)
    # Round-trip through the file form so the returned object is exactly what a saved file loads to.
    spec = VineSpec.from_dict(spec.to_dict(), validate=False)
    validate_spec(spec)
    return spec


def _min_distance(a: np.ndarray, b: np.ndarray, samples: int = 4) -> float:
    """Smallest distance (m) between two polylines, sampled densely along each segment."""
    def dense(p: np.ndarray) -> np.ndarray:
        t = np.linspace(0.0, 1.0, samples, endpoint=False)[:, None, None]
        seg = p[:-1][None] + t * (p[1:] - p[:-1])[None]
        return np.concatenate([seg.reshape(-1, 3), p[-1:]])
    da, db = dense(a), dense(b)
    return float(np.min(np.linalg.norm(da[:, None] - db[None], axis=2)))


def _make_crossings(rng: np.random.Generator, st: CordonSpurStyle, b: _Builder, regions: list[dict[str, Any]], basal: dict[int, Organ]) -> None:
    """Re-aim some basal canes so that they cross a neighbour's basal cane in the x-z projection, passing in front of it."""
    for ri in range(len(regions) - 1):
        ra, rb = regions[ri], regions[ri + 1]
        if ra["ventral"] or rb["ventral"] or rng.random() >= st.p_crossing:
            continue
        a_i, b_i = (ri, ri + 1) if rng.random() < 0.5 else (ri + 1, ri)
        A, B = basal[a_i], basal[b_i]
        if "crossing" in A.extra["tags"] or "crossing" in B.extra["tags"]:
            continue
        o = A.origin
        frac = float(rng.uniform(0.25, 0.6))
        for _ in range(4):
            target = B.point_at(frac * B.length)
            dxz = math.hypot(target[0] - o[0], target[2] - o[2])
            if dxz <= A.length - 0.1 and target[2] > o[2] + 0.1:
                break
            frac *= 0.7
        else:
            continue
        tilt = math.degrees(math.atan2(target[0] - o[0], target[2] - o[2]))
        # A passes in front of B (towards the camera, -y) with a clearance of crossing_gap_m.
        r_sum = A.radius_at(dxz) + B.radius_at(frac * B.length)
        y_at = target[1] - (r_sum + st.crossing_gap_m)
        if abs(y_at) > st.max_abs_y_m * 0.9:
            continue
        y_tilt = math.degrees(math.atan2(y_at - o[1], dxz))
        plan = _CanePlan(A.length, A.radius, A.end_radius, tilt, 0.0, y_tilt, 0.0, 0.0, A.nodes)
        pts = _rigid_crossing(o, plan, dxz, st)
        if _min_distance(pts, B.points) < r_sum + 0.5 * st.crossing_gap_m:
            continue
        if not _projections_cross(pts, B.points):
            continue
        parent = b.organs[A.parent - 1]  # ids are 1-based and sequential
        exit_before, old = exit_arc_length(A, parent), A.points
        A.points = pts
        exit_after = exit_arc_length(A, parent)
        if exit_after > max(exit_before, 0.006):  # re-aimed along its spur: it would hide its first bud
            A.points = old
            continue
        A.nodes = _shift_nodes(A.nodes, exit_after - exit_before, A.length)
        A.extra["tags"].append("crossing")
        B.extra["tags"].append("crossing")


def _samples(o: Organ, step: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """Centreline points (K x 3, m) every ``step`` m along ``o`` (both ends included) and the radius there (m)."""
    cum = o.cumulative_length
    s = np.linspace(0.0, cum[-1], max(2, math.ceil(cum[-1] / step) + 1))
    pts = np.stack([np.interp(s, cum, o.points[:, k]) for k in range(3)], axis=1)
    L = cum[-1]
    rad = o.radius + (s / L if L > 0 else 0.0) * (o.end_radius - o.radius)
    return pts, rad


def _roll(points: np.ndarray, centre: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``points`` (N x 3) rotated by ``angle`` rad about the line through ``centre`` along unit ``axis`` (Rodrigues)."""
    r = points - centre
    c, s = math.cos(angle), math.sin(angle)
    return centre + r * c + np.cross(axis, r) * s + np.outer(r @ axis, axis) * (1.0 - c)


_CANE_LEVER_M = 0.05  # a cane met this far or more above (or below) its base tilts on its own [m]


def _mover(o: Organ, point: np.ndarray, root: int, region_axis: tuple[np.ndarray, np.ndarray],
           by_id: dict[int, Organ]) -> tuple[tuple[str, int], np.ndarray, np.ndarray, np.ndarray] | None:
    """What turns to move ``point`` of organ ``o`` (``root``'s region) in y: (mover, centre, axis, the
    point whose y it moves), or None. A cane met well above its base tilts about its base (about x, like its
    ``cane_y_tilt_deg``); otherwise the region rolls about the cordon (``region_axis``: centre, unit
    axis), its canes carried along upright, so a roll near the cordon does not swing a long cane's tip."""
    # An intermediate region keeps its origin on the cordon's side (its location class): only its canes tilt.
    side = "intermediate" in by_id[root].extra["tags"]
    if o.type == "cane" and (abs(point[2] - o.origin[2]) >= _CANE_LEVER_M or (side and o.id != root)):
        return ("cane", o.id), o.origin.copy(), np.array([1.0, 0.0, 0.0]), point
    if side:
        return None
    centre, axis = region_axis
    return ("region", root), centre, axis, (point if o.type != "cane" or o.id == root else o.origin)


def _turned(mover: tuple[str, int], members: list[Organ], centre: np.ndarray, axis: np.ndarray, angle: float,
            by_id: dict[int, Organ]) -> dict[int, np.ndarray]:
    """New points of the organs ``mover`` moves, turned by ``angle`` rad about (``centre``, ``axis``):
    a cane alone, or a region's wood (a root cane turns whole) with its other canes translated with
    their origins (they keep their direction)."""
    kind, ident = mover
    if kind == "cane":
        return {ident: _roll(by_id[ident].points, centre, axis, angle)}
    out = {}
    for o in members:
        if o.type != "cane" or o.id == ident:
            out[o.id] = _roll(o.points, centre, axis, angle)
        else:
            out[o.id] = o.points + (_roll(o.origin[None], centre, axis, angle)[0] - o.origin)
    return out


def _separate_regions(st: CordonSpurStyle, organs: list[Organ], roots: list[Organ]) -> None:
    """Turn organs of different regions apart until no two come within ``wood_clearance_m`` of each other.

    Each region is grown on its own, so an arm leaning over its neighbour, or the canes of two regions
    3-6 cm apart, can share space: organs passing through one another (common on generated vines,
    arms and spurs among them). A real vine's wood grows around the wood it meets, in
    front of it or behind it. The worst pair is taken first and its two sides move apart in y (the
    row's depth), each half the missing gap, by a turn (``_mover``): a cane met 5 cm or more from its
    base tilts about its base; otherwise the region rolls about the cordon's axis at its origin (the
    freedom of ``origin_roll_deg``), carrying its canes upright. Each mover turns at most 3 deg a step
    and ``separation_roll_deg`` in all, always the way it first turned (no see-saw between two
    neighbours); one that cannot go on (at its limit, the wrong way, beyond ``max_abs_y_m``, or an
    intermediate region, which keeps its origin on the cordon's side) leaves the rest to the other,
    a pair parts the other way round when neither can turn the first way, and a pair that cannot part
    is left as it is. Every organ moves rigidly and stays on its parent, so lengths, radii and buds are
    kept. No random draws: a vine without such a pair comes out unchanged.
    """
    limit = math.radians(st.separation_roll_deg)
    if limit <= 0 or len(roots) < 2:
        return
    cordon = next(o for o in organs if o.type == "main_cordon")
    by_id = {o.id: o for o in organs}

    def root_of(o: Organ) -> int:
        while by_id[o.parent].type != "main_cordon":
            o = by_id[o.parent]
        return o.id

    members: dict[int, list[Organ]] = {r.id: [] for r in roots}
    for o in organs:
        if o.type != "main_cordon":
            members[root_of(o)].append(o)
    axes = {}
    for r in roots:
        s_c, _ = cordon.project(r.origin)
        axes[r.id] = (cordon.point_at(s_c), cordon.tangent_at(s_c))
    rolled: dict[tuple[str, int], float] = {}  # mover -> its turn so far [rad]
    stuck: set[tuple[int, int]] = set()  # organ pairs (lower region's first) neither side can clear
    sides: dict[tuple[int, int], float] = {}  # organ pair -> +1: the first goes back (+y), -1: forward
    flipped: set[tuple[int, int]] = set()
    step_max = math.radians(3.0)  # rad per step: small turns, re-measured, since the closest pair moves as a region turns
    clouds: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, cKDTree]] = {}

    def cloud(root: int) -> None:
        parts = [_samples(o) for o in members[root]]
        pts = np.concatenate([p for p, _ in parts])
        rad = np.concatenate([r for _, r in parts])
        oid = np.concatenate([np.full(len(p), o.id) for o, (p, _) in zip(members[root], parts)])
        clouds[root] = (pts, rad, oid, cKDTree(pts))

    def worst_between(ra: int, rb: int) -> tuple[float, int, int, np.ndarray, np.ndarray, float] | None:
        """Regions ``ra`` and ``rb``'s pair of samples with the smallest surface gap under the clearance:
        (gap m, organ a, organ b, point a, point b, sum of the radii there m)."""
        pa, rad_a, oid_a, ta = clouds[ra]
        pb, rad_b, oid_b, tb = clouds[rb]
        near = ta.sparse_distance_matrix(tb, rad_a.max() + rad_b.max() + st.wood_clearance_m, output_type="ndarray")
        if len(near) == 0:
            return None
        i, j = near["i"], near["j"]
        gap = near["v"] - rad_a[i] - rad_b[j]
        keep = gap < st.wood_clearance_m
        if stuck:
            keep &= np.array([(int(x), int(y)) not in stuck for x, y in zip(oid_a[i], oid_b[j])])
        if not keep.any():
            return None
        k = np.flatnonzero(keep)[int(np.argmin(gap[keep]))]
        return float(gap[k]), int(oid_a[i[k]]), int(oid_b[j[k]]), pa[i[k]], pb[j[k]], float(rad_a[i[k]] + rad_b[j[k]])

    ids = list(members)
    for r in ids:
        cloud(r)
    pairs = {(ra, rb): worst_between(ra, rb) for n, ra in enumerate(ids) for rb in ids[n + 1:]}
    for _ in range(400):
        found = [(w, ra, rb) for (ra, rb), w in pairs.items() if w is not None]
        if not found:
            return
        (gap, a, b, pa, pb, r_sum), ra, rb = min(found, key=lambda f: (f[0][0], f[1], f[2]))
        # Which way the pair parts is chosen once: at first the organ behind (larger y) goes back and the
        # other forward (a tie by organ id); when the regions cannot turn that way, the other way round,
        # one passing to the other side of the other.
        if (a, b) not in sides:
            sides[(a, b)] = 1.0 if (pa[1], a) > (pb[1], b) else -1.0
        moved, turned = 0.0, []
        for attempt in (0, 1):
            sign_a = sides[(a, b)]
            # m of y separation missing: to r_sum + clearance apart in y, or to the clearance where the
            # two already part in y (side by side); half a mm to spare.
            need = max(st.wood_clearance_m - gap, r_sum + st.wood_clearance_m - sign_a * (pa[1] - pb[1])) + 0.0005
            for root, oid, point, sign, first in ((ra, a, pa, sign_a, True), (rb, b, pb, -sign_a, False)):
                how = _mover(by_id[oid], point, root, axes[root], by_id)
                if how is None:
                    continue
                mover, centre, axis, lever_point = how
                dy_dangle = float(np.cross(axis, lever_point - centre)[1])  # m of y per rad of turn at that point
                want = 0.5 * need if first else need - moved
                if abs(dy_dangle) < 1e-3 or want <= 0:
                    continue
                done = rolled.get(mover, 0.0)
                angle = float(np.clip(sign * want / dy_dangle, -step_max, step_max))
                angle = float(np.clip(done + angle, -limit, limit) - done)
                if abs(angle) < 1e-6 or angle * done < 0:  # one way only: no see-saw between neighbours
                    continue
                new = _turned(mover, members[root], centre, axis, angle, by_id)
                if any(np.abs(q[:, 1]).max() >= st.max_abs_y_m for q in new.values()):
                    continue
                for k, q in new.items():
                    by_id[k].points = q
                rolled[mover] = done + angle
                moved += abs(angle * dy_dangle)
                turned.append(root)
            if moved > 1e-6 or attempt == 1 or (a, b) in flipped:
                break
            sides[(a, b)] = -sign_a
            flipped.add((a, b))
        if moved <= 1e-6:
            stuck.add((a, b))
        for root in turned:
            cloud(root)
        # Only the pairs whose samples moved, and this pair when it was found stuck (the filter of its
        # organ pairs changed), can have another worst pair now.
        changed = set(turned)
        pairs = {(x, y): (worst_between(x, y) if {x, y} & changed or (x, y) == (ra, rb) else w)
                 for (x, y), w in pairs.items()}


def _rigid_crossing(origin: np.ndarray, plan: _CanePlan, s_cross: float, st: CordonSpurStyle) -> np.ndarray:
    """Straight cane from ``origin`` with the given x-z tilt whose y drift stops just past the crossing (m)."""
    n = max(1, math.ceil(plan.length / st.cane_step_m - 1e-9))
    h = plan.length / n
    tx, ty = math.radians(plan.tilt), math.radians(plan.y_tilt)
    pts = [np.asarray(origin, dtype=float)]
    travelled = 0.0  # distance in the x-z plane
    for _ in range(n):
        drifting = travelled < s_cross + 0.05
        d = np.array([math.sin(tx), math.tan(ty) if drifting else 0.0, math.cos(tx)])
        d = _unit(d)
        pts.append(pts[-1] + h * d)
        travelled += h * math.hypot(d[0], d[2])
    return np.array(pts)


def _projections_cross(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the x-z projections of two polylines intersect (proper crossing of two segments)."""
    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    pa, pb = a[:, [0, 2]], b[:, [0, 2]]
    for i in range(len(pa) - 1):
        for j in range(len(pb) - 1):
            p, q, r, s = pa[i], pa[i + 1], pb[j], pb[j + 1]
            d1, d2, d3, d4 = orient(r, s, p), orient(r, s, q), orient(p, q, r), orient(p, q, s)
            if d1 * d2 < 0 and d3 * d4 < 0:
                return True
    return False


def cane_chord_tilt_deg(o: Organ) -> float:
    """Angle (deg) between a cane's origin-to-end chord and its growth vertical (+z dorsal, -z ventral).

    The paper's growth-direction assessment also compares origin and endpoint only.
    """
    up = np.array([0.0, 0.0, -1.0 if "ventral" in o.extra.get("tags", []) else 1.0])
    return _angle_deg(o.endpoint - o.origin, up)


def cane_bend_deg(o: Organ) -> float:
    """Angle (deg) between a cane's first and last segment directions."""
    return _angle_deg(o.points[1] - o.points[0], o.points[-1] - o.points[-2])


def _geometric_tags(st: CordonSpurStyle, organs: list[Organ], roots: list[Organ]) -> None:
    """Add the tags that follow from geometry: too_close, too_thin, too_thick, leaning, curved."""
    for i, r in enumerate(roots):
        near = [roots[j] for j in (i - 1, i + 1) if 0 <= j < len(roots)]
        if any(np.linalg.norm(r.origin - n.origin) < st.too_close_distance_m for n in near):
            r.extra["tags"].append("too_close")
    for o in organs:
        if o.type != "cane":
            continue
        tags = o.extra["tags"]
        if 2 * o.radius < st.thin_threshold_m:
            tags.append("too_thin")
        if 2 * o.radius > st.thick_threshold_m:
            tags.append("too_thick")
        if cane_chord_tilt_deg(o) > st.leaning_threshold_deg:
            tags.append("leaning")
        if cane_bend_deg(o) > st.curved_threshold_deg:
            tags.append("curved")


# ---------------------------------------------------------------------------
def _trellis(rng: np.random.Generator, st: CordonSpurStyle, organs: list[Organ], cz: float) -> dict[str, Any]:
    """Posts beyond the whole vine's x extent, cordon wire height, catch wires above, trunk (m, world).

    Keys are those ``sim.arena.trellis_from_spec`` reads (docs/vine-spec.md, ``trellis``).
    """
    xs = np.concatenate([o.points[:, 0] for o in organs])
    z1 = cz + _u(rng, st.catch_wire_first_m)
    dz = _u(rng, st.catch_wire_spacing_m)
    post_r = _u(rng, st.post_radius_m)
    cordon = organs[0]
    s0, _ = cordon.project(np.array([0.0, 0.0, cz]))
    return {
        "cordon_height": round(cz, 4),
        "catch_wire_heights": [round(z1 + k * dz, 4) for k in range(_ui(rng, st.catch_wires))],
        "post_x": [round(float(xs.min()) - post_r - _u(rng, st.post_margin_m), 4),
                   round(float(xs.max()) + post_r + _u(rng, st.post_margin_m), 4)],
        "post_height": round(_u(rng, st.post_height_m), 4),
        "post_radius": round(post_r, 4),
        "wire_radius": st.wire_radius_m,
        "wire_y": 0.0,
        # The trunk rises at x = 0 to the cordon; it is scenery, not an organ (exactly one main_cordon).
        "trunk_base": [0.0, round(float(cordon.point_at(s0)[1]), 4)],
        "trunk_radius": round(_u(rng, st.trunk_radius_m), 4),
    }


def _jitter(rng: np.random.Generator, rgb: tuple[float, float, float], amount: float) -> list[float]:
    return [round(float(np.clip(c + rng.uniform(-amount, amount), 0.0, 1.0)), 4) for c in rgb]


def _scene(rng: np.random.Generator, st: CordonSpurStyle) -> dict[str, Any]:
    """Light, colours, bark texture and distractor rows (docs/vine-spec.md, ``scene``; read by ``sim.arena``)."""
    el = math.radians(_u(rng, st.light_elevation_deg))
    if rng.random() < st.p_backlight:
        az = float(rng.uniform(0.0, 2 * math.pi))
    else:  # sun on the camera side: the light travels towards +y
        az = float(rng.uniform(math.pi + 0.3, 2 * math.pi - 0.3))
    direction = [round(-math.cos(el) * math.cos(az), 4), round(-math.cos(el) * math.sin(az), 4), round(-math.sin(el), 4)]
    j = st.colour_jitter
    bark = {
        "main_cordon": _jitter(rng, (0.36, 0.30, 0.25), j),  # greyish-brown old wood
        "arm": _jitter(rng, (0.40, 0.33, 0.26), j),
        "spur": _jitter(rng, (0.45, 0.35, 0.25), j),
        "cane": _jitter(rng, (0.56, 0.37, 0.23), j),  # lighter reddish-brown 1-year wood
        "node": _jitter(rng, (0.42, 0.27, 0.17), j),
    }
    plant = _u(rng, st.distractor_vine_spacing_m)
    return {
        "light": {"dir": direction, "intensity": round(_u(rng, st.light_intensity), 4), "ambient": round(_u(rng, st.ambient), 4)},
        "bark": bark,
        "texture": {"random": round(_u(rng, st.bark_mark_density), 4), "mark_scale": round(_u(rng, st.bark_mark_darkening), 4)},
        "ground_rgb": _jitter(rng, (0.36, 0.31, 0.24), j),
        "sky_rgb": _jitter(rng, (0.55, 0.68, 0.85), j),
        "post_rgb": _jitter(rng, (0.45, 0.42, 0.38), j),
        "distractors": {
            "rows": st.distractor_rows,
            "vines_per_row": max(1, math.ceil(2 * st.distractor_extent_m / plant)),
            "row_spacing": round(_u(rng, st.row_spacing_m), 4),
            "plant_spacing": round(plant, 4),
        },
    }
