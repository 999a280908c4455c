"""The timestep engine: runs the two-timestep protocol on a `Network`, in either precision.

The timestep protocol (docs/loihi2-fixed-point.md, section 2): synapses deliver at
t what was sent at t-1 and start empty, so iteration j is

    t = 2j+1  constraint neurons: e = A x_j - k, omega, w, gamma (send gamma);
              variable neurons store Q x_j (send nothing)
    t = 2j+2  variable neurons: x_{j+1} = x_j - alpha (Q x_j + p + A' gamma_j) (send x)

and at t = 1 the products see Q 0 and A 0 even with a warm start (the hardware warm-start quirk;
`correct_warm_start_quirk=True` feeds Q x_0 and A x_0 instead). A run has a fixed budget and no
convergence test, like the chip.

`FixedPointEngine` and `FloatEngine` share one API (`run(x0, iterations) -> EngineRun`) and the
same loop; they differ only in the step functions they call (see `pipg_steps`). Two backends run
that loop:

* "scipy", the reference implementation: per iteration two sparse mat-vecs on the fused
  matrices (the same synaptic operations as Q x, A x and A' gamma) plus a few in-place vector
  operations, one named function per update line; nothing is allocated inside the loop.
* "compiled": `neuro_solver.kernel`, the same arithmetic in one compiled loop, counters
  included: over the same CSR arrays in the QP's stored neuron order (A' gamma as a scatter along
  W_x's rows or a gather along W_dual's), or, given a `NeuronOrder` (`neuro_solver.interleaving`),
  with the states permuted into that order and back, the stage-repeated synapses on diagonal runs.
  Bit-identical to "scipy" in both precisions (tests/neuro_solver/test_neuro_kernel.py);
  "auto" picks it when numba imports.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from neuro_solver import kernel
from neuro_solver import pipg_steps as steps
from neuro_solver.counters import SolveCounters, count_out_of_range
from neuro_solver.exceptions import SettingsError
from neuro_solver.interleaving import NeuronOrder
from neuro_solver.network import Network
from neuro_solver.schedules import doublings_per_iteration, halvings_per_iteration
from neuro_solver.settings import AlphaSchedule, BetaSchedule, SigmaDelta, StepSize

try:  # scipy's compiled kernels accumulate into a caller's buffer: no allocation per product
    from scipy.sparse import _sparsetools as _kernels
except ImportError:  # pragma: no cover - private module; fall back to the public operator
    _kernels = None

# Called after iteration j with (j, x, w, gamma): the neurons' states, valid during the call only.
IterationCallback = Callable[[int, np.ndarray, np.ndarray, np.ndarray], None]

# What `backend=` accepts; "auto" resolves to "compiled" when the kernel imports, else "scipy".
BACKENDS: tuple[str, ...] = ("auto", "compiled", "scipy")


def resolve_backend(backend: str) -> str:
    """The backend that will run: "compiled" or "scipy".

    Raises:
        SettingsError: an unknown backend, or "compiled" without numba installed.
    """
    if backend not in BACKENDS:
        raise SettingsError(f"engine backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "compiled" if kernel.KERNEL_AVAILABLE else "scipy"
    if backend == "compiled" and not kernel.KERNEL_AVAILABLE:
        raise SettingsError("engine backend 'compiled' needs numba, which does not import here; "
                            "use backend='scipy' or 'auto'")
    return backend


# Iterations of event masks buffered before one vectorised reduction (memory: rows x neurons
# bytes, 16 x 8424 = 135 kB; larger blocks fell out of cache and measured slower at N = 175).
_COUNT_BLOCK = 16


def accumulate_matvec(matrix: sp.csr_matrix | sp.csc_matrix, x: np.ndarray,
                      out: np.ndarray) -> None:
    """out += matrix @ x without allocating (CSR or CSC, same dtype for matrix, x and out):
    the synapses add their products onto the accumulator."""
    if _kernels is None or matrix.dtype != x.dtype or x.dtype != out.dtype:
        out += matrix @ x
        return
    n_row, n_col = matrix.shape
    kernel = _kernels.csr_matvec if matrix.format == "csr" else _kernels.csc_matvec
    kernel(n_row, n_col, matrix.indptr, matrix.indices, matrix.data, x, out)


def _to_stored_order(order: NeuronOrder | None, x: np.ndarray, w: np.ndarray,
                  gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States in the kernel's neuron order, back in the stored order (new arrays)."""
    if order is None:
        return x, w, gamma
    out = []
    for values, index in ((x, order.variables), (w, order.rows), (gamma, order.rows)):
        stored = np.empty_like(values)
        stored[index] = values
        out.append(stored)
    return out[0], out[1], out[2]


