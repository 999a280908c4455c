"""The relaxed barrier's penalties and their expansion (`mpc.relaxed_barrier`), compiled: per foot
and stage they are a few dozen scalar operations, which NumPy spread over ~40 array passes of
(N, 4) entries (0.22 ms at N = 100 against 0.03 ms here, the wrapper's reshapes included). Each
formula is written in NumPy's order of operations (both branches' expressions, products left to
right), so the results are NumPy's bit for bit; the formulas: docs/centroidal-model.md."""

from __future__ import annotations

import math

import numpy as np

from compiled import loop


@loop("UniTuple(f8, 3)(f8, f8, f8)")
def penalty(h, mu, delta):
    """(p(h), p'(h), p''(h)) of the relaxed log barrier with weight mu and threshold delta (a NaN
    takes the quadratic branch, as NumPy's where did)."""
    if h > delta:
        return -mu * math.log(h), -mu / h, mu / (h * h)
    t = (h - 2.0 * delta) / delta
    return (-mu * math.log(delta) + 0.5 * mu * (t * t - 1.0), mu * (h - 2.0 * delta) / (delta * delta),
            mu / (delta * delta))


@loop("UniTuple(f8, 6)(f8, f8, f8, f8, f8)")
def cone(fx, fy, fz, mu, eps):
    """(h, dh/dfx, dh/dfy, d2h/dfx2, d2h/dfy2, d2h/dfxdfy) of h = mu fz - sqrt(fx^2 + fy^2 + eps);
    dh/dfz = mu and the other second derivatives are zero."""
    s = fx * fx + fy * fy + eps
    n = math.sqrt(s)
    inv_n3 = 1.0 / (n * s)
    return (mu * fz - n, -fx / n, -fy / n, -(fy * fy + eps) * inv_n3, -(fx * fx + eps) * inv_n3,
            fx * fy * inv_n3)


@loop("f8[:, ::1](f8[::1], f8, f8)")
def penalty_terms(h, mu, delta):
    """(M, 3): p, p' and p'' at each of the M values h."""
    out = np.empty((h.shape[0], 3))
    for i in range(h.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = penalty(h[i], mu, delta)
    return out


@loop("Tuple((f8[::1], f8[:, ::1], f8[:, :, ::1]))(f8[:, ::1], f8, f8)")
def cone_terms(forces, mu, eps):
    """h (M,), its gradient (M, 3) and Hessian (M, 3, 3) at M forces (M, 3)."""
    m = forces.shape[0]
    h = np.empty(m)
    grad = np.empty((m, 3))
    hess = np.zeros((m, 3, 3))
    for i in range(m):
        h[i], g0, g1, h00, h11, h01 = cone(forces[i, 0], forces[i, 1], forces[i, 2], mu, eps)
        grad[i, 0], grad[i, 1], grad[i, 2] = g0, g1, mu
        hess[i, 0, 0], hess[i, 1, 1] = h00, h11
        hess[i, 0, 1] = hess[i, 1, 0] = h01
    return h, grad, hess


@loop("Tuple((f8[::1], f8[:, ::1], f8[:, :, ::1]))(f8[:, ::1], f8[::1], f8, f8, f8, f8)")
def force_barrier_expansion(forces, weights, mu, eps, barrier_mu, barrier_delta):
    """weights[i] * [p(h_cone(f_i)) + p(f_z,i)] at M forces (M, 3): its value (M,), gradient
    (M, 3) and Hessian p'' grad h grad h' + p' hess h of both terms (M, 3, 3)."""
    m = forces.shape[0]
    value = np.empty(m)
    grad = np.empty((m, 3))
    hess = np.empty((m, 3, 3))
    gc = np.empty(3)
    gz = np.zeros(3)
    gz[2] = 1.0
    hc = np.zeros((3, 3))
    for i in range(m):
        fz = forces[i, 2]
        h_c, gc[0], gc[1], hc[0, 0], hc[1, 1], hc[0, 1] = cone(forces[i, 0], forces[i, 1], fz, mu,
                                                               eps)
        gc[2] = mu
        hc[1, 0] = hc[0, 1]
        p0c, p1c, p2c = penalty(h_c, barrier_mu, barrier_delta)
        p0z, p1z, p2z = penalty(fz, barrier_mu, barrier_delta)
        w = weights[i]
        value[i] = w * (p0c + p0z)
        for a in range(3):
            grad[i, a] = w * (p1c * gc[a] + p1z * gz[a])
            for b in range(3):
                hess[i, a, b] = w * (p2c * gc[a] * gc[b] + p1c * hc[a, b] + p2z * gz[a] * gz[b])
    return value, grad, hess
