"""Cut mechanics in MuJoCo: the blade plane cuts the crossed capsule at the right arc length and detaches the rest."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from sim.cutting import ShearCutter, prune_spec
from sim.scene import build_scene
from sim.spec import load_spec

VINE = Path(__file__).resolve().parents[1] / "assets" / "vines" / "trial_small.json"


@pytest.fixture(scope="module")
def scene():
    return build_scene(load_spec(VINE), np.random.default_rng(0))


def test_blade_plane_cuts_at_the_arc_length_and_detaches_beyond(scene):
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cutter = ShearCutter.from_scene(scene)
    cane = scene.vine.organ(3)
    s = 0.1
    events = cutter.close(model, data, cane.point_at(s), cane.tangent_at(s))
    assert [e.organ for e in events] == [3]
    assert events[0].s == pytest.approx(s, abs=1e-4) and events[0].blade_angle_deg < 1.0
    for _, g, s0, s1 in scene.organ_segments[3]:
        inert = model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0 and model.geom_rgba[g, 3] == 0
        assert inert == (s1 > s)
    for j, g in enumerate(scene.node_geoms[3]):
        assert (model.geom_contype[g] == 0) == (cane.nodes[j] > s)
    # a second closing at the same place finds nothing left to cut
    assert cutter.close(model, data, cane.point_at(s), cane.tangent_at(s)) == []


def test_cut_through_a_spur_detaches_its_canes(scene):
    # a fresh scene: the fixture's model was already cut
    fresh = build_scene(scene.vine, np.random.default_rng(0))
    data = mujoco.MjData(fresh.model)
    mujoco.mj_forward(fresh.model, data)
    cutter = ShearCutter.from_scene(fresh)
    spur = fresh.vine.organ(5)
    events = cutter.close(fresh.model, data, spur.point_at(0.01), spur.tangent_at(0.01))
    assert [e.organ for e in events] == [5]
    assert cutter.detached_organs == {6}
    for organ_id in (6,):
        assert all(fresh.model.geom_contype[g] == 0 for _, g, _, _ in fresh.organ_segments[organ_id])


def test_blade_far_from_the_vine_cuts_nothing(scene):
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    cutter = ShearCutter.from_scene(scene)
    cane = scene.vine.organ(7)
    off = cane.point_at(0.1) + np.array([0.0, -0.05, 0.0])
    assert cutter.close(scene.model, data, off, cane.tangent_at(0.1)) == []


def test_pruned_spec_keeps_the_stub():
    vine = load_spec(VINE)
    pruned = prune_spec(vine, [(3, 0.1), (7, 0.0)])
    assert 7 not in [o.id for o in pruned.organs]
    assert pruned.organ(3).length == pytest.approx(0.1)
    assert pruned.organ(3).nodes == [0.03, 0.075]


def test_stub_end_in_the_kerf_loses_contacts_until_released(scene):
    """Just past a capsule joint, the stub's last capsule's round cap reaches into the cut plane: it
    touches nothing while the blades finish (as a flat-cut stub would), and gets its contacts back
    on release; the capsules farther down keep theirs throughout."""
    from sim.cutting import KERF_M

    fresh = build_scene(scene.vine, np.random.default_rng(0))
    model = fresh.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cutter = ShearCutter.from_scene(fresh)
    cane = fresh.vine.organ(3)
    segs = fresh.organ_segments[3]
    _, g_end, _, s_joint = segs[1]  # the joint between the 2nd and 3rd capsules
    s = s_joint + 0.002
    before = {g: (int(model.geom_contype[g]), int(model.geom_conaffinity[g])) for _, g, _, _ in segs}
    assert [e.organ for e in cutter.close(model, data, cane.point_at(s), cane.tangent_at(s))] == [3]
    for _, g, s0, s1 in segs:
        if s1 > s:
            continue  # gone with the cut
        in_kerf = s1 + cane.radius_at(s1) > s - KERF_M
        assert (model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0) == in_kerf
        assert model.geom_rgba[g, 3] > 0  # still seen
    assert g_end in cutter.kerf
    cutter.release_kerf(model)
    assert not cutter.kerf
    for _, g, _, s1 in segs:
        if s1 <= s:
            assert (int(model.geom_contype[g]), int(model.geom_conaffinity[g])) == before[g]


def test_a_kept_bud_reaching_into_the_cut_loses_contacts_until_released(scene):
    """A cut one cane radius above a node slices that bud's ellipsoid (1.6 radii along the cane): the bud
    stays, seen, but touches nothing while the blades finish, and gets its contacts back on release. A cut
    midway between two nodes far apart leaves every bud its contacts."""
    fresh = build_scene(scene.vine, np.random.default_rng(0))
    model = fresh.model
    cane = fresh.vine.organ(3)
    buds = fresh.node_geoms[3]
    s_node = cane.nodes[0]

    def cut_at(s):  # on the vine as built
        nonlocal fresh, model
        fresh = build_scene(scene.vine, np.random.default_rng(0))
        model = fresh.model
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        cutter = ShearCutter.from_scene(fresh)
        assert [e.organ for e in cutter.close(model, data, cane.point_at(s), cane.tangent_at(s))] == [3]
        return cutter

    before = [(int(model.geom_contype[g]), int(model.geom_conaffinity[g])) for g in buds]
    assert all(c or a for c, a in before)
    cutter = cut_at(s_node + cane.radius_at(s_node))
    assert buds[0] in cutter.kerf and model.geom_contype[buds[0]] == 0 and model.geom_rgba[buds[0], 3] > 0
    assert all(g not in cutter.kerf for g in buds[1:])  # beyond the cut: gone with it (inert), not in the kerf
    cutter.release_kerf(model)
    assert (int(model.geom_contype[buds[0]]), int(model.geom_conaffinity[buds[0]])) == before[0]

    gaps = np.diff(cane.nodes)
    k = int(np.argmax(gaps))
    assert gaps[k] > 4 * 1.6 * cane.radius_at(cane.nodes[k])  # room for a cut clear of both buds
    cutter = cut_at(float(cane.nodes[k] + gaps[k] / 2))
    assert not any(g in cutter.kerf for g in buds)
    cutter.release_kerf(model)


def test_a_closing_on_wood_needing_more_than_the_tools_force_stalls_and_cuts_nothing(scene):
    """A hand shear stalls on a branch harder than its force cuts: nothing is cut or detached, and the
    cutter says on what it stalled and the force it needed. With the force above that the same closing cuts."""
    import dataclasses

    from control.description import SHEAR

    fresh = build_scene(scene.vine, np.random.default_rng(0))
    model, data = fresh.model, mujoco.MjData(fresh.model)
    mujoco.mj_forward(model, data)
    cane, s = fresh.vine.organ(3), 0.1
    d = 2 * cane.radius_at(s)
    contacts = model.geom_contype.copy()
    need = SHEAR.force_needed_n(d, fresh.vine.cutting_strength_n_per_mm2)
    stalled = ShearCutter.from_scene(fresh, dataclasses.replace(SHEAR, max_force_n=0.9 * need))
    assert stalled.close(model, data, cane.point_at(s), cane.tangent_at(s)) == []
    assert [(o, round(x, 6), round(f, 3)) for o, _, x, f in stalled.stalled] == [(3, round(d, 6), round(need, 3))]
    assert np.array_equal(model.geom_contype, contacts) and not stalled.cut_at
    cutter = ShearCutter.from_scene(fresh, dataclasses.replace(SHEAR, max_force_n=1.1 * need))
    assert [e.organ for e in cutter.close(model, data, cane.point_at(s), cane.tangent_at(s))] == [3]
    assert cutter.stalled == []


def test_crossings_keep_a_long_capsule_whose_centre_lies_beyond_the_jaw(scene):
    # the broad phase measures from each capsule's centre less its half-length: a crossing near a
    # capsule's end, its centre further than the jaw's radius from the cutting point, is kept
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    cutter = ShearCutter.from_scene(scene)
    seg = max(cutter.segments, key=lambda g: scene.model.geom_size[g.geom_id, 1])
    half = scene.model.geom_size[seg.geom_id, 1]
    assert half > cutter.jaw_radius_m / 2, "the vine needs a capsule longer than the jaw's radius"
    axis = data.geom_xmat[seg.geom_id].reshape(3, 3)[:, 2]
    end = data.geom_xpos[seg.geom_id] + 0.95 * half * axis  # near one end of its axis
    normal = axis  # the blade plane square to the capsule there
    side = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    tool = end + 0.8 * cutter.jaw_radius_m * side / np.linalg.norm(side)  # the crossing inside the jaw, the centre not
    assert np.linalg.norm(data.geom_xpos[seg.geom_id] - tool) > cutter.jaw_radius_m
    found = [(g.organ_id, s) for g, s, _ in cutter.crossings(scene.model, data, tool, normal)]
    assert any(o == seg.organ_id and s == pytest.approx(seg.s0 + 0.975 * (seg.s1 - seg.s0), abs=1e-6)
               for o, s in found), found


def test_a_checks_margin_widens_the_jaw_and_the_cut_keeps_its_own(scene):
    """A crossing 1 mm outside the jaw is not cut, but a check with a 2 mm margin (made before the cut,
    while the vine may still sway) counts it as between the blades."""
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    cutter = ShearCutter.from_scene(scene)
    cane, s = scene.vine.organ(3), 0.1
    axis = cane.tangent_at(s)
    side = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    tool = cane.point_at(s) + (cutter.jaw_radius_m + 0.001) * side / np.linalg.norm(side)
    assert 3 not in [g.organ_id for g, _, _ in cutter.crossings(scene.model, data, tool, axis)]
    widened = [(g.organ_id, round(arc, 4)) for g, arc, _ in cutter.crossings(scene.model, data, tool, axis, margin_m=0.002)]
    assert (3, round(s, 4)) in widened
    assert 3 not in [e.organ for e in cutter.close(scene.model, data, tool, axis)]


def _reaction_world(tool_name: str, s: float, feed_limit_n: float | None = None):
    """The small vine's world with ``tool_name`` and a cut just made on cane 3 at arc length ``s`` [m]."""
    from control.tool_spec import load_tool
    from sim.cutting import CutEvent
    from vinebench.sim_execution import build_sim_world

    tool = load_tool(tool_name)
    vine = load_spec(VINE)
    world = build_sim_world(vine, "panda", np.random.default_rng(0), 0.0, tool)
    cane = vine.organ(3)
    world.trigger.events = [CutEvent(3, s, [float(v) for v in cane.point_at(s)], 0.0, cane.radius_at(s),
                                     float(world.data.time))]
    world.trigger.start_reaction(world.data, feed_limit_n)
    world.trigger.apply_reaction(world.data)
    return tool, vine, world