@dataclass
class EngineRun:
    """Final neuron states of one run (internal units: scaled, preconditioned) and counters."""

    x: np.ndarray
    w: np.ndarray
    gamma: np.ndarray
    counters: SolveCounters
    iterations: int


class _Engine:
    """The shared loop. Subclasses provide `_constraint_update` and `_variable_update`."""

    dtype: type = np.int64

    def __init__(self, network: Network, alpha_schedule: AlphaSchedule,
                 beta_schedule: BetaSchedule, count_events: bool = True,
                 correct_warm_start_quirk: bool = False, backend: str = "scipy") -> None:
        self.backend = resolve_backend(backend)
        self._pattern: kernel.KernelPattern | None = None
        self.network = network
        self.alpha_schedule = alpha_schedule
        self.beta_schedule = beta_schedule
        self.count_events = count_events
        self.correct_warm_start_quirk = correct_warm_start_quirk
        net = network
        self._acc_x = np.zeros(net.n + net.m_eq + net.m_in, dtype=self.dtype)
        self._omega = np.zeros(net.m_eq + net.m_in, dtype=self.dtype)
        # columns: fan-out (synops), population indicators (message counts)
        m = net.m_eq + net.m_in
        eq_rows = np.zeros(m)
        eq_rows[: net.m_eq] = 1.0
        fan_dual = np.concatenate([net.fanout_eq, net.fanout_ineq])
        exact32 = max(net.fanout_variable.sum(), fan_dual.sum(), net.axons_variable.sum(),
                      net.axons_dual.sum(), net.n, m) < 2**24
        self._tally_dtype = np.float32 if exact32 else np.float64
        self._tally_x = np.column_stack([net.fanout_variable, np.ones(net.n),
                                         net.axons_variable]).astype(self._tally_dtype)
        self._tally_g = np.column_stack([fan_dual, eq_rows, 1.0 - eq_rows,
                                         net.axons_dual]).astype(self._tally_dtype)
        self._block_rows = _COUNT_BLOCK
        self._mask_x = np.zeros((0, net.n), dtype=bool)
        self._mask_g = np.zeros((0, net.m_eq + net.m_in), dtype=bool)
        self._sent_dual = np.zeros(m, dtype=np.int64)  # the compiled kernel's scratch
        self._state32 = np.zeros(net.n + m, dtype=np.int32)  # and its int32 copies of x, gamma
        self.neuron_order: NeuronOrder | None = None  # the compiled kernel's (None: stored)

    def run(self, x0: np.ndarray, iterations: int, w0: np.ndarray | None = None,
            on_iteration: IterationCallback | None = None) -> EngineRun:
        """Run `iterations` iterations (2 * iterations timesteps) from variable state x0 and
        constraint-neuron state w0 (zero when None, as in the tutorial). `on_iteration`, when
        given, sees the states after every iteration (it must copy what it keeps); the compiled
        backend then runs one kernel call per iteration, and one call for the whole run when it
        is None."""
        if self.backend == "compiled":
            return self._run_compiled(x0, iterations, w0, on_iteration)
        net = self.network
        n, m_eq, m_in = net.n, net.m_eq, net.m_in
        m = m_eq + m_in
        state = np.zeros(n + 2 * m, dtype=self.dtype)  # [x; w; gamma]: one range check
        x, w, gamma = state[:n], state[n:n + m], state[n + m:]
        x[:] = x0
        if w0 is not None:
            w[:] = w0
        counters = SolveCounters.zeros(iterations)
        halvings = halvings_per_iteration(self.alpha_schedule, iterations)
        doublings = doublings_per_iteration(self.beta_schedule, iterations)
        self._begin(counters)
        if self.count_events and self._mask_x.shape[0] < min(iterations, _COUNT_BLOCK):
            self._block_rows = min(iterations, _COUNT_BLOCK)
            self._mask_x = np.zeros((self._block_rows, n), dtype=bool)
            self._mask_g = np.zeros((self._block_rows, m_eq + m_in), dtype=bool)
        self._block_rows = max(self._mask_x.shape[0], 1)
        acc_x = self._acc_x
        acc_var = acc_x[:n]  # variable neurons: P, then Q x (odd t), then A' gamma (even t)
        for j in range(iterations):
            # t = 2j+1: deliver x sent at t-1 (nothing at t = 1 unless the quirk is corrected)
            steps.load_bias(acc_x, net.acc_x_init)
            if j > 0 or self.correct_warm_start_quirk:
                accumulate_matvec(net.W_x, x, acc_x)
            self._constraint_update(acc_x[n:], w, gamma, int(doublings[j]))
            # t = 2j+2: deliver gamma sent at t-1 onto P + Q x_j (accumulated at t-1)
            accumulate_matvec(net.W_dual, gamma, acc_var)
            self._variable_update(acc_var, x, int(halvings[j]), j, counters)
            if self.count_events:
                self._count(j, x, state, gamma, counters, j == iterations - 1)
            if on_iteration is not None:
                on_iteration(j, x, w, gamma)
        return EngineRun(x=x.copy(), w=w.copy(), gamma=gamma.copy(), counters=counters,
                         iterations=iterations)

    def _run_compiled(self, x0: np.ndarray, iterations: int, w0: np.ndarray | None,
                      on_iteration: IterationCallback | None) -> EngineRun:
        net = self.network
        n, m = net.n, net.m_eq + net.m_in
        if self._pattern is None:  # the patterns never change after setup
            self._pattern = kernel.KernelPattern.of(
                net.W_x, net.W_dual, net.fanout_variable,
                np.concatenate([net.fanout_eq, net.fanout_ineq]), net.axons_variable,
                net.axons_dual, order=self.neuron_order)
        pat = self._pattern
        order = pat.order  # the kernel's neuron order: states go in and come out in the stored one
        x = np.array(x0 if order is None else np.asarray(x0)[order.variables], dtype=self.dtype)
        w = (np.zeros(m, dtype=self.dtype) if w0 is None else
             np.array(w0 if order is None else np.asarray(w0)[order.rows], dtype=self.dtype))
        gamma = np.zeros(m, dtype=self.dtype)
        bias = net.acc_x_init if order is None else net.acc_x_init[order.accumulators]
        lb, ub = x, x
        if net.has_bounds:
            lb, ub = (net.lb, net.ub) if order is None else (net.lb[order.variables],
                                                             net.ub[order.variables])
        counters = SolveCounters.zeros(iterations)
        halvings = halvings_per_iteration(self.alpha_schedule, iterations)
        doublings = doublings_per_iteration(self.beta_schedule, iterations)
        flags = np.array([0, -1, 0], dtype=np.int64)
        tally = np.zeros((5, iterations), dtype=np.int64)
        wx, wd, run_w, run_wd = pat.weights(net.W_x, net.W_dual)
        args = (net.n, net.m_eq, m, pat.wx_ptr, pat.wx_idx, wx, pat.wd_ptr, pat.wd_idx, wd,
                pat.scatter_duals, bias, self._acc_x[:n], x, w, gamma, lb, ub,
                bool(net.has_bounds), pat.q_diagonal)
        tail = (bool(self.correct_warm_start_quirk), bool(self.count_events), pat.fan_x,
                pat.fan_g, pat.axons_x, pat.axons_g, tally, flags, self._sent_dual,
                self._acc_x[n:])
        middle = self._kernel_parameters(halvings, doublings)
        coding, sent = self._coding(x, gamma)
        runs = self._kernel_runs((*pat.run_arrays(), run_w, run_wd, pat.csr_rows,
                                  self._state32[:n], self._state32[n:]))
        run_kernel = self._kernel_function()
        if on_iteration is None:
            run_kernel(0, iterations, *args, *middle, *tail, *coding, *runs)
        else:
            for j in range(iterations):
                run_kernel(j, j + 1, *args, *middle, *tail, *coding, *runs)
                on_iteration(j, *_to_stored_order(order, x, w, gamma))
        (counters.messages_variable, counters.messages_eq, counters.messages_ineq,
         counters.synops, counters.packets) = tally
        counters.out_of_range_values = int(flags[0])
        if flags[1] >= 0:
            counters.alpha_underflow_iteration = int(flags[1])
        if sent is not None:
            error = max(int(np.abs(x - sent[0]).max(initial=0)),
                        int(np.abs(gamma - sent[1]).max(initial=0)))
            plain = int(flags[2])
            counters.sigma_delta = {"plain_messages": plain,
                                    "messages_saved": plain - counters.total_messages,
                                    "max_abs_error": error}
        x, w, gamma = _to_stored_order(order, x, w, gamma)
        return EngineRun(x=x, w=w, gamma=gamma, counters=counters, iterations=iterations)

    def _coding(self, x: np.ndarray,
                gamma: np.ndarray) -> tuple[tuple, tuple[np.ndarray, np.ndarray] | None]:
        """The kernel's message-coding arguments and the receivers' copies (None: plain)."""
        return (), None

    def _kernel_runs(self, runs: tuple) -> tuple:
        """The kernel's diagonal-run arguments (the float twin takes none: it keeps scipy's
        order of additions)."""
        return ()

    def _kernel_function(self) -> Callable:  # pragma: no cover - abstract
        raise NotImplementedError

    def _kernel_parameters(self, halvings: np.ndarray,
                           doublings: np.ndarray) -> tuple:  # pragma: no cover - abstract
        raise NotImplementedError

    def _begin(self, counters: SolveCounters) -> None:
        """Hook for per-run set-up (flags that depend on the loaded values)."""

    def _count(self, j: int, x: np.ndarray, state: np.ndarray, gamma: np.ndarray,
               counters: SolveCounters, last: bool) -> None:
        """Record which neurons send a non-zero message at iteration j.

        The loop only writes two boolean rows (x != 0, gamma != 0) into a block buffer and
        checks the 24-bit range; every `_COUNT_BLOCK` iterations the block is reduced at once
        (one float32 BLAS product per population gives synops and message counts together;
        float32 is exact for integer sums below 2**24, checked at construction). x, w and gamma
        share one buffer so the 24-bit range check is one pair of reductions.
        """
        row = j % self._block_rows
        np.not_equal(x, 0, out=self._mask_x[row])
        np.not_equal(gamma, 0, out=self._mask_g[row])
        counters.out_of_range_values += count_out_of_range(state)
        if row == self._block_rows - 1 or last:
            self._flush(j - row, row + 1, counters)

    def _flush(self, first: int, rows: int, counters: SolveCounters) -> None:
        tally_x = self._mask_x[:rows].astype(self._tally_dtype) @ self._tally_x
        tally_g = self._mask_g[:rows].astype(self._tally_dtype) @ self._tally_g
        span = slice(first, first + rows)
        counters.messages_variable[span] = np.rint(tally_x[:, 1])
        counters.messages_eq[span] = np.rint(tally_g[:, 1])
        counters.messages_ineq[span] = np.rint(tally_g[:, 2])
        counters.synops[span] = np.rint(tally_x[:, 0] + tally_g[:, 0])
        counters.packets[span] = np.rint(tally_x[:, 2] + tally_g[:, 3])

    def _constraint_update(self, acc_rows: np.ndarray, w: np.ndarray, gamma: np.ndarray,
                           doublings: int) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _variable_update(self, acc: np.ndarray, x: np.ndarray, halvings: int, j: int,
                         counters: SolveCounters) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _project_duals(self, w: np.ndarray, omega: np.ndarray, gamma: np.ndarray) -> None:
        """w += omega; gamma = w + omega; ReLU on the inequality rows (extension)."""
        m_eq = self.network.m_eq
        steps.integrate_dual(w, omega)
        if self.network.m_in:
            steps.project_nonnegative(w[m_eq:])
        steps.extrapolate_dual(w, omega, gamma)
        if self.network.m_in:
            steps.project_nonnegative(gamma[m_eq:])


