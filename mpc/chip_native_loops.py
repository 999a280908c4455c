"""The chip-native QP's per-tick values (`mpc.chip_native_qp`), compiled: each stage's blocks are
formed in a local buffer, checked against the fixed pattern there and written straight into the
CSC data arrays at positions found once at construction (NumPy formed every block for all N
stages, scanned them again for the check and gathered them through a permutation: 3.6 ms at
N = 100).

Per stage k (the formulas: the module docstring of `mpc.chip_native_qp`):
    dynamics rows   -(A_k + B_qd,k E_k) (mask_A), -B_f,k S_k (mask_Bf), +I on x_{k+1}
    right-hand side d_k = A_k x_bar_k + B_k u_bar_k + c_k - x_bar_{k+1}
    state cost      E_k' R_qd E_k + diag(Q) (mask_Px)
    force cost      the barrier's Hessian blocks + r_f I (mask_Pf)
    linear terms    Q (x_bar_k - x_ref_k) + E_k' R_qd (qd_bar_k - qd_ref_k), r_f f_err + the
                    barrier's gradient
Every sum runs in the order the earlier NumPy build ran it: the 24 x 12 by 12 x 24 products go to
BLAS through np.dot (NumPy's matmul called the same dgemm per stage), E' R_qd is summed over its
rows in order (NumPy's einsum there), the matrix-vector sums over a contiguous axis follow
einsum's two-lane order (`einsum_matvec`). So the QP, and the closed loop, are the same bit for bit
(tests/mpc/test_chip_native_loops.py checks the fill against a dense evaluation); the objective
constant (the tracking cost at dz = 0, a reported number) is summed stage by stage here.

Pattern checks: a block with a non-zero outside its mask is reported as (block, largest such
|value|) instead of raising here; blocks are numbered 1 (E), 2 (A + B_qd E), 3 (B_f S), 4 (the
state cost), 0 meaning none. A NaN is not a non-zero (as in `mpc.qp_pattern`).
"""

from __future__ import annotations

import numpy as np

from compiled import loop

BLOCK_E, BLOCK_DYNAMICS, BLOCK_FORCES, BLOCK_STATE_COST = 1, 2, 3, 4


@loop("void(f8[:, ::1], f8[::1], f8[:, ::1], f8[::1])")
def einsum_matvec(M, v, lanes, out):
    """out = M v, each row's sum in the order of NumPy's einsum over a contiguous axis at its
    x86-64-v2 baseline (two lanes, unrolled four times, then the lanes added), so that
    "kij,kj->ki" is the same bit for bit; the rows are summed side by side (independent
    chains, not one latency-bound sum after another). lanes: (2, rows) scratch."""
    rows, n = M.shape
    lane0, lane1 = lanes[0], lanes[1]
    for r in range(rows):
        lane0[r] = 0.0
        lane1[r] = 0.0
    t = 0
    while n - t >= 8:
        for i in (6, 4, 2, 0):
            v0, v1 = v[t + i], v[t + i + 1]
            for r in range(rows):
                lane0[r] = M[r, t + i] * v0 + lane0[r]
                lane1[r] = M[r, t + i + 1] * v1 + lane1[r]
        t += 8
    while t < n:
        v0 = v[t]
        for r in range(rows):
            lane0[r] = M[r, t] * v0 + lane0[r]
        if t + 1 < n:
            v1 = v[t + 1]
            for r in range(rows):
                lane1[r] = M[r, t + 1] * v1 + lane1[r]
        t += 2
    for r in range(rows):
        out[r] = (lane0[r] + lane1[r]) + 0.0


@loop("Tuple((f8[::1], f8[::1], i8, f8))"
      "(f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], f8[:, :, ::1], f8[:, ::1], f8[:, ::1], f8[::1],"
      " f8[:, ::1], i8, i8, i8[::1], i8[::1], i8[::1], i8[::1], i8[::1], i8[:, ::1], i8[::1],"
      " i8, i8)")
