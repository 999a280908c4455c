"""Partial condensing (`neuro_solver.condensing`) against independent references: the condensed
QP solved by Clarabel and mapped back is Clarabel's optimum of the original QP, and the duals
mapped back satisfy the original QP's stationarity; the emulator's float twin with condensing
converges to the same optimum as without."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from neuro_solver.adapter import NeuroSolver
from neuro_solver.condensing import Condensing
from neuro_solver.exceptions import CondensingError
from neuro_solver.settings import AlphaSchedule, BetaSchedule, NeuroSettings, StepSizeChoice
from qp.clarabel_adapter import ClarabelSettings, ClarabelSolver
from qp.problem import QP, STAGE_N_STATE_KEY
from qp.synthetic import N_INPUTS, N_STATES, SyntheticMpcSpec, synthetic_mpc_qp

TIGHT = ClarabelSettings(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)


def _equality_mpc(horizon: int = 12, seed: int = 0, stage_rows: int = 0) -> QP:
    """A synthetic MPC QP with equality rows only, a coupled (non-diagonal) stage cost, and
    `stage_rows` extra equality rows per stage on that stage's variables (like foot-velocity
    rows)."""
    qp = synthetic_mpc_qp(SyntheticMpcSpec(horizon=horizon, friction=False, bounds=False), seed)
    rng = np.random.default_rng(seed + 1)
    stage = N_STATES + N_INPUTS
    P = qp.P.toarray()
    for k in range(horizon):  # a PSD cross term between each stage's states and inputs
        c = rng.standard_normal((stage, 3)) * 0.1
        P[k * stage:(k + 1) * stage, k * stage:(k + 1) * stage] += c @ c.T
    A, b = qp.A, qp.b
    if stage_rows:
        rows = np.zeros((stage_rows * horizon, qp.n_variables))
        for k in range(horizon):
            rows[k * stage_rows:(k + 1) * stage_rows, k * stage:(k + 1) * stage] = (
                rng.standard_normal((stage_rows, stage)))
        A = sp.vstack([A, sp.csc_matrix(rows)], format="csc")
        b = np.concatenate([b, rng.standard_normal(stage_rows * horizon)])
    blocks = qp.eq_blocks + ((("extra", len(qp.b), len(b)),) if stage_rows else ())
    return QP(P=sp.csc_matrix(P), q=qp.q, A=sp.csc_matrix(A), b=b, G=qp.G, h=qp.h, lb=qp.lb,
              ub=qp.ub, eq_blocks=blocks, name=qp.name, metadata=dict(qp.metadata))


def _clarabel(qp: QP):
    solver = ClarabelSolver(TIGHT)
    solver.setup(qp)
    return solver.solve()


@pytest.mark.parametrize("stages", [1, 2, 5, 7, 12])
@pytest.mark.parametrize("stage_rows", [0, 4])
def test_condensed_optimum_mapped_back_is_the_original_optimum(stages: int, stage_rows: int):
    qp = _equality_mpc(stage_rows=stage_rows)
    condensing = Condensing(qp, stages)
    reduced = condensing.reduce(qp)
    assert reduced.n_variables < qp.n_variables
    z_ref = _clarabel(qp).x
    z = condensing.expand(_clarabel(reduced).x)
    assert np.max(np.abs(z - z_ref)) <= 1e-9 * (1.0 + np.max(np.abs(z_ref)))
    # the kept rows' multipliers expanded: the original QP's stationarity holds
    y = condensing.expand_duals(z, _clarabel(reduced).y_eq)
    stationarity = qp.P @ z + qp.q + qp.A.T @ y
    assert np.max(np.abs(stationarity)) <= 1e-7 * (1.0 + np.max(np.abs(qp.q)))
    # restrict is the left inverse of expand on feasible points
    assert np.allclose(condensing.restrict(z), _clarabel(reduced).x, atol=1e-9)


def test_pattern_fixed_across_updates_with_new_values():
    qp = _equality_mpc(seed=0)
    condensing = Condensing(qp, 3)
    first = condensing.reduce(qp)
    other = synthetic_mpc_qp(SyntheticMpcSpec(horizon=12, friction=False, bounds=False), 5)
    A = other.A.copy()
    A.data[A.data == A.data.min()] = 0.0  # an explicit zero: the pattern must stay
    later = condensing.reduce(QP(P=qp.P, q=other.q, A=A, b=other.b, G=qp.G, h=qp.h,
                                 lb=qp.lb, ub=qp.ub, eq_blocks=qp.eq_blocks,
                                 metadata=qp.metadata))
    assert np.array_equal(first.A.indices, later.A.indices)
    assert np.array_equal(first.P.indptr, later.P.indptr)


def test_refuses_what_it_cannot_condense():
    with pytest.raises(CondensingError, match="equality rows only"):
        Condensing(synthetic_mpc_qp(SyntheticMpcSpec(horizon=4)), 2)
    plain = _equality_mpc(horizon=4)
    undeclared = QP(P=plain.P, q=plain.q, A=plain.A, b=plain.b, G=plain.G, h=plain.h,
                    lb=plain.lb, ub=plain.ub, metadata={})
    with pytest.raises(CondensingError, match="declares no"):
        Condensing(undeclared, 2)
    A = plain.A.tolil()
    A[N_STATES * 3, 0] = 1.0  # a dynamics row reaching two stages back
    spanning = QP(P=plain.P, q=plain.q, A=sp.csc_matrix(A), b=plain.b, G=plain.G, h=plain.h,
                  lb=plain.lb, ub=plain.ub, metadata=dict(plain.metadata))
    with pytest.raises(CondensingError, match="beyond the previous stage"):
        Condensing(spanning, 2)
    with pytest.raises(CondensingError, match="block_stages"):
        Condensing(plain, 0)


def test_emulator_float_twin_with_condensing_reaches_the_same_optimum():
    qp = _equality_mpc(horizon=8)
    z_ref = _clarabel(qp).x
    for stages in (0, 4):
        # constant steps (no halving, no doubling) at the theory's pair with mu = lambda,
        # alpha (lambda + beta sigma) = 1: linear convergence from any start
        settings = NeuroSettings.closed_loop(
            precision="float", iterations=4000, condensing_stages=stages,
            alpha_schedule=AlphaSchedule(d_idx=10**7), beta_schedule=BetaSchedule(g_idx=10**7),
            step_choice=StepSizeChoice(mu_floor_fraction=1.0))
        solver = NeuroSolver(settings)
        solver.setup(qp)
        result = solver.solve()
        assert result.x.shape == z_ref.shape
        assert np.max(np.abs(result.x - z_ref)) <= 1e-3 * (1.0 + np.max(np.abs(z_ref)))
        assert result.extras["option_labels"].get("condensing_stages") == (
            "chip-realisable" if stages else None)
    assert qp.metadata[STAGE_N_STATE_KEY] == N_STATES


@pytest.mark.parametrize("stages", [0, 2, 4])
def test_a_start_at_the_exact_primal_and_dual_optimum_stays_there(stages: int):
    """The warm start's duals reach the chip through the condensing's row map with the QP's own
    sign and scale (those of OSQP, Clarabel and a KKT solve: P z + q + A'y = 0): PIPG started
    at Clarabel's (z*, y*) is at its fixed point; the duals negated, it is not."""
    qp = _equality_mpc(horizon=8)
    ref = _clarabel(qp)
    settings = NeuroSettings.closed_loop(precision="float", iterations=20, condensing_stages=stages,
                                         correct_warm_start_quirk=True)

    def from_start(y_eq: np.ndarray) -> float:
        solver = NeuroSolver(settings)
        solver.setup(qp)
        solver.warm_start(ref.x, y_eq=y_eq)
        x = solver.solve().x
        return float(np.max(np.abs(x - ref.x)) / (1.0 + np.max(np.abs(ref.x))))

    assert from_start(ref.y_eq) <= 1e-6
    assert from_start(-ref.y_eq) >= 1e3 * max(from_start(ref.y_eq), 1e-9)