class FixedPointEngine(_Engine):
    """The chip: int64 states holding 24-bit values, floor shifts, integer step mantissas."""

    dtype = np.int64

    def __init__(self, network: Network, alpha: StepSize, beta: StepSize,
                 alpha_schedule: AlphaSchedule, beta_schedule: BetaSchedule,
                 count_events: bool = True, correct_warm_start_quirk: bool = False,
                 backend: str = "scipy", sigma_delta: SigmaDelta | None = None,
                 neuron_order: NeuronOrder | None = None) -> None:
        """neuron_order: the compiled kernel's memory layout (`interleaving`); the results are
        the same in any order."""
        super().__init__(network, alpha_schedule, beta_schedule, count_events,
                         correct_warm_start_quirk, backend)
        self.neuron_order = neuron_order
        if neuron_order is not None:
            try:
                neuron_order.check(network.n, network.m_eq, network.m_eq + network.m_in)
            except ValueError as exc:
                raise SettingsError(str(exc)) from None
        if sigma_delta is not None and self.backend != "compiled":
            raise SettingsError("sigma_delta coding runs on the compiled backend only "
                                f"(this engine runs {self.backend!r})")
        self.alpha = alpha
        self.beta = beta
        self.sigma_delta = sigma_delta

    def _coding(self, x: np.ndarray,
                gamma: np.ndarray) -> tuple[tuple, tuple[np.ndarray, np.ndarray] | None]:
        """Plain: the receivers read x and gamma themselves. Sigma-delta: their own copies, which
        start empty (zero) like the synapse buffers, or at x_0 when the quirk is corrected."""
        sd = self.sigma_delta
        if sd is None:
            return (False, 0, 0, x, gamma), None
        x_sent = x.copy() if self.correct_warm_start_quirk else np.zeros_like(x)
        gamma_sent = np.zeros_like(gamma)
        return (True, int(sd.threshold), int(sd.halving_iterations), x_sent,
                gamma_sent), (x_sent, gamma_sent)

    def _kernel_function(self) -> Callable:
        return kernel.fixed_iterations

    def _kernel_runs(self, runs: tuple) -> tuple:
        return runs

    def _kernel_parameters(self, halvings: np.ndarray, doublings: np.ndarray) -> tuple:
        net = self.network
        return (int(net.constraint_shift), int(net.c_shift), int(self.alpha.mantissa),
                int(self.alpha.shift), halvings, int(self.beta.mantissa), int(self.beta.shift),
                doublings)

    def _constraint_update(self, acc_rows: np.ndarray, w: np.ndarray, gamma: np.ndarray,
                           doublings: int) -> None:
        om = self._omega
        steps.constraint_error_fixed(acc_rows, self.network.constraint_shift, om)
        steps.dual_increment_fixed(om, self.beta.mantissa << doublings, self.beta.shift, om)
        self._project_duals(w, om, gamma)

    def _variable_update(self, acc: np.ndarray, x: np.ndarray, halvings: int, j: int,
                         counters: SolveCounters) -> None:
        net = self.network
        a_m = self.alpha.mantissa >> halvings
        if a_m == 0 and counters.alpha_underflow_iteration is None:
            counters.alpha_underflow_iteration = j
        g = steps.gradient_fixed(acc, net.c_shift, acc)  # in place: reloaded next iteration
        steps.primal_step_fixed(x, g, a_m, self.alpha.shift)
        if net.has_bounds:
            steps.project_box(x, net.lb, net.ub)