def dynamics_values(A, B, c, E, x_bar, u_bar, x_measured, stance_cols, force_start, qd_start,
                    a_inside, a_outside, bf_inside, bf_outside, e_outside, positions,
                    initial_positions, nnz, n_eq):
    """(data (nnz,), b (n_eq,), block, size): the initial-state and dynamics rows' CSC values and
    right-hand side from the discrete model A, B (N, nx, nu), c (N, nx), the projection E
    (N, nq, nx), the point x_bar (N+1, nx), u_bar (N, nu), the measured state and the stance
    multipliers (N, nf) of the force columns [force_start, force_start + nf); the joint-velocity
    columns start at qd_start. a_inside / bf_inside are the flat (r, c) indices of mask_A in an
    (nx, nx) block and of mask_Bf in an (nx, nf) block, in the order of positions[k] =
    [those of -A~, those of -B_f S, the nx of +I on x_{k+1}]; the *_outside their complements
    (e_outside in an (nq, nx) block). Entries of data no position names are left unset (the
    caller's rows), as are the b rows past 24 (N + 1)."""
    n, nx, _ = A.shape
    nq = E.shape[1]
    nf = stance_cols.shape[1]
    n_a, n_bf = a_inside.shape[0], bf_inside.shape[0]
    data = np.empty(nnz)
    b = np.empty(n_eq)
    sizes = np.zeros(4)
    for i in range(nx):
        data[initial_positions[i]] = 1.0
        b[i] = x_measured[i] - x_bar[0, i]
    at = np.empty((nx, nx))
    bf = np.empty((nx, nf))
    b_qd = np.empty((nx, nq))
    lanes = np.empty((2, nx))
    ax = np.empty(nx)
    bu = np.empty(nx)
    at_flat = at.reshape(-1)
    bf_flat = bf.reshape(-1)
    for k in range(n):
        e_flat = E[k].reshape(-1)
        for idx in e_outside:
            if abs(e_flat[idx]) > 0.0:
                sizes[BLOCK_E - 1] = max(sizes[BLOCK_E - 1], abs(e_flat[idx]))
        for r in range(nx):
            for j in range(nq):
                b_qd[r, j] = B[k, r, qd_start + j]
        b_qd_e = np.dot(b_qd, E[k])  # BLAS, as NumPy's matmul per stage
        einsum_matvec(A[k], x_bar[k], lanes, ax)
        einsum_matvec(B[k], u_bar[k], lanes, bu)
        for r in range(nx):
            for col in range(nx):
                at[r, col] = A[k, r, col] + b_qd_e[r, col]
            for f in range(nf):
                bf[r, f] = B[k, r, force_start + f] * stance_cols[k, f]
            b[nx + nx * k + r] = ax[r] + bu[r] + c[k, r] - x_bar[k + 1, r]
        for idx in a_outside:
            if abs(at_flat[idx]) > 0.0:
                sizes[BLOCK_DYNAMICS - 1] = max(sizes[BLOCK_DYNAMICS - 1], abs(at_flat[idx]))
        for idx in bf_outside:
            if abs(bf_flat[idx]) > 0.0:
                sizes[BLOCK_FORCES - 1] = max(sizes[BLOCK_FORCES - 1], abs(bf_flat[idx]))
        pos = positions[k]
        for e in range(n_a):
            data[pos[e]] = -at_flat[a_inside[e]]
        for e in range(n_bf):
            data[pos[n_a + e]] = -bf_flat[bf_inside[e]]
        for i in range(nx):
            data[pos[n_a + n_bf + i]] = 1.0
    for block in range(3):
        if sizes[block] > 0.0:
            return data, b, block + 1, sizes[block]
    return data, b, 0, 0.0


@loop("Tuple((f8[::1], f8[::1], i8, f8, f8))"
      "(f8[:, :, ::1], f8[:, ::1], f8[::1], f8, f8[::1], f8[:, :, :, ::1], f8[:, ::1],"
      " f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], i8, i8, i8[::1], i8[::1],"
      " i8[::1], i8[:, ::1], i8[::1], i8, i8, i8)")
