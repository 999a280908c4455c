"""The controller's terrain perception (mpc.terrain) against closed-form grounds defined here: a
tilted plane and a step, each with its own analytic height and normal."""

import numpy as np
import pytest

from mpc.exceptions import MpcError
from mpc.terrain import (
    FlatGround,
    HeightQuery,
    TerrainPerception,
    ground_under_base,
    place_footholds,
    swings_onto_ground,
)

R = 0.03
CFG = TerrainPerception()


class TiltedPlane:
    """z = z0 + gx x + gy y."""

    def __init__(self, z0=0.1, gx=np.tan(np.radians(10.0)), gy=0.0):
        self.z0, self.g = z0, np.array([gx, gy])

    def heights(self, xy):
        xy = np.asarray(xy, dtype=float)
        n = np.concatenate([-self.g, [1.0]]) / np.sqrt(1.0 + self.g @ self.g)
        return self.z0 + xy @ self.g, np.broadcast_to(n, xy.shape[:-1] + (3,)).copy()


class Step:
    """z = height for x >= edge, 0 before; vertical normals on both levels."""

    def __init__(self, edge=1.0, height=0.05):
        self.edge, self.height = edge, height

    def heights(self, xy):
        xy = np.asarray(xy, dtype=float)
        n = np.zeros(xy.shape[:-1] + (3,))
        n[..., 2] = 1.0
        return np.where(xy[..., 0] >= self.edge, self.height, 0.0), n


def test_the_queries_here_satisfy_the_protocol():
    for q in (FlatGround(), TiltedPlane(), Step()):
        assert isinstance(q, HeightQuery)


def test_flat_ground_footholds_keep_xy_at_the_foot_radius():
    xy = np.array([[0.3, 0.2], [0.3, -0.2], [-0.3, 0.2], [-0.3, -0.2]])
    fh = place_footholds(xy, FlatGround(), R, CFG)
    np.testing.assert_array_equal(fh[:, :2], xy)
    np.testing.assert_array_equal(fh[:, 2], R)


def test_footholds_on_a_slope_sit_the_sphere_on_the_plane():
    plane = TiltedPlane()
    xy = np.array([[0.5, 0.1], [1.2, -0.3]])
    fh = place_footholds(xy, plane, R, CFG)
    np.testing.assert_array_equal(fh[:, :2], xy)  # a plane is steppable everywhere
    # centre of a sphere of radius R resting on z = z0 + g x: R / cos(angle) above the plane
    expected = plane.z0 + xy @ plane.g + R * np.sqrt(1.0 + plane.g @ plane.g)
    np.testing.assert_allclose(fh[:, 2], expected, atol=1e-12)


@pytest.mark.parametrize("x", [0.97, 0.99, 1.0, 1.02, 1.04])
def test_a_foothold_near_a_step_edge_moves_off_it(x):
    step = Step()
    fh = place_footholds(np.array([[x, 0.0]]), step, R, CFG)[0]
    assert abs(fh[0] - step.edge) > CFG.foot_reach_m  # the whole foot's reach on one level
    assert np.hypot(fh[0] - x, fh[1]) <= CFG.search_radius_m + 1e-12
    level = step.height if fh[0] >= step.edge else 0.0
    assert fh[2] == pytest.approx(level + R)


def test_footholds_far_from_the_edge_do_not_move():
    fh = place_footholds(np.array([[0.8, 0.1], [1.2, -0.1]]), Step(), R, CFG)
    np.testing.assert_allclose(fh, [[0.8, 0.1, R], [1.2, -0.1, 0.05 + R]])


def _swings(ends_xy, later):
    """One foot's swings, one stage each: (swinging, later, p_lo, p_td) from (lift-off x, y,
    touchdown x, y) rows and their cycles after the current swing; heights 9 (to be set)."""
    n = len(ends_xy)
    ends = np.asarray(ends_xy, dtype=float)
    p_lo = np.concatenate([ends[:, None, :2], np.full((n, 1, 1), 9.0)], axis=2)
    p_td = np.concatenate([ends[:, None, 2:], np.full((n, 1, 1), 9.0)], axis=2)
    return (np.ones((n, 1), dtype=bool), np.asarray(later, dtype=float).reshape(n, 1), p_lo,
            p_td)


