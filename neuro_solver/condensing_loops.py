"""The condensed QP's values (`neuro_solver.condensing`), compiled: one pass over the blocks and
their stages forms each stage's map v_k = M_k y_block + t_k and adds its terms straight into the
condensed CSC data arrays, at positions found once at construction (NumPy formed ~10 small dense
products per stage in a Python loop and gathered the tiles afterwards: 6-9 ms at N = 100, now
~1.4 ms).

Per block of stages [lo, hi) with free columns [start, start + width) (the kept state x_lo when
lo >= 1, then the inputs of stages lo .. hi - 1):
    M_lo = [I 0] (lo >= 1), M_0 = 0 and t_0 = b_0 (x_0 fixed), else
    M_k[:nx] = -F_k M_{k-1},  t_k[:nx] = b_k - F_k t_{k-1}        (the defining rows)
    M_k[nx:] selects u_k (columns input_offset[k] ...)
    H += M_k' P_k M_k,   g += M_k' (P_k t_k + q_k)                 (condensed P and q)
    a stage's other rows R:  R M_k,  b - R t_k                      (condensed A and b)
    the kept state's rows:   F_lo M_{lo-1} and I,  b_lo - F_lo t_{lo-1}
and the block's tile of P is ½ (H + H'). M_k is non-zero only in its first input_offset[k]
columns on the state rows (the kept state and the block's earlier inputs); its input rows, and
its state rows at a kept state, select one column each: the products are dense loops over the
state rows' columns only (F_k, P_k and R are scattered into dense stage blocks first: in an MPC
they are nearly dense, and regular loops vectorise). The sums run in another order than NumPy's
products did (values equal to ~1e-15 relative).

Tiles are addressed in one flat layout: P's tile of block b entry (i, j) at (b W + i) W + j, A's
kept row r at r 2W + j for column j of the previous block and r 2W + W + j for column j of its
own block (W the widest block); `q_target` / `a_target` give each slot's CSC position (-1: not in
the pattern). With targets arange(slots) the loop returns the dense tiles (set-up: the pattern is
where random data make them non-zero).
"""

from __future__ import annotations

import numpy as np

from compiled import loop


@loop("void(f8[:, ::1], f8[:, ::1], i8, i8, f8[:, ::1], i8, i8, b1)", reassociate=True)
def times_map(out, D, n_rows, n_cols, Mk, n_states, support, unit):
    """out[:n_rows, :support + n_cols - n_states] = D[:n_rows, :n_cols] M_k: M_k's input rows and,
    at a kept state (unit), its state rows select one column each; other state rows reach the
    first `support` columns (dense loops: the stage blocks are nearly dense)."""
    nx = n_states
    for i in range(n_rows):
        for col in range(support + n_cols - nx):
            out[i, col] = 0.0
        if unit:
            for j in range(nx):
                out[i, j] = D[i, j]
        else:
            for j in range(nx):
                v = D[i, j]
                for col in range(support):
                    out[i, col] += v * Mk[j, col]
        for j in range(nx, n_cols):
            out[i, support + j - nx] = D[i, j]


@loop("f8(f8[::1], f8[::1], i8)")
def state_dot(d, t, n_states):
    """d[:n_states] . t[:n_states] (t_k is zero on the inputs)."""
    total = 0.0
    for j in range(n_states):
        total += d[j] * t[j]
    return total


@loop("Tuple((f8[::1], f8[::1], f8[::1], f8[::1], f8[:, :, ::1], f8[:, ::1], f8[:, :, ::1]))"
      "(f8[::1], f8[::1], f8[::1], f8[::1], i8, i8, i8, i8[:, ::1], i8[::1], i8[::1],"
      " i8[:, ::1], i8[::1], i8[:, ::1], i8[::1], i8[:, ::1], i8[:, ::1], i8[::1], i8[::1], i8,"
      " i8[::1], i8)", reassociate=True)
