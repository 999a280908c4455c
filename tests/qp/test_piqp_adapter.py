"""PIQP adapter: set up once, updated in place, checked against Clarabel; statuses, not exceptions."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from qp.clarabel_adapter import ClarabelSettings
from qp.exceptions import SolverError
from qp.piqp_adapter import PiqpSettings, PiqpSolver
from qp.problem import QP, make_qp
from qp.registry import make_solver, solve_once
from qp.result import SolveStatus


def clarabel_solve(qp: QP) -> np.ndarray:
    result = solve_once(qp, "clarabel", settings=ClarabelSettings(1e-11, 1e-11, 1e-11, max_iter=400))
    assert result.status is SolveStatus.SOLVED
    return result.x


@pytest.mark.parametrize("kkt_solver", ["sparse_multistage", "sparse_ldlt"])
def test_updates_match_clarabel_on_stage_qps(stage_qps, kkt_solver):
    factory = stage_qps(5)
    s = PiqpSolver(PiqpSettings(kkt_solver=kkt_solver))
    qp0, _ = factory.qp()
    s.setup(qp0)
    for drift in (0.0, 0.02, 0.05):
        qp, _ = factory.qp(drift=drift)
        s.update(qp)
        s.warm_start(np.zeros(qp.n_variables))  # accepted, ignored
        r = s.solve()
        assert r.status is SolveStatus.SOLVED
        unit = qp.variable_scale()
        np.testing.assert_allclose(r.x / unit, clarabel_solve(qp) / unit, atol=1e-6)
        assert r.primal_residual < 1e-9 and r.dual_residual < 1e-7
        assert r.extras["warm_start_used"] is False


def test_changed_cost_and_pattern_are_taken_up(stage_qps):
    """A new P value is passed on; a new sparsity pattern sets the solver up again."""
    factory = stage_qps(3)
    qp1, _ = factory.qp()
    s = make_solver("piqp")
    s.setup(qp1)
    s.solve()
    qp2 = QP(P=3.0 * qp1.P, q=qp1.q, A=qp1.A, b=qp1.b, G=qp1.G, h=qp1.h, lb=qp1.lb, ub=qp1.ub,
             metadata=qp1.metadata)
    s.update(qp2)
    np.testing.assert_allclose(s.solve().x, clarabel_solve(qp2), atol=1e-6)
    A = qp1.A.tolil()
    A[0, qp1.n_variables - 1] = 1e-3  # a new structural non-zero
    qp3 = QP(P=qp1.P, q=qp1.q, A=sp.csc_matrix(A), b=qp1.b, G=qp1.G, h=qp1.h, lb=qp1.lb,
             ub=qp1.ub)
    s.update(qp3)
    np.testing.assert_allclose(s.solve().x, clarabel_solve(qp3), atol=1e-6)


def test_infeasible_qp_is_a_status():
    qp = make_qp(np.eye(2), np.zeros(2), A=np.array([[1.0, 0.0]]), b=np.array([5.0]),
                 lb=np.array([-1.0, -1.0]), ub=np.array([1.0, 1.0]))
    r = solve_once(qp, "piqp")
    assert r.status is SolveStatus.PRIMAL_INFEASIBLE
    assert np.all(np.isnan(r.x))


def test_bad_settings_and_calls_before_setup_raise():
    with pytest.raises(SolverError, match="kkt_solver 'dense'"):
        PiqpSettings(kkt_solver="dense")
    with pytest.raises(SolverError, match="tolerances must be > 0"):
        PiqpSettings(eps_abs=0.0)
    with pytest.raises(SolverError, match="before setup"):
        PiqpSolver().solve()


@pytest.mark.parametrize("reuse", [False, True])
def test_reused_scaling_still_matches_clarabel(stage_qps, reuse):
    """With the setup's Ruiz scaling kept for every update (the loop's setting), updated QPs whose
    values drift still solve to Clarabel's answer; the setting reaches PIQP."""
    factory = stage_qps(5)
    s = PiqpSolver(PiqpSettings(preconditioner_reuse_on_update=reuse))
    qp0, _ = factory.qp()
    s.setup(qp0)
    assert s._solver.settings.preconditioner_reuse_on_update is reuse
    for drift in (0.02, 0.05, 0.1):
        qp, _ = factory.qp(drift=drift)
        s.update(qp)
        r = s.solve()
        assert r.status is SolveStatus.SOLVED
        unit = qp.variable_scale()
        np.testing.assert_allclose(r.x / unit, clarabel_solve(qp) / unit, atol=1e-6)


@pytest.mark.parametrize("eps", [1e-3, 1e-4, 1e-5])
def test_control_tolerances_against_clarabel(stage_qps, eps):
    """At the loop's tolerances (scaling reused) PIQP stops early but near the optimum: the
    objective within 10 eps of Clarabel's (relative to 1 + |J*|), the rows and bounds held to
    10 eps, and fewer iterations than at the reference's 1e-11."""
    factory = stage_qps(5)
    loose = PiqpSolver(PiqpSettings(eps, eps, eps, eps, preconditioner_reuse_on_update=True))
    tight = PiqpSolver()
    qp0, _ = factory.qp()
    loose.setup(qp0)
    tight.setup(qp0)
    for drift in (0.0, 0.05):
        qp, _ = factory.qp(drift=drift)
        loose.update(qp)
        tight.update(qp)
        r, ref = loose.solve(), tight.solve()
        assert r.status is SolveStatus.SOLVED
        truth = solve_once(qp, "clarabel", settings=ClarabelSettings(1e-11, 1e-11, 1e-11,
                                                                     max_iter=400))
        assert abs(r.objective - truth.objective) <= 10 * eps * (1 + abs(truth.objective))
        assert qp.relative_primal_residual(r.x) <= 10 * eps
        assert r.iterations < ref.iterations


def test_hand_made_projection_at_control_tolerance():
    """min 1/2 |x - a|^2 s.t. x1 + x2 <= 1, -0.5 <= x <= 2: the projection of a = (2, 1, -3)
    is (1, 0, -0.5) (the half-plane's foot on x1 - x2 = 1 inside the box, x3 on its bound)."""
    a = np.array([2.0, 1.0, -3.0])
    qp = make_qp(np.eye(3), -a, G=np.array([[1.0, 1.0, 0.0]]), h=np.array([1.0]),
                 lb=np.full(3, -0.5), ub=np.full(3, 2.0))
    for eps in (1e-3, 1e-5):
        r = solve_once(qp, "piqp", settings=PiqpSettings(eps, eps, eps, eps,
                                                         preconditioner_reuse_on_update=True))
        assert r.status is SolveStatus.SOLVED
        np.testing.assert_allclose(r.x, [1.0, 0.0, -0.5], atol=20 * eps)
