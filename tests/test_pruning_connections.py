"""The paper's Algorithm 1 on upward and downward growth, and node connections by bounding box."""

import numpy as np

from pruning.connections import connect_model
from pruning.model import GrapevineItem, PlantModel
from pruning.policy import ConnectionParams, Policy

H, W = 120, 160


def item(i: int, kind: str, mask: np.ndarray) -> GrapevineItem:
    rows, cols = np.nonzero(mask)
    return GrapevineItem(i, kind, mask=mask, bbox=(int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max())))


def box(r0, r1, c0, c1) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[r0:r1, c0:c1] = True
    return m


def model(*items: GrapevineItem) -> PlantModel:
    return PlantModel({it.id: it for it in items}, 0)


def test_upward_cane_connects_to_the_cordon_below_it():
    m = model(item(0, "main_cordon", box(60, 70, 0, W)), item(1, "cane", box(10, 58, 50, 53)))
    connect_model(m, ConnectionParams(dilation=3, max_iter=4, n_slots=3, include_top=False), Policy().node_connections)
    assert m.item(1).parent == 0 and m.item(0).children == [1]


def test_downward_cane_needs_include_top():
    def build():
        return model(item(0, "main_cordon", box(60, 70, 0, W)), item(1, "cane", box(72, 115, 50, 53)))

    m = build()
    connect_model(m, ConnectionParams(dilation=3, max_iter=4, n_slots=3, include_top=False), Policy().node_connections)
    assert m.item(1).parent is None  # overlap in the first slot, not the n-th
    m = build()
    connect_model(m, ConnectionParams(dilation=3, max_iter=4, n_slots=3, include_top=True), Policy().node_connections)
    assert m.item(1).parent == 0


def test_lowest_correspondence_wins_over_a_parent_touched_higher_up():
    # A cane rising from a spur on the cordon, brushing an arm near its top.
    m = model(
        item(0, "main_cordon", box(80, 90, 0, W)),
        item(1, "spur", box(70, 80, 50, 54)),
        item(2, "arm", box(20, 30, 54, 90)),
        item(3, "cane", box(22, 69, 51, 53)),
    )
    connect_model(m, Policy().organ_connections, Policy().node_connections)
    assert m.item(3).parent == 1
    assert m.item(1).parent == 0


def test_too_far_child_stays_an_orphan():
    m = model(item(0, "main_cordon", box(60, 70, 0, W)), item(1, "cane", box(10, 40, 50, 53)))
    connect_model(m, ConnectionParams(dilation=3, max_iter=4, n_slots=3, include_top=True), Policy().node_connections)
    assert m.item(1).parent is None and m.orphans()[0].id == 1


def test_node_connects_by_bounding_box_to_the_nearest_cane():
    m = model(
        item(0, "main_cordon", box(100, 110, 0, W)),
        item(1, "cane", box(10, 99, 50, 52)),
        item(2, "cane", box(10, 99, 55, 57)),
        item(3, "node", box(40, 42, 52, 54)),  # touches cane 1 (col 51) and is 1 px from cane 2
    )
    connect_model(m, Policy().organ_connections, Policy().node_connections)
    assert m.item(3).parent == 1
    assert {m.item(1).parent, m.item(2).parent} == {0}


def _cane_on_a_spur_beside_its_arm() -> PlantModel:
    # An arm rising from the cordon, a spur on its side, a cane rising from the spur's top; the
    # arm runs on beside the cane's foot, so one dilation meets both, down to the same row.
    return model(
        item(0, "main_cordon", box(100, 110, 0, W)),
        item(1, "arm", box(30, 100, 40, 50)),
        item(2, "spur", box(40, 50, 50, 58)),
        item(3, "cane", box(5, 40, 50, 55)),
    )


def test_a_cane_takes_the_parent_at_its_base_not_the_arm_beside_it():
    m = _cane_on_a_spur_beside_its_arm()
    connect_model(m, Policy().organ_connections, Policy().node_connections)
    assert m.item(3).parent == 2 and m.item(2).parent == 1


def test_the_papers_lowest_parent_rule_stays_available():
    m = _cane_on_a_spur_beside_its_arm()
    connect_model(m, ConnectionParams(pick="lowest"), Policy().node_connections)
    assert m.item(3).parent == 1  # the overlaps tie on the lowest row; the first parent (the arm) wins