class FloatEngine(_Engine):
    """The float twin: the same protocol, schedules and loop in float64, without floors."""

    dtype = np.float64

    def __init__(self, network: Network, alpha: float, beta: float,
                 alpha_schedule: AlphaSchedule, beta_schedule: BetaSchedule,
                 count_events: bool = True, correct_warm_start_quirk: bool = False,
                 backend: str = "scipy") -> None:
        super().__init__(network, alpha_schedule, beta_schedule, count_events,
                         correct_warm_start_quirk, backend)
        self.alpha = float(alpha)
        self.beta = float(beta)

    def _kernel_function(self) -> Callable:
        return kernel.float_iterations

    def _kernel_parameters(self, halvings: np.ndarray, doublings: np.ndarray) -> tuple:
        # the scalars the scipy path computes per iteration, as the same float64 values
        alphas = np.array([self.alpha * 2.0**-int(h) for h in halvings])
        betas = np.array([self.beta * 2.0**int(d) for d in doublings])
        return (alphas, betas)

    def _constraint_update(self, acc_rows: np.ndarray, w: np.ndarray, gamma: np.ndarray,
                           doublings: int) -> None:
        om = self._omega
        steps.dual_increment_float(acc_rows, self.beta * 2.0**doublings, om)
        self._project_duals(w, om, gamma)

    def _variable_update(self, acc: np.ndarray, x: np.ndarray, halvings: int, j: int,
                         counters: SolveCounters) -> None:
        net = self.network
        # float: the accumulator is the gradient (no floor); the step overwrites it in place
        steps.primal_step_float(x, acc, self.alpha * 2.0**-halvings)
        if net.has_bounds:
            steps.project_box(x, net.lb, net.ub)
