"""The upload count, the link model and the whole tick against hand computations."""

from __future__ import annotations

import numpy as np
import pytest

from neuro_solver.deadband import deadband_by_stage, hold_within_deadband
from neuro_solver.quantisation import QuantisedProblem
from neuro_solver.upload import (
    HostLink,
    UploadFormat,
    break_even_bandwidth_bytes_per_s,
    chip_tick,
    count_upload,
)


def _net(q_m, q_e, a_m, a_e, p, k, overflow=()) -> QuantisedProblem:
    i = np.array
    return QuantisedProblem(Q_m=i(q_m), Q_e=q_e, A_m=i(a_m), A_e=a_e, G_m=i([], dtype=np.int64),
                            G_e=0, c=min(q_e, a_e), P=i(p), K=i(k), H=i([], dtype=np.int64),
                            lb=i([-9, -9]), ub=i([9, 9]), vector_overflow=overflow)


def test_a_hand_made_sequence_of_networks():
    """Q has 3 stored weights, A 2 (held twice on chip: A and A'), 2 variables, 1 equality row."""
    first = _net([2, 4, 6], -7, [8, 10], -6, [100, 200], [5])
    count = count_upload(None, first)  # an empty chip: everything
    assert (count.synapses, count.exponents, count.biases) == (3 + 2 * 2, 2, 2 + 1 + 2 + 2)
    # one Q weight and one A weight change, one bias: 1 + 2 synapse writes, 1 bias write
    second = _net([2, 4, 8], -7, [8, 12], -6, [100, 201], [5])
    count = count_upload(first, second)
    assert (count.synapses, count.exponents, count.biases) == (3, 0, 1)
    # A's exponent changes: all of A and A' rewritten (4 writes) plus its exponent
    third = _net([2, 4, 8], -7, [8, 12], -5, [100, 201], [5])
    count = count_upload(second, third)
    assert (count.synapses, count.exponents, count.biases) == (4, 1, 0)
    assert count.full.synapses == 7 and count.full.biases == 7
    # the same network again: nothing
    count = count_upload(third, third)
    assert (count.synapses, count.exponents, count.biases) == (0, 0, 0)


def test_a_weight_deadband_on_a_hand_made_sequence_of_networks():
    """d = 2 LSB: a mantissa is written when it moved by more than 2 from the one held."""
    first = _net([2, 4, 6], -7, [8, 10], -6, [100, 200], [5])
    held = hold_within_deadband(None, first, 2)  # an empty chip: the first network whole
    assert held is first and count_upload(None, held).synapses == 7
    # Q moves by 2, 0, 6 (only the third is written), A by 0, 4 (written, twice: A and A')
    second = _net([4, 4, 12], -7, [8, 14], -6, [100, 201], [5])
    held2 = hold_within_deadband(held, second, 2)
    assert held2.Q_m.tolist() == [2, 4, 12] and held2.A_m.tolist() == [8, 14]
    count = count_upload(held, held2)
    assert (count.synapses, count.exponents, count.biases) == (1 + 2 * 1, 0, 1)
    # Q against the held [2, 4, 12]: 4, 2, 0 (the first written); A's exponent changes: A whole
    third = _net([6, 2, 12], -7, [4, 6], -5, [100, 201], [6])
    held3 = hold_within_deadband(held2, third, 2)
    assert held3.Q_m.tolist() == [6, 4, 12] and held3.A_m.tolist() == [4, 6]
    count = count_upload(held2, held3)
    assert (count.synapses, count.exponents, count.biases) == (1 + 2 * 2, 1, 1)
    for h, now in ((held2, second), (held3, third)):  # never more than d from this tick's
        assert np.abs(h.Q_m - now.Q_m).max() <= 2 and np.abs(h.A_m - now.A_m).max() <= 2
        assert h.P.tolist() == now.P.tolist() and h.K.tolist() == now.K.tolist()
    # d = 0 is "changed only": the network as quantised
    assert hold_within_deadband(held2, third, 0) is third


def test_a_deadband_graded_by_stage_writes_the_first_stages_whole():
    """Q's weights on variables of stages 0, 1, 2 and A's on 1, 3; the first 2 stages exact; and
    a band per matrix."""
    bands = deadband_by_stage((np.array([0, 1, 2]), np.array([1, 3]), np.array([], dtype=int)),
                              cost_lsb=4, constraint_lsb=4, exact_stages=2)
    assert [b.tolist() for b in bands] == [[0, 0, 4], [0, 4], []]
    q, a, _ = deadband_by_stage((np.array([0, 5]), np.array([5]), np.array([5])), 16, 2, 0)
    assert (q.tolist(), a.tolist()) == ([16, 16], [2])  # no exact stages: Q's band and A's
    held = _net([2, 4, 6], -7, [8, 10], -6, [100, 200], [5])
    now = _net([4, 6, 10], -7, [10, 12], -6, [100, 200], [5])  # every weight moved by 2 or 4
    out = hold_within_deadband(held, now, bands)
    assert out.Q_m.tolist() == [4, 6, 6] and out.A_m.tolist() == [10, 10]
    assert count_upload(held, out).synapses == 2 + 2 * 1


def test_a_held_weight_is_flagged_by_what_the_chip_holds():
    """A floor-quantised 128 (flagged) within the band of a held 126 is not written: the chip
    holds 126, a valid mantissa, and the flag goes; a vector's flag stays."""
    held = _net([126, 4], -7, [8, 10], -6, [100, 200], [5])
    now = _net([128, 4], -7, [8, 10], -6, [100, 200], [5], overflow=("p", "Q_weights"))
    out = hold_within_deadband(held, now, 2)
    assert out.Q_m.tolist() == [126, 4] and out.vector_overflow == ("p",)
    assert hold_within_deadband(held, now, 0).vector_overflow == ("p", "Q_weights")


