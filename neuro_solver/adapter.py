"""PIPG workspaces behind the shared QPSolver verbs: the Loihi 2 emulator and textbook PIPG.

`NeuroSolver` runs the emulator (`precision="fixed"`: the chip's integer arithmetic, bit-exact
against the published hardware run; `"float"`: its float64 twin). `TextbookPipgSolver` runs the
plain float algorithm. Both precondition on the host exactly as lava-optimization does, solve a
fixed budget, and report residuals in the QP's own units. The status comes from the final state
(`neuro_solver.termination`): SOLVED within tolerance, MAX_ITERATIONS when the budget ran out
above it, PRIMAL_INFEASIBLE when the dual increment certifies infeasibility, OUT_OF_RANGE when
a fixed-point run left the chip's 24-bit range.

Extensions NOT on Intel's chip (inequality rows G z <= h as ReLU constraint neurons, variable
bounds as a clip in the variable neurons) are used automatically when the QP has them, and are
listed in `result.extras["extensions_used"]`; `extras["faithful_to_loihi"]` is True only for a
fixed-precision run with neither extension, the hardware warm-start quirk kept, and nothing out
of the chip's range.

Numerical trouble in `solve` never raises: it returns a status (NUMERICAL_ERROR, FAILED).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from neuro_solver.condensing import Condensing, StageStructure
from neuro_solver.curvature import (
    CurvatureBounds,
    estimate_curvature,
    quantised_step_sizes,
    theory_step_sizes,
)
from neuro_solver.deadband import Deadband, deadband_by_stage, hold_within_deadband
from neuro_solver.engine import FixedPointEngine, FloatEngine
from neuro_solver.exceptions import (
    CondensingError,
    NeuroSolverError,
    PreconditioningError,
    QuantisationError,
)
from neuro_solver.interleaving import NeuronOrder, stage_interleaved_order
from neuro_solver.network import Network
from neuro_solver.preconditioning import PreconditionedProblem, Preconditioner
from neuro_solver.quantisation import (
    QuantisedProblem,
    RowGroups,
    quantise_problem,
    quantise_state,
    weight_row_groups,
)
from neuro_solver.settings import NeuroSettings, StepSize, TextbookPipgSettings
from neuro_solver.termination import (
    SOLVED_TOLERANCE,
    certifies_infeasibility,
    range_problems,
    unbounded_direction,
)
from neuro_solver.textbook import run_textbook_pipg, step_size_sequences
from neuro_solver.upload import UploadCount, UploadFormat, count_upload
from qp.problem import HORIZON_KEY, QP
from qp.protocol import SolverCapabilities
from qp.residuals import dual_residuals, stationarity, stationarity_terms
from qp.result import SolverResult, SolveStatus, failed_result

# A fixed-point state beyond this is meaningless (int64 arithmetic about to wrap).
_FIXED_GARBAGE = 2.0**53
# Per-iteration quantities `NeuroSolver.solve(trace=...)` records: the variables in the QP's
# units, the variable neurons' raw states, and the constraint neurons' w and gamma.
TRACE_QUANTITIES: tuple[str, ...] = ("x", "x_internal", "w", "gamma")


def extensions_used(qp: QP) -> list[str]:
    """Which non-Intel extensions a QP needs: "inequality_rows", "variable_bounds"."""
    used = []
    if qp.n_ineq:
        used.append("inequality_rows")
    if np.any(np.isfinite(qp.lb)) or np.any(np.isfinite(qp.ub)):
        used.append("variable_bounds")
    return used


def bound_duals(qp: QP, x: np.ndarray, y_eq: np.ndarray, y_ineq: np.ndarray,
                at_lower: np.ndarray, at_upper: np.ndarray) -> np.ndarray:
    """Bound multipliers that absorb the stationarity residual where a bound is active."""
    return bound_duals_from(stationarity(stationarity_terms(qp, x, y_eq, y_ineq)), at_lower,
                            at_upper)


def bound_duals_from(r: np.ndarray, at_lower: np.ndarray, at_upper: np.ndarray) -> np.ndarray:
    """`bound_duals` from the stationarity residual r = P x + q + A'y_eq + G'y_ineq."""
    y = np.zeros(r.shape[0])
    lower = at_lower & (r > 0)
    upper = at_upper & (r < 0)
    y[lower] = -r[lower]
    y[upper] = -r[upper]
    return y


class _PipgWorkspace:
    """Set-up, update and warm-start bookkeeping shared by both PIPG solvers."""

    name = "pipg-base"

    def __init__(self) -> None:
        self._qp: QP | None = None  # the QP as given
        self._inner: QP | None = None  # the QP the network solves (condensed, or the same)
        self._condensing: Condensing | None = None
        self._preconditioner: Preconditioner | None = None
        self._pre: PreconditionedProblem | None = None
        self._deferred_error: str | None = None
        self._warm: tuple | None = None  # (x, y_eq, y_ineq) from warm_start, original units
        self._previous: tuple | None = None  # the same from the last solve
        self._setup_time_s = 0.0
        self._update_time_s = 0.0
        self._host_time_s = 0.0  # the last setup's or update's: the host's work for this QP
        self.curvature: CurvatureBounds | None = None

    # hooks
    def _preconditioner_for(self, qp: QP) -> Preconditioner:  # pragma: no cover - abstract
        raise NotImplementedError

    def _preconditioned(self, qp: QP, first: bool) -> PreconditionedProblem:
        assert self._preconditioner is not None  # internal invariant
        return self._preconditioner.apply(qp)

    def _load(self, first: bool) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _condensing_for(self, qp: QP) -> Condensing | None:
        """The host's condensing of the QP family, or None to solve it as given."""
        return None

    def setup(self, qp: QP) -> None:
        """Fix the sparsity pattern, precondition, choose step sizes and build the network.

        Raises:
            NeuroSolverError: zero rows (Ruiz), non-finite matrices, or bad settings.
        """
        t0 = time.perf_counter()
        self._condensing = self._condensing_for(qp)
        inner = qp if self._condensing is None else self._condensing.reduce(qp)
        self._preconditioner = self._preconditioner_for(inner)
        self._pre = self._preconditioned(inner, first=True)
        self._qp, self._inner = qp, inner
        self._deferred_error = None
        self._previous = None
        self._load(first=True)
        self._setup_time_s = self._host_time_s = time.perf_counter() - t0

    def update(self, qp: QP) -> None:
        """New values with the setup's sparsity: re-run Ruiz and quantisation, keep structure.

        Numerical trouble (e.g. a row that became zero) is deferred: the next `solve` returns a
        FAILED status naming it.

        Raises:
            SparsityPatternError: the sparsity pattern changed (call setup again).
        """
        if self._preconditioner is None:
            self.setup(qp)
            return
        t0 = time.perf_counter()
        self._qp = qp
        try:
            inner = qp if self._condensing is None else self._condensing.reduce(qp)
            self._inner = inner
            self._pre = self._preconditioned(inner, first=False)
            self._load(first=False)
            self._deferred_error = None
        except (PreconditioningError, QuantisationError, CondensingError) as exc:
            self._deferred_error = str(exc)
        self._update_time_s = self._host_time_s = time.perf_counter() - t0

    def warm_start(self, x: np.ndarray, y_eq: np.ndarray | None = None,
                   y_ineq: np.ndarray | None = None) -> None:
        """Start the next solve from x (original units) and, when given, the duals.

        x maps to x_s = 2**s x / D (rounded to integers in fixed precision). Duals map to the
        constraint neurons' integral state w = 2**s y / E (F for inequality rows, clipped at 0);
        the tutorial starts w at zero, so dual warm starts are our addition. In fixed precision
        the hardware warm-start quirk (first products Q 0 and A 0) still applies unless
        `correct_warm_start_quirk` is set; it costs most of a primal-only warm start's benefit.

        Raises:
            NeuroSolverError: called before setup, or a vector has the wrong shape.
        """
        if self._qp is None:
            raise NeuroSolverError(f"{self.name} warm_start called before setup")
        qp = self._qp

        def check(v: np.ndarray | None, size: int, name: str) -> np.ndarray | None:
            if v is None:
                return None
            v = np.asarray(v, dtype=float).ravel()
            if v.shape != (size,):
                raise NeuroSolverError(
                    f"{self.name} warm_start: {name} has shape {v.shape}, expected ({size},)")
            return np.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0)

        self._warm = (check(x, qp.n_variables, "x"), check(y_eq, qp.n_eq, "y_eq"),
                      check(y_ineq, qp.n_ineq, "y_ineq"))

    def _initial_point(self, mode: str) -> tuple | None:
        """(x, y_eq, y_ineq) in original units of the QP the network solves (the condensed one
        when condensing) for this solve, or None for a zero start."""
        point = None
        if mode in ("warm", "previous") and self._warm is not None:
            point = self._warm
        elif mode == "previous" and self._previous is not None:
            point = self._previous
        self._warm = None
        if point is None or self._condensing is None:
            return point
        c = self._condensing
        return (None if point[0] is None else c.restrict(point[0]),
                None if point[1] is None else c.restrict_duals(point[1]), point[2])

    def _internal_duals(self, point: tuple | None) -> np.ndarray | None:
        """Constraint-neuron start state w = 2**s [y_eq / E; y_ineq / F] (float)."""
        if point is None or (point[1] is None and point[2] is None):
            return None
        pre = self._pre
        assert pre is not None  # internal invariant
        y_eq = np.zeros(pre.n_eq) if point[1] is None else point[1]
        y_in = np.zeros(pre.n_ineq) if point[2] is None else np.maximum(point[2], 0.0)
        return pre.scale * np.concatenate([y_eq / pre.E, y_in / pre.F])

    def _result(self, qp: QP, pre: PreconditionedProblem, x_internal: np.ndarray,
                gamma: np.ndarray, dual_growth: np.ndarray, at_lower: np.ndarray,
                at_upper: np.ndarray, iterations: int, wall_s: float, extras: dict[str, Any],
                counters: dict[str, Any] | None = None,
                out_of_range: list[str] | None = None,
                x_start: np.ndarray | None = None) -> SolverResult:
        """The result of a run from its final states (internal units): x, the constraint
        neurons' output gamma, and the growth of their integral w over the run."""
        x = pre.to_original(x_internal)
        m_eq = pre.n_eq
        y_eq, y_ineq = pre.duals_to_original(gamma[:m_eq], gamma[m_eq:])
        if self._condensing is not None and np.all(np.isfinite(x)):
            x = self._condensing.expand(x)
            y_eq = self._condensing.expand_duals(x, y_eq)
        elif self._condensing is not None:
            x = np.full(qp.n_variables, np.nan)
        extras = {**extras, "setup_time_s": self._setup_time_s,
                  "update_time_s": self._update_time_s,
                  "out_of_range": list(out_of_range or [])}
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(gamma))):
            return SolverResult(
                x=np.full(qp.n_variables, np.nan),
                status=SolveStatus.OUT_OF_RANGE if out_of_range else SolveStatus.NUMERICAL_ERROR,
                iterations=iterations, solve_time_s=wall_s, primal_residual=float("nan"),
                dual_residual=float("nan"), objective=float("nan"), counters=counters or {},
                extras=extras)
        self._previous = (x.copy(), y_eq.copy(), y_ineq.copy())
        terms = stationarity_terms(qp, x, y_eq, y_ineq)  # each product once per solve
        y_bound = bound_duals_from(stationarity(terms), at_lower, at_upper)
        Ax = pre.A_pattern.matvec(pre.A, x_internal)
        extras["constraint_violation_pre"] = float(np.linalg.norm(Ax - pre.k))
        primal, rel_primal = qp.primal_residuals(x)
        dual, rel_dual = dual_residuals(terms, y_bound)
        infeasible, radius = certifies_infeasibility(pre, dual_growth, x_internal)
        if x_start is None:
            start = np.zeros(qp.n_variables)
        else:  # the start in the given QP's variables (through the condensing's expansion)
            start = pre.to_original(x_start)
            start = start if self._condensing is None else self._condensing.expand(start)
        unbounded = unbounded_direction(qp, x - start, start, stationarity(terms) + y_bound)
        extras.update({"relative_primal_residual": rel_primal, "relative_dual_residual": rel_dual,
                       "tolerance": SOLVED_TOLERANCE, "infeasibility_radius": radius})
        if out_of_range:
            status = SolveStatus.OUT_OF_RANGE
        elif infeasible and rel_primal > SOLVED_TOLERANCE:
            status = SolveStatus.PRIMAL_INFEASIBLE
        elif unbounded is not None:
            status = SolveStatus.DUAL_INFEASIBLE
            extras["dual_infeasibility_certificate"] = unbounded
        elif rel_primal <= SOLVED_TOLERANCE and rel_dual <= SOLVED_TOLERANCE:
            status = SolveStatus.SOLVED
        else:
            status = SolveStatus.MAX_ITERATIONS
        return SolverResult(
            x=x, status=status, iterations=iterations, solve_time_s=wall_s,
            primal_residual=primal, dual_residual=dual,
            objective=qp.objective(x), y_eq=y_eq, y_ineq=y_ineq, counters=counters or {},
            extras=extras)


