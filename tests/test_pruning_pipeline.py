"""Bad input to the pruning stage gives reasons per region, never a crash."""

from functools import partial
from pathlib import Path

import numpy as np
import pytest

from perception.base import Instance
from pruning.pipeline import pruning_document, run_pruning
from pruning.policy import Policy, policy_from_dict
from sim.spec import load_spec
from vinebench.evaluation.synthetic import default_frame_geometry, rasterize

VINE = load_spec(Path(__file__).resolve().parent.parent / "assets" / "vines" / "rules_regions.json")


@pytest.fixture(scope="module")
def view():
    K, T = default_frame_geometry()
    return rasterize(VINE, K, T)


def reasons(res) -> str:
    return " | ".join([*res.issues, *(r for rep in res.regions for r in rep.reasons)])


def test_document_has_the_contract_keys(view):
    frame, inst = view
    res = run_pruning(frame, inst)
    doc = pruning_document(res, Policy(), {"perception": "oracle"})
    assert doc["format"] == "vinebench.pruning/1" and doc["quaternion_order"] == "wxyz"
    assert "gt_cuts" not in doc and "metrics" not in doc
    for c in doc["cuts"]:
        assert c["cut_type"] in ("clean", "base_bud", "spur", "replacement")
        assert len(c["position"]) == 3 and len(c["orientation"]) == 4 and len(c["image_xy"]) == 2
    assert res.model.to_dict()["items"][0]["type"] == "main_cordon"


def test_empty_masks_and_no_instances(view):
    frame, inst = view
    empty = [Instance(i.category, np.zeros_like(i.mask)) for i in inst]
    res = run_pruning(frame, empty)
    assert res.cuts == [] and "empty mask" in reasons(res) and "no main cordon" in reasons(res)
    assert run_pruning(frame, []).cuts == []


def test_no_nodes_falls_back_on_the_user_distance(view):
    frame, inst = view
    res = run_pruning(frame, [i for i in inst if i.category != "node"])
    cut = next(c for c in res.cuts if c.rule == "spur:fallback")
    assert cut.cut_type == "spur" and "nodes detected" in reasons(res)


def test_unsure_nodes_are_not_used(view):
    """Nodes scoring below min_node_score count as not detected: the same cuts as without them."""
    import dataclasses

    frame, inst = view
    unsure = [dataclasses.replace(i, score=0.5) if i.category == "node" else i for i in inst]
    res = run_pruning(frame, unsure)
    without = run_pruning(frame, [i for i in inst if i.category != "node"])
    assert [c.rule for c in res.cuts] == [c.rule for c in without.cuts]
    assert any(c.rule.endswith(":fallback") for c in res.cuts)
    n = sum(1 for i in inst if i.category == "node")
    assert f"{n} detected node(s) scored below min_node_score 0.8: not used" in reasons(res)
    sure = run_pruning(frame, unsure, dataclasses.replace(Policy(), min_node_score=0.5))
    assert [c.rule for c in sure.cuts] == [c.rule for c in run_pruning(frame, inst).cuts]


def test_zero_depth_drops_regions_with_reasons(view):
    frame, inst = view
    frame = type(frame)(frame.rgb, np.zeros_like(frame.depth_m), frame.K, frame.world_from_camera)
    res = run_pruning(frame, inst)
    assert res.cuts == []
    assert all(rep.decision == "skipped" for rep in res.regions) and "no valid depth" in reasons(res)


def test_border_organs_are_reported(view):
    frame, inst = view
    res = run_pruning(frame, inst)
    assert "touches the image border" in reasons(res)


def test_orphans_are_reported_and_not_pruned(view):
    frame, inst = view
    lifted = []
    for i in inst:
        if i.category == "cane" and i.organ_id == 2:
            m = np.zeros_like(i.mask)
            m[:-60] = i.mask[60:]  # the cane moved 60 px up, away from the cordon
            i = Instance("cane", m, 1.0, 2, None)
        lifted.append(i)
    res = run_pruning(frame, lifted)
    assert "orphan" in reasons(res)
    assert all(c.region != 2 for c in res.cuts)


def test_masks_of_the_wrong_size_are_ignored(view):
    frame, inst = view
    res = run_pruning(frame, [*inst, Instance("cane", np.ones((10, 10), bool))])
    assert "not 640x480" in reasons(res) and len(res.cuts) == 5


