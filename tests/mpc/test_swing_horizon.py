"""The compiled swing segments and velocity references equal their NumPy versions bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.gait import trot
from mpc.swing import SwingConfig
from mpc.swing_horizon import (
    swing_segments,
    swing_segments_numpy,
    swing_velocity_refs,
    swing_velocity_refs_numpy,
)


def _case(rng: np.random.Generator, n_stages: int, time_s: float):
    gait = trot()
    stage_times = time_s + 0.02 * np.arange(n_stages)
    contact = gait.in_contact(stage_times)
    footholds = rng.normal(size=(4, 3))
    liftoff = rng.normal(size=(4, 3))
    stride = np.array([*rng.normal(size=2), 0.0])
    args = (stage_times, contact, time_s, gait.start_time_s, gait.period_s, gait.duty_factor,
            np.asarray(gait.phase_offsets), footholds, liftoff, stride)
    return gait, args


@pytest.mark.parametrize("n_stages", [1, 25, 100])
@pytest.mark.parametrize("time_s", [0.0, 0.37, 3.131])
def test_swing_segments_equal_numpy(rng, n_stages, time_s):
    _, args = _case(rng, n_stages, time_s)
    got, want = swing_segments(*args), swing_segments_numpy(*args)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and g.shape == w.shape
        np.testing.assert_array_equal(g, w)
    if n_stages == 100:  # several cycles ahead: lift-off from earlier footholds
        assert got[2].max() >= 2


@pytest.mark.parametrize("n_stages", [25, 100])
def test_swing_velocity_refs_equal_numpy(rng, n_stages):
    gait, args = _case(rng, n_stages, 1.234)
    progress, swinging, _, p_lo, p_td = swing_segments_numpy(*args)
    clearance = np.where(swinging, rng.normal(size=swinging.shape), -np.inf)
    foot_pos_lin = p_lo + 0.05 * rng.normal(size=p_lo.shape)
    config = SwingConfig(max_feedback_speed_mps=0.05)  # the bound active on some stages
    got = swing_velocity_refs(progress, swinging, p_lo, p_td, clearance, foot_pos_lin,
                              gait.swing_duration_s, config)
    want = swing_velocity_refs_numpy(progress, swinging, p_lo, p_td, clearance, foot_pos_lin,
                                     gait.swing_duration_s, config)
    np.testing.assert_array_equal(got, want)
    assert np.any(got != 0) and np.all(got[~swinging] == 0)