def _pushes_at(world, t: float):
    """(stub force, tool force) [N, world] applied at time ``t`` [s], and the closing direction."""
    data, trigger = world.data, world.trigger
    data.time = t
    trigger.apply_reaction(data)
    stub = trigger.pushes[0][0]
    closing = -data.xmat[world.sim.tool_body].reshape(3, 3)[:, 1]
    return data.xfrc_applied[stub, :3].copy(), data.xfrc_applied[world.sim.tool_body, :3].copy(), closing


def test_a_rotary_cutters_feed_pushes_the_stub_and_the_tool_equally_and_oppositely_while_it_cuts():
    """From a cut on, for the bit's time through the wood, the stub (the cane's last capsule wholly below
    the cut; the crossed one goes with the part cut off) is pushed at the cut along the sweep (tool -y)
    by the feed force, the tool the other way: a half sine over the traverse that peaks at the whole feed
    force halfway; then both forces end."""
    s = 0.1
    tool, vine, world = _reaction_world("rotary", s)
    data, trigger, cane = world.data, world.trigger, vine.organ(3)
    need = tool.force_needed_n(2 * cane.radius_at(s), vine.cutting_strength_n_per_mm2)
    t0, span = float(data.time), tool.traverse_time_s(2 * cane.radius_at(s))
    assert trigger.push_until_s == pytest.approx(t0 + span)
    stub = max((g for g in world.cutter.segments if g.organ_id == 3 and g.s1 <= s), key=lambda g: g.s1).body_id
    assert trigger.pushes[0][0] == stub
    for frac, share in ((0.5, 1.0), (0.25, np.sin(np.pi / 4))):
        on_stub, on_tool, closing = _pushes_at(world, t0 + frac * span)
        np.testing.assert_allclose(on_stub, share * need * closing, rtol=1e-9)
        np.testing.assert_allclose(on_tool, -share * need * closing, rtol=1e-9)
    data.time = trigger.push_until_s + 1e-3
    trigger.apply_reaction(data)
    assert not data.xfrc_applied.any()