def test_local_axis_follows_a_cane_curving_out_of_its_parent():
    """At an origin cut the blade's normal is the mask's direction there, not the chord to the far end."""
    from perception.base import Frame
    from pruning.model import GrapevineItem
    from pruning.pipeline import local_axis

    h, w = 200, 200
    K = np.array([[600.0, 0, 100], [0, 600.0, 100], [0, 0, 1]])
    frame = Frame(np.zeros((h, w, 3), np.uint8), np.full((h, w), 1.0, np.float32), K, np.eye(4))
    mask = np.zeros((h, w), bool)
    mask[100:190, 96:104] = True  # foot: straight up from v = 190 (image v grows downward)
    for k in range(60):  # then bending right at 45 deg
        mask[100 - k: 104 - k, 100 + k: 108 + k] = True
    rows, cols = np.nonzero(mask)
    it = GrapevineItem(0, "cane", mask=mask, bbox=(int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max())))
    chord = np.array([60.0, -150.0, 0.0]) / np.linalg.norm([60.0, -150.0])  # foot -> tip, image units = world here
    a = local_axis(frame, it, np.array([100.0, 175.0]), 14.0, chord)
    assert a is not None and abs(a[1]) > 0.99 and a[1] < 0  # up the foot, signed like the chord
    assert np.degrees(np.arccos(abs(chord @ a))) > 20  # the chord misses the foot's axis
    blob = GrapevineItem(1, "cane", mask=np.pad(np.ones((20, 20), bool), 90), bbox=(90, 90, 109, 109))
    assert local_axis(frame, blob, np.array([100.0, 100.0]), 12.0, chord) is None  # no clear direction


def test_origin_and_node_cuts_take_the_blade_normal_from_the_organs_centreline(view, monkeypatch):
    """place_cut's wiring of the mask axes: a base-bud, clean or node cut's tool x is the organ's centreline
    near the cut (a stand-in here: the direction it is given, turned 20 deg), followed along the mask's
    principal axis there (local_axis; the chord where that shows no clear direction)."""
    import dataclasses

    import pinocchio as pin

    import pruning.pipeline as pipeline

    frame, inst = view
    c, s = np.cos(np.deg2rad(20.0)), np.sin(np.deg2rad(20.0))
    given, pca = [], []

    def turned(frame, mask, uv, half_px, direction, occluders, policy=None):
        given.append(np.asarray(direction, float))
        d = given[-1]
        return np.array([c * d[0] - s * d[2], d[1], s * d[0] + c * d[2]])  # about world y

    def recorded_local_axis(*args):
        pca.append(real_local_axis(*args))
        return pca[-1]

    def blade_normal(cut):
        w, x, y, z = cut.orientation_wxyz
        return pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()[:, 0]

    chord = run_pruning(frame, inst, dataclasses.replace(Policy(), local_axis_m=None)).cuts
    real_local_axis = pipeline.local_axis
    monkeypatch.setattr(pipeline, "local_axis", recorded_local_axis)
    monkeypatch.setattr(pipeline, "centreline_axis", turned)
    cuts = run_pruning(frame, inst).cuts
    assert [k.rule for k in cuts] == [k.rule for k in chord]
    node = [k.rule.endswith(":node") for k in cuts]
    origin = [not k.rule.endswith((":node", ":fallback", ":parent")) for k in cuts]
    assert any(origin) and any(node)
    assert len(given) == len(pca) == sum(origin) + sum(node)
    masked = iter(zip(given, pca))
    for a, b, at_mask in zip(chord, cuts, [o or n for o, n in zip(origin, node)]):
        angle = np.degrees(np.arccos(min(1.0, abs(float(blade_normal(a) @ blade_normal(b))))))
        if at_mask:  # the principal axis (or the chord) given to follow, turned: the normal moved
            g, p = next(masked)
            assert p is None or np.allclose(g, p)
            assert angle > 10.0, (b.rule, angle)
        else:
            assert angle < 1e-3, (b.rule, angle)


