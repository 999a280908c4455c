"""The paper's "within 8 %" made exact: a QP iterate counts as solved when its cost is within 8 % of
OSQP's at a feasibility bound.

    cost gap   |J(z) - J_osqp| / |J_osqp|,   J(z) = ½ z'Pz + q'z, the QP's own objective
    feasible   relative primal residual max|A z - b| / (1 + max(|b|, |A z|)) <= 1e-2

J_osqp is the objective of OSQP's solution of the same QP (the benchmarks' reference: OSQP at
1e-7, polished, cross-checked against Clarabel). The cost is the QP objective as the paper states
it: the paper's QPs are in deviation coordinates around a trajectory (x = 0 is that trajectory),
and so are our chip-native QPs, whose objective is the change of the tracking cost from the
linearisation point (J(0) = 0). On QPs whose objective drops a large constant (our hard QPs:
J* ~ -390 against an optimal tracking cost ~5) this gap passes at once and says nothing; the
benchmarks therefore also report the gap on the tracking cost, (J - J*) / (J* + c) with c the
declared constant (`tracking_cost_gap`). The feasibility bound is ours (the paper states none):
without it an infeasible iterate can match or undercut the optimal cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GAP_TOLERANCE = 0.08
FEASIBILITY_TOLERANCE = 1e-2


@dataclass(frozen=True)
class PaperCriterion:
    """|J - J_osqp| <= gap_tolerance |J_osqp| and relative primal residual <= feasibility_tolerance.

    Attributes:
        gap_tolerance: the paper's 8 %.
        feasibility_tolerance: the bound on `QP.relative_primal_residual`.
    """

    gap_tolerance: float = GAP_TOLERANCE
    feasibility_tolerance: float = FEASIBILITY_TOLERANCE

    def __post_init__(self) -> None:
        for name in ("gap_tolerance", "feasibility_tolerance"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"PaperCriterion.{name} must be finite and > 0, got {value!r}")

    @staticmethod
    def cost_gap(objective: np.ndarray | float, osqp_objective: float) -> np.ndarray:
        """|J - J_osqp| / |J_osqp| (elementwise)."""
        return np.abs(np.asarray(objective, dtype=float) - osqp_objective) / max(
            abs(osqp_objective), 1e-300)

    def within(self, gap: np.ndarray | float, relative_violation: np.ndarray | float
               ) -> np.ndarray:
        """Where |gap| <= gap_tolerance at the feasibility bound (elementwise), for a gap already
        formed: the paper's `cost_gap`, or another measure such as `tracking_cost_gap`."""
        return ((np.abs(np.asarray(gap, dtype=float)) <= self.gap_tolerance)
                & (np.asarray(relative_violation, dtype=float) <= self.feasibility_tolerance))

    def met(self, objective: np.ndarray | float, relative_violation: np.ndarray | float,
            osqp_objective: float) -> np.ndarray:
        """Where the criterion holds (elementwise over iterates)."""
        return self.within(self.cost_gap(objective, osqp_objective), relative_violation)

    def meets(self, qp: object, z: np.ndarray, osqp_objective: float) -> bool:
        """Whether plan z of `qp` meets the criterion."""
        if not np.all(np.isfinite(z)):
            return False
        return bool(self.met(qp.objective(z), qp.relative_primal_residual(z), osqp_objective))

    def first_iteration(self, objectives: np.ndarray, relative_violations: np.ndarray,
                        osqp_objective: float) -> int | None:
        """The first iteration count (1-based) of a trace that meets it, None if none does."""
        return first_true(self.met(objectives, relative_violations, osqp_objective))

    def settled_iteration(self, objectives: np.ndarray, relative_violations: np.ndarray,
                          osqp_objective: float) -> int | None:
        """The first iteration count from which every later iterate meets it, None if the last
        does not."""
        ok = self.met(objectives, relative_violations, osqp_objective)
        if not ok.size or not ok[-1]:
            return None
        misses = np.flatnonzero(~ok)
        return int(misses[-1]) + 2 if misses.size else 1


def first_true(flags: np.ndarray) -> int | None:
    """The 1-based index of the first True of a trace's flags, None if none is."""
    hits = np.flatnonzero(flags)
    return int(hits[0]) + 1 if hits.size else None


def tracking_cost_gap(objective: np.ndarray | float, optimal_objective: float,
                      cost_constant: float) -> np.ndarray:
    """(J - J*) / (J* + c): the gap on the tracking cost J + c (our secondary measure)."""
    return (np.asarray(objective, dtype=float) - optimal_objective) / max(
        optimal_objective + cost_constant, 1e-12)
