"""OSQP behind the shared QPSolver verbs, set up once and updated in place each tick."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
import osqp

from qp.exceptions import QPFormatError, SolverError
from qp.osqp.stacking import StackedQP
from qp.problem import QP
from qp.protocol import SolverCapabilities
from qp.result import SolverResult, SolveStatus, failed_result

_STATUS = {
    osqp.SolverStatus.OSQP_SOLVED: SolveStatus.SOLVED,
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: SolveStatus.SOLVED_INACCURATE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: SolveStatus.MAX_ITERATIONS,
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED: SolveStatus.MAX_ITERATIONS,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE: SolveStatus.PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE: SolveStatus.DUAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_NON_CVX: SolveStatus.NUMERICAL_ERROR,
}


# OSQP's defaults of sigma and eps_dual_inf, which the settings leave at OSQP's default
OSQP_DEFAULT_SIGMA = 1e-6
OSQP_DEFAULT_EPS_DUAL_INF = 1e-4
# OSQP picks the first installed of its cuda, mkl and builtin algebras; naming builtin (QDLDL)
# keeps the solver the settings were measured with (docs/osqp-settings.md) if another is installed
OSQP_ALGEBRA = "builtin"
# What the adapter calls on the workspace object behind osqp's Python wrapper (osqp>=1.1.3),
# skipping the wrapper's per-call constant lookups and info copies (docs/osqp-settings.md)
WORKSPACE_CALLS = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")


@dataclass(frozen=True)
class OsqpSettings:
    """OSQP settings we set explicitly (the rest keep OSQP's defaults).

    The defaults are the control loop's; why each: docs/osqp-settings.md. `scaling` is the
    number of Ruiz passes the adapter computes once at setup (`qp.osqp.stacking`; OSQP's own
    scaling is off); with `polishing` the cost scale goes into the data rather than into rho
    and sigma, so that OSQP's polish sees its duals in its own units.
    """

    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    max_iter: int = 25
    polishing: bool = False
    warm_starting: bool = True
    adaptive_rho: bool = False
    scaling: int = 10
    rho: float = 0.003
    check_termination: int = 10

    def __post_init__(self) -> None:
        if self.eps_abs < 0 or self.eps_rel < 0:
            raise SolverError(f"OSQP tolerances must be >= 0 (eps_abs={self.eps_abs}, eps_rel={self.eps_rel})")
        if self.eps_abs == 0 and self.eps_rel == 0:  # OSQP's own check, before its C error line
            raise SolverError("OSQP tolerances eps_abs and eps_rel cannot both be 0")
        if self.max_iter < 1:
            raise SolverError(f"OSQP max_iter must be >= 1, got {self.max_iter}")
        if self.rho <= 0:
            raise SolverError(f"OSQP rho must be > 0, got {self.rho}")
        if self.check_termination < 0:
            raise SolverError(f"OSQP check_termination must be >= 0, got {self.check_termination}")
        if self.scaling < 0:
            raise SolverError(f"OSQP scaling must be >= 0, got {self.scaling}")

    @classmethod
    def reference(cls) -> OsqpSettings:
        """Tight tolerances with polishing and adaptive rho: the high-accuracy shadow solve."""
        return cls(eps_abs=1e-9, eps_rel=1e-9, max_iter=200000, polishing=True, adaptive_rho=True,
                   rho=0.1)


class OsqpSolver:
    """Workspace: `setup` factorises once; `update` swaps values with the same sparsity."""

    name = "osqp"
    capabilities = SolverCapabilities()

    def __init__(self, settings: OsqpSettings | None = None) -> None:
        self.settings = settings or OsqpSettings()
        self._stacked: StackedQP | None = None
        self._qp: QP | None = None
        self._setup_time_s = 0.0
        self._workspace: object | None = None  # the object behind osqp's wrapper (WORKSPACE_CALLS)
        self._infinity = 0.0  # OSQP_INFTY: the wrapper clips the bounds to it, so does the adapter

    def _osqp_kwargs(self, stacked: StackedQP) -> dict:
        """OSQP's settings: its own scaling off (the adapter's replaces it), and the part of the
        cost scale c the data does not carry entering as rho / c and sigma / c (the same ADMM
        iterates as OSQP's scaled cost c P, c q; `qp.osqp.stacking`)."""
        s = asdict(self.settings)
        penalty_scale = stacked.cost_scale / stacked.objective_scale
        s["scaling"] = 0
        s["rho"] = s["rho"] / penalty_scale
        s["sigma"] = OSQP_DEFAULT_SIGMA / penalty_scale
        # OSQP's dual-infeasibility test compares P dx and q'dx with eps_dual_inf in its own cost
        # units: data that carries c is c times smaller, so the tolerance scales with it (OSQP's
        # own scaling divides c out instead); otherwise a small c makes any direction a
        # certificate
        s["eps_dual_inf"] = OSQP_DEFAULT_EPS_DUAL_INF * stacked.objective_scale
        return {**s, "verbose": False}

    def setup(self, qp: QP) -> None:
        t0 = time.perf_counter()
        self._workspace = None  # a failed set-up must not leave the previous workspace in use
        try:
            st = StackedQP.from_qp(qp, variable_scale=qp.variable_scale(),
                                   ruiz_iterations=self.settings.scaling,
                                   cost_scale_in_data=self.settings.polishing)
        except (QPFormatError, SolverError) as exc:
            raise SolverError(f"OSQP setup failed on QP {qp.name!r}: {exc}") from exc
        self._stacked = st
        solver = osqp.OSQP(algebra=OSQP_ALGEBRA)
        try:
            solver.setup(st.P_upper, st.q, st.C, st.l, st.u, **self._osqp_kwargs(st))
        except (ValueError, osqp.OSQPException) as exc:
            raise SolverError(f"OSQP setup failed on QP {qp.name!r}: {exc}") from exc
        workspace = getattr(solver, "_solver", None)
        missing = [name for name in WORKSPACE_CALLS if not hasattr(workspace, name)]
        if missing:
            raise SolverError(f"osqp {osqp.__version__}: its workspace object lacks {missing}; "
                              f"the adapter needs osqp>=1.1.3")
        self._qp = qp
        self._workspace = workspace
        self._infinity = float(solver.constant("OSQP_INFTY"))
        self._setup_time_s = time.perf_counter() - t0

    def update(self, qp: QP) -> None:
        if self._workspace is None or self._stacked is None:
            self.setup(qp)
            return
        st = self._stacked
        st.load(qp)
        px = st.P_upper.data if st.P_changed else None  # unchanged: one refactorisation for A
        # what osqp's wrapper calls, with its clipping of the bounds
        inf = self._infinity
        self._workspace.update_data_vec(q=st.q, l=np.maximum(st.l, -inf), u=np.minimum(st.u, inf))
        self._workspace.update_data_mat(P_x=px, P_i=None, A_x=st.C.data, A_i=None)
        self._qp = qp

    def warm_start(self, x: np.ndarray, y_eq: np.ndarray | None = None,
                   y_ineq: np.ndarray | None = None) -> None:
        """Primal starting point in the QP's units; call after setup/update. OSQP keeps its own y
        from the previous solve (it does not ask for duals: `capabilities.dual_warm_start`).

        Raises:
            SolverError: before setup, an x of the wrong size, or duals.
        """
        if self._workspace is None or self._stacked is None or self._qp is None:
            raise SolverError("OSQP warm_start called before setup")
        if y_eq is not None or y_ineq is not None:
            raise SolverError("OSQP takes no dual warm start (capabilities.dual_warm_start is "
                              "False: it keeps its own duals between solves)")
        x = np.asarray(x, dtype=float).ravel()
        if x.shape != (self._qp.n_variables,):
            raise SolverError(f"warm start x has {x.shape[0]} entries, expected {self._qp.n_variables}")
        self._workspace.warm_start(self._stacked.x_to_solver(x), None)

    def solve(self, trace: tuple[str, ...] = ()) -> SolverResult:
        if self._workspace is None or self._qp is None or self._stacked is None:
            raise SolverError("OSQP solve called before setup")
        if trace:
            raise SolverError(f"OSQP records no per-iteration trace (asked for {list(trace)})")
        qp = self._qp
        t0 = time.perf_counter()
        try:
            self._workspace.solve()
            info, solution = self._workspace.info, self._workspace.solution
            x_raw, y_raw = solution.x, solution.y
        except Exception as exc:  # the backend failing is data for the loop, not a crash
            return failed_result(qp, f"OSQP raised: {exc}", time.perf_counter() - t0)
        wall_s = time.perf_counter() - t0
        status = _STATUS.get(osqp.SolverStatus(info.status_val), SolveStatus.FAILED)
        x_s = np.array(x_raw, dtype=float)
        x = self._stacked.x_from_solver(x_s)
        if not np.all(np.isfinite(x)) or status in (SolveStatus.PRIMAL_INFEASIBLE,
                                                   SolveStatus.DUAL_INFEASIBLE):
            return SolverResult(
                x=np.full(qp.n_variables, np.nan), status=status, iterations=int(info.iter),
                solve_time_s=wall_s, primal_residual=float("nan"), dual_residual=float("nan"),
                objective=float("nan"), extras={"osqp_status": info.status},
            )
        y_s = np.array(y_raw, dtype=float)
        y = self._stacked.y_from_solver(y_s)
        y_eq, y_ineq, y_bound = self._stacked.split_duals(y, qp)
        primal, dual, objective = self._stacked.solution_residuals(x_s, y_s, qp)
        return SolverResult(
            x=x,
            status=status,
            iterations=int(info.iter),
            solve_time_s=wall_s,
            primal_residual=primal,
            dual_residual=dual,
            objective=objective,
            y_eq=y_eq,
            y_ineq=y_ineq,
            extras={"osqp_status": info.status, "osqp_solve_time_s": info.solve_time,
                    "setup_time_s": self._setup_time_s, "y_stacked": y, "y_bound": y_bound},
        )
