"""The compiled condensing pass (`neuro_solver.condensing_loops`, through `Condensing.reduce`)
against a dense reference built independently: z = T y + t by rolling the dynamics forward from
unit vectors, then P_c = T'PT, q_c = T'(Pt + q), A_c = A_kept T, b_c = b_kept - A_kept t, and
the expansion z = T y + t."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from neuro_solver.condensing import Condensing
from qp.problem import HORIZON_KEY, QP, STAGE_N_STATE_KEY

NX, NU = 3, 2


def _stage_qp(horizon: int, seed: int, other_rows: dict[int, int]) -> QP:
    """Random dynamics x_j + F_j [x_{j-1}; u_{j-1}] = b_j with sparse F_j, a symmetric PSD cost
    per stage, and other_rows[k] random rows on stage k's variables (k = horizon: on x_N)."""
    rng = np.random.default_rng(seed)
    S = NX + NU
    n = horizon * S + NX
    n_def = (horizon + 1) * NX
    extra = sum(other_rows.values())
    A = np.zeros((n_def + extra, n))
    A[:NX, :NX] = np.eye(NX)
    for j in range(1, horizon + 1):
        F = rng.standard_normal((NX, S)) * (rng.random((NX, S)) < 0.7)
        A[j * NX:(j + 1) * NX, (j - 1) * S:j * S] = F
        A[j * NX:(j + 1) * NX, j * S:j * S + NX] = np.eye(NX)
    r = n_def
    for k, count in sorted(other_rows.items(), reverse=True):  # rows not in stage order
        size = S if k < horizon else NX
        A[r:r + count, k * S:k * S + size] = rng.standard_normal((count, size))
        r += count
    P = np.zeros((n, n))
    for k in range(horizon + 1):
        size = S if k < horizon else NX
        L = rng.standard_normal((size, size)) * (rng.random((size, size)) < 0.6)
        P[k * S:k * S + size, k * S:k * S + size] = L @ L.T + 0.1 * np.eye(size)
    m = A.shape[0]
    return QP(P=sp.csc_matrix(P), q=rng.standard_normal(n), A=sp.csc_matrix(A),
              b=rng.standard_normal(m), G=sp.csc_matrix((0, n)), h=np.zeros(0),
              lb=np.full(n, -np.inf), ub=np.full(n, np.inf), eq_blocks=(("eq", 0, m),),
              name="random stages", metadata={HORIZON_KEY: horizon, STAGE_N_STATE_KEY: NX})


def _rolled_out(qp: QP, free: np.ndarray, y: np.ndarray, b: np.ndarray, horizon: int,
                kept: set[int]) -> np.ndarray:
    """z with z[free] = y and every other state from its defining row, front to back."""
    S = NX + NU
    A = qp.A.toarray()
    z = np.zeros(qp.n_variables)
    z[free] = y
    for j in range(horizon + 1):
        if j in kept:
            continue
        rows = slice(j * NX, (j + 1) * NX)
        previous = A[rows, (j - 1) * S:j * S] @ z[(j - 1) * S:j * S] if j else 0.0
        z[j * S:j * S + NX] = b[rows] - previous
    return z


@pytest.mark.parametrize(("horizon", "stages"), [(5, 1), (6, 2), (7, 2), (7, 3), (4, 5)])
@pytest.mark.parametrize("other_rows", [{}, {0: 1, 2: 2, 3: 1}, {1: 2, 4: 1}])
def test_condensed_qp_is_the_dense_reference(horizon: int, stages: int,
                                             other_rows: dict[int, int]):
    other_rows = {k: v for k, v in other_rows.items() if k <= horizon}
    qp = _stage_qp(horizon, seed=horizon * 10 + stages, other_rows=other_rows)
    condensing = Condensing(qp, stages)
    reduced = condensing.reduce(qp)
    kept = {j for j in range(stages, horizon + 1, stages)} | {horizon}
    n_free = condensing.n_free
    t = _rolled_out(qp, condensing.free, np.zeros(n_free), qp.b, horizon, kept)
    T = np.stack([_rolled_out(qp, condensing.free, np.eye(n_free)[i], np.zeros(qp.n_eq),
                              horizon, kept) for i in range(n_free)], axis=1)
    P, A = qp.P.toarray(), qp.A.toarray()[condensing.kept_rows]
    scale = 1e-12 * max(1.0, np.abs(T).max()) ** 2
    np.testing.assert_allclose(reduced.P.toarray(), T.T @ P @ T,
                               atol=scale * np.abs(P).max(), rtol=1e-12)
    np.testing.assert_allclose(reduced.q, T.T @ (P @ t + qp.q), atol=scale * 10, rtol=1e-12)
    np.testing.assert_allclose(reduced.A.toarray(), A @ T, atol=scale, rtol=1e-12)
    np.testing.assert_allclose(reduced.b, qp.b[condensing.kept_rows] - A @ t, atol=scale,
                               rtol=1e-12)
    y = np.random.default_rng(1).standard_normal((3, n_free))
    np.testing.assert_allclose(condensing.expand(y[0]), T @ y[0] + t, atol=scale, rtol=1e-12)
    np.testing.assert_allclose(condensing.expand(y), y @ T.T + t, atol=scale, rtol=1e-12)


def test_values_follow_new_data_with_the_pattern_fixed():
    qp = _stage_qp(7, seed=3, other_rows={2: 1})
    condensing = Condensing(qp, 3)
    first = condensing.reduce(qp)
    rng = np.random.default_rng(4)
    A = qp.A.copy()
    A.data = np.where(A.data == 1.0, 1.0, A.data * rng.uniform(0.5, 1.5, A.nnz))
    other = QP(P=qp.P * 1.7, q=rng.standard_normal(qp.n_variables), A=A,
               b=rng.standard_normal(qp.n_eq), G=qp.G, h=qp.h, lb=qp.lb, ub=qp.ub,
               eq_blocks=qp.eq_blocks, metadata=qp.metadata)
    later = condensing.reduce(other)
    assert np.array_equal(first.P.indices, later.P.indices)
    assert np.array_equal(first.A.indptr, later.A.indptr)
    fresh = Condensing(other, 3).reduce(other)
    np.testing.assert_allclose(later.P.toarray(), fresh.P.toarray(), rtol=0, atol=0)
    np.testing.assert_allclose(later.q, fresh.q, rtol=0, atol=0)