def condensed_values(a, p, q, b, horizon, n_states, stage_size, blocks, input_offset, f_ptr,
                     f_entries, p_ptr, p_entries, o_ptr, o_rows, oe_entries, def_kept, q_target,
                     nnz_q, a_target, nnz_a):
    """(P data (nnz_q,), A data (nnz_a,), q_c, b_c, M (N+1, S, W), t (N+1, S), F (N, nx, S)) of
    one update from A's data a and P's data p (CSR order), q and b.

    blocks: (lo, hi, start, width) per block; input_offset[k]: u_k's first column in its block;
    f_ptr[k] .. f_ptr[k + 1]: F_k's entries in f_entries (local row, column in stage k - 1, index
    into a), k = 1 .. N; p_ptr / p_entries: P's per stage (local row, local column, index into
    p); o_ptr[k] .. o_ptr[k + 1]: stage k's other rows in o_rows (kept row, index into b, first
    and end entry in oe_entries = (local column, index into a)); def_kept[k]: the kept row of
    x_k's first defining row (kept stages only)."""
    n, nx, S = horizon, n_states, stage_size
    nu = S - nx
    n_blocks = blocks.shape[0]
    W = 0
    n_free = 0
    for blk in range(n_blocks):
        W = max(W, blocks[blk, 3])
        n_free += blocks[blk, 3]
    n_kept = a_target.shape[0] // (2 * W)
    most_rows = 0
    for k in range(n + 1):
        most_rows = max(most_rows, o_ptr[k + 1] - o_ptr[k])
    P_data = np.zeros(nnz_q)
    A_data = np.zeros(nnz_a)
    g = np.zeros(n_free)
    b_c = np.zeros(n_kept)
    M = np.zeros((n + 1, S, W))
    t = np.zeros((n + 1, S))
    F = np.zeros((n, nx, S))
    for k in range(1, n + 1):
        for e in range(f_ptr[k], f_ptr[k + 1]):
            F[k - 1, f_entries[e, 0], f_entries[e, 1]] = a[f_entries[e, 2]]
    H = np.zeros((W, W))
    Pk = np.zeros((S, S))
    Rk = np.zeros((max(most_rows, 1), S))
    Wk = np.zeros((S, W))
    X = np.zeros((max(most_rows, nx), W))
    pt = np.zeros(S)
    for blk in range(n_blocks):
        lo, hi, start, width = blocks[blk, 0], blocks[blk, 1], blocks[blk, 2], blocks[blk, 3]
        H[:, :] = 0.0
        for k in range(lo, hi):
            size = S if k < n else nx
            support = input_offset[k] if k < n else width  # M_k's state rows reach these columns
            span = support + nu if k < n else width  # and its input rows up to here
            unit = k == lo and lo >= 1
            Mk, tk = M[k], t[k]
            if unit:
                for i in range(nx):
                    Mk[i, i] = 1.0
            elif k == 0:
                for i in range(nx):
                    tk[i] = b[i]
            else:  # M_k[:nx] = -F_k M_{k-1}, t_k = b_k - F_k t_{k-1}
                times_map(X, F[k - 1], nx, S, M[k - 1], nx, input_offset[k - 1],
                          k - 1 == lo and lo >= 1)
                for i in range(nx):
                    for col in range(support):
                        Mk[i, col] = -X[i, col]
                    tk[i] = b[k * nx + i] - state_dot(F[k - 1, i], t[k - 1], nx)
            if k < n:
                for i in range(nu):
                    Mk[nx + i, support + i] = 1.0
            # W = P_k M_k and pt = P_k t_k + q_k
            Pk[:, :] = 0.0
            for e in range(p_ptr[k], p_ptr[k + 1]):
                Pk[p_entries[e, 0], p_entries[e, 1]] = p[p_entries[e, 2]]
            times_map(Wk, Pk, size, size, Mk, nx, support, unit)
            for i in range(size):
                pt[i] = state_dot(Pk[i], tk, nx) + q[k * S + i]
            # H += M_k' W and g += M_k' pt: the state rows, then the input rows (a selection)
            for j in range(size):
                if j >= nx or unit:
                    r = support + j - nx if j >= nx else j
                    for col in range(span):
                        H[r, col] += Wk[j, col]
                    g[start + r] += pt[j]
                    continue
                for r in range(support):
                    m = Mk[j, r]
                    for col in range(span):
                        H[r, col] += m * Wk[j, col]
                    g[start + r] += m * pt[j]
            # the stage's other rows: R M_k and b - R t_k
            n_rows = o_ptr[k + 1] - o_ptr[k]
            if n_rows:
                Rk[:, :] = 0.0
                for o in range(n_rows):
                    for e in range(o_rows[o_ptr[k] + o, 2], o_rows[o_ptr[k] + o, 3]):
                        Rk[o, oe_entries[e, 0]] = a[oe_entries[e, 1]]
                times_map(X, Rk, n_rows, size, Mk, nx, support, unit)
                for o in range(n_rows):
                    kept, b_index = o_rows[o_ptr[k] + o, 0], o_rows[o_ptr[k] + o, 1]
                    base = kept * 2 * W + W
                    for col in range(span):
                        pos = a_target[base + col]
                        if pos >= 0:
                            A_data[pos] = X[o, col]
                    b_c[kept] = b[b_index] - state_dot(Rk[o], tk, nx)
        base = blk * W * W
        for r in range(width):
            for col in range(width):
                pos = q_target[base + r * W + col]
                if pos >= 0:
                    P_data[pos] = 0.5 * (H[r, col] + H[col, r])
        if lo >= 1:  # the kept state's defining rows reach the previous block's columns
            times_map(X, F[lo - 1], nx, S, M[lo - 1], nx, input_offset[lo - 1],
                      lo - 1 == blocks[blk - 1, 0] and lo > 1)
            for i in range(nx):
                kept = def_kept[lo] + i
                base = kept * 2 * W
                for col in range(blocks[blk - 1, 3]):
                    pos = a_target[base + col]
                    if pos >= 0:
                        A_data[pos] = X[i, col]
                pos = a_target[base + W + i]
                if pos >= 0:
                    A_data[pos] = 1.0
                b_c[kept] = b[lo * nx + i] - state_dot(F[lo - 1, i], t[lo - 1], nx)
    return P_data, A_data, g, b_c, M, t, F


@loop("f8[:, ::1](f8[:, ::1], f8[:, :, ::1], f8[:, ::1], i8[:, ::1], i8, i8, i8, i8)",
      reassociate=True)
def expanded(y, M, t, blocks, horizon, n_states, stage_size, n_variables):
    """z = T y + t for a stack of points y (points, n_free): each stage's v_k = M_k y_block + t_k
    (M and t from `condensed_values`)."""
    n, nx, S = horizon, n_states, stage_size
    z = np.empty((y.shape[0], n_variables))
    for blk in range(blocks.shape[0]):
        lo, hi, start, width = blocks[blk, 0], blocks[blk, 1], blocks[blk, 2], blocks[blk, 3]
        for k in range(lo, hi):
            size = S if k < n else nx
            for point in range(y.shape[0]):
                for i in range(size):
                    total = t[k, i]
                    for col in range(width):
                        total += M[k, i, col] * y[point, start + col]
                    z[point, k * S + i] = total
    return z
