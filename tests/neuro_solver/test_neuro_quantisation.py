"""Host-side quantiser and schedules against the worked examples of docs/loihi2-fixed-point.md
(sections 3.2 and 5)."""

import numpy as np

from neuro_solver.quantisation import (
    force_even,
    quantise_bounds,
    quantise_vector,
    quantise_weights,
    to_fixed,
)
from neuro_solver.schedules import alpha_halving_timesteps, beta_doubling_timesteps
from neuro_solver.settings import AlphaSchedule, BetaSchedule


def test_block_exponent_and_floor():
    m, e = to_fixed(np.array([1.0000000000000004, -0.3, 0.0]), 8)
    assert e == 1 - 8 + 1  # ceil(log2(1.0000000000000004)) = 1: only 6 effective bits
    assert m.tolist() == [64, -20, 0]  # floor(-0.3 * 64) = -20 (toward minus infinity)
    assert to_fixed(np.zeros(3), 8)[1] == 0


def test_even_mantissas_floor_minus_three_to_minus_four():
    assert force_even(np.array([-3, -2, 3, 5, 0])).tolist() == [-4, -2, 2, 4, 0]
    m, e = quantise_weights(np.array([1.5, -1e-20, 0.5]))
    assert e == -6 and m.tolist() == [96, -2, 32]  # floor: a tiny negative weight is -2 LSB


def test_nearest_rounding_keeps_tiny_weights_at_zero():
    data = np.array([1.5, -1e-20, 0.5, -0.51, 0.999])
    m, e = quantise_weights(data, "nearest")
    assert m.tolist()[:4] == [96, 0, 32, -32]
    assert np.all(m % 2 == 0) and np.max(np.abs(m * 2.0**e - data)) <= 2.0**e


def test_vector_bias_and_overflow_flag():
    values, overflow = quantise_vector(np.array([2.0**22, -3.7]))
    assert values.tolist() == [2**22, -4] and overflow  # mantissa 2**23 does not fit 24 bits
    values, overflow = quantise_vector(np.array([1000.5, -3.7]))
    assert values.tolist() == [1000, -4] and not overflow


def test_bounds_round_inward_and_collapse():
    lo, hi = quantise_bounds(np.array([-1.5, 0.2, -np.inf]), np.array([2.5, 0.7, np.inf]))
    assert lo[:2].tolist() == [-1, 0] and hi[:2].tolist() == [2, 0]
    assert lo[2] < -2**60 and hi[2] > 2**60


def test_default_schedules_match_spec():
    assert alpha_halving_timesteps(AlphaSchedule(), 3000) == [100, 200, 400, 700, 1100, 1600,
                                                               2200, 2900]
    assert beta_doubling_timesteps(BetaSchedule(), 600) == [3, 7, 15, 31, 63, 127, 255, 511]
    assert alpha_halving_timesteps(AlphaSchedule(0, 100, 0), 600) == []  # d_idx 0 -> 1, odd


def test_nearest_rounding_clips_a_negative_power_of_two_maximum_to_minus_126():
    """max |M| = 1 = 2**0: e = 0 - 8 + 1 = -7, so -1 is -128 LSB and -0.996 (-127.5 LSB) rounds
    to -128 as well; both are clipped to -126, the 8-bit even mantissa of 7 bits' magnitude, as
    +1 (+128 LSB) is to +126. 0.25 is 32 LSB exactly."""
    m, e = quantise_weights(np.array([-1.0, -127.5 / 128, 0.25, 1.0]), "nearest")
    assert e == -7 and m.tolist() == [-126, -126, 32, 126]


def test_a_negative_power_of_two_maximum_stays_faithful_under_nearest_rounding():
    """The closed loop's rounding on a QP whose largest |A| entry is -1 (no Ruiz: A_pre = A)."""
    from neuro_solver.adapter import NeuroSolver
    from neuro_solver.settings import NeuroSettings
    from qp.problem import make_qp

    qp = make_qp(np.diag([0.75, 0.5]), np.array([0.3, -0.7]), np.array([[-1.0, 0.5]]),
                 np.array([0.3]))
    solver = NeuroSolver(NeuroSettings().with_options(ruiz_iterations=0, iterations=2,
                                                      weight_rounding="nearest"))
    solver.setup(qp)
    assert solver.quantised.A_m.tolist() == [-126, 64]
    result = solver.solve()
    assert list(result.counters["vector_overflow"]) == []  # before the fix: ["A_weights"]
    assert result.extras["faithful_to_loihi"]


def test_power_of_two_weight_maximum_is_flagged():
    from neuro_solver.adapter import NeuroSolver
    from neuro_solver.settings import NeuroSettings
    from qp.problem import make_qp

    qp = make_qp(np.diag([4.0, 1.0]), np.ones(2), np.array([[1.0, 0.0], [0.0, 1.0]]),
                 np.zeros(2))
    solver = NeuroSolver(NeuroSettings().with_options(ruiz_iterations=0, iterations=2))
    solver.setup(qp)
    assert "Q_weights" in solver.solve().counters["vector_overflow"]
