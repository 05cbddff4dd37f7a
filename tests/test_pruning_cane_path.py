"""A cane's main path in its mask: buds of a second cane merged into the mask lie off it."""

import numpy as np

from pruning.cane_path import main_path, off_path


def _band(mask: np.ndarray, v0: int, u0: int, n: int, slope: float, half: int = 3, skip: range = range(0)) -> None:
    """A 7 px wide straight cane from (u0, v0) upwards, ``slope`` px of u per row; rows in ``skip`` hidden."""
    for t in range(n):
        if t in skip:
            continue
        u = u0 + int(round(t * slope))
        mask[v0 - t, u - half:u + half + 1] = True


def test_path_runs_along_the_longer_arm_of_a_v_through_the_middle():
    m = np.zeros((480, 640), bool)
    _band(m, 400, 300, 250, -0.3)  # the longer cane, up and to the left
    _band(m, 400, 300, 150, 0.5)  # a sibling merged into the same mask
    path, half, reached = main_path(m, np.array([300.0, 400.0]))
    assert tuple(path[0]) == (300, 400) and path[-1][1] == 151  # origin to the far end of the long arm
    for u, v in path[10:-10]:  # keeps to the middle of the band, not its edge
        assert abs(u - (300 - 0.3 * (400 - v))) <= 1.0
    assert np.all(half[10:-10] >= 3) and reached.sum() == m.sum()


def test_buds_of_the_merged_arm_are_off_the_path_and_own_buds_on_it():
    m = np.zeros((480, 640), bool)
    _band(m, 400, 300, 250, -0.3)
    _band(m, 400, 300, 150, 0.5)
    own = [np.array([274.0, 300.0]), np.array([304.0, 395.0])]  # 4 px off the long arm's middle
    other = [np.array([354.0, 300.0]), np.array([320.0, 360.0])]  # on the sibling
    for u, v in own + other:  # bud pixels belong to the mask the pipeline passes
        m[int(v) - 1:int(v) + 2, int(u) - 1:int(u) + 2] = True
    assert off_path(m, np.array([300.0, 400.0]), own + other, 3.0) == [False, False, True, True]


def test_buds_beyond_an_occluding_gap_are_not_judged():
    m = np.zeros((480, 640), bool)
    _band(m, 400, 300, 250, 0.0, skip=range(100, 110))  # a crossing organ hides 10 rows
    bud_beyond = np.array([330.0, 250.0])  # far from the reachable path, but on the unreached piece
    m[248:253, 328:333] = True
    m[250, 304:328] = True  # joins it to the piece beyond the gap, not to the origin's piece
    assert off_path(m, np.array([300.0, 400.0]), [bud_beyond], 3.0) == [False]
