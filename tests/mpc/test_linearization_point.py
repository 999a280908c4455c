"""The compiled re-sampling of the previous plan and its clipping into the model's domain equal
their NumPy versions bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from mpc import centroidal_indices as ix
from mpc.linearization_point import (
    clip_to_domain,
    clip_to_domain_numpy,
    resampled_plan,
    resampled_plan_numpy,
)


@pytest.mark.parametrize("offset_s, stage_dt_s", [
    (0.02, 0.02),      # the loop's one-stage shift
    (0.01, 0.02),      # half a stage: inputs held by rounding half to even
    (0.013, 0.015),    # stage times off the previous plan's grid
    (0.0, 0.02),       # the same time
    (1.0, 0.02),       # past the previous plan's end: its last stage held
])
def test_resampled_plan_equals_numpy(rng, offset_s, stage_dt_s):
    n_prev, n = 25, 25
    prev_xs = rng.normal(size=(n_prev + 1, ix.N_STATE))
    prev_us = rng.normal(size=(n_prev, ix.N_INPUT))
    args = (3.7, 0.02, prev_xs, prev_us, 3.7 + offset_s, n, stage_dt_s)
    for got, want in zip(resampled_plan(*args), resampled_plan_numpy(*args)):
        assert got.shape == want.shape
        np.testing.assert_array_equal(got, want)


def test_clip_to_domain_equals_numpy(rng):
    xs = 4.0 * rng.normal(size=(26, ix.N_STATE))
    us = 800.0 * rng.normal(size=(25, ix.N_INPUT))
    xs[3, 5] = np.nan
    x_measured = rng.normal(size=ix.N_STATE)
    state_range = np.full(ix.N_STATE, 1.5)
    args = (x_measured, state_range, [ix.PITCH, ix.ROLL], 1.2, ix.FORCES, 600.0)
    want_xs, want_us = xs.copy(), us.copy()
    clip_to_domain_numpy(want_xs, want_us, *args)
    clip_to_domain(xs, us, *args)
    np.testing.assert_array_equal(xs, want_xs)  # NaN where NumPy's clip leaves one
    np.testing.assert_array_equal(us, want_us)
    assert np.isnan(xs[3, 5]) and np.any(np.abs(us[:, ix.FORCES]) == 600.0)


def test_clip_to_domain_refuses_layouts_it_cannot_write():
    xs, us = np.zeros((4, ix.N_STATE)), np.zeros((3, ix.N_INPUT))
    args = (np.zeros(ix.N_STATE), np.ones(ix.N_STATE), [ix.PITCH, ix.ROLL], 1.2)
    with pytest.raises(ValueError, match="C-contiguous"):
        clip_to_domain(xs.T.copy().T, us, *args, ix.FORCES, 600.0)
    with pytest.raises(ValueError, match="contiguous slice"):
        clip_to_domain(xs, us, *args, slice(0, 12, 2), 600.0)
