"""What the final state of a fixed-budget PIPG run says about the solve, since the chip has no
convergence test: NUMERICAL_ERROR (decided by the adapter), OUT_OF_RANGE (fixed precision),
PRIMAL_INFEASIBLE, DUAL_INFEASIBLE (an unbounded direction), SOLVED or MAX_ITERATIONS, in that
order (docs/loihi2-fixed-point.md, section 10).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from neuro_solver.counters import count_out_of_range
from neuro_solver.preconditioning import PreconditionedProblem
from neuro_solver.quantisation import STATE_MAX
from neuro_solver.schedules import doublings_per_iteration
from neuro_solver.settings import MAX_STEP_MANTISSA, BetaSchedule, StepSize
from qp.problem import QP

SOLVED_TOLERANCE = 1e-3  # relative primal and dual residual of a SOLVED result
INFEASIBILITY_RADIUS = 10.0  # a proof of infeasibility must reach this many iterate sizes
# An unbounded direction's conditions hold to this fraction of the data's norms: the fixed-point
# run moves along the null space of its 8-bit weights (2**-7 relative), not of P itself.
UNBOUNDED_TOLERANCE = 1e-2


def range_problems(pre: PreconditionedProblem, final_states: tuple[np.ndarray, ...],
                   counters: dict, alpha: StepSize, beta: StepSize,
                   beta_schedule: BetaSchedule, iterations: int) -> list[str]:
    """Why a fixed-point run is outside the chip's range (empty: it is not)."""
    problems = []
    if counters.get("out_of_range_values"):
        problems.append(f"{counters['out_of_range_values']} neuron state values beyond 24 bits")
    else:
        beyond = sum(count_out_of_range(np.asarray(s)) for s in final_states)
        if beyond:
            problems.append(f"{beyond} final neuron state values beyond 24 bits")
    for name, values in (("p", pre.p), ("k", pre.k), ("h", pre.h[np.isfinite(pre.h)])):
        top = float(np.max(np.abs(values), initial=0.0))
        if top > STATE_MAX:
            problems.append(f"bias {name} reaches {top:.3g}, beyond the 24-bit range "
                            f"(2**s = {pre.scale:g}: a smaller host scale, --scale-exponent, fits it)")
    doublings = int(np.max(doublings_per_iteration(beta_schedule, iterations), initial=0))
    if beta.mantissa << doublings > MAX_STEP_MANTISSA:
        problems.append(f"beta mantissa {beta.mantissa} doubled {doublings} times exceeds 24 bits")
    if counters.get("alpha_underflow_iteration") is not None:
        problems.append(f"alpha mantissa reached 0 at iteration "
                        f"{counters['alpha_underflow_iteration']} (x stops moving)")
    return problems


def primal_infeasibility_radius(pre: PreconditionedProblem, delta_eq: np.ndarray,
                                delta_ineq: np.ndarray) -> float:
    """The ||x||_inf radius within which a dual direction proves the preconditioned problem has no
    feasible point: 0 proves nothing, inf is a Farkas certificate (docs/loihi2-fixed-point.md, 10)."""
    d_eq = np.nan_to_num(np.asarray(delta_eq, dtype=float))
    h = pre.h / pre.scale
    d_in = np.where(np.isfinite(h), np.maximum(np.nan_to_num(np.asarray(delta_ineq, float)), 0.0), 0.0)
    d = pre.A_pattern.rmatvec(pre.A, d_eq) + pre.G_pattern.rmatvec(pre.G, d_in)
    lb, ub = pre.lb / pre.scale, pre.ub / pre.scale
    takes_lb = (d > 0) & np.isfinite(lb)  # min over X of d'x sits at lb where d > 0, ub where d < 0
    takes_ub = (d < 0) & np.isfinite(ub)
    unbounded = (d != 0) & ~takes_lb & ~takes_ub
    support = float(d[takes_lb] @ lb[takes_lb] + d[takes_ub] @ ub[takes_ub])
    gap = float(pre.k @ d_eq / pre.scale + np.where(np.isfinite(h), h, 0.0) @ d_in) - support
    if not gap < 0:
        return 0.0
    leak = float(np.sum(np.abs(d[unbounded])))
    return float("inf") if leak == 0.0 else -gap / leak