def test_path_clearance_is_the_highest_ground_between_the_ends_plus_the_foot_radius():
    swinging, later, p_lo, p_td = _swings([[0.8, 0.0, 1.1, 0.0], [0.2, 0.0, 0.5, 0.0]], [0, 0])
    clear = swings_onto_ground(swinging, later, p_lo, p_td, Step(), R, CFG)
    np.testing.assert_allclose(clear[:, 0], [0.05 + R, R])
    assert np.all(p_lo[..., 2] == 9.0) and np.all(p_td[..., 2] == 9.0)  # current swings: kept


def test_later_swings_land_and_lift_off_on_the_ground():
    plane = TiltedPlane()
    swinging, later, p_lo, p_td = _swings([[0.1, 0.2, 0.4, 0.3], [0.4, 0.3, 0.7, 0.4]], [1, 2])
    swinging = np.concatenate([swinging, np.zeros((2, 1), dtype=bool)], axis=1)  # a stance foot
    later, p_lo, p_td = (np.concatenate([a, a], axis=1) for a in (later, p_lo, p_td))
    clear = swings_onto_ground(swinging, later, p_lo, p_td, plane, R, CFG)
    h_td, n_td = plane.heights(p_td[:, 0, :2])
    h_lo, _ = plane.heights(p_lo[:, 0, :2])
    np.testing.assert_allclose(p_td[:, 0, 2], h_td + R / n_td[:, 2])
    np.testing.assert_allclose(p_lo[:, 0, 2], [9.0, h_lo[1] + R / n_td[1, 2]])  # later 1: kept
    np.testing.assert_allclose(clear[:, 0], h_td + R)  # uphill: the touchdown is the highest
    assert np.all(clear[:, 1] == -np.inf) and np.all(p_td[:, 1, 2] == 9.0)


def _swings_onto_ground_reference(swinging, later, p_lo, p_td, query, r, cfg):
    """swings_onto_ground written out in NumPy: every masked point and every swinging stage's
    path queried, none shared."""
    for points, mask in ((p_td, (later > 0) & swinging), (p_lo, (later > 1) & swinging)):
        h, n = query.heights(points[mask][:, :2])
        points[mask, 2] = h + r / np.maximum(n[:, 2], 1e-3)
    s = np.linspace(0.0, 1.0, cfg.path_samples + 2)
    a, b = p_lo[swinging][:, :2], p_td[swinging][:, :2]
    h, _ = query.heights(a[:, None, :] + (b - a)[:, None, :] * s[:, None])
    clearance = np.full(swinging.shape, -np.inf)
    clearance[swinging] = np.max(h, axis=-1) + r
    return clearance


@pytest.mark.parametrize("stride_x", [0.35, 0.0])
def test_swings_onto_ground_queried_once_per_swing_equal_every_stage_queried(stride_x):
    from mpc.footstep_loops import swing_segments
    from mpc.gait import trot

    gait, rng = trot(), np.random.default_rng(13)
    for time_s in (0.1, 1.0, 1.37):  # 0.1: the gait starts within the horizon
        stage_times = time_s + 0.02 * np.arange(100)
        footholds = np.concatenate([rng.uniform(0.5, 1.5, (4, 2)), np.zeros((4, 1))], axis=1)
        _, swinging, later, p_lo, p_td = swing_segments(
            stage_times, gait.in_contact(stage_times), time_s, gait.start_time_s, gait.period_s,
            gait.duty_factor, np.asarray(gait.phase_offsets, dtype=float), footholds,
            rng.uniform(0.5, 1.5, (4, 3)), np.array([stride_x, 0.05, 0.0]))
        want_lo, want_td = p_lo.copy(), p_td.copy()
        want = _swings_onto_ground_reference(swinging, later, want_lo, want_td, RoughQuery(), R,
                                             CFG)
        got = swings_onto_ground(swinging, later, p_lo, p_td, RoughQuery(), R, CFG)
        assert np.array_equal(got, want) and np.array_equal(p_lo, want_lo)
        assert np.array_equal(p_td, want_td)
        assert swinging.any() and (later > 1).any()


