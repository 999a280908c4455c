"""Swing trajectories against their boundary conditions and their own finite differences."""

import numpy as np
import pytest

from mpc.swing import SwingConfig, raibert_footholds, swing_reference

CFG = SwingConfig(swing_height_m=0.08, liftoff_speed_mps=0.2, touchdown_speed_mps=0.3)
P0 = np.array([0.1, 0.2, 0.03])
P1 = np.array([0.4, 0.25, 0.03])
T = 0.35


def test_endpoints_apex_and_vertical_speeds():
    pos, vel = swing_reference(np.array([0.0, 0.5, 1.0]), T, P0, P1, CFG)
    np.testing.assert_allclose(pos[0], P0, atol=1e-12)
    np.testing.assert_allclose(pos[2], P1, atol=1e-12)
    assert pos[1, 2] == pytest.approx(0.03 + 0.08)
    assert vel[0, 2] == pytest.approx(0.2)
    assert vel[2, 2] == pytest.approx(-0.3)
    assert vel[1, 2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(vel[[0, 2], :2], 0.0, atol=1e-12)  # no horizontal speed at the ends


def test_velocity_is_the_time_derivative_of_position():
    s = np.linspace(0.01, 0.99, 99)
    h = 1e-6
    pos_p, _ = swing_reference(s + h, T, P0, P1, CFG)
    pos_m, _ = swing_reference(s - h, T, P0, P1, CFG)
    _, vel = swing_reference(s, T, P0, P1, CFG)
    fd = (pos_p - pos_m) / (2 * h) / T
    mask = np.abs(s - 0.5) > 2 * h  # the two height segments join at s = 0.5 (C1 there)
    np.testing.assert_allclose(vel[mask], fd[mask], atol=1e-6)


def test_raibert_foothold_shifts_by_half_stance_of_command_plus_capture_point():
    hips = np.array([[0.3, 0.2], [0.3, -0.2], [-0.3, 0.2], [-0.3, -0.2]])
    cfg = SwingConfig(capture_point_gain=1.0, max_step_m=10.0)
    fh = raibert_footholds(hips, np.array([0.5, 0.0]), np.array([0.6, 0.1]), 0.35, 0.55, cfg)
    k = np.sqrt(0.55 / 9.81)
    expected = hips + np.array([0.5 * 0.35 * 0.5 + k * 0.1, k * 0.1])
    np.testing.assert_allclose(fh[:, :2], expected, atol=1e-12)
    np.testing.assert_allclose(fh[:, 2], cfg.ground_height_m)


def test_foothold_step_is_clipped():
    hips = np.zeros((4, 2))
    cfg = SwingConfig(max_step_m=0.1)
    fh = raibert_footholds(hips, np.array([3.0, 0.0]), np.array([3.0, 0.0]), 0.35, 0.55, cfg)
    np.testing.assert_allclose(np.linalg.norm(fh[:, :2], axis=1), 0.1)


def test_per_foot_commands_give_each_foot_its_own_shift():
    """A (4, 2) command: each foot shifts by half a stance of its own command plus the capture
    point term, as four single-foot calls with that foot's command do (closed form)."""
    hips = np.array([[0.3, 0.2], [0.3, -0.2], [-0.3, 0.2], [-0.3, -0.2]])
    cfg = SwingConfig(capture_point_gain=1.0, max_step_m=10.0)
    v_cmd = np.array([[0.5, 0.0], [0.4, 0.1], [0.3, -0.1], [0.0, 0.2]])
    v_meas = np.array([0.6, 0.1])
    fh = raibert_footholds(hips, v_cmd, v_meas, 0.35, 0.55, cfg)
    k = np.sqrt(0.55 / 9.81)
    expected = hips + 0.5 * 0.35 * v_cmd + k * (v_meas - v_cmd)
    np.testing.assert_allclose(fh[:, :2], expected, atol=1e-12)
    for foot in range(4):
        one = raibert_footholds(hips[foot:foot + 1], v_cmd[foot], v_meas, 0.35, 0.55, cfg)
        np.testing.assert_array_equal(one[0], fh[foot])