def certifies_infeasibility(pre: PreconditionedProblem, dual_growth: np.ndarray,
                            x_internal: np.ndarray) -> tuple[bool, float]:
    """(whether the run's dual growth proves infeasibility, the radius it proves it within): proof
    once the radius exceeds INFEASIBILITY_RADIUS times (1 + the iterate's size), which a feasible
    problem's iterate, approaching a feasible point, never allows."""
    m_eq = pre.n_eq
    growth = np.asarray(dual_growth, dtype=float)
    radius = primal_infeasibility_radius(pre, growth[:m_eq], growth[m_eq:])
    size = float(np.max(np.abs(np.asarray(x_internal, dtype=float)), initial=0.0)) / pre.scale
    return radius > INFEASIBILITY_RADIUS * (1.0 + size), radius


def _row_norm(matrix: sp.spmatrix) -> float:
    """The largest absolute row sum (||M||_inf; 0 for an empty matrix)."""
    if matrix.shape[0] == 0 or matrix.nnz == 0:
        return 0.0
    return float(np.max(np.asarray(abs(matrix).sum(axis=1)).ravel()))


def unbounded_direction(qp: QP, growth: np.ndarray, start: np.ndarray,
                        dual_residual: np.ndarray) -> dict | None:
    """The certificate of an unbounded objective read from the primal iterate's growth over a
    run (original units), or None when the growth proves nothing.

    The growth counts only when it is larger than INFEASIBILITY_RADIUS times (1 + the start's
    size), as for the primal certificate. Its direction d (||d||_inf = 1) must then satisfy, each
    to UNBOUNDED_TOLERANCE relative to the data: ||P d|| <= tol ||P||, q'd <= -tol ||q||_1,
    ||A d|| <= tol ||A||, G d <= tol ||G|| on rows with a finite h, and d_i >= -tol where lb_i is
    finite, d_i <= tol where ub_i is. Then for any feasible x, x + t d stays feasible and its
    objective falls without bound as t grows: the dual has no feasible point. For a problem
    with an optimum no such d exists exactly, but a large optimum reached from a cold start can
    meet these relative tolerances (the lava tutorial QP does), so the run's own stationarity
    residual r = P x + q + A'y + G'z + y_bound must say it too: for a true direction
    d'r <= q'd whatever the multipliers (z >= 0 with G d <= 0, the bound duals likewise), so r
    never vanishes; we ask d'r <= q'd / 2, which an iterate near an optimum (r -> 0) never meets.
    """
    d = np.asarray(growth, dtype=float)
    size = float(np.max(np.abs(d), initial=0.0))
    reach = float(np.max(np.abs(np.asarray(start, dtype=float)), initial=0.0))
    if not (np.isfinite(size) and size > INFEASIBILITY_RADIUS * (1.0 + reach)):
        return None
    d = d / size
    tol = UNBOUNDED_TOLERANCE
    slope = float(qp.q @ d)
    q_norm = float(np.sum(np.abs(qp.q)))
    p_res = float(np.max(np.abs(qp.P @ d), initial=0.0))
    a_res = float(np.max(np.abs(qp.A @ d), initial=0.0)) if qp.n_eq else 0.0
    finite_h = np.isfinite(qp.h)
    g_max = float(np.max((qp.G @ d)[finite_h], initial=0.0)) if qp.n_ineq else 0.0
    lb_out = float(np.max(-d[np.isfinite(qp.lb)], initial=0.0))
    ub_out = float(np.max(d[np.isfinite(qp.ub)], initial=0.0))
    along = float(np.asarray(dual_residual, dtype=float) @ d)
    holds = (slope < -tol * q_norm and along <= 0.5 * slope and p_res <= tol * _row_norm(qp.P)
             and a_res <= tol * _row_norm(qp.A) and g_max <= tol * _row_norm(qp.G)
             and lb_out <= tol and ub_out <= tol)
    if not holds:
        return None
    return {"direction": d, "objective_slope": slope, "dual_residual_along": along,
            "P_residual": p_res, "A_residual": a_res,
            "G_max": g_max, "bound_violation": max(lb_out, ub_out), "growth": size,
            "tolerance": tol}