def test_no_swing_needs_no_query():
    class NoQuery:
        def heights(self, xy):
            raise AssertionError("queried")

    swinging, later, p_lo, p_td = _swings([[0.1, 0.2, 0.4, 0.3]], [1])
    clear = swings_onto_ground(~swinging, later, p_lo, p_td, NoQuery(), R, CFG)
    assert np.all(clear == -np.inf) and np.all(p_td[..., 2] == 9.0)


def test_footholds_moved_off_an_edge_are_at_the_height_of_their_new_place():
    xy = np.array([[0.99, 0.0], [1.5, 0.2]])
    fh = place_footholds(xy, RoughQuery(), R, CFG)
    assert not np.array_equal(fh[0, :2], xy[0])  # moved off the step
    h, n = RoughQuery().heights(fh[:, :2])
    assert np.array_equal(fh[:, 2], h + R / n[:, 2])


def test_ground_under_the_base_gives_height_and_pitch_of_a_tilted_plane():
    angle = np.radians(8.0)
    plane = TiltedPlane(z0=0.2, gx=np.tan(angle) * np.cos(0.3), gy=np.tan(angle) * np.sin(0.3))
    offsets = np.array([[0.36, 0.2], [0.36, -0.2], [-0.36, 0.2], [-0.36, -0.2]])
    base = np.array([[1.0, 0.5], [2.0, -0.4]])
    # heading along the steepest ascent (yaw 0.3): nose up by the full angle (ZYX pitch < 0)
    h, pitch = ground_under_base(base, np.array([0.3, 0.3 + np.pi / 2]), offsets, plane, CFG)
    np.testing.assert_allclose(h, plane.z0 + base @ plane.g, atol=1e-12)
    np.testing.assert_allclose(pitch, [-angle, 0.0], atol=1e-12)  # across the slope: level


def test_perception_settings_are_checked():
    with pytest.raises(MpcError, match="path_samples"):
        TerrainPerception(path_samples=0)
    with pytest.raises(MpcError, match="foot_reach_m"):
        TerrainPerception(foot_reach_m=-0.01)


def _plane_residual(points_xy, heights):
    """Max |residual| of the least-squares plane z = a + b x + c y of each sample set (the
    leading indices of heights (..., S), all at points_xy (S, 2)), by np.linalg.lstsq per set."""
    design = np.concatenate([np.ones((points_xy.shape[0], 1)), points_xy], axis=1)
    out = np.empty(heights.shape[:-1])
    for idx in np.ndindex(out.shape):
        coef = np.linalg.lstsq(design, heights[idx], rcond=None)[0]
        out[idx] = np.max(np.abs(design @ coef - heights[idx]))
    return out


def test_plane_residual_matches_a_least_squares_fit_per_sample_set():
    """One pseudo-inverse for all sample sets gives each set's own least-squares plane residual,
    and zero on an exact plane."""
    from mpc.terrain import _residual_of_fit

    rng = np.random.default_rng(7)
    points = rng.normal(size=(9, 2))
    heights = rng.normal(size=(4, 3, 9))
    design = np.concatenate([np.ones((9, 1)), points], axis=1)
    pinv_t = np.linalg.pinv(design).T
    np.testing.assert_allclose(_residual_of_fit(design, pinv_t, heights),
                               _plane_residual(points, heights), rtol=1e-12)
    plane = 0.3 + points @ np.array([0.1, -0.2])
    assert _residual_of_fit(design, pinv_t, plane[None]) == pytest.approx([0.0], abs=1e-14)