def test_centreline_axis_skips_the_sections_a_bud_cuts_short():
    """Buds alternating along a cane notch its mask on one side and the other: the midpoints of the clean
    cross-sections still give its axis (within 1 deg), where the pixels' principal axis or the chord from
    bud to bud is degrees off; too few clear sections give None."""
    from perception.base import Frame
    from pruning.model import GrapevineItem
    from pruning.pipeline import centreline_axis, local_axis

    h, w = 240, 240
    K = np.array([[600.0, 0, 120], [0, 600.0, 120], [0, 0, 1]])
    frame = Frame(np.zeros((h, w, 3), np.uint8), np.full((h, w), 1.0, np.float32), K, np.eye(4))
    theta = np.deg2rad(70.0)  # the cane's image direction, from the u axis
    t = np.array([np.cos(theta), -np.sin(theta)])  # (du, dv): up and to the right
    n = np.array([t[1], -t[0]])
    vv, uu = np.mgrid[0:h, 0:w]
    rel = np.stack([uu - 120.0, vv - 120.0], axis=-1)
    along, across = rel @ t, rel @ n
    mask = (np.abs(along) <= 90) & (np.abs(across) <= 6)
    buds = np.zeros_like(mask)
    for k, side in ((-30, 1), (30, -1)):  # two buds in front of the cane's edge, on opposite sides
        bud = np.hypot(along - k, across - side * 6) <= 6
        buds |= bud
        mask &= ~bud
    rows, cols = np.nonzero(mask)
    it = GrapevineItem(0, "cane", mask=mask, bbox=(int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max())))
    true = np.array([t[0], t[1], 0.0])  # identity camera: world x = u, world y = v
    chord = np.array([*(60 * t + 12 * n), 0.0])  # bud to bud, across the cane
    chord /= np.linalg.norm(chord)

    def deg(a):
        return np.degrees(np.arccos(min(1.0, abs(float(a @ true)))))

    line = centreline_axis(frame, mask, np.array([120.0, 120.0]), 40.0, chord, buds)
    pca = local_axis(frame, it, np.array([120.0, 120.0]), 40.0, chord)
    assert line is not None and float(line @ chord) > 0  # signed like the direction it was given
    assert deg(line) < 1.0
    assert deg(chord) > 10.0 and deg(pca) > deg(line) + 0.5
    # every section within reach touches a bud: nothing left to fit
    assert centreline_axis(frame, mask, np.array([120.0, 120.0]), 40.0, chord, np.ones_like(mask)) is None


def _bar(shape, c: int, r0: int, r1: int, half: int = 2) -> np.ndarray:
    m = np.zeros(shape, bool)
    m[r0:r1, c - half : c + half + 1] = True
    return m


def _piece(id_: int, organ_type: str, mask: np.ndarray, parent: int | None = None,
           ends: tuple[tuple[float, float], tuple[float, float]] | None = None):
    """A model item with its bounding box and pixel cache, and its image origin and endpoint (u, v) [px]
    when ``ends`` gives them: as the pipeline has its items when it joins split organs."""
    from pruning.model import GrapevineItem, mask_bbox

    it = GrapevineItem(id=id_, organ_type=organ_type, mask=mask, parent=parent)
    it.bbox = mask_bbox(mask)
    it.pixels()
    if ends is not None:
        it.origin_px, it.endpoint_px = (np.array(e, float) for e in ends)
    return it


def _linked(items, root: int | None):
    """A PlantModel of ``items``, each parent's children listed from the items' parents."""
    from pruning.model import PlantModel

    for it in items:
        it.children = [c.id for c in items if c.parent == it.id]
    return PlantModel({it.id: it for it in items}, root)


def test_an_orphan_cane_continuing_a_connected_one_is_joined_to_it():
    """A segmenter split a cane where something crossed it: the near piece (rows 150-179, connected
    to its spur) and the far piece (rows 40-146, no parent, with a bud) are one cane. An orphan 20 px
    off, or going across, is not its continuation."""
    from pruning.pipeline import _join_split_organs

    shape = (200, 200)
    across = np.zeros(shape, bool)
    across[145:149, 104:160] = True
    model = _linked([
        _piece(0, "spur", _bar(shape, 100, 180, 195)),
        _piece(1, "cane", _bar(shape, 100, 150, 180), parent=0, ends=((100, 179), (100, 150))),
        _piece(2, "cane", _bar(shape, 101, 40, 147), ends=((101, 146), (101, 40))),
        _piece(3, "node", _bar(shape, 104, 90, 94, 1), parent=2),
        _piece(4, "cane", _bar(shape, 140, 60, 125), ends=((140, 124), (140, 60))),
        _piece(5, "cane", across, ends=((104, 147), (159, 147))),
    ], None)
    notes = _join_split_organs(model, 8.0)
    assert len(notes) == 1 and "cane 2" in notes[0]
    assert 2 not in model.items and {4, 5} <= set(model.items)
    assert model.items[1].mask[40:147, 101].all() and model.items[1].mask[150:180, 100].all()
    assert model.items[3].parent == 1 and 3 in model.items[1].children
    assert model.items[1].endpoint_px[1] == 40.0 and model.items[1].pixels()[0].min() == 40
    assert _join_split_organs(model, None) == []


