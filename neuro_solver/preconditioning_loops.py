"""The host preconditioner's loops over a pattern's entries, compiled (`compiled.loop`): every
emulator set-up and closed-loop update runs them on three matrices. Called by
`neuro_solver.preconditioning` only; index arrays are int64 (`CsrPattern` holds them so)."""

from __future__ import annotations

import numpy as np

from compiled import loop


@loop("void(int64[::1], int64[::1], int64, int64[::1], int64[::1], int64[::1], int64[::1])")
def csc_to_csr(csc_indptr, csc_indices, n_rows, indptr, columns, rows, order):
    """Counting sort of a CSC pattern's entries by row, stable (columns ascend within a row):
    fills the CSR indptr (zeros on entry), each entry's column and row, and the CSC position of
    each CSR entry."""
    for k in range(csc_indices.shape[0]):
        indptr[csc_indices[k] + 1] += 1
    for i in range(n_rows):
        indptr[i + 1] += indptr[i]
    fill = indptr[:-1].copy()
    for j in range(csc_indptr.shape[0] - 1):
        for k in range(csc_indptr[j], csc_indptr[j + 1]):
            i = csc_indices[k]
            pos = fill[i]
            fill[i] = pos + 1
            columns[pos] = j
            rows[pos] = i
            order[pos] = k


@loop("Tuple((float64[::1], int64))(int64[::1], int64[::1], float64[::1], int64, int64, int64)")
def ruiz_left_passes(rows, cols, data, n_rows, n_cols, iterations):
    """Lava's Ruiz passes (2-norms) on (rows, cols, data): the accumulated left factor and the
    first zero or non-finite row of the failing pass (-1: none). Each pass sums the squares in
    entry order, then scales every entry as (v d_i) d_j."""
    left = np.ones(n_rows)
    current = data.copy()
    row_norm = np.zeros(n_rows)
    col_norm = np.zeros(n_cols)
    d_left = np.ones(n_rows)
    d_right = np.ones(n_cols)
    square = n_rows == n_cols
    for _ in range(iterations):
        row_norm[:] = 0.0
        col_norm[:] = 0.0
        for k in range(rows.shape[0]):
            sq = current[k] * current[k]
            row_norm[rows[k]] += sq
            col_norm[cols[k]] += sq
        for i in range(n_rows):
            r = np.sqrt(row_norm[i])
            if not r > 0:
                return left, i
            d_left[i] = 1.0 / np.sqrt(r)
        if square:
            d_right[:] = d_left
        else:
            for j in range(n_cols):
                c = np.sqrt(col_norm[j])
                d_right[j] = 1.0 / np.sqrt(c) if c > 0 else 1.0
        for k in range(rows.shape[0]):
            current[k] = current[k] * d_left[rows[k]] * d_right[cols[k]]
        for i in range(n_rows):
            left[i] = left[i] * d_left[i]
    return left, -1


@loop("float64[::1](int64[::1], int64[::1], float64[::1], int64[::1], int64[::1], float64[::1], "
      "int64[::1], int64[::1], float64[::1], int64, int64, int64)")
def kkt_ruiz_passes(q_ptr, q_rows, abs_q, a_ptr, a_cols, abs_a, a_col_ptr, a_rows, abs_a_by_col,
                    n, m, iterations):
    """OSQP's modified Ruiz (infinity norms) on [[Q, A'], [A, 0]] from the entries' magnitudes:
    the variable factor D. Each pass scales an entry as (|v| D_i) D_j, takes the column and row
    maxima (a NaN spreads to its column and row, as np.maximum would) and divides by their
    square roots (an empty column or row keeps its factor). Q comes column by column (q_ptr,
    q_rows, abs_q), A row by row (a_ptr, a_cols, abs_a) and column by column (a_col_ptr, a_rows,
    abs_a_by_col): each maximum is a running one in a register, with a select instead of a
    branch on the data (the scattered maxima of one entry order took a quarter longer)."""
    D = np.ones(n)
    E = np.ones(m)
    col = np.zeros(n)
    row = np.zeros(m)
    for _ in range(iterations):
        for j in range(n):
            top = 0.0
            nan = False
            d_j = D[j]
            for k in range(q_ptr[j], q_ptr[j + 1]):
                v = abs_q[k] * D[q_rows[k]] * d_j
                top = v if v > top else top
                nan |= v != v
            for k in range(a_col_ptr[j], a_col_ptr[j + 1]):
                v = abs_a_by_col[k] * E[a_rows[k]] * d_j
                top = v if v > top else top
                nan |= v != v
            col[j] = np.nan if nan else top
        for i in range(m):
            top = 0.0
            nan = False
            e_i = E[i]
            for k in range(a_ptr[i], a_ptr[i + 1]):
                v = abs_a[k] * e_i * D[a_cols[k]]
                top = v if v > top else top
                nan |= v != v
            row[i] = np.nan if nan else top
        for j in range(n):
            D[j] /= np.sqrt(col[j] if col[j] > 0 else 1.0) if col[j] == col[j] else np.nan
        for i in range(m):
            E[i] /= np.sqrt(row[i] if row[i] > 0 else 1.0) if row[i] == row[i] else np.nan
    return D