class NeuroSolver(_PipgWorkspace):
    """The Loihi 2 PIPG emulator as a QPSolver workspace.

    Args:
        settings: `NeuroSettings`; default: fixed precision, 300 iterations (600 timesteps),
            automatic step sizes, s = 0, hardware warm-start quirk kept.
    """

    name = "neuro"

    @property
    def capabilities(self) -> SolverCapabilities:
        """A per-iteration trace of `TRACE_QUANTITIES`; event counters when
        `settings.implementation.count_events`; the previous duals asked for in `warm_start` when
        `settings.host.dual_warm_start`."""
        return SolverCapabilities(dual_warm_start=self.settings.host.dual_warm_start,
                                  iteration_trace=TRACE_QUANTITIES,
                                  event_counters=self.settings.implementation.count_events)

    @property
    def engine(self) -> FixedPointEngine | FloatEngine | None:
        """The timestep engine of the current set-up (None before `setup`): benchmarks time
        its loop alone."""
        return self._engine

    def __init__(self, settings: NeuroSettings | None = None) -> None:
        super().__init__()
        self.settings = settings or NeuroSettings()
        self.alpha: StepSize | float | None = None
        self.beta: StepSize | float | None = None
        self.network: Network | None = None
        self._engine: FixedPointEngine | FloatEngine | None = None
        self._vector_overflow: tuple[str, ...] = ()
        self.quantised: QuantisedProblem | None = None  # the network the chip holds
        self.upload: UploadCount | None = None  # the writes of the last load (fixed point)
        self.weights_refreshed = True
        self._refresh_pre: PreconditionedProblem | None = None
        self._since_refresh = 0
        self._row_groups: RowGroups | None = None
        self._deadband: Deadband = 0
        self._neuron_order: NeuronOrder | None = None

    def _condensing_for(self, qp: QP) -> Condensing | None:
        stages = self.settings.host.condensing_stages
        return Condensing(qp, stages) if stages else None

    def _preconditioner_for(self, qp: QP) -> Preconditioner:
        h = self.settings.host
        return replace(Preconditioner.for_qp(qp, h.ruiz_iterations, h.scale_exponent,
                                             h.equilibrate_A_after_D, h.preconditioner),
                       powers_of_two=h.power_of_two_scaling)

    def _choose_steps(self) -> None:
        a, choice = self.settings.algorithm, self.settings.host.step_choice
        pre = self._pre
        assert pre is not None  # internal invariant: set by setup/update before _load
        alpha, beta = a.alpha, a.beta
        if alpha is None or beta is None:
            H = sp.vstack([pre.A_matrix(), pre.G_matrix()], format="csr")
            self.curvature = estimate_curvature(pre.Q_matrix(), H, choice)
            auto_alpha, auto_beta = quantised_step_sizes(self.curvature, choice,
                                                         a.alpha_schedule, a.beta_schedule,
                                                         a.iterations)
            alpha = auto_alpha if alpha is None else alpha
            beta = auto_beta if beta is None else beta
        if a.precision == "float":
            alpha = alpha.value if isinstance(alpha, StepSize) else float(alpha)
            beta = beta.value if isinstance(beta, StepSize) else float(beta)
        self.alpha, self.beta = alpha, beta

    def _preconditioned(self, qp: QP, first: bool) -> PreconditionedProblem:
        """This tick's preconditioned problem. With `hold_scaling` the first QP's Ruiz factors
        serve every later one; with `weight_refresh_ticks` K > 1 the weights are the last
        refresh's (their factors too, so weights and biases stay consistent) except every K-th
        update. (A contact-switch trigger would refresh every tick: as the horizon moves one
        stage a tick, some stage changes contact almost every tick; docs/chip-in-the-loop.md.)"""
        h = self.settings.host
        pre_of = self._preconditioner
        assert pre_of is not None  # internal invariant
        if first:
            self._refresh_pre, self._since_refresh = None, 0
        held = self._refresh_pre
        refresh = held is None or self._since_refresh + 1 >= h.weight_refresh_ticks
        factors = None if held is None else (held.D, held.E, held.F)
        if refresh:
            pre = pre_of.apply(qp, factors if h.hold_scaling else None)
            self._refresh_pre, self._since_refresh = pre, 0
            self.weights_refreshed = True
            return pre
        self._since_refresh += 1
        self.weights_refreshed = False
        return replace(pre_of.apply(qp, factors), Q=held.Q, A=held.A, G=held.G)

    def _load(self, first: bool) -> None:
        a, h, o = self.settings.algorithm, self.settings.host, self.settings.chip_options
        fixed = a.precision == "fixed"
        pre = self._pre
        assert pre is not None  # internal invariant
        if first or h.retune_on_update:
            self._choose_steps()
        if first:
            self._row_groups = None
            if fixed and o.weight_exponents != "matrix":
                qp = self._inner
                assert qp is not None  # internal invariant
                self._row_groups = weight_row_groups(pre, o.weight_exponents, qp.eq_blocks,
                                                     qp.ineq_blocks)
            groups = (None if self._row_groups is None
                      else tuple(g for g, _ in self._row_groups))
            self.network = Network.empty_for(pre, np.int64 if fixed else np.float64,
                                             o.weight_synapses if fixed else 1, groups)
            self._neuron_order = self._kernel_order(self.network)
        net = self.network
        assert net is not None  # internal invariant
        if fixed:
            if first:
                self._deadband = self._weight_deadband()
            before = None if first else self.quantised
            quant = hold_within_deadband(
                before,
                quantise_problem(pre, h.weight_rounding, o.weight_synapses, self._row_groups),
                self._deadband)
            net.load_fixed(quant, pre.has_bounds)
            self.upload = None if quant.layered else count_upload(before, quant)
            self.quantised = quant
            self._vector_overflow = quant.vector_overflow
        else:
            net.load_float(pre)
            self._vector_overflow = ()
        if first or h.retune_on_update:
            count = self.settings.implementation.count_events
            if fixed:
                self._engine = FixedPointEngine(
                    net, self.alpha, self.beta, a.alpha_schedule, a.beta_schedule,
                    count_events=count, correct_warm_start_quirk=a.correct_warm_start_quirk,
                    sigma_delta=o.sigma_delta, neuron_order=self._neuron_order)
            else:
                self._engine = FloatEngine(net, self.alpha, self.beta, a.alpha_schedule,
                                           a.beta_schedule, count_events=count,
                                           correct_warm_start_quirk=a.correct_warm_start_quirk)

    def _weight_deadband(self) -> Deadband:
        """The dead-band of every stored weight: `cost_deadband_lsb` on Q (when set),
        `weight_deadband_lsb` elsewhere, 0 on the variables of the first `deadband_exact_stages`
        stages (their stage through the condensing's map).

        Raises:
            NeuroSolverError: exact stages asked for on a QP that declares no stages.
        """
        h, pre, qp = self.settings.host, self._pre, self._qp
        assert pre is not None and qp is not None  # internal invariant
        cost = h.weight_deadband_lsb if h.cost_deadband_lsb is None else h.cost_deadband_lsb
        if not h.deadband_exact_stages:
            return (cost, h.weight_deadband_lsb, h.weight_deadband_lsb)
        try:
            structure = StageStructure.of(qp)
        except CondensingError as exc:
            raise NeuroSolverError(f"deadband_exact_stages={h.deadband_exact_stages} needs a QP "
                                   f"that declares its stages: {exc}") from exc
        columns = (np.arange(qp.n_variables) if self._condensing is None
                   else self._condensing.free)
        stage = structure.stage_of(columns)
        return deadband_by_stage(tuple(stage[p.indices] for p in (
            pre.Q_pattern, pre.A_pattern, pre.G_pattern)), cost, h.weight_deadband_lsb,
            h.deadband_exact_stages)

    @property
    def kernel_layout(self) -> str:
        """The kernel's memory layout for the QP set up: "interleaved" (stage blocks numbered
        position-major) or "stored" (the QP's order: the float twin, or no declared horizon)."""
        return "stored" if self._neuron_order is None else "interleaved"

    def _kernel_order(self, net: Network) -> NeuronOrder | None:
        """The fixed-point kernel's stage-interleaved neuron order, when the QP declares a horizon
        whose row blocks match the network (the float twin keeps the stored order)."""
        qp = self._inner
        assert qp is not None  # internal invariant
        horizon = qp.metadata.get(HORIZON_KEY)
        if (self.settings.algorithm.precision != "fixed" or not isinstance(horizon, (int, np.integer))
                or (net.m_eq, net.m_in) != (qp.n_eq, qp.n_ineq)):
            return None
        return stage_interleaved_order(net.W_x, net.n, net.m_eq, net.m_in, int(horizon),
                                       qp.eq_blocks, qp.ineq_blocks)

    def _step_report(self) -> dict[str, Any]:
        def one(step: StepSize | float | None) -> Any:
            if isinstance(step, StepSize):
                return {"mantissa": step.mantissa, "exponent": step.exponent, "value": step.value}
            return step
        out: dict[str, Any] = {"alpha": one(self.alpha), "beta": one(self.beta)}
        if self.curvature is not None:
            c = self.curvature
            out["curvature"] = {"mu": c.mu, "lambda": c.lam, "sigma": c.sigma,
                                "mu_estimate": c.mu_estimate,
                                "theory_alpha_beta": list(theory_step_sizes(c))}
        return out

    def solve(self, trace: tuple[str, ...] = ()) -> SolverResult:
        """Run the fixed budget of 2 * iterations timesteps. Never raises for numerical trouble.

        Args:
            trace: quantities of `TRACE_QUANTITIES` to record after every iteration, returned in
                `result.trace` as (iterations, size) arrays; recording copies each state, so
                leave it empty for timing.

        Raises:
            NeuroSolverError: called before setup, or an unknown trace quantity.
        """
        if self._qp is None or self._engine is None or self._pre is None or self.network is None:
            raise NeuroSolverError("neuro solve called before setup")
        unknown = sorted(set(trace) - set(TRACE_QUANTITIES))
        if unknown:
            raise NeuroSolverError(f"neuro cannot trace {unknown}; it traces {TRACE_QUANTITIES}")
        recorded: dict[str, list[np.ndarray]] = {name: [] for name in trace}

        def record(j: int, x: np.ndarray, w: np.ndarray, gamma: np.ndarray) -> None:
            for name, value in (("x", x), ("x_internal", x), ("w", w), ("gamma", gamma)):
                if name in recorded:
                    recorded[name].append(value.copy())
        qp, pre, s = self._qp, self._pre, self.settings
        a = s.algorithm
        fixed = a.precision == "fixed"
        if self._deferred_error is not None:
            return failed_result(qp, self._deferred_error)
        t0 = time.perf_counter()
        try:
            point = self._initial_point(a.initial_state)
            n = pre.n_variables
            w0 = self._internal_duals(point)
            if point is None or point[0] is None:
                x0 = np.zeros(n, dtype=self._engine.dtype)
            elif fixed:
                x0 = quantise_state(pre.to_internal(point[0]))
            else:
                x0 = pre.to_internal(point[0])
            if w0 is not None and fixed:
                w0 = quantise_state(w0)
            w_start = np.zeros(self.network.m_eq + self.network.m_in) if w0 is None else w0
            with np.errstate(all="ignore"):
                run = self._engine.run(x0, a.iterations, w0, record if trace else None)
        # numerical trouble is data for the loop, not a crash
        except Exception as exc:  # noqa: BLE001
            return failed_result(qp, f"neuro emulator raised: {exc!r}", time.perf_counter() - t0)
        wall_s = time.perf_counter() - t0
        run.counters.vector_overflow = self._vector_overflow
        net = self.network
        x_int = run.x
        if fixed and np.max(np.abs(x_int), initial=0) > _FIXED_GARBAGE:
            x_int = np.full(n, np.nan)
        used = extensions_used(qp)
        counter_dict = run.counters.as_dict()
        beyond = (range_problems(pre, (run.x, run.w, run.gamma), counter_dict, self.alpha,
                                 self.beta, a.beta_schedule, a.iterations) if fixed else [])
        extras: dict[str, Any] = {
            "precision": a.precision, "timesteps": 2 * run.iterations,
            "kernel_layout": self.kernel_layout,
            "extensions_used": used,
            "faithful_to_loihi": (fixed and not used and not a.correct_warm_start_quirk
                                  and not beyond and not self._vector_overflow
                                  and s.chip_options.published),
            "option_labels": s.option_labels(used),
            "warm_start_quirk_corrected": a.correct_warm_start_quirk,
            "scale_exponent": s.host.scale_exponent,
            "network_size": net.size.as_dict(),
            "x_internal": np.array(run.x),
            "host_update_s": self._host_time_s,
            "weights_refreshed": self.weights_refreshed,
            "upload": (None if self.upload is None else
                       {"synapses": self.upload.synapses, "biases": self.upload.biases,
                        "exponents": self.upload.exponents,
                        "bytes": UploadFormat().upload_bytes(self.upload),
                        "full_bytes": UploadFormat().upload_bytes(self.upload.full),
                        "readout_bytes": UploadFormat().readout_bytes(n)}),
            **self._step_report(),
        }
        at_lower = run.x <= net.lb if net.has_bounds else np.zeros(qp.n_variables, dtype=bool)
        at_upper = run.x >= net.ub if net.has_bounds else np.zeros(qp.n_variables, dtype=bool)
        traced = {name: np.array(rows) for name, rows in recorded.items()}
        if "x" in traced:
            traced["x"] = pre.to_original(traced["x"])
            if self._condensing is not None:
                traced["x"] = self._condensing.expand(traced["x"])
        growth = np.asarray(run.w, dtype=float) - np.asarray(w_start, dtype=float)
        result = self._result(qp, pre, x_int, run.gamma, growth, at_lower, at_upper,
                              run.iterations, wall_s, extras,
                              counter_dict if s.implementation.count_events else {}, beyond,
                              x_start=np.asarray(x0, dtype=float))
        return replace(result, trace=traced) if traced else result


