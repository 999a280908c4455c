"""The foot-velocity projection's per-stage solves (`mpc.foot_projection`), compiled: one
elimination per stage of D [qd_bar - qd_lin, E, D^-1] = [v_ref - v, -V_x, I], Gaussian with
partial pivoting, its row operations over the whole augmented row (they vectorise). The inverse
it yields on the way gives the condition test; the solve and the test were LAPACK's dgesv after a
separate Gauss-Jordan inverse before (0.55 ms at N = 100, quiet machine, against 0.27 ms now:
docs/throughput.md), and that dgesv does not run faster on two threads.

D is dense, not block-diagonal per leg: the base twist the centroidal momentum implies depends on
every joint velocity (docs/centroidal-model.md), so each foot's velocity does too.

The condition test needs no SVD: kappa_F = ||D||_F ||D^-1||_F bounds the 2-norm condition number
from above (||M||_2 <= ||M||_F <= sqrt(m) ||M||_2, so kappa_2 <= kappa_F <= m kappa_2):
kappa_F below the threshold proves kappa_2 below it. The caller decides the few stages the bound
does not with the exact condition number."""

from __future__ import annotations

import math

import numpy as np

from compiled import loop


@loop("f8(f8[:, ::1], f8[:, ::1])")
def eliminate(D, W):
    """W = [rhs | I] (m, r + m) becomes D^-1 W in place, D (m, m) is overwritten by its
    elimination; returns kappa_F = ||D||_F ||D^-1||_F (inf, W left partly eliminated, if a pivot
    is zero or NaN). Gaussian elimination with partial pivoting, then back substitution."""
    m, width = D.shape[0], W.shape[1]
    d_sq = 0.0
    for i in range(m):
        for j in range(m):
            d_sq += D[i, j] * D[i, j]
    for c in range(m):
        pivot_row = c
        largest = abs(D[c, c])
        for i in range(c + 1, m):
            if abs(D[i, c]) > largest:
                largest = abs(D[i, c])
                pivot_row = i
        if not largest > 0.0:
            return np.inf
        if pivot_row != c:
            for j in range(m):
                D[c, j], D[pivot_row, j] = D[pivot_row, j], D[c, j]
            for j in range(width):
                W[c, j], W[pivot_row, j] = W[pivot_row, j], W[c, j]
        inv_pivot = 1.0 / D[c, c]
        # whole-row views: the inner loops then vectorise (no aliasing check per entry)
        d_c, w_c = D[c], W[c]
        for i in range(c + 1, m):
            factor = D[i, c] * inv_pivot
            if factor != 0.0:
                d_i, w_i = D[i], W[i]
                for j in range(c + 1, m):
                    d_i[j] -= factor * d_c[j]
                for j in range(width):
                    w_i[j] -= factor * w_c[j]
    inv_sq = 0.0
    for i in range(m - 1, -1, -1):  # back substitution, row i of D^-1 W
        w_i = W[i]
        for t in range(i + 1, m):
            u_it = D[i, t]
            w_t = W[t]
            for j in range(width):
                w_i[j] -= u_it * w_t[j]
        inv_diag = 1.0 / D[i, i]
        for j in range(width):
            w_i[j] *= inv_diag
        for j in range(width - m, width):
            inv_sq += w_i[j] * w_i[j]
    return math.sqrt(d_sq * inv_sq)


@loop("Tuple((f8[:, ::1], f8[:, :, ::1], f8[::1]))"
      "(f8[:, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], f8[:, ::1], i8, f8)")
def projected_stages(foot_vel, foot_vel_x, foot_vel_u, u_lin, v_ref, qd_start, max_condition):
    """Per stage k with kappa_F(D_k) <= max_condition the solution of D_k [qd_bar_k - qd_lin_k,
    E_k] = [v_ref_k - v_k, -V_x,k], D_k = foot_vel_u[k][:, qd_start:qd_start + m]:
    (qd_bar (N, m), E (N, m, nx), kappa_F (N,)) from the foot velocities v (N, m), their
    Jacobians V_x (N, m, nx) and V_u (N, m, nu), the inputs u_lin (N, nu) and the references
    v_ref (N, m). The other stages keep zeros (the caller decides them)."""
    n, m, nx = foot_vel_x.shape
    qd_bar = np.zeros((n, m))
    E = np.zeros((n, m, nx))
    kappa = np.empty(n)
    D = np.empty((m, m))
    W = np.empty((m, 1 + nx + m))
    for k in range(n):
        for i in range(m):
            for j in range(m):
                D[i, j] = foot_vel_u[k, i, qd_start + j]
            W[i, 0] = v_ref[k, i] - foot_vel[k, i]
            for j in range(nx):
                W[i, 1 + j] = -foot_vel_x[k, i, j]
            for j in range(m):
                W[i, 1 + nx + j] = 1.0 if i == j else 0.0
        kappa[k] = eliminate(D, W)
        if not kappa[k] <= max_condition:
            continue
        for i in range(m):
            qd_bar[k, i] = u_lin[k, qd_start + i] + W[i, 0]
            for j in range(nx):
                E[k, i, j] = W[i, 1 + j]
    return qd_bar, E, kappa