def test_a_rotary_feed_held_to_a_limit_presses_with_that_much_for_longer():
    """Held to half its force, the feed runs at half its rate: it peaks at the limit and takes twice as long."""
    s = 0.1
    tool, vine, _ = _reaction_world("rotary", s)
    d = 2 * vine.organ(3).radius_at(s)
    need = tool.force_needed_n(d, vine.cutting_strength_n_per_mm2)
    _, _, world = _reaction_world("rotary", s, feed_limit_n=need / 2)
    t0 = float(world.data.time)
    assert world.trigger.push_until_s == pytest.approx(t0 + 2 * tool.traverse_time_s(d))
    on_stub, _, closing = _pushes_at(world, t0 + tool.traverse_time_s(d))
    np.testing.assert_allclose(on_stub, need / 2 * closing, rtol=1e-9)
    assert tool.held_feed(d, vine.cutting_strength_n_per_mm2, need / 2) == pytest.approx((need / 2, 2.0))
    assert tool.held_feed(d, vine.cutting_strength_n_per_mm2, 2 * need) == (pytest.approx(need), 1.0)
    from control.tool_spec import MAX_FEED_SLOWDOWN
    assert tool.held_feed(d, vine.cutting_strength_n_per_mm2, 0.0)[1] == MAX_FEED_SLOWDOWN


def test_a_bypass_shears_blades_hold_the_wood_between_them_and_push_nothing():
    _, _, world = _reaction_world("bypass25", 0.1)
    assert not world.data.xfrc_applied.any() and not world.trigger.pushes