def test_bytes_and_the_link_by_hand():
    first = _net([2, 4, 6], -7, [8, 10], -6, [100, 200], [5])
    second = _net([2, 4, 8], -7, [8, 12], -6, [100, 201], [5])
    fmt = UploadFormat()  # 4 B per synapse, 6 B per bias, 4 B per exponent, 3 B per state
    n_bytes = fmt.upload_bytes(count_upload(first, second))
    assert n_bytes == 3 * 4 + 1 * 6
    link = HostLink(bandwidth_bytes_per_s=1e6, latency_s=1e-4)
    assert link.transfer_s(n_bytes) == pytest.approx(1e-4 + 18 / 1e6)
    assert link.transfer_s(0) == 0.0
    tick = chip_tick(host_s=2e-3, solve_s=4e-3, upload_bytes=n_bytes,
                     readout_bytes=fmt.readout_bytes(2), link=link)
    assert tick.readout_s == pytest.approx(1e-4 + 6 / 1e6)
    assert tick.total_s == pytest.approx(2e-3 + 4e-3 + (1e-4 + 18e-6) + (1e-4 + 6e-6))


def test_break_even_bandwidth_by_hand():
    # cpu 10 ms, chip host 2 ms + solve 4 ms + 2 x 0.5 ms latency: 3 ms left for 30 kB -> 10 MB/s
    assert break_even_bandwidth_bytes_per_s(10e-3, 2e-3, 4e-3, 30_000, 0.5e-3) == pytest.approx(1e7)
    assert break_even_bandwidth_bytes_per_s(5e-3, 2e-3, 4e-3, 30_000, 0.5e-3) == np.inf
    assert break_even_bandwidth_bytes_per_s(7e-3, 2e-3, 4e-3, 0, 0.5e-3) == 0.0


def test_bad_link_figures_are_named():
    from neuro_solver.exceptions import SettingsError

    with pytest.raises(SettingsError, match="bandwidth_bytes_per_s"):
        HostLink(bandwidth_bytes_per_s=0.0)
    with pytest.raises(SettingsError, match="latency_s"):
        HostLink(latency_s=-1.0)


@pytest.mark.parametrize("band, cost_band, exact_stages", [(4, None, 0), (4, None, 1), (2, 16, 0)])
def test_the_emulator_solves_with_held_weights_within_the_deadband(band, cost_band, exact_stages):
    """The same QP sequence with and without a dead-band: the chip's weights stay within their
    band of this tick's quantisation (same exponents, the same biases) and equal it on the
    variables of the exact stages (stage 0: the first 48 columns), the network holds them, fewer
    synapses are written, and every tick stays faithful."""
    from dataclasses import replace

    import scipy.sparse as sp

    from neuro_solver.adapter import NeuroSolver
    from neuro_solver.settings import NeuroSettings
    from qp.synthetic import SyntheticMpcSpec, synthetic_mpc_qp

    base = synthetic_mpc_qp(SyntheticMpcSpec(horizon=3, friction=False, bounds=False))
    rng = np.random.default_rng(0)

    def moved(m: sp.csc_matrix) -> sp.csc_matrix:
        out = m.copy()
        out.data = out.data * (1.0 + 0.03 * rng.standard_normal(out.nnz))
        return out

    qps = [base] + [replace(base, A=moved(base.A), b=base.b + 0.01 * rng.standard_normal(
        base.n_eq)) for _ in range(4)]
    held = NeuroSolver(NeuroSettings.closed_loop(iterations=5, weight_deadband_lsb=band,
                                                 cost_deadband_lsb=cost_band,
                                                 deadband_exact_stages=exact_stages))
    q_band = band if cost_band is None else cost_band
    fresh = NeuroSolver(NeuroSettings.closed_loop(iterations=5))
    written = {"held": 0, "fresh": 0}
    stale = False
    for i, qp in enumerate(qps):
        for solver in (held, fresh):
            (solver.setup if i == 0 else solver.update)(qp)
        h, f = held.quantised, fresh.quantised
        assert (h.Q_e, h.A_e, h.c) == (f.Q_e, f.A_e, f.c)
        assert np.abs(h.Q_m - f.Q_m).max() <= q_band and np.abs(h.A_m - f.A_m).max() <= band
        assert np.array_equal(h.K, f.K) and np.array_equal(h.P, f.P)
        first = held._pre.A_pattern.indices < 48 * exact_stages
        assert np.array_equal(h.A_m[first], f.A_m[first])
        # no G: A's rows carry no shift into the constraint neurons, A' carries A_e - c
        assert np.array_equal(held.network.W_x.data[h.Q_m.size:], h.A_m)
        assert np.array_equal(held.network.W_dual.data, h.A_m << (h.A_e - h.c))
        assert held.solve().extras["faithful_to_loihi"]
        written["held"] += held.upload.synapses
        written["fresh"] += fresh.upload.synapses
        stale = stale or not np.array_equal(h.A_m, f.A_m)
    assert stale and written["held"] < written["fresh"]


def test_exact_stages_need_a_qp_that_declares_its_stages():
    from neuro_solver.adapter import NeuroSolver
    from neuro_solver.exceptions import NeuroSolverError
    from neuro_solver.settings import NeuroSettings
    from qp.problem import make_qp

    qp = make_qp(np.diag([0.75, 0.5]), np.array([0.3, -0.7]), np.array([[-1.0, 0.5]]),
                 np.array([0.3]))
    solver = NeuroSolver(NeuroSettings().with_options(weight_deadband_lsb=2,
                                                      deadband_exact_stages=1))
    with pytest.raises(NeuroSolverError, match="deadband_exact_stages=1 needs a QP that declares"):
        solver.setup(qp)
