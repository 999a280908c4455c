"""Terrain perception's compiled swing loops (mpc.terrain_loops) on hand cases: which points a
table of swings asks for, and what given heights make of them."""

from __future__ import annotations

import numpy as np

from mpc.terrain_loops import swing_ground, swing_query_points

PATH_S = np.array([0.0, 0.5, 1.0])


def _one_foot(ends, later):
    """(swinging, later, p_lo, p_td) of one foot, one stage per (lift-off x, y, touchdown x, y)
    row; heights 9."""
    n = len(ends)
    ends = np.asarray(ends, dtype=float)
    p_lo = np.concatenate([ends[:, None, :2], np.full((n, 1, 1), 9.0)], axis=2)
    p_td = np.concatenate([ends[:, None, 2:], np.full((n, 1, 1), 9.0)], axis=2)
    return np.ones((n, 1), dtype=bool), np.asarray(later, float).reshape(n, 1), p_lo, p_td


def test_each_distinct_swing_asks_for_its_path_then_its_later_ends():
    # stages 0-1: the current swing; 2: one cycle on; 3: two cycles on; 4: stance
    swinging, later, p_lo, p_td = _one_foot(
        [[0, 0, 2, 0], [0, 0, 2, 0], [2, 0, 4, 2], [4, 2, 6, 4], [0, 0, 0, 0]], [0, 0, 1, 2, 0])
    swinging[4] = False
    points, swing, first = swing_query_points(swinging, later, p_lo, p_td, PATH_S)
    np.testing.assert_array_equal(swing[:, 0], [0, 0, 1, 2, -1])
    np.testing.assert_array_equal(first, [0, 3, 7, 12])
    np.testing.assert_array_equal(points, [[0, 0], [1, 0], [2, 0],
                                           [2, 0], [3, 1], [4, 2], [4, 2],
                                           [4, 2], [5, 3], [6, 4], [6, 4], [4, 2]])


def test_swings_equal_in_ends_but_not_in_cycles_are_distinct():
    swinging, later, p_lo, p_td = _one_foot([[1, 1, 1, 1], [1, 1, 1, 1]], [1, 2])  # no stride
    points, swing, first = swing_query_points(swinging, later, p_lo, p_td, PATH_S)
    np.testing.assert_array_equal(swing[:, 0], [0, 1])
    np.testing.assert_array_equal(first, [0, 4, 9])


def test_no_swing_asks_for_nothing():
    swinging, later, p_lo, p_td = _one_foot([[0, 0, 1, 1]], [1])
    points, swing, first = swing_query_points(~swinging, later, p_lo, p_td, PATH_S)
    assert points.shape == (0, 2) and swing[0, 0] == -1 and list(first) == [0]
    clearance = swing_ground(swing, first, np.empty(0), np.empty((0, 3)), later, p_lo, p_td, 3,
                             0.02)
    assert clearance[0, 0] == -np.inf and p_td[0, 0, 2] == 9.0


def test_heights_set_the_later_ends_and_the_clearance():
    swinging, later, p_lo, p_td = _one_foot(
        [[0, 0, 2, 0], [2, 0, 4, 2], [4, 2, 6, 4]], [0, 1, 2])
    points, swing, first = swing_query_points(swinging, later, p_lo, p_td, PATH_S)
    heights = np.array([0.1, 0.3, 0.2,  0.2, 0.0, 0.4, 0.5,  0.4, np.nan, 0.1, 0.7, 0.8])
    normals = np.tile([0.0, 0.6, 0.8], (12, 1))
    normals[10] = [1.0, 0.0, 0.0]  # a wall: n_z bounded below by 1e-3
    r = 0.02
    clearance = swing_ground(swing, first, heights, normals, later, p_lo, p_td, 3, r)
    np.testing.assert_allclose(clearance[:, 0], [0.3 + r, 0.4 + r, np.nan])  # NaN propagates
    np.testing.assert_allclose(p_td[:, 0, 2], [9.0, 0.5 + r / 0.8, 0.7 + r / 1e-3])
    np.testing.assert_allclose(p_lo[:, 0, 2], [9.0, 9.0, 0.8 + r / 0.8])


def test_base_sample_points_turn_the_heading_frame_points_by_the_yaw():
    from mpc.terrain_loops import base_sample_points

    local = np.array([[[1.0, 0.0], [0.0, 2.0], [-1.0, 0.5]]])  # one foot, three points
    yaw = np.array([0.0, np.pi / 2])
    pts = base_sample_points(np.array([[0.0, 0.0], [1.0, -1.0]]), np.cos(yaw), np.sin(yaw),
                             local)
    np.testing.assert_array_equal(pts[0, 0], local[0])
    np.testing.assert_allclose(pts[1, 0], [[1.0, 0.0], [-1.0, -1.0], [0.5, -2.0]], atol=1e-15)


def test_mean_heights_are_numpys_means_bit_for_bit():
    from mpc.terrain_loops import mean_heights

    rng = np.random.default_rng(2)
    h = rng.normal(size=(50, 4, 3)) * 10.0 ** rng.integers(-6, 6, size=(50, 4, 3))
    per_foot, overall = mean_heights(h)
    assert np.array_equal(per_foot, h.mean(axis=-1))
    assert np.array_equal(overall, h.mean(axis=-1).mean(axis=1))
