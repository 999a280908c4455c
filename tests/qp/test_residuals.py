"""Residuals per constraint family, against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from qp.problem import make_qp
from qp.residuals import dual_residual, violations_by_family


def _qp():
    # z = (a, b, c); rows: eq "pair" a + b = 1 (row 0), eq "single" c = 2 (row 1), an unnamed
    # eq row a - c = 0 (row 2); ineq "cap" a <= 0.5; bounds 0 <= b <= 1 (group "b_n"), c <= 3
    return make_qp(np.eye(3), np.zeros(3),
                   A=np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, -1.0]]),
                   b=np.array([1.0, 2.0, 0.0]), G=np.array([[1.0, 0.0, 0.0]]), h=np.array([0.5]),
                   lb=np.array([-np.inf, 0.0, -np.inf]), ub=np.array([np.inf, 1.0, 3.0]),
                   eq_blocks=(("pair", 0, 1), ("single", 1, 2)), ineq_blocks=(("cap", 0, 1),),
                   metadata={"bound_groups": {"b_n": np.array([1])}})


def test_each_family_reports_its_own_largest_violation():
    z = np.array([0.8, -0.25, 3.5])
    v = violations_by_family(_qp(), z)
    assert v == pytest.approx({
        "eq/pair": abs(0.8 - 0.25 - 1.0),  # 0.45
        "eq/single": 1.5,
        "eq/other": abs(0.8 - 3.5),  # the unnamed row a - c = 0
        "ineq/cap": 0.3,
        "bound/b_n": 0.25,  # b below its lower bound 0
        "bound/other": 0.5,  # c above 3, no group names it
    })


def test_families_a_point_satisfies_report_zero():
    z = np.array([0.5, 0.5, 2.0])  # satisfies every row and bound except a - c = 0
    v = violations_by_family(_qp(), z)
    assert v.pop("eq/other") == pytest.approx(1.5)
    assert set(v.values()) == {0.0}


def test_dual_residual_is_the_stationarity_norm():
    qp = _qp()
    x = np.array([0.5, 0.5, 2.0])
    y_eq, y_in, y_b = np.array([1.0, 0.0, 0.0]), np.array([0.0]), np.zeros(3)
    # P x + q + A' y = (0.5 + 1, 0.5 + 1, 2): infinity norm 2
    assert dual_residual(qp, x, y_eq, y_in, y_b) == pytest.approx(2.0)


def test_residual_pairs_match_the_hand_worked_values():
    from qp.residuals import dual_residuals, stationarity_terms

    qp = _qp()
    z = np.array([0.8, -0.25, 3.5])
    # largest violation: eq row 2 |0.8 - 3.5| = 2.7; scale max(|b| 2, |h| 0.5, |Az| 3.5, |Gz| 0.8)
    primal, relative = qp.primal_residuals(z)
    assert primal == pytest.approx(2.7)
    assert relative == pytest.approx(2.7 / (1.0 + 3.5))
    x = np.array([0.5, 0.5, 2.0])
    y_eq, y_in, y_b = np.array([1.0, 0.0, 0.0]), np.array([0.5]), np.array([0.0, -1.0, 0.0])
    # P x + q + A'y + G'y + y_b = (0.5 + 1 + 0.5, 0.5 + 1 - 1, 2) = (2, 0.5, 2); the largest
    # term is P x (2), so the relative residual is 2 / 3
    dual, relative_dual = dual_residuals(stationarity_terms(qp, x, y_eq, y_in), y_b)
    assert dual == pytest.approx(2.0)
    assert relative_dual == pytest.approx(2.0 / 3.0)


def test_relative_equality_residual_by_hand_for_a_point_and_a_stack():
    qp = _qp()  # b = (1, 2, 0), ||b|| = sqrt(5)
    z = np.array([0.8, -0.25, 3.5])  # A z - b = (-0.45, 1.5, -2.7)
    expected = np.sqrt(0.45**2 + 1.5**2 + 2.7**2) / np.sqrt(5.0)
    assert qp.relative_equality_residual(z) == pytest.approx(expected)
    assert qp.relative_equality_residual(np.zeros(3)) == pytest.approx(1.0)  # z = 0: ||b|| / ||b||
    stack = qp.relative_equality_residual(np.array([z, np.zeros(3), [0.5, 0.5, 2.0]]))
    assert stack == pytest.approx([expected, 1.0, 1.5 / np.sqrt(5.0)])


def test_unconstrained_minimiser_by_hand_and_none_for_a_singular_p():
    qp = make_qp(np.diag([2.0, 4.0]), np.array([-2.0, -8.0]))  # min (z1 - 1)^2 + 2 (z2 - 2)^2
    np.testing.assert_allclose(qp.unconstrained_minimiser(), [1.0, 2.0])
    assert make_qp(np.diag([1.0, 0.0]), np.array([1.0, 1.0])).unconstrained_minimiser() is None