def test_an_orphan_spur_continuing_a_connected_spur_is_joined_with_its_canes():
    """The network split a spur where its class flipped: the lower piece (rows 160-189) is on the
    cordon, the upper one (rows 130-156) has the spur's cane and no parent (a spur is never a spur's
    parent), so the region had no canes. Joined, the cane is the region's again; a piece of another
    type in line (an arm) is not joined to a spur."""
    from pruning.pipeline import _join_split_organs

    shape = (200, 200)
    model = _linked([
        _piece(0, "main_cordon", _bar(shape, 100, 190, 199, 40)),
        _piece(1, "spur", _bar(shape, 100, 160, 190, 4), parent=0, ends=((100, 189), (100, 160))),
        _piece(2, "spur", _bar(shape, 100, 130, 157, 4), ends=((100, 156), (100, 130))),
        _piece(3, "cane", _bar(shape, 100, 20, 131), parent=2, ends=((100, 130), (100, 20))),
        _piece(4, "arm", _bar(shape, 160, 130, 157, 4), ends=((160, 156), (160, 130))),
        _piece(5, "spur", _bar(shape, 160, 160, 190, 4), parent=0, ends=((160, 189), (160, 160))),
    ], 0)
    notes = _join_split_organs(model, 8.0)
    assert notes == ["spur 2 (no parent) continues spur 1 across 4 px: joined to it"]
    assert 2 not in model.items and model.items[3].parent == 1 and 3 in model.items[1].children
    assert model.items[1].mask[130:157, 100].all() and model.items[1].mask[160:190, 100].all()
    assert model.items[1].endpoint_px[1] == 130.0
    assert model.items[4].parent is None  # the arm is not a spur's continuation


def _pushed(frame, organ: Instance, dz_m: float):
    """``frame`` with ``organ``'s depth moved ``dz_m`` [m] (positive = away from the camera)."""
    d = frame.depth_m.copy()
    d[organ.mask & (d > 0)] += dz_m
    return type(frame)(frame.rgb, d, frame.K, frame.world_from_camera)


def _cut_list(res):
    """Rule, image point and position of each cut (to compare two runs)."""
    return [(c.rule, list(c.image_xy_px), np.round(c.position_m, 4).tolist()) for c in res.cuts]


def test_a_bud_far_behind_its_cane_is_not_counted(view):
    """A bud reading 3 cm behind the cane around it belongs to a cane passing behind: it is not
    counted (the same cuts as without its instance) and the issue says so. Within the tolerance,
    or with the test off, it counts as before."""
    import dataclasses

    frame, inst = view
    k = next(i for i, x in enumerate(inst) if x.category == "node" and x.organ_id == 2 and x.node_index == 1)
    pushed = partial(_pushed, frame, inst[k])

    orig = run_pruning(frame, inst)
    assert not any("behind cane" in i for i in orig.issues)  # exact depth: every bud on its cane
    back = run_pruning(pushed(0.03), inst)
    assert any(i.startswith(f"node {k}: ") and "behind cane" in i and "not counted" in i for i in back.issues)
    assert back.model.item(k).parent is None
    assert _cut_list(back) == _cut_list(run_pruning(frame, [x for i, x in enumerate(inst) if i != k]))
    assert _cut_list(run_pruning(pushed(0.003), inst)) == _cut_list(orig)
    off = run_pruning(pushed(0.03), inst, dataclasses.replace(Policy(), bud_depth_tol_m=None))
    assert _cut_list(off) == _cut_list(orig) and off.model.item(k).parent is not None