def cost_values(E, r_qd, q_state, r_f, q_terminal, barrier_hess, barrier_grad, x_bar, x_ref,
                u_bar, u_ref, stance_cols, force_start, qd_start, px_inside, px_outside,
                pf_inside, positions, terminal_positions, stage_size, n_variables, nnz):
    """(data (nnz,), q (n_variables,), block, size, constant): the cost's CSC values and linear
    term, and the tracking cost at dz = 0 (without the barrier), from
    the projection E (N, nq, nx), the weights R_qd
    (nq, nq), Q (nx,), r_f and Q_N (nx,), the barrier's Hessian (N, feet, 3, 3) and gradient
    (N, nf), the point x_bar (N+1, nx), u_bar (N, nu) and the reference x_ref, u_ref (the forces
    of both multiplied by the stance multipliers (N, nf)). px_inside / pf_inside are the flat
    (r, c) indices of mask_Px in an (nx, nx) block and of mask_Pf in the (nf, nf) force block, in
    the order of positions[k] = [those of the state cost, those of the force cost]; the stage's
    states start at k stage_size, its forces nx later; the terminal diagonal goes to
    terminal_positions. Entries no position names are left unset, q's zero (the caller's, with
    the joint velocities kept)."""
    n, nq, nx = E.shape
    nf = stance_cols.shape[1]
    n_px, n_pf = px_inside.shape[0], pf_inside.shape[0]
    data = np.empty(nnz)
    q = np.zeros(n_variables)
    size = 0.0
    etr = np.empty((nx, nq))  # E_k' R_qd
    pf = np.zeros((nf, nf))
    qd_err = np.empty(nq)
    lanes = np.empty((2, nx))
    lin = np.empty(nx)  # E_k' R_qd qd_err
    pf_flat = pf.reshape(-1)
    cost = 0.0  # twice the tracking cost at the linearisation point
    for k in range(n):
        Ek = E[k]
        for j in range(nq):
            qd_err[j] = u_bar[k, qd_start + j] - u_ref[k, qd_start + j]
        for j in range(nq):
            r_err = 0.0
            for i in range(nq):
                r_err += r_qd[j, i] * qd_err[i]
            cost += qd_err[j] * r_err
        # each entry summed over j in order from 0, as NumPy's einsum did (j outermost, so the
        # inner loop runs along contiguous rows without reordering any entry's sum)
        for a in range(nx):
            for t in range(nq):
                etr[a, t] = 0.0
        for j in range(nq):
            e_row, r_row = Ek[j], r_qd[j]
            for a in range(nx):
                e_ja = e_row[a]
                etr_a = etr[a]
                for t in range(nq):
                    etr_a[t] += e_ja * r_row[t]
        px = np.dot(etr, Ek)  # BLAS, as NumPy's matmul per stage
        for a in range(nx):
            px[a, a] += q_state[a]
        px_flat = px.reshape(-1)
        for idx in px_outside:
            if abs(px_flat[idx]) > 0.0:
                size = max(size, abs(px_flat[idx]))
        x0 = k * stage_size
        einsum_matvec(etr, qd_err, lanes, lin)
        for a in range(nx):
            x_err = x_bar[k, a] - x_ref[k, a]
            q[x0 + a] = q_state[a] * x_err + lin[a]
            cost += q_state[a] * x_err * x_err
        for foot in range(nf // 3):
            for r in range(3):
                for col in range(3):
                    pf[3 * foot + r, 3 * foot + col] = barrier_hess[k, foot, r, col]
        u0 = x0 + nx
        for f in range(nf):
            pf[f, f] += r_f
            s = stance_cols[k, f]
            f_err = u_bar[k, force_start + f] * s - u_ref[k, force_start + f] * s
            q[u0 + f] = r_f * f_err + barrier_grad[k, f]
            cost += r_f * f_err * f_err
        pos = positions[k]
        for e in range(n_px):
            data[pos[e]] = px_flat[px_inside[e]]
        for e in range(n_pf):
            data[pos[n_px + e]] = pf_flat[pf_inside[e]]
    xN = n * stage_size
    for a in range(nx):
        data[terminal_positions[a]] = q_terminal[a]
        x_err = x_bar[n, a] - x_ref[n, a]
        q[xN + a] = q_terminal[a] * x_err
        cost += q_terminal[a] * x_err * x_err
    if size > 0.0:
        return data, q, BLOCK_STATE_COST, size, 0.5 * cost
    return data, q, 0, 0.0, 0.5 * cost
