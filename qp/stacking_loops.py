"""The stacked arrays' per-update and per-solve loops, compiled (numba).

A closed-loop tick loads one QP into the stacked arrays and reads one solution back; in NumPy and
scipy each is a dozen calls on arrays of a few thousand entries, where the calls' own overhead is
most of the time. These loops do the same arithmetic in the same order (products, quotients and
sums of the same operands, matrix-vector products walking the entries as scipy's do), so their
results are bit for bit those of the NumPy expressions they replace; `qp.stacking` keeps the
expressions where it needs them (the reference for the tests, the per-load scaling path).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def same_pattern(indptr_a: np.ndarray, indices_a: np.ndarray, indptr_b: np.ndarray,
                 indices_b: np.ndarray) -> bool:
    """True if two compressed matrices store the same entries (equal index arrays)."""
    if indptr_a.shape[0] != indptr_b.shape[0] or indices_a.shape[0] != indices_b.shape[0]:
        return False
    for i in range(indptr_a.shape[0]):
        if indptr_a[i] != indptr_b[i]:
            return False
    for i in range(indices_a.shape[0]):
        if indices_a[i] != indices_b[i]:
            return False
    return True


@numba.njit(cache=True)
def any_finite_at(lb: np.ndarray, ub: np.ndarray, index: np.ndarray) -> bool:
    """True if any variable in `index` has a finite lower or upper bound."""
    for i in index:
        if math.isfinite(lb[i]) or math.isfinite(ub[i]):
            return True
    return False


@numba.njit(cache=True)
def scatter_scaled(dest: np.ndarray, positions: np.ndarray, values: np.ndarray,
                   scales: np.ndarray) -> None:
    """dest[positions] = values * scales."""
    for k in range(positions.shape[0]):
        dest[positions[k]] = values[k] * scales[k]


@numba.njit(cache=True)
def load_scaled_vectors(b: np.ndarray, h: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                        bounded: np.ndarray, row_scale: np.ndarray, q: np.ndarray,
                        q_scale: np.ndarray, l_out: np.ndarray, u_out: np.ndarray,
                        q_out: np.ndarray) -> None:
    """The scaled two-sided rows of [A; G; I_bounded] and the scaled cost vector:
    l = E [b; -inf; lb_bounded], u = E [b; h; ub_bounded], q_s = D q."""
    m_eq, m_in = b.shape[0], h.shape[0]
    for i in range(m_eq):
        v = b[i] * row_scale[i]
        l_out[i] = v
        u_out[i] = v
    for i in range(m_in):
        r = m_eq + i
        l_out[r] = -np.inf
        u_out[r] = h[i] * row_scale[r]
    for k in range(bounded.shape[0]):
        r = m_eq + m_in + k
        j = bounded[k]
        l_out[r] = lb[j] * row_scale[r]
        u_out[r] = ub[j] * row_scale[r]
    for j in range(q.shape[0]):
        q_out[j] = q[j] * q_scale[j]


@numba.njit(cache=True)
def _maximum(a: float, b: float) -> float:
    """np.maximum(a, b): a NaN in either is the result (`mpc.numba_rules.maximum`, which this
    package cannot import)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@numba.njit(cache=True)
def _csc_matvec(data: np.ndarray, indices: np.ndarray, indptr: np.ndarray, x: np.ndarray,
                out: np.ndarray) -> None:
    """out = M x for a CSC matrix, walking columns and adding into rows as scipy's csc_matvec."""
    out[:] = 0.0
    for j in range(indptr.shape[0] - 1):
        xj = x[j]
        for k in range(indptr[j], indptr[j + 1]):
            out[indices[k]] += data[k] * xj


@numba.njit(cache=True, error_model="numpy")  # x / 0 is inf, as in NumPy
def residual_products(c_data: np.ndarray, c_indices: np.ndarray, c_indptr: np.ndarray,
                      x_s: np.ndarray, y_s: np.ndarray, col_scale: np.ndarray,
                      row_scale: np.ndarray, p_data: np.ndarray, p_indices: np.ndarray,
                      p_indptr: np.ndarray, q: np.ndarray, b: np.ndarray, h: np.ndarray,
                      lb: np.ndarray, ub: np.ndarray, x: np.ndarray, cz: np.ndarray,
                      px: np.ndarray) -> tuple[float, float]:
    """(primal, dual residual) in the QP's units of the solver's (x_s, y_s), as
    `qp.stacking.StackedQP.solution_residuals` defines them; leaves x = D x_s and px = P x for the
    objective.

    For finite data the same values bit for bit; a NaN in any group makes the residual NaN (where
    the NumPy version's Python max() of the four groups' maxima keeps a NaN only from the first
    group)."""
    n, m = x_s.shape[0], cz.shape[0]
    m_eq, m_in = b.shape[0], h.shape[0]
    for j in range(n):
        x[j] = x_s[j] * col_scale[j]
    _csc_matvec(c_data, c_indices, c_indptr, x_s, cz)
    primal = 0.0
    for i in range(m):
        cz[i] = cz[i] / row_scale[i]
    for i in range(m_eq):
        primal = _maximum(primal, abs(cz[i] - b[i]))
    for i in range(m_in):
        primal = _maximum(primal, cz[m_eq + i] - h[i])
    for j in range(n):
        primal = _maximum(primal, lb[j] - x[j])
    for j in range(n):
        primal = _maximum(primal, x[j] - ub[j])
    _csc_matvec(p_data, p_indices, p_indptr, x, px)
    dual = 0.0
    for j in range(n):
        # C' y_s as scipy's csr_matvec of C's arrays read as CSR: the column's sum in index order
        s = 0.0
        for k in range(c_indptr[j], c_indptr[j + 1]):
            s += c_data[k] * y_s[c_indices[k]]
        dual = _maximum(dual, abs(px[j] + q[j] + s / col_scale[j]))
    return primal, dual


def load_compiled() -> None:
    """Load (or compile) every loop here now, on scratch arrays of the types `qp.stacking` passes:
    numba does it at the first call, which would otherwise fall into a control loop's first
    tick."""
    i32, i64, f64 = np.zeros(2, np.int32), np.zeros(1, np.int64), np.zeros(1)
    same_pattern(i32, i32[:1], i32, i32[:1])
    any_finite_at(f64, f64, i64)
    scatter_scaled(f64.copy(), i64, f64, f64)
    load_scaled_vectors(f64, f64, f64, f64, i64, np.ones(3), f64, f64, np.zeros(3), np.zeros(3),
                        f64.copy())
    one = np.ones(1)
    residual_products(f64, np.zeros(1, np.int32), np.array([0, 1], np.int32), f64, f64, one, one,
                      f64, np.zeros(1, np.int32), np.array([0, 1], np.int32), f64, f64, f64[:0],
                      f64, f64, f64.copy(), f64.copy(), f64.copy())
