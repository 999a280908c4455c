"""The compiled touchdown footholds equal the NumPy composition of the base pose reference, the
hips and the Raibert step bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.reference import VelocityCommand
from mpc.swing import SwingConfig
from mpc.touchdown_footholds import touchdown_footholds, touchdown_footholds_numpy


@pytest.mark.parametrize("command", [VelocityCommand(0.5, 0.0, 0.0),
                                     VelocityCommand(0.3, -0.2, 0.6),
                                     VelocityCommand(-0.4, 0.1, -1.0),
                                     VelocityCommand(2.0, 1.5, 0.0)])  # a step over max_step_m
def test_touchdown_footholds_equal_numpy(rng, command):
    offsets = rng.normal(scale=0.3, size=(4, 2))
    for _ in range(50):
        args = (rng.normal(size=2), rng.uniform(-4, 4), command, rng.uniform(0, 0.7, 4), offsets,
                rng.normal(size=2), 0.35, rng.uniform(-0.1, 0.6), SwingConfig())
        got, want = touchdown_footholds(*args), touchdown_footholds_numpy(*args)
        assert got.shape == want.shape == (4, 3)
        np.testing.assert_array_equal(got, want)
