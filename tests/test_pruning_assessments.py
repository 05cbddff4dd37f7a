"""Each assessment of the seed paper's "Pruning Points Detection" on small constructed masks."""

import math

import numpy as np
import pytest

from perception.base import Frame
from pruning.assessments import (
    adjacent_distances, basal_cane, canes_number, is_vertical, location_from_angle, origin_kind, region_location, vigor,
)
from pruning.model import GrapevineItem, PlantModel

F = 500.0


def flat_frame(h=200, w=200, z=1.0) -> Frame:
    K = np.array([[F, 0, w / 2], [0, F, h / 2], [0, 0, 1.0]])
    return Frame(np.zeros((h, w, 3), np.uint8), np.full((h, w), z, np.float32), K, np.eye(4))


def cordon_mask() -> np.ndarray:
    m = np.zeros((200, 200), bool)
    m[100:120, :] = True  # 20 px diameter, top row 100
    return m


@pytest.mark.parametrize("y_pr, expected", [(99, "dorsal"), (101, "dorsal"), (110, "intermediate"), (119, "ventral"), (121, "ventral")])
def test_region_location_follows_the_paper_formula(y_pr, expected):
    # alpha = 120 deg: the dorsal band is d/2 (1 - cos 60) = 5 px below the top row.
    assert region_location(np.array([50.0, y_pr]), cordon_mask(), 120.0, 120.0) == expected


def test_region_location_without_cordon_pixels_is_unknown():
    assert region_location(np.array([50.0, 50.0]), np.zeros((200, 200), bool), 120.0, 120.0) is None


def test_location_from_angle_matches_the_image_formula_sector():
    assert location_from_angle(10.0, 120.0, 120.0) == "dorsal"
    assert location_from_angle(90.0, 120.0, 120.0) == "intermediate"
    assert location_from_angle(170.0, 120.0, 120.0) == "ventral"


def test_growth_direction_uses_tangent_of_both_angles():
    o = np.zeros(3)
    assert is_vertical(o, np.array([0.0, 0.0, 1.0]), 35, 35)
    assert is_vertical(o, np.array([math.tan(math.radians(30)), 0.0, 1.0]), 35, 35)
    assert not is_vertical(o, np.array([math.tan(math.radians(40)), 0.0, 1.0]), 35, 35)
    assert not is_vertical(o, np.array([0.0, math.tan(math.radians(40)), 1.0]), 35, 35)
    assert not is_vertical(o, np.array([1.0, 0.0, 0.0]), 35, 35)


def at_centreline(t: float, z: float = 1.0) -> float:
    """A width t [m] read at the near surface's depth z [m], seen at the centreline's (z + t/2)."""
    return t * (z + t / 2) / z


def test_vigor_of_a_vertical_bar_is_its_width_at_depth():
    m = np.zeros((200, 200), bool)
    m[20:180, 98:103] = True  # 5 px at z = 1 m, f = 500 px -> 10 mm (at the near surface)
    assert vigor(m, flat_frame()) == pytest.approx(at_centreline(0.010), abs=1e-6)


def test_vigor_takes_the_segmenters_mask_edge_off_each_row():
    """A mask 5 px wide from a segmenter whose masks run 0.5 px wide (both edges) reads 4.5 px: 9 mm."""
    m = np.zeros((200, 200), bool)
    m[20:180, 98:103] = True
    assert vigor(m, flat_frame(), edge_px=0.5) == pytest.approx(at_centreline(0.009), abs=1e-6)


def test_a_policy_takes_the_mask_edge_and_vigor_doubt_of_its_segmenter_unless_it_sets_them():
    from perception.oracle import OracleSegmenter
    from pruning.policy import VIGOR_DOUBT_M, Policy, policy_from_dict

    class Wide:
        mask_edge_px = 0.3
        vigor_doubt_m = 0.0004

    assert Policy().for_segmenter(Wide()).mask_edge_px == 0.3
    assert Policy().for_segmenter(None).mask_edge_px == 0.0
    assert Policy().for_segmenter(OracleSegmenter).mask_edge_px == 0.0  # exact masks
    assert policy_from_dict({"mask_edge_px": 0.0}).for_segmenter(Wide()).mask_edge_px == 0.0
    assert Policy().for_segmenter(Wide()).vigor_doubt_m == 0.0004
    assert Policy().for_segmenter(OracleSegmenter).vigor_doubt_m == VIGOR_DOUBT_M == Policy().vigor_doubt()
    assert policy_from_dict({"vigor_doubt_m": 0.0}).for_segmenter(Wide()).vigor_doubt_m == 0.0


