"""What every solver adapter returns."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qp.problem import QP


class SolveStatus(enum.Enum):
    """How a solve ended. `usable` says whether its x may be applied (the closed loop applies
    only usable solutions and otherwise keeps the previous plan)."""

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    MAX_ITERATIONS = "max_iterations"  # budget spent above tolerance: normal for PIPG and Loihi
    PRIMAL_INFEASIBLE = "primal_infeasible"  # a certificate of infeasibility was found
    DUAL_INFEASIBLE = "dual_infeasible"
    NUMERICAL_ERROR = "numerical_error"
    OUT_OF_RANGE = "out_of_range"  # fixed point: left the chip's 24-bit range; not Loihi's answer
    FAILED = "failed"  # the backend raised; `extras["error"]` says what

    @property
    def usable(self) -> bool:
        """A solution the controller may apply: solved, solved inaccurately, or the budget spent
        without evidence against it (an approximate answer, e.g. every closed-loop emulator
        tick). Infeasible, numerically broken, out-of-range and failed solves are not."""
        return self in (SolveStatus.SOLVED, SolveStatus.SOLVED_INACCURATE, SolveStatus.MAX_ITERATIONS)


@dataclass(frozen=True)
class SolverResult:
    """One solve. Residuals are infinity norms in the QP's own (unscaled) units.

    Attributes:
        x: primal solution (n,), NaN-filled when the solver produced none.
        status: see SolveStatus.
        iterations: solver iterations (PIPG: iterations = timesteps / 2).
        solve_time_s: wall time of the solve call alone (no setup).
        primal_residual: max violation of equalities, inequalities and bounds.
        dual_residual: ||P x + q + A'y + G'z + bound duals||_inf, NaN when duals are unknown.
        objective: 1/2 x'Px + q'x.
        y_eq / y_ineq: duals when the solver has them.
        counters: event counts of the solve (solvers with `capabilities.event_counters`; the
            emulator's messages and synaptic operations), empty otherwise.
        trace: per-iteration arrays (iterations, size) of the quantities asked for with
            `solve(trace=...)` (solvers with `capabilities.iteration_trace`), empty otherwise.
        extras: solver-specific data (setup time, labels, error text).
    """

    x: np.ndarray
    status: SolveStatus
    iterations: int
    solve_time_s: float
    primal_residual: float
    dual_residual: float
    objective: float
    y_eq: np.ndarray | None = None
    y_ineq: np.ndarray | None = None
    counters: Mapping[str, Any] = field(default_factory=dict)
    trace: Mapping[str, np.ndarray] = field(default_factory=dict)
    extras: dict[str, Any] = field(default_factory=dict)


def failed_result(qp: QP, error: str, solve_time_s: float = 0.0,
                  extras: Mapping[str, Any] | None = None) -> SolverResult:
    """The result of a solve whose backend raised: data for the control loop, not an exception."""
    return SolverResult(
        x=np.full(qp.n_variables, np.nan),
        status=SolveStatus.FAILED,
        iterations=0,
        solve_time_s=solve_time_s,
        primal_residual=float("nan"),
        dual_residual=float("nan"),
        objective=float("nan"),
        extras={**(extras or {}), "error": error},
    )
