import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from samalm.sim.geometry import close_pairs, fov_mask, segment_point_min, swept_min_distance


def test_swept_distance_catches_a_pass_between_samples():
    # a moves (-1,0) -> (1,0); b stands at (0, 0.5): ends are 1.118 apart, closest 0.5.
    d = swept_min_distance(np.array([-1.0, 0]), np.array([1.0, 0]),
                           np.array([0.0, 0.5]), np.array([0.0, 0.5]))
    assert math.isclose(float(d), 0.5)


def test_swept_distance_both_moving_head_on():
    # a: (-1,0)->(0,0), b: (1,0)->(0,0) => they meet at t=1.
    d = swept_min_distance(np.array([-1.0, 0]), np.array([0.0, 0]),
                           np.array([1.0, 0]), np.array([0.0, 0]))
    assert float(d) == 0.0
    # parallel motion keeps the distance.
    d = swept_min_distance(np.array([0.0, 0]), np.array([1.0, 0]),
                           np.array([0.0, 2]), np.array([1.0, 2]))
    assert math.isclose(float(d), 2.0)


def test_swept_distance_broadcasts():
    a0 = np.zeros((2, 1, 2))
    a1 = np.array([[[1.0, 0]], [[0, 1.0]]])
    b = np.array([[[3.0, 0], [0, 3.0]]])
    d = swept_min_distance(a0, a1, b, b)
    np.testing.assert_allclose(d, [[2.0, 3.0], [3.0, 2.0]])


def test_segment_point_min_returns_fraction():
    d, t = segment_point_min(np.array([0.0, 0]), np.array([4.0, 0]), np.array([1.0, 1.0]))
    assert math.isclose(float(d), 1.0) and math.isclose(float(t), 0.25)
    d, t = segment_point_min(np.array([0.0, 0]), np.array([0.0, 0]), np.array([3.0, 4.0]))
    assert math.isclose(float(d), 5.0) and float(t) == 0.0


def test_fov_mask_cone_and_range():
    pos = np.array([[0.0, 0.0]])
    heading = np.array([0.0])
    pts = np.array([[2.0, 0.0], [2.0, 1.9], [2.0, 2.1], [-2.0, 0.0], [2.9, 0.0], [3.1, 0.0],
                    [0.0, 0.0]])
    m = fov_mask(pos, heading, pts, 90.0, 3.0)[0]
    assert m.tolist() == [True, True, False, False, True, False, True]
    m = fov_mask(pos, heading, pts, 360.0, 3.0)[0]
    assert m.tolist() == [True, True, True, True, True, False, True]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=0, max_size=40),
       st.floats(0.05, 3.0))
def test_close_pairs_matches_brute_force(points, thr):
    pos = np.array(points, dtype=float).reshape(-1, 2)
    i, j = close_pairs(pos, thr)
    brute = [(a, b) for a in range(len(pos)) for b in range(a + 1, len(pos))
             if np.sum((pos[a] - pos[b]) ** 2) < thr * thr]
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == brute
