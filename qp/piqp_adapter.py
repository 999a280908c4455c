"""PIQP (proximal interior point) behind the shared verbs, set up once and updated in place (a new
sparsity pattern sets up again). Its problem is the `QP` type as it stands (h_l = -inf); its
`sparse_multistage` KKT backend factorises a stage-ordered QP stage by stage, which makes it the
per-tick shadow reference (docs/reference-solver.md) and, at control tolerances, a loop solver of
the hard QPs (docs/hard-qp-solvers.md). `warm_start` is ignored (`extras["warm_start_used"]`): an
interior point starts from its own central point, and PIQP has no warm-start input. Duals in the
QP's convention: y_eq = y, y_ineq = z_u - z_l, y_bound = z_bu - z_bl.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import piqp
import scipy.sparse as sp

from qp.exceptions import SolverError
from qp.problem import QP
from qp.protocol import SolverCapabilities
from qp.residuals import dual_residual
from qp.result import SolverResult, SolveStatus, failed_result

_STATUS = {
    piqp.PIQP_SOLVED: SolveStatus.SOLVED,
    piqp.PIQP_MAX_ITER_REACHED: SolveStatus.MAX_ITERATIONS,
    piqp.PIQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    piqp.PIQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
    piqp.PIQP_NUMERICS: SolveStatus.NUMERICAL_ERROR,
    piqp.PIQP_UNSOLVED: SolveStatus.FAILED,
    piqp.PIQP_INVALID_SETTINGS: SolveStatus.FAILED,
}
KKT_SOLVERS = ("sparse_multistage", "sparse_ldlt")


@dataclass(frozen=True)
class PiqpSettings:
    """PIQP settings we set (the rest keep PIQP's defaults); the defaults are the shadow
    reference's, checked against Clarabel in the tests (why 1e-11: docs/reference-solver.md).

    `preconditioner_reuse_on_update` keeps the Ruiz scaling computed at setup for every later
    update (PIQP's one reuse between solves: it cuts an update of the hard QPs from ~5 to ~1 ms
    at N = 25, with the same iterations; docs/hard-qp-solvers.md); off, each update equilibrates
    the new data again, as the reference was measured.
    """

    eps_abs: float = 1e-11
    eps_rel: float = 1e-11
    eps_duality_gap_abs: float = 1e-11
    eps_duality_gap_rel: float = 1e-11
    max_iter: int = 200
    kkt_solver: str = "sparse_multistage"
    preconditioner_reuse_on_update: bool = False

    def __post_init__(self) -> None:
        tolerances = (self.eps_abs, self.eps_rel, self.eps_duality_gap_abs, self.eps_duality_gap_rel)
        if min(tolerances) <= 0:
            raise SolverError(f"PIQP tolerances must be > 0: {self}")
        if self.max_iter < 1:
            raise SolverError(f"PIQP max_iter must be >= 1, got {self.max_iter}")
        if self.kkt_solver not in KKT_SOLVERS:
            raise SolverError(f"PIQP kkt_solver {self.kkt_solver!r}: expected one of {KKT_SOLVERS}")


def _pattern(mat: sp.csc_matrix) -> tuple[tuple[int, int], np.ndarray, np.ndarray]:
    return mat.shape, mat.indptr.copy(), mat.indices.copy()


def _same_pattern(mat: sp.csc_matrix, pattern: tuple[tuple[int, int], np.ndarray, np.ndarray]) -> bool:
    shape, indptr, indices = pattern
    return (mat.shape == shape and mat.nnz == len(indices) and np.array_equal(mat.indptr, indptr)
            and np.array_equal(mat.indices, indices))


def _csc(mat) -> sp.csc_matrix:
    mat = mat if isinstance(mat, sp.csc_matrix) else sp.csc_matrix(mat)
    return mat if mat.has_sorted_indices else mat.sorted_indices()


class PiqpSolver:
    """Workspace: `setup` analyses the KKT pattern once; `update` swaps values."""

    name = "piqp"
    capabilities = SolverCapabilities()

    def __init__(self, settings: PiqpSettings | None = None) -> None:
        self.settings = settings or PiqpSettings()
        self._solver: piqp.SparseSolver | None = None
        self._qp: QP | None = None
        self._patterns: tuple | None = None
        self._P_data: np.ndarray | None = None
        self._G_data: np.ndarray | None = None
        self._setup_time_s = 0.0

    def _new_solver(self) -> piqp.SparseSolver:
        solver = piqp.SparseSolver()
        s, cfg = solver.settings, self.settings
        s.verbose = False
        s.eps_abs, s.eps_rel = cfg.eps_abs, cfg.eps_rel
        s.eps_duality_gap_abs, s.eps_duality_gap_rel = cfg.eps_duality_gap_abs, cfg.eps_duality_gap_rel
        s.max_iter = cfg.max_iter
        s.kkt_solver = getattr(piqp.KKTSolver, cfg.kkt_solver)
        s.preconditioner_reuse_on_update = cfg.preconditioner_reuse_on_update
        return solver

    def setup(self, qp: QP) -> None:
        t0 = time.perf_counter()
        P_upper = sp.triu(_csc(qp.P), format="csc")
        A, G = _csc(qp.A), _csc(qp.G)
        solver = self._new_solver()
        try:
            solver.setup(P_upper, qp.q, A, qp.b, G, None, qp.h, qp.lb, qp.ub)
        except (ValueError, RuntimeError) as exc:
            raise SolverError(f"PIQP setup failed on QP {qp.name!r}: {exc}") from exc
        self._solver = solver
        self._patterns = (_pattern(_csc(qp.P)), _pattern(A), _pattern(G))
        self._P_data, self._G_data = _csc(qp.P).data.copy(), G.data.copy()
        self._qp = qp
        self._setup_time_s = time.perf_counter() - t0

    def update(self, qp: QP) -> None:
        """New values with the setup's pattern (P and G are passed only when they changed)."""
        if self._solver is None or self._patterns is None:
            self.setup(qp)
            return
        P, A, G = _csc(qp.P), _csc(qp.A), _csc(qp.G)
        same = all(_same_pattern(m, p) for m, p in zip((P, A, G), self._patterns))
        same = same and qp.n_eq == self._qp.n_eq and qp.n_ineq == self._qp.n_ineq
        if not same:
            self.setup(qp)
            return
        kwargs = {"c": qp.q, "A": A, "b": qp.b, "h_u": qp.h, "x_l": qp.lb, "x_u": qp.ub}
        if not np.array_equal(P.data, self._P_data):
            kwargs["P"] = sp.triu(P, format="csc")
            self._P_data = P.data.copy()
        if not np.array_equal(G.data, self._G_data):
            kwargs["G"] = G
            self._G_data = G.data.copy()
        try:
            self._solver.update(**kwargs)
        except (ValueError, RuntimeError) as exc:
            raise SolverError(f"PIQP update failed on QP {qp.name!r}: {exc}") from exc
        self._qp = qp

    def warm_start(self, x: np.ndarray, y_eq: np.ndarray | None = None,
                   y_ineq: np.ndarray | None = None) -> None:
        """Ignored: an interior-point method starts from its own central point."""

    def solve(self, trace: tuple[str, ...] = ()) -> SolverResult:
        if self._solver is None or self._qp is None:
            raise SolverError("PIQP solve called before setup")
        if trace:
            raise SolverError(f"PIQP records no per-iteration trace (asked for {list(trace)})")
        qp = self._qp
        t0 = time.perf_counter()
        try:
            piqp_status = self._solver.solve()
        except Exception as exc:  # the backend failing is data for the loop, not a crash
            return failed_result(qp, f"PIQP raised: {exc}", time.perf_counter() - t0)
        wall_s = time.perf_counter() - t0
        status = _STATUS.get(piqp_status, SolveStatus.FAILED)
        r = self._solver.result
        x = np.array(r.x, dtype=float)
        extras = {"piqp_status": str(piqp_status), "setup_time_s": self._setup_time_s,
                  "warm_start_used": False}
        if not (status.usable and np.all(np.isfinite(x))):
            return SolverResult(x=np.full(qp.n_variables, np.nan), status=status,
                                iterations=int(r.info.iter), solve_time_s=wall_s,
                                primal_residual=float("nan"), dual_residual=float("nan"),
                                objective=float("nan"), extras=extras)
        y_eq = np.array(r.y, dtype=float)
        y_ineq = np.array(r.z_u, dtype=float) - np.array(r.z_l, dtype=float)
        y_bound = np.array(r.z_bu, dtype=float) - np.array(r.z_bl, dtype=float)
        return SolverResult(
            x=x, status=status, iterations=int(r.info.iter), solve_time_s=wall_s,
            primal_residual=qp.primal_residual(x),
            dual_residual=dual_residual(qp, x, y_eq, y_ineq, y_bound),
            objective=qp.objective(x), y_eq=y_eq, y_ineq=y_ineq,
            extras={**extras, "y_bound": y_bound},
        )
