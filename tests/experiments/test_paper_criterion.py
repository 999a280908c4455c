"""The paper's 8 % criterion (`experiments.benchmarks.paper_criterion`) on a QP whose optimal cost
is known in closed form: min ½||z||² - 1'z s.t. z_0 + z_1 = 1 has z* = (1/2, 1/2, 1, ..., 1) and
J* = -(n - 2)/2 - 1/4 (the equality pair: ½(¼ + ¼) - 1 = -3/4; each free entry: ½ - 1 = -½)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from experiments.benchmarks.paper_criterion import PaperCriterion
from qp.osqp.adapter import OsqpSettings, OsqpSolver
from qp.problem import make_qp

N = 6
J_STAR = -0.75 - 0.5 * (N - 2)


def _qp():
    A = np.zeros((1, N))
    A[0, :2] = 1.0
    return make_qp(sp.eye(N), -np.ones(N), A, np.array([1.0]))


def test_osqp_finds_the_closed_form_cost():
    solver = OsqpSolver(OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=10000, polishing=True,
                                       adaptive_rho=True, rho=0.1))
    qp = _qp()
    solver.setup(qp)
    result = solver.solve()
    assert result.objective == pytest.approx(J_STAR, rel=1e-7)


@pytest.mark.parametrize("fraction, expected", [(0.079, True), (-0.079, True), (0.081, False),
                                                (-0.081, False)])
def test_cost_within_eight_percent_of_osqp(fraction: float, expected: bool):
    qp = _qp()
    # a feasible point whose cost is J* (1 + fraction): move the free entries off the optimum
    # by d, which adds ½ d² (N - 2) to the cost (J* < 0, so a positive fraction lowers the cost
    # below J*: only an infeasible point could do that, so those cases scale the pair instead)
    criterion = PaperCriterion()
    if fraction <= 0:
        d = np.sqrt(2 * abs(fraction * J_STAR) / (N - 2))
        z = np.concatenate([[0.5, 0.5], np.ones(N - 2) + d])
        assert qp.objective(z) == pytest.approx(J_STAR * (1 + fraction))
        assert qp.relative_primal_residual(z) == 0.0
        assert criterion.meets(qp, z, J_STAR) is expected
    else:
        # undercutting J* takes an infeasible z: the cost passes, the feasibility bound decides
        assert bool(criterion.met(J_STAR * (1 + fraction), 0.0, J_STAR)) is expected
        assert not bool(criterion.met(J_STAR * (1 + fraction), 0.011, J_STAR))


def test_feasibility_bound_and_first_iteration():
    criterion = PaperCriterion()
    objectives = np.array([0.0, J_STAR * 0.5, J_STAR * 0.95, J_STAR * 0.97])
    violations = np.array([0.5, 0.02, 0.02, 0.005])
    assert criterion.first_iteration(objectives, violations, J_STAR) == 4
    assert criterion.first_iteration(objectives[:3], violations[:3], J_STAR) is None
    with pytest.raises(ValueError):
        PaperCriterion(gap_tolerance=0.0)


def test_settled_iteration_and_a_gap_formed_elsewhere():
    criterion = PaperCriterion()
    # met at 2, missed at 3 (cost), met from 4 on: first 2, settled 4
    objectives = np.array([0.0, J_STAR * 0.95, J_STAR * 0.5, J_STAR * 0.97, J_STAR * 1.01])
    violations = np.array([0.0, 0.001, 0.001, 0.001, 0.001])
    assert criterion.first_iteration(objectives, violations, J_STAR) == 2
    assert criterion.settled_iteration(objectives, violations, J_STAR) == 4
    assert criterion.settled_iteration(objectives[:3], violations[:3], J_STAR) is None
    assert criterion.settled_iteration(objectives[3:], violations[3:], J_STAR) == 1
    # a gap measured on another scale (e.g. the tracking cost): |gap| <= 8 % at the bound
    gaps = np.array([0.5, -0.079, 0.081, 0.0])
    assert criterion.within(gaps, np.array([0.0, 0.0, 0.0, 0.011])).tolist() == [
        False, True, False, False]
