"""The discrete-time affine model x_{k+1} ~= A_d x_k + B_d u_k + c_d of the centroidal flow.

The first-order expansion of the flow at the stage's (x_bar, u_bar),
    xdot ~= A x + B u + c,    A = f_x,  B = f_u,  c = f(x_bar, u_bar) - A x_bar - B u_bar,
with u held over the stage (zero-order hold), is carried over dt by the second-order truncation
of its exact solution: Phi = dt I + A dt^2 / 2 (~ int_0^dt e^{A s} ds), A_d = I + A Phi,
B_d = Phi B, c_d = Phi c. At the linearisation point that is the second-order Taylor step
x + dt f + dt^2/2 f_x f (one-step error O(dt^3)); explicit Euler would cut the flow's integrator
chains (force -> momentum -> base position), so that a force held for one stage moved the base
only at the next. The comparison with Euler against RK4: docs/discretization.md.

Written once, over CasADi expressions: the centroidal model's compiled function emits A_d, B_d,
c_d beside the flow (`mpc.centroidal_model`), its products over A's structural non-zeros only
(NumPy's dense batched products took 0.5 ms a tick at N = 100; docs/throughput.md).
"""

from __future__ import annotations

import casadi as ca


def second_order_step(f: ca.SX, f_x: ca.SX, f_u: ca.SX, x_bar: ca.SX, u_bar: ca.SX,
                      dt: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(A_d, B_d, c_d) of the module docstring from the flow f (n,), its Jacobians f_x (n, n),
    f_u (n, m) at the point (x_bar, u_bar) and the stage's duration dt (a scalar expression)."""
    n = f_x.shape[0]
    c = f - ca.mtimes(f_x, x_bar) - ca.mtimes(f_u, u_bar)
    phi = dt * ca.SX.eye(n) + (0.5 * dt * dt) * f_x  # int_0^dt e^{As} ds + O(dt^3)
    return ca.SX.eye(n) + ca.mtimes(f_x, phi), ca.mtimes(phi, f_u), ca.mtimes(phi, c)