class TextbookPipgSolver(_PipgWorkspace):
    """Textbook float PIPG (Yu, Elango, Acikmese) behind the same verbs, for reference.

    Args:
        settings: `TextbookPipgSettings`; default: 300 iterations, constant steps.
    """

    name = "pipg"
    capabilities = SolverCapabilities()

    def __init__(self, settings: TextbookPipgSettings | None = None) -> None:
        super().__init__()
        self.settings = settings or TextbookPipgSettings()
        self._alphas = np.zeros(0)
        self._betas = np.zeros(0)

    def _preconditioner_for(self, qp: QP) -> Preconditioner:
        return Preconditioner.for_qp(qp, self.settings.ruiz_iterations, scale_exponent=0)

    def _load(self, first: bool) -> None:
        if not first:
            return
        pre = self._pre
        assert pre is not None  # internal invariant
        s = self.settings
        H = sp.vstack([pre.A_matrix(), pre.G_matrix()], format="csr")
        self.curvature = c = estimate_curvature(pre.Q_matrix(), H, s.step_choice)
        self._alphas, self._betas = step_size_sequences(s.schedule, s.iterations, c.mu, c.lam,
                                                        c.sigma, s.omega)

    def solve(self, trace: tuple[str, ...] = ()) -> SolverResult:
        """Run the fixed iteration budget. Never raises for numerical trouble.

        Raises:
            NeuroSolverError: called before setup.
        """
        if self._qp is None or self._pre is None:
            raise NeuroSolverError("pipg solve called before setup")
        if trace:
            raise NeuroSolverError(f"pipg records no per-iteration trace (asked for {list(trace)})")
        qp, pre = self._qp, self._pre
        if self._deferred_error is not None:
            return failed_result(qp, self._deferred_error)
        t0 = time.perf_counter()
        try:
            point = self._initial_point("warm")
            x0 = (np.zeros(qp.n_variables) if point is None or point[0] is None
                  else pre.to_internal(point[0]))
            w0 = self._internal_duals(point)
            with np.errstate(all="ignore"):
                run = run_textbook_pipg(pre, x0, self._alphas, self._betas, w0)
        # numerical trouble is data for the loop, not a crash
        except Exception as exc:  # noqa: BLE001
            return failed_result(qp, f"textbook PIPG raised: {exc!r}", time.perf_counter() - t0)
        wall_s = time.perf_counter() - t0
        c = self.curvature
        extras: dict[str, Any] = {
            "precision": "float", "schedule": self.settings.schedule,
            "extensions_used": extensions_used(qp), "faithful_to_loihi": False,
            "alpha0": float(self._alphas[0]), "beta0": float(self._betas[0]),
            "curvature": None if c is None else {"mu": c.mu, "lambda": c.lam, "sigma": c.sigma},
        }
        growth = run.w if w0 is None else run.w - w0
        return self._result(qp, pre, run.x, run.v, growth, run.x <= pre.lb, run.x >= pre.ub,
                            run.iterations, wall_s, extras, x_start=x0)