def test_a_bud_far_in_front_of_its_cane_is_not_counted_with_exact_masks(view):
    """A bud reading 3 cm in front of the cane around it belongs to a cane crossing in front: with
    exact masks (no segmenter, or the oracle) it is not counted and the issue says so. Within the
    tolerance, or with the learned segmenter's setting (0, off), it counts as before."""

    from perception.oracle import OracleSegmenter

    frame, inst = view
    k = next(i for i, x in enumerate(inst) if x.category == "node" and x.organ_id == 2 and x.node_index == 1)
    pushed = partial(_pushed, frame, inst[k])

    class Spilling:  # a segmenter whose masks run onto the background (as the learned one's)
        bud_front_tol_m = 0.0

    orig = run_pruning(frame, inst)
    assert not any("in front of cane" in i for i in orig.issues)
    for policy in (Policy(), Policy().for_segmenter(None), Policy().for_segmenter(OracleSegmenter)):
        front = run_pruning(pushed(-0.03), inst, policy)
        assert any(i.startswith(f"node {k}: ") and "in front of cane" in i and "not counted" in i for i in front.issues)
        assert front.model.item(k).parent is None
        assert _cut_list(front) == _cut_list(run_pruning(frame, [x for i, x in enumerate(inst) if i != k]))
    assert _cut_list(run_pruning(pushed(-0.003), inst)) == _cut_list(orig)
    learned = Policy().for_segmenter(Spilling())
    assert learned.bud_front_tol() is None
    off = run_pruning(pushed(-0.03), inst, learned)
    assert _cut_list(off) == _cut_list(orig) and off.model.item(k).parent is not None
    assert policy_from_dict({"bud_front_tol_m": 0.02}).for_segmenter(Spilling()).bud_front_tol() == 0.02


def test_a_cane_based_far_behind_its_parent_is_not_connected_to_it_with_exact_masks(view):
    """A cane whose base reads 5 cm behind the parent Algorithm 1 met passes behind that parent (its
    junction is hidden): with exact masks it is not connected to it and the issue says so. Pushed a few
    mm only, or with the learned segmenter's setting (0, off), it is connected as before."""
    from perception.oracle import OracleSegmenter

    frame, inst = view
    orig = run_pruning(frame, inst)
    cane = next(it for it in orig.model.items.values() if it.organ_type == "cane" and it.parent is not None)
    parent = cane.parent
    pushed = partial(_pushed, frame, inst[cane.id])

    class Spilling:  # a segmenter whose masks run onto the background (as the learned one's)
        junction_depth_ratio = 0.0

    assert not any("passes behind" in i for i in orig.issues)
    for policy in (Policy(), Policy().for_segmenter(OracleSegmenter)):
        back = run_pruning(pushed(0.05), inst, policy)
        assert back.model.item(cane.id).parent != parent
        assert any(i.startswith(f"cane {cane.id}: its base reads ") and "passes behind" in i for i in back.issues)
        assert not any(i.startswith(f"cane {cane.id}: orphan") for i in back.issues)
    assert run_pruning(pushed(0.003), inst).model.item(cane.id).parent == parent
    off = run_pruning(pushed(0.05), inst, Policy().for_segmenter(Spilling()))
    assert off.model.item(cane.id).parent == parent
    assert Policy().for_segmenter(Spilling()).junction_depth() is None
    assert policy_from_dict({"junction_depth_ratio": 2.0}).for_segmenter(Spilling()).junction_depth() == 2.0


def test_lift_axis_keeps_the_image_direction_and_gives_it_the_chords_depth_slope():
    """An origin cut's local image axis has no depth component; lift_axis gives it the chord's
    (camera looking along world +y here: the image plane is x-z)."""
    from types import SimpleNamespace

    from pruning.pipeline import lift_axis

    frame = SimpleNamespace(world_from_camera=np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]]))
    chord = np.array([0.0, 0.5, 1.0])  # up and away from the camera, 0.5 m of depth per metre up
    image_axis = np.array([0.6, 0.0, 0.8])  # the mask leans right where the cut is
    v = lift_axis(frame, image_axis, chord)
    assert np.linalg.norm(v) == pytest.approx(1.0)
    assert v[[0, 2]] / np.linalg.norm(v[[0, 2]]) == pytest.approx([0.6, 0.8])  # the image's direction
    assert v[1] / np.linalg.norm(v[[0, 2]]) == pytest.approx(0.5)  # the chord's slope
    assert lift_axis(frame, np.zeros(3), chord) == pytest.approx(chord / np.linalg.norm(chord))
