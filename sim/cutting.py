"""Cut mechanics: where a closing shear cuts the vine, what falls off, the pruned spec.

Two halves, one per kind of vine:

* Spec level (pure geometry on :class:`sim.spec.VineSpec`): :func:`removed_by_cut`
  says which organs and buds a cut at arc length ``s`` on an organ detaches,
  :func:`prune_spec` returns the vine after a list of cuts (for ``after.png``).
* Simulation level (:class:`ShearCutter`): when the shear closes in MuJoCo, every
  vine capsule whose *current* centreline (the compliant vine may have bent)
  crosses the blade plane within the jaw is cut there; the part beyond the cut
  (rest of the organ, its children, their buds) is detached.

Detaching at run time: a compiled MuJoCo model cannot re-parent bodies or delete
joints, so a detached part is made inert instead: its geoms lose all contact bits
(``contype = conaffinity = 0``) and become invisible (alpha 0). Its bodies stay in
the kinematic tree, hanging from the stub, without touching anything. The images
of the pruned vine are rendered from :func:`prune_spec`, which removes the part
for real.

The kerf: the stub's last capsule keeps its round end cap, which reaches up to a
radius past the capsule's end, into the plane the blades have just cut through. A
real stub ends flat at the cut, and the blade that made the kerf does not press on
it. So the stub capsules whose cap reaches within :data:`KERF_M` of the cut lose
their contacts until :meth:`ShearCutter.release_kerf` (the trial calls it when the next
attempt starts): the blades finish closing and open through the kerf, as they would on wood.
The same holds for a bud the cut keeps whose ellipsoid reaches into the cut: the ellipsoid, a
collision shape scaled with the cane, runs up to 1.6 radii along the cane from its node, past
the bud's own tip, so a cut a centimetre above a node slices it; the blade goes through that
tissue with the wood instead of pressing the stub and the arm with tens of newtons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from control.description import SHEAR
from control.tool_spec import ToolSpec
from sim.spec import Organ, VineSpec

#: [m] how far either blade reaches from the cutting plane: a 4 mm blade 0.5 mm off it (control.description).
KERF_M = 0.005
#: A cut closer than this to an organ's base removes the whole organ [m].
MIN_STUB_M = 1e-3


def attach_arc_length(vine: VineSpec, organ_id: int) -> float:
    """Arc length (m) on the parent where ``organ_id`` grows (its origin projected on the parent)."""
    o = vine.organ(organ_id)
    return vine.organ(o.parent).project(o.origin)[0]


def removed_by_cut(vine: VineSpec, organ_id: int, s: float) -> tuple[set[int], set[tuple[int, int]]]:
    """What a cut on ``organ_id`` at arc length ``s`` (m) detaches.

    Returns (organs removed entirely, buds removed as (organ id, node index)). The
    cut organ itself counts as removed entirely when ``s`` < :data:`MIN_STUB_M`;
    otherwise its buds beyond ``s`` and its children growing beyond ``s`` (with all
    their descendants) are removed.
    """
    organ = vine.organ(organ_id)
    organs: set[int] = set()
    if s < MIN_STUB_M:
        organs.add(organ_id)
        organs.update(d.id for d in vine.descendants(organ_id))
    else:
        for child in vine.children(organ_id):
            if attach_arc_length(vine, child.id) > s:
                organs.add(child.id)
                organs.update(d.id for d in vine.descendants(child.id))
    buds = {(o, j) for o in organs for j in range(len(vine.organ(o).nodes))}
    if organ_id not in organs:
        buds.update((organ_id, j) for j, sj in enumerate(organ.nodes) if sj > s)
    return organs, buds


def truncate_organ(organ: Organ, s: float) -> Organ:
    """The organ cut at arc length ``s`` (m): the polyline up to ``s``, the buds before it."""
    cum = organ.cumulative_length
    keep = organ.points[cum < s - 1e-9]
    end = organ.point_at(s)
    points = np.vstack([keep, end[None]]) if len(keep) else np.vstack([organ.points[0], end])
    tip = organ.radius_at(s)
    return Organ(organ.id, organ.type, organ.parent, points, organ.radius,
                 tip if organ.tip_radius is not None or tip != organ.radius else None,
                 [sj for sj in organ.nodes if sj <= s], dict(organ.extra))


def prune_spec(vine: VineSpec, cuts: list[tuple[int, float]]) -> VineSpec:
    """The vine after the cuts ``[(organ id, s m), ...]``: truncated organs, detached parts removed."""
    removed: set[int] = set()
    shortest: dict[int, float] = {}
    for organ_id, s in cuts:
        organs, _ = removed_by_cut(vine, organ_id, s)
        removed |= organs
        if organ_id not in organs:
            shortest[organ_id] = min(s, shortest.get(organ_id, math.inf))
    out = vine.copy()
    organs_out = []
    for o in out.organs:
        if o.id in removed:
            continue
        if o.id in shortest and shortest[o.id] < o.length:
            o = truncate_organ(o, shortest[o.id])
        organs_out.append(o)
    return VineSpec(out.name, organs_out, out.trellis, out.camera, out.scene, out.extra)


# -- simulation --------------------------------------------------------------------
@dataclass
class Segment:
    """One vine capsule in a compiled model: ids and the arc-length interval (m) it covers."""

    organ_id: int
    body_id: int
    geom_id: int
    s0: float
    s1: float


@dataclass
class CutEvent:
    """One cut made in simulation.

    organ: spec organ id; s: arc length of the cut [m]; point: where the blade
    plane crossed the centreline [m, world]; blade_angle_deg: angle between the
    blade-plane normal and the organ's axis at the cut [deg] (0 = a square cut);
    radius: organ radius at the cut [m]; time_s: simulated time of the cut [s].
    """

    organ: int
    s: float
    point: list[float]
    blade_angle_deg: float
    radius: float
    time_s: float

    def to_dict(self) -> dict:
        return {"organ": self.organ, "s": round(self.s, 6), "point": [round(v, 6) for v in self.point],
                "blade_angle_deg": round(self.blade_angle_deg, 3), "radius": round(self.radius, 6),
                "time_s": round(self.time_s, 6)}


@dataclass
class ShearCutter:
    """Cuts the compiled vine where the closing shear's blade plane crosses it.

    segments: every vine capsule (see :class:`Segment`); node_geoms: organ id ->
    bud geom ids by node index; tool: the :class:`control.tool_spec.ToolSpec` that cuts. A centreline
    crossing within half the tool's jaw opening of the tool point (the cutting point) lies between
    the blades. The blade cuts an organ there when the tool's ``max_force_n`` covers the force the wood
    needs (``tool.force_needed_n`` with the vine's cutting strength: F = factor k pi d^2 / 4) and the
    wood fits the opening; a closing that meets wood it cannot cut stalls and cuts nothing
    (:attr:`stalled` says on what), as a hand shear does.
    """

    vine: VineSpec
    segments: list[Segment]
    node_geoms: dict[int, list[int]]
    tool: ToolSpec = SHEAR
    #: the last closing's stall: (organ id, s [m], diameter [m], needed force [N]) of each organ in the
    #: jaw the tool could not cut
    stalled: list[tuple[int, float, float, float]] = field(default_factory=list)
    detached_organs: set[int] = field(default_factory=set)
    cut_at: dict[int, float] = field(default_factory=dict)  # organ id -> shortest cut s [m]
    kerf: dict[int, tuple[int, int]] = field(default_factory=dict)  # stub end or bud geom id -> its (contype, conaffinity)

    @classmethod
    def from_scene(cls, scene, tool: ToolSpec = SHEAR) -> "ShearCutter":
        """The cutter of ``tool`` in a compiled :class:`sim.scene.VineScene` (robot attached or not)."""
        segments = [Segment(organ_id, b, g, s0, s1)
                    for organ_id, segs in scene.organ_segments.items() for b, g, s0, s1 in segs]
        return cls(scene.vine, segments, dict(scene.node_geoms), tool)

    @property
    def jaw_radius_m(self) -> float:
        """[m] how far from the cutting point a crossing still lies between the blades: half the opening."""
        return self.tool.jaw_opening_m / 2.0

    def segment_of(self, geom_id: int) -> Segment | None:
        return self._by_geom().get(geom_id)

    def _by_geom(self) -> dict[int, Segment]:
        if not hasattr(self, "_geom_index"):
            self._geom_index = {seg.geom_id: seg for seg in self.segments}
        return self._geom_index

    def _geom_ids(self) -> np.ndarray:
        """The geom of each of :attr:`segments`, in their order."""
        if not hasattr(self, "_geoms"):
            self._geoms = np.array([seg.geom_id for seg in self.segments], int)
        return self._geoms

    def is_detached(self, organ_id: int, s: float | None = None) -> bool:
        """True when the organ (or its part at arc length ``s`` m) has been cut off."""
        if organ_id in self.detached_organs:
            return True
        return s is not None and organ_id in self.cut_at and s > self.cut_at[organ_id]

    def crossings(self, model, data, tool_pos: np.ndarray, blade_normal: np.ndarray,
                  margin_m: float = 0.0) -> list[tuple[Segment, float, np.ndarray]]:
        """Vine centrelines crossing the blade plane within the jaw: (segment, s m, point m world).

        ``tool_pos`` is the cutting point [m, world], ``blade_normal`` the unit normal
        of the blade plane. Only the nearest crossing per organ is kept: one closing
        cuts an organ once. ``margin_m`` [m] widens the jaw's radius, for a check made before the cut
        (the vine sways a little before the blade meets it); the cut itself takes 0.
        """
        radius = self.jaw_radius_m + margin_m
        best: dict[int, tuple[float, Segment, float, np.ndarray]] = {}
        n = np.asarray(blade_normal, dtype=float)
        p = np.asarray(tool_pos, dtype=float)
        # Broad phase: a crossing lies on its capsule's axis, so it is at least the centre's distance
        # less the half-length from p (the slack keeps every capsule the exact test below could keep).
        geoms = self._geom_ids()
        reach = np.linalg.norm(data.geom_xpos[geoms] - p, axis=1) - model.geom_size[geoms, 1]
        for k in np.flatnonzero(reach <= radius + 1e-6):
            seg = self.segments[k]
            if self.is_detached(seg.organ_id) or (seg.organ_id in self.cut_at and seg.s0 >= self.cut_at[seg.organ_id]):
                continue
            centre = data.geom_xpos[seg.geom_id]
            axis = data.geom_xmat[seg.geom_id].reshape(3, 3)[:, 2]
            half = model.geom_size[seg.geom_id, 1]
            a, b = centre - half * axis, centre + half * axis
            da, db = float(n @ (a - p)), float(n @ (b - p))
            # a closed interval with a little slack: a plane through a joint between two capsules must not slip between them
            if min(da, db) > 1e-9 or max(da, db) < -1e-9 or da == db:
                continue
            t = float(np.clip(da / (da - db), 0.0, 1.0))
            x = a + t * (b - a)
            dist = float(np.linalg.norm(x - p))
            if dist > radius:
                continue
            s = seg.s0 + t * (seg.s1 - seg.s0)
            if s >= self.cut_at.get(seg.organ_id, math.inf) - 1e-6:
                continue  # that part is already off
            if seg.organ_id not in best or dist < best[seg.organ_id][0]:
                best[seg.organ_id] = (dist, seg, s, x)
        return [(seg, s, x) for _, seg, s, x in sorted(best.values(), key=lambda v: v[1].organ_id)]

    def close(self, model, data, tool_pos: np.ndarray, blade_normal: np.ndarray) -> list[CutEvent]:
        """Cut everything between the blades and detach what lies beyond; returns the cuts made.

        Nothing is cut when the jaw holds wood the tool cannot cut (a stall: too hard for its force or
        too thick for its opening)."""
        events = []
        n = np.asarray(blade_normal, dtype=float)
        crossing = self.crossings(model, data, tool_pos, blade_normal)
        k = self.vine.cutting_strength_n_per_mm2
        thickness = [(seg.organ_id, float(s), 2 * self.vine.organ(seg.organ_id).radius_at(s)) for seg, s, _ in crossing]
        self.stalled = [(o, s, d, self.tool.force_needed_n(d, k)) for o, s, d in thickness if not self.tool.can_cut(d, k)]
        if self.stalled:
            return events
        for seg, s, x in crossing:
            axis = data.geom_xmat[seg.geom_id].reshape(3, 3)[:, 2]
            angle = math.degrees(math.acos(min(1.0, abs(float(axis @ n)))))
            organ = self.vine.organ(seg.organ_id)
            events.append(CutEvent(seg.organ_id, float(s), [float(v) for v in x], angle,
                                   organ.radius_at(s), float(data.time)))
            self._detach(model, seg.organ_id, float(s))
            self._kerf_buds(model, data, seg.organ_id, np.asarray(tool_pos, float), n)
        return events

    def _kerf_buds(self, model, data, organ_id: int, tool_pos: np.ndarray, n: np.ndarray) -> None:
        """The kerf for the buds ``organ_id`` keeps (those the cut detached are inert already) whose
        ellipsoid reaches within :data:`KERF_M` of the blade plane within the jaw (point ``tool_pos`` [m], unit normal
        ``n``, world): they lose their contacts until :meth:`release_kerf`."""
        for g in self.node_geoms.get(organ_id, []):
            if g < 0 or not (model.geom_contype[g] or model.geom_conaffinity[g]):
                continue
            R = data.geom_xmat[g].reshape(3, 3)
            support = float(np.linalg.norm((R.T @ n) * model.geom_size[g]))  # the ellipsoid's half-extent along n
            near = np.linalg.norm(data.geom_xpos[g] - tool_pos) <= self.jaw_radius_m + model.geom_rbound[g]
            if near and abs(float(n @ (data.geom_xpos[g] - tool_pos))) <= support + KERF_M:
                self.kerf[g] = (int(model.geom_contype[g]), int(model.geom_conaffinity[g]))
                model.geom_contype[g] = model.geom_conaffinity[g] = 0

    def stub_segment(self, organ_id: int, s: float) -> Segment | None:
        """The capsule that ends the stub a cut at arc length ``s`` [m] on ``organ_id`` leaves: the organ's last
        one wholly below the cut (the crossed capsule goes with the part cut off), or, for a cut in the organ's
        first capsule, the parent's capsule at the junction; None for the cordon's own first capsule."""
        below = [g for g in self.segments if g.organ_id == organ_id and g.s1 <= s + 1e-9]
        if below:
            return max(below, key=lambda g: g.s1)
        parent = self.vine.organ(organ_id).parent
        if parent is None:
            return None
        at = attach_arc_length(self.vine, organ_id)
        return min((g for g in self.segments if g.organ_id == parent),
                   key=lambda g: 0.0 if g.s0 <= at <= g.s1 else min(abs(g.s0 - at), abs(g.s1 - at)), default=None)

    def replay(self, model, cuts: list[tuple[int, float]]) -> None:
        """Make the cuts (organ id, s [m]) that another model of the same vine saw made: what they detach is
        inert here too (a second world of the vine, e.g. the robot on the other side of the row)."""
        for organ_id, s in cuts:
            if not self.is_detached(organ_id, s):
                self._detach(model, int(organ_id), float(s))
        self.release_kerf(model)

    def release_kerf(self, model) -> None:
        """Give the stub ends of the last closing their contacts back (the blades have left the kerf)."""
        for g, (contype, conaffinity) in self.kerf.items():
            if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0 and model.geom_rgba[g, 3] > 0:
                model.geom_contype[g], model.geom_conaffinity[g] = contype, conaffinity
        self.kerf.clear()

    def _detach(self, model, organ_id: int, s: float) -> None:
        organs, buds = removed_by_cut(self.vine, organ_id, s)
        self.detached_organs |= organs
        if organ_id not in organs:
            self.cut_at[organ_id] = min(s, self.cut_at.get(organ_id, math.inf))
        organ = self.vine.organ(organ_id)
        for seg in self.segments:
            # the capsule the blade crossed goes too: its stub is shorter than the capsule
            beyond = seg.organ_id == organ_id and seg.s1 > s
            if seg.organ_id in organs or beyond:
                _make_inert(model, seg.geom_id)
            elif seg.organ_id == organ_id and seg.s1 + organ.radius_at(seg.s1) > s - KERF_M:
                g = seg.geom_id
                if model.geom_contype[g] or model.geom_conaffinity[g]:
                    self.kerf[g] = (int(model.geom_contype[g]), int(model.geom_conaffinity[g]))
                    model.geom_contype[g] = model.geom_conaffinity[g] = 0
        for o, j in buds:
            geoms = self.node_geoms.get(o, [])
            if j < len(geoms):
                _make_inert(model, geoms[j])


def _make_inert(model, geom_id: int) -> None:
    model.geom_contype[geom_id] = 0
    model.geom_conaffinity[geom_id] = 0
    model.geom_matid[geom_id] = -1  # a material's colour would override the geom's alpha
    model.geom_rgba[geom_id, 3] = 0.0
