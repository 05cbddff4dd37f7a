"""The vine as MuJoCo bodies: capsule segments joined by beam-theory ball joints.

Each organ's centreline is cut into segments of about ``segment_length`` (longer
on straight parts); every segment is one body (frame at the segment start, local
z along the segment) holding one capsule geom ``vine/o{id}/s{k}``. Buds are
ellipsoid geoms ``vine/o{id}/n{j}`` on the segment that contains them. The main
cordon is static (bodies without joints, fixed to its wire); every other segment
hangs from the previous one (or from the parent organ's segment that contains its
origin) by a ball joint.

Joint stiffness (discrete Euler-Bernoulli beam, a Hencky bar chain): the joint at
arc length ``s_i`` stands for the wood between the midpoints of the segments on
either side of it, of length ``lam_i = (l_{i-1} + l_i) / 2`` (``l_0 / 2`` at an
organ's base, which is clamped to its parent), so ``k_i = E * I(s_i) / lam_i``
with ``I = pi r^4 / 4``. With uniform segments a cantilever's tip deflection is
then ``F L^3 / (3 E I) * (1 + 1 / (2 n^2))``: within 2 % of the continuum beam
for n >= 5 segments.

Damping is stiffness-proportional (Rayleigh, ``d_i = beta * k_i``) with
``beta = 2 * zeta / omega_1``, where ``omega_1 = 1.875^2 sqrt(E I / (rho A L^4))``
is the organ's lowest cantilever mode at its base radius: the lowest mode gets
damping ratio ``zeta`` (default 1, critical), higher modes more. MuJoCo's Euler
integrator treats joint damping implicitly, and with ``beta > dt / 2`` the
explicit spring is stable whatever its stiffness; ``beta`` is floored at
``min_damping_time_s`` (4 ms, twice the 2 ms step) for short stiff organs.

Gravity is compensated on every vine body (``gravcomp = 1``) and the joints'
spring reference is the compiled pose (``qpos_spring = qpos0``), so the spec's
shape is the rest shape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.arena import CONTACT_ROBOT, CONTACT_VINE
from sim.spec import Organ, VineSpec

#: Default Young's modulus of dormant wood along the grain (Pa); see docs/scene.md.
YOUNGS_MODULUS_PA = 3.0e9


@dataclass(frozen=True)
class WoodParams:
    """Mechanics and discretisation of the vine.

    youngs_modulus_pa: E of dormant wood along the grain [Pa].
    density_kg_m3: fresh wood density [kg/m^3] (masses only matter for dynamics:
        gravity is compensated).
    damping_ratio: damping ratio of each organ's lowest bending mode [-].
    segment_length_m: target segment length [m].
    max_segment_length_m: longest segment allowed on a straight stretch [m].
    straight_tolerance_m: largest distance of the centreline from a segment's
        chord for that stretch to count as straight [m].
    bud_scale: bud semi-axes as multiples of the cane radius at the node [-].
    min_damping_time_s: floor on the Rayleigh factor beta [s]. Explicit springs
        with implicit stiffness-proportional damping are stable for any stiffness
        when beta > dt / 2; short thick organs (spurs) have omega_1 so high that
        2 zeta / omega_1 falls below that, so they are overdamped instead.
    static_types: organ types built as static geometry (no joints).
    """

    youngs_modulus_pa: float = YOUNGS_MODULUS_PA
    density_kg_m3: float = 1000.0
    damping_ratio: float = 1.0
    segment_length_m: float = 0.05
    max_segment_length_m: float = 0.10
    straight_tolerance_m: float = 0.002
    bud_scale: tuple[float, float, float] = (1.25, 1.25, 1.6)
    min_damping_time_s: float = 0.004
    static_types: tuple[str, ...] = ("main_cordon",)


# Stiff contacts, set by the vine (priority 1 wins over the robot's geoms): MuJoCo's
# contacts act on accelerations, and a light cane segment held by a stiff spring
# needs a short time constant (2 x the 2 ms step) and high impedance, or a pushing
# shear sinks centimetres into it instead of bending it (penetration at rest is
# (1 - imp) / imp * spring acceleration / contact stiffness).
_CONTACT = dict(priority=1, solref=[0.004, 1.0], solimp=[0.95, 0.99, 0.001, 0.5, 2.0])


# -- beam theory ---------------------------------------------------------------
def second_moment(radius_m: float) -> float:
    """Second moment of area of a solid round section, I = pi r^4 / 4 [m^4]."""
    return math.pi * radius_m**4 / 4.0


def cantilever_tip_deflection(force_n: float, length_m: float, radius_m: float,
                              youngs_modulus_pa: float = YOUNGS_MODULUS_PA) -> float:
    """Tip deflection F L^3 / (3 E I) of a uniform round cantilever [m]."""
    return force_n * length_m**3 / (3.0 * youngs_modulus_pa * second_moment(radius_m))


def lowest_mode(length_m: float, radius_m: float, params: WoodParams) -> float:
    """First bending mode of a uniform round cantilever, 1.875^2 sqrt(EI / (rho A L^4)) [rad/s]."""
    ei = params.youngs_modulus_pa * second_moment(radius_m)
    rho_a = params.density_kg_m3 * math.pi * radius_m**2
    return 1.8751**2 * math.sqrt(ei / (rho_a * length_m**4))


# -- discretisation --------------------------------------------------------------
def segment_bounds(organ: Organ, params: WoodParams) -> list[tuple[float, float]]:
    """Arc-length intervals (m) of the organ's segments, base to tip.

    A segment is ``segment_length_m`` long unless the centreline stays within
    ``straight_tolerance_m`` of a longer chord (up to ``max_segment_length_m``).
    The last segment absorbs a remainder shorter than half a segment.
    """
    L = organ.length
    seg, longest = params.segment_length_m, max(params.max_segment_length_m, params.segment_length_m)
    cum = organ.cumulative_length
    bounds: list[tuple[float, float]] = []
    s0 = 0.0
    while L - s0 > 1e-9:
        chosen = min(seg, L - s0)
        for cand in np.arange(longest, seg, -seg / 2):
            cand = float(min(cand, L - s0))
            if cand <= seg or _is_straight(organ, cum, s0, s0 + cand, params.straight_tolerance_m):
                chosen = max(chosen, cand)
                break
        s1 = s0 + chosen
        if L - s1 < 0.5 * seg:
            s1 = L
        bounds.append((s0, s1))
        s0 = s1
    return bounds


def _is_straight(organ: Organ, cum: np.ndarray, s0: float, s1: float, tol: float) -> bool:
    a, b = organ.point_at(s0), organ.point_at(s1)
    ab = b - a
    n = np.linalg.norm(ab)
    inner = organ.points[(cum > s0) & (cum < s1)]
    if len(inner) == 0 or n <= 0:
        return True
    d = np.linalg.norm(np.cross(inner - a, ab / n), axis=1)
    return bool(d.max() <= tol)


def _frame_along(z_new: np.ndarray, R_prev: np.ndarray) -> np.ndarray:
    """Rotation whose z axis is ``z_new``, reached from ``R_prev`` by the smallest turn (parallel transport)."""
    z_old = R_prev[:, 2]
    v = np.cross(z_old, z_new)
    c = float(np.clip(z_old @ z_new, -1.0, 1.0))
    if np.linalg.norm(v) < 1e-12 or 1.0 + c < 1e-9:  # (anti)parallel: the formula below divides by 1 + c
        if c > 0:
            return R_prev.copy()
        axis = R_prev[:, 0]
        turn = 2 * np.outer(axis, axis) - np.eye(3)  # 180 degrees about x
        return turn @ R_prev
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    turn = np.eye(3) + vx + vx @ vx / (1.0 + c)
    return turn @ R_prev


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).reshape(-1))
    return q


# -- building ----------------------------------------------------------------------
def add_vine(spec: mujoco.MjSpec, vine: VineSpec, params: WoodParams,
             materials: dict[str, str] | None = None) -> None:
    """Add the vine's bodies, joints and geoms to ``spec``'s world body.

    ``materials`` maps organ type (and ``"node"``) to a material name.
    """
    materials = materials or {}
    intervals: dict[int, list[tuple[float, float]]] = {}
    # world pose (p, R) of each segment body, to place children relative to it
    poses: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    bodies: dict[int, list[mujoco.MjsBody]] = {}
    for organ in _parents_first(vine):
        bounds = segment_bounds(organ, params)
        static = organ.type in params.static_types
        if organ.parent is None:
            parent_body, p_par, R_par = spec.worldbody, np.zeros(3), np.eye(3)
        else:
            parent = vine.organ(organ.parent)
            s_on_parent = parent.project(organ.origin)[0]
            k = _segment_index(intervals[parent.id], s_on_parent)
            parent_body = bodies[parent.id][k]
            p_par, R_par = poses[parent.id][k]
        omega1 = lowest_mode(max(organ.length, 1e-3), organ.radius, params)
        beta = max(2.0 * params.damping_ratio / omega1, params.min_damping_time_s)
        R = R_par if organ.parent is not None else np.eye(3)
        body = parent_body
        p_prev, R_prev = p_par, R_par
        organ_poses, organ_bodies = [], []
        for k, (s0, s1) in enumerate(bounds):
            a, b = organ.point_at(s0), organ.point_at(s1)
            length = float(np.linalg.norm(b - a))
            R = _frame_along((b - a) / length, R)
            body = body.add_body(
                name=f"vine/o{organ.id}/b{k}",
                pos=R_prev.T @ (a - p_prev),
                quat=_quat(R_prev.T @ R),
                gravcomp=1.0,
            )
            if not static:
                lam = 0.5 * length if k == 0 else 0.5 * (length + organ_poses[-1][2])
                stiffness = params.youngs_modulus_pa * second_moment(organ.radius_at(s0)) / lam
                joint = body.add_joint(name=f"vine/o{organ.id}/j{k}", type=mujoco.mjtJoint.mjJNT_BALL)
                joint.stiffness = [stiffness, 0.0, 0.0]
                joint.damping = [beta * stiffness, 0.0, 0.0]
            geom = body.add_geom(
                name=f"vine/o{organ.id}/s{k}",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                pos=[0.0, 0.0, length / 2],
                size=[organ.radius_at(0.5 * (s0 + s1)), length / 2, 0.0],
                density=params.density_kg_m3,
                contype=CONTACT_VINE,
                conaffinity=CONTACT_ROBOT,
                group=1,
            )
            if organ.type in materials:
                geom.material = materials[organ.type]
            organ_poses.append((a, R, length))
            organ_bodies.append(body)
            p_prev, R_prev = a, R
        poses[organ.id] = [(p, Rk) for p, Rk, _ in organ_poses]
        bodies[organ.id] = organ_bodies
        intervals[organ.id] = bounds
        _add_buds(organ, bounds, organ_bodies, poses[organ.id], params, materials.get("node"))


def _add_buds(organ: Organ, bounds: list[tuple[float, float]], organ_bodies: list, poses: list,
              params: WoodParams, material: str | None) -> None:
    """Buds on alternating sides of the cane (grapevine phyllotaxis is distichous, 180 degrees)."""
    for j, s in enumerate(organ.nodes):
        k = _segment_index(bounds, s)
        p, R = poses[k]
        r = organ.radius_at(s)
        t = organ.tangent_at(s)
        # side in the plane facing the camera (y < 0): perpendicular to the cane, toward -y
        side = np.cross(t, [0.0, 1.0, 0.0])
        if np.linalg.norm(side) < 1e-6:
            side = np.cross(t, [1.0, 0.0, 0.0])
        side = side / np.linalg.norm(side) * (1 if j % 2 == 0 else -1)
        side = side - 0.5 * np.array([0.0, 1.0, 0.0])
        side -= (side @ t) * t
        side /= np.linalg.norm(side)
        centre = organ.point_at(s) + 0.45 * r * side
        R_bud = _frame_along(t, R)
        geom = organ_bodies[k].add_geom(
            name=f"vine/o{organ.id}/n{j}",
            type=mujoco.mjtGeom.mjGEOM_ELLIPSOID,
            pos=R.T @ (centre - p),
            quat=_quat(R.T @ R_bud),
            size=[params.bud_scale[0] * r, params.bud_scale[1] * r, params.bud_scale[2] * r],
            density=params.density_kg_m3,
            contype=CONTACT_VINE,
            conaffinity=CONTACT_ROBOT,
            group=1,
            **_CONTACT,
        )
        if material:
            geom.material = material


def _segment_index(bounds: list[tuple[float, float]], s: float) -> int:
    """Index of the interval containing arc length ``s`` (m); the last one past the tip."""
    return next((k for k, (_, s1) in enumerate(bounds) if s < s1), len(bounds) - 1)


def _parents_first(vine: VineSpec) -> list[Organ]:
    order, stack = [], [vine.main_cordon]
    while stack:
        o = stack.pop(0)
        order.append(o)
        stack.extend(sorted(vine.children(o.id), key=lambda c: c.id))
    return order