def test_vigor_of_a_leaning_bar_is_corrected_for_the_lean():
    m = np.zeros((200, 200), bool)
    for r in range(20, 180):  # 45 deg lean, 7 px across each row: diameter 7 / sqrt(2) px
        c = 20 + (r - 20)
        m[r, max(c - 3, 0) : c + 4] = True
    m = m[:, :200]
    assert vigor(m, flat_frame()) == pytest.approx(7 / math.sqrt(2) / F, rel=0.05)


def test_vigor_fit_reads_a_tapering_cane_at_the_basal_length():
    m = np.zeros((200, 200), bool)
    for r in range(20, 181):  # 9 px wide at the base (row 180) to 3 px at the tip (row 20)
        w = int(round(3 + 6 * (r - 20) / 160))
        m[r, 100 - w // 2 : 100 - w // 2 + w] = True
    v = vigor(m, flat_frame(), origin_px=np.array([100.0, 180.0]), at_m=0.0)
    assert v == pytest.approx(9 / F, rel=0.08)
    assert vigor(m, flat_frame()) < v  # the paper's plain mean is thinner: the taper


def test_vigor_fit_is_not_read_past_the_rows_it_measured():
    # A stub of 12 rows tapering 8 -> 3 px; read 3 cm out (30 px at z = 1 m, f = 500 px) the line
    # gives less than nothing. The reading stops at the last row measured, within the widths seen.
    m = np.zeros((200, 200), bool)
    for k, r in enumerate(range(180, 168, -1)):
        w = 8 - round(5 * k / 11)
        m[r, 100 - w // 2 : 100 - w // 2 + w] = True
    v = vigor(m, flat_frame(), origin_px=np.array([100.0, 180.0]), at_m=0.03)
    assert 2.8 / F <= v <= 4.5 / F


def test_vigor_ignores_depth_holes_and_needs_some_depth():
    f = flat_frame()
    m = np.zeros((200, 200), bool)
    m[20:180, 98:103] = True
    f.depth_m[::2] = 0  # every other row without depth
    assert vigor(m, f) == pytest.approx(at_centreline(0.010), abs=1e-6)
    f.depth_m[:] = 0
    assert vigor(m, f) is None


def test_vigor_leaves_out_rows_a_bud_occludes():
    """A bud (its own instance) hides part of its cane's rows and sticks out of it: those
    rows tell nothing about the diameter, neither with nor without the bud's pixels."""
    m = np.zeros((200, 200), bool)
    buds = np.zeros((200, 200), bool)
    for r in range(20, 180):  # 20 deg lean, 9 px across each row
        c = int(round(100 + math.tan(math.radians(20)) * (180 - r)))
        m[r, c - 4 : c + 5] = True
    for r0 in (150, 110, 70):  # buds 9 rows tall, covering the left part and 4 px beyond
        for r in range(r0, r0 + 9):
            c = int(round(100 + math.tan(math.radians(20)) * (180 - r)))
            buds[r, c - 8 : c + 2] = True
            m[r, c - 4 : c + 2] = False
    truth = 9 * math.cos(math.radians(20)) / F
    origin = np.array([100.0, 180.0])
    v = vigor(m, flat_frame(), origin, 0.03, occluders=buds)
    assert v == pytest.approx(truth, rel=0.04)
    assert abs(vigor(m | buds, flat_frame(), origin, 0.03) - truth) > abs(v - truth)


def test_vigor_fit_keeps_the_base_rows_when_most_rows_have_one_width():
    """Widths are whole pixels. A cane seen in two stretches (the rest hidden): 5 rows of 9-10 px
    near the base and 17 rows of exactly 8 px far out. Their median residual is ~0, and a
    trim scaled by it alone drops every base row and reads 8 px."""
    m = np.zeros((200, 200), bool)
    for r, w in zip(range(160, 165), (10, 10, 9, 9, 10)):
        m[r, 95 : 95 + w] = True
    m[20:37, 96:104] = True
    v = vigor(m, flat_frame(), origin_px=np.array([100.0, 175.0]), at_m=0.03)
    assert v > at_centreline(9 / F)


def test_vigor_leaves_out_rows_whose_edge_a_nearer_organ_hides():
    """A cane (9 px) with another running in front along its left side over rows 60-160, hiding
    3 px of it: those rows read 6 px. An organ behind it (deeper by 5 cm) hides nothing."""
    f = flat_frame()
    m = np.zeros((200, 200), bool)
    m[20:181, 96:105] = True
    front = np.zeros((200, 200), bool)
    front[60:160, 90:99] = True
    m &= ~front
    f.depth_m[front] = 0.98
    origin = np.array([100.0, 180.0])
    truth = at_centreline(9 / F)
    hidden = vigor(m, f, origin, 0.03, others=front)
    assert hidden == pytest.approx(truth, rel=0.03)
    assert vigor(m, f, origin, 0.03) < 0.9 * truth  # taking every row reads it thinner
    g = flat_frame()
    g.depth_m[front] = 1.05
    assert vigor(m, g, origin, 0.03, others=front) == pytest.approx(vigor(m, g, origin, 0.03))


def test_vigor_follows_its_organ_through_a_mask_that_holds_another_beside_it():
    """A segmenter that merges two canes into one instance: each row's width is that of
    the run followed up from the origin, not the span of both canes."""
    m = np.zeros((200, 200), bool)
    m[20:181, 98:103] = True  # the cane from the origin: 5 px at 1 m -> 10 mm
    m[20:150, 120:131] = True  # another, 11 px, 17 px to its right
    origin = np.array([100.0, 180.0])
    assert vigor(m, flat_frame(), origin, 0.03) == pytest.approx(0.010, rel=0.02)
    assert vigor(m, flat_frame()) > 0.015  # the paper's row span, without an origin, takes both


def _tree() -> PlantModel:
    items = {i: GrapevineItem(i, t) for i, t in [(0, "main_cordon"), (1, "arm"), (2, "spur"), (3, "cane"), (4, "cane"), (5, "cane")]}
    m = PlantModel(items, 0)
    for p, c in [(0, 1), (1, 2), (2, 3), (1, 4), (0, 5)]:
        m.link(p, c)
    items[3].cordon_distance_m, items[4].cordon_distance_m = 0.05, 0.03
    return m


def test_canes_number_counts_the_region_subtree_depth_first():
    m = _tree()
    assert canes_number(m, 1) == 2
    assert canes_number(m, 5) == 1


def test_basal_cane_is_the_cane_closest_to_the_cordon():
    m = _tree()
    assert basal_cane(m, 1).id == 4
    assert basal_cane(m, 5).id == 5
    assert basal_cane(m, 2).id == 3


def test_basal_cane_passes_over_a_piece_seen_too_short_while_a_longer_cane_is_there():
    m = _tree()
    for k, length_px in [(3, 200.0), (4, 15.0)]:  # cane 4 is nearer the cordon but seen for 1.5 cm
        it = m.item(k)
        it.m_per_px, it.origin_px, it.endpoint_px = 0.001, np.array([50.0, 100.0]), np.array([50.0, 100.0 - length_px])
    assert basal_cane(m, 1).id == 4
    assert basal_cane(m, 1, min_seen_m=0.02).id == 3
    m.item(3).endpoint_px = np.array([50.0, 90.0])  # both short: the nearest is still the best there is
    assert basal_cane(m, 1, min_seen_m=0.02).id == 4


def test_origin_kind_from_the_basal_cane_parent():
    assert [origin_kind(t) for t in ("main_cordon", "arm", "spur", None)] == ["new", "replacement", "spur", "orphan"]


def test_adjacent_distance_takes_the_nearer_neighbour():
    o = [np.array([0.0, 0, 0]), np.array([0.05, 0, 0]), np.array([0.35, 0, 0])]
    assert adjacent_distances(o) == pytest.approx([0.05, 0.05, 0.30])
    assert adjacent_distances([np.zeros(3)]) == [math.inf]