class RoughQuery:
    """A smooth bumpy ground with steps: heights that make the plane test pass and fail."""

    def heights(self, xy):
        xy = np.asarray(xy, dtype=float)
        h = 0.02 * np.sin(7.0 * xy[..., 0]) * np.cos(5.0 * xy[..., 1]) + 0.05 * (xy[..., 0] > 1.0)
        n = np.zeros(xy.shape[:-1] + (3,))
        n[..., 2] = 1.0
        return h, n


def _steppable_reference(query, centres_xy, cfg):
    """The steppability test written out: the ring offsets and a least-squares fit per set."""
    from mpc.terrain import _RING

    offsets = np.concatenate([np.zeros((1, 2)), cfg.foot_reach_m * _RING])
    h, _ = query.heights(centres_xy[..., None, :] + offsets)
    return _plane_residual(offsets, h) <= cfg.max_plane_residual_m


@pytest.mark.parametrize("reach", [0.045, 0.02, 0.1])
def test_the_steppability_test_with_its_fit_computed_once_equals_the_fit_per_call(reach):
    from mpc.terrain import _steppable

    cfg = TerrainPerception(foot_reach_m=reach)
    rng = np.random.default_rng(3)
    verdicts = []
    for shape in [(4, 2), (4, 20, 2), (1, 2)]:
        centres = rng.uniform(0.0, 2.0, size=shape)
        got, h, n = _steppable(RoughQuery(), centres, cfg)
        want_h, want_n = RoughQuery().heights(centres)
        assert np.array_equal(h, want_h) and np.array_equal(n, want_n)
        want = _steppable_reference(RoughQuery(), centres, cfg)
        assert got.shape == shape[:-1] and np.array_equal(got, want)
        verdicts.append(got.ravel())
    assert np.concatenate(verdicts).any() and not np.concatenate(verdicts).all()


def _ground_under_base_reference(base_xy, yaw, off, query, cfg):
    """ground_under_base as first written: the sample points and the design built per call, the
    plane fitted by lstsq."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    along = np.array([-cfg.reference_smoothing_m, 0.0, cfg.reference_smoothing_m])
    local = off[:, None, :] + np.stack([along, np.zeros(3)], axis=1)[None]
    wx = base_xy[:, None, None, 0] + c[..., None] * local[..., 0] - s[..., None] * local[..., 1]
    wy = base_xy[:, None, None, 1] + s[..., None] * local[..., 0] + c[..., None] * local[..., 1]
    h, _ = query.heights(np.stack([wx, wy], axis=-1))
    h_feet = h.mean(axis=-1)
    design = np.concatenate([np.ones((off.shape[0], 1)), off], axis=1)
    coef = np.linalg.lstsq(design, h_feet.T, rcond=None)[0]
    return h_feet.mean(axis=1), -np.arctan(coef[1])


@pytest.mark.parametrize("smoothing", [0.1, 0.0, 0.03])
def test_ground_under_base_with_its_sampling_computed_once_equals_the_per_call_computation(
        smoothing):
    cfg = TerrainPerception(reference_smoothing_m=smoothing)
    rng = np.random.default_rng(11)
    for n_poses in (1, 6):
        off = rng.normal(scale=0.3, size=(4, 2))
        for query in (RoughQuery(), TiltedPlane(), Step()):
            base = rng.uniform(0.0, 2.0, size=(n_poses, 2))
            yaw = rng.uniform(-np.pi, np.pi, size=n_poses)
            for _ in range(2):  # the second call reads the cached sampling
                got = ground_under_base(base, yaw, off, query, cfg)
                want = _ground_under_base_reference(base, yaw, off, query, cfg)
                # heights bit for bit; the slope from a pseudo-inverse instead of lstsq
                assert np.array_equal(got[0], want[0])
                np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-13)
