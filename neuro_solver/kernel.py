"""The compiled emulator kernel: one fused loop per PIPG iteration, counters included.

Why numba and not a C extension: numba installs from PyPI as a binary wheel (numba + llvmlite)
for CPython 3.11 in a clean venv, so `make test` from a clean clone needs no C compiler, no numpy
headers at build time and no build step; the kernel stays Python source beside the scipy
reference it must match bit for bit. The cost is a one-off JIT compilation (cached on disk with
`cache=True`, so it is paid once per machine, not per process).

One call runs iterations [j0, j1) of `engine._Engine`'s protocol (docs/loihi2-fixed-point.md,
sections 2 and 4) with no Python in between:

    rows i < n:        acc_i = bias_i + sum_j W_x[i, j] x_j            (Q x, kept for t = 2j+2)
    rows r = n + c:    e = bias_r + sum_j W_x[r, j] x_j; omega; w; gamma; then at once
                       acc_j += W_dual[j, c] gamma_c along the same entries (the A' product)
    variables:         x_i -= alpha (floor (acc_i)); clip; count the message

In a stage-interleaved neuron order (`neuro_solver.interleaving`) most constraint synapses lie on
diagonal runs, whose A x and A' gamma terms are added by contiguous loops (`_add_runs`) after the
CSR rows' sums.

The float twin adds in the same order as scipy's csr_matvec (row, ascending column) and
csc_matvec (column by column), so it is bit-identical too, not only the integer path.

Counters (messages per population, synaptic operations, 24-bit out-of-range values, the first
iteration whose alpha mantissa underflowed) are accumulated in the same loop, in int64.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; the scipy path is the fallback
    numba = None

from neuro_solver.interleaving import DiagonalRuns, NeuronOrder, diagonal_runs
from neuro_solver.quantisation import STATE_MAX, STATE_MIN

KERNEL_AVAILABLE = numba is not None


def _njit(function):
    """numba.njit with an on-disk cache, or the function itself when numba is absent (the engine
    never calls it then: `KERNEL_AVAILABLE` is False)."""
    if numba is None:  # pragma: no cover
        return function
    return numba.njit(cache=True, nogil=True)(function)


# Rows at least this long are summed by a loop LLVM may vectorise (AVX-512 gathers pay off on
# the closed loop's 33-47-entry dynamics rows); shorter rows by a scalar loop with a bounds
# guard on the source index (`col >= size` ends the row; never true for a pattern built by
# `KernelPattern.of`), which keeps LLVM from vectorising them: on 1-10-entry rows its gathers
# measured slower than scalar code. (A row's loop is written out where it is used: numba passes
# the array structs to a jitted helper, even one marked for inlining, with reference counting
# that measured 3-4x slower when called per row; helpers called once per iteration over a whole
# matrix, `_add_runs` and `_row_products`, cost about 1 %.)
LONG_ROW = 16

_INT32_MAX, _INT32_MIN = 2**31 - 1, -(2**31)


@_njit
def _count_out_of_range(x, w, gamma, lo_state, hi_state):
    """State values outside [lo_state, hi_state] (only called when the running extremes say
    there are some)."""
    bad = 0
    for values in (x, w, gamma):
        for v in values:
            bad += 1 if (v > hi_state or v < lo_state) else 0
    return bad


@_njit
def _add_runs(dst, dst_start, src, src_start, length, offset, weights):
    """dst[dst_start[g] + k] += weights[offset[g] + k] * src[src_start[g] + k] along every
    diagonal run g (unsigned starts: the loops vectorise). Called twice per iteration, so the
    call costs nothing; the products are int64 (numba widens int32 * int32)."""
    for g in range(dst_start.shape[0]):
        d0 = dst_start[g]
        s0 = src_start[g]
        o0 = offset[g]
        for k in range(length[g]):
            dst[d0 + k] += weights[o0 + k] * src[s0 + k]


@_njit
def _row_products(out, n_rows, init, init0, ptr, row0, idx, dat, src, limit):
    """out[r] = init[init0 + r] + sum of CSR row row0 + r of (ptr, idx, dat) times src, for
    r < n_rows, in the row's stored order (scipy's csr_matvec order; `init` may be `out`). A
    short row stops at its first column >= limit (entries past the block). The whole-matrix
    passes of both kernels: Q x, the float twin's A x and, gathering, A' gamma along W_dual's
    rows. Called a few times per iteration, so the call costs nothing measurable."""
    for r in range(n_rows):
        s = init[init0 + r]
        p0 = ptr[row0 + r]
        p1 = ptr[row0 + r + 1]
        if p1 - p0 >= LONG_ROW:
            for jj in range(p0, p1):
                s += dat[jj] * src[idx[jj]]
        else:
            for jj in range(p0, p1):
                col = idx[jj]
                if col >= limit:
                    break
                s += dat[jj] * src[col]
        out[r] = s


@_njit
def _tally_duals(m_eq, m, sent_g, w, gamma, fan_g, axons_g, top, bottom):
    """One iteration's constraint-neuron counters from its sent flags, and the running state
    extremes: a separate, branch-free pass (it vectorises; inside the row loop these sums cost
    about a sixth of an iteration at N = 100)."""
    sent_eq = 0
    sent_in = 0
    ops = 0
    packets = 0
    for c in range(m):
        sent = sent_g[c]
        sent_eq += sent if c < m_eq else 0
        sent_in += 0 if c < m_eq else sent
        ops += fan_g[c] * sent
        packets += axons_g[c] * sent
        top = max(top, max(w[c], gamma[c]))
        bottom = min(bottom, min(w[c], gamma[c]))
    return sent_eq, sent_in, ops, packets, top, bottom


# The per-row loops are written out in full: numba compiles a call to another jitted function
# with array arguments as a real call (the struct of every array is passed), which measured
# 5-10x slower per row than the inline loop here; whole-matrix passes are shared helpers.
# Data-dependent branches are replaced by selects and 0/1 sums where the outcome changes from row
# to row (which duals are zero, which bounds bind).
#
# Per iteration (docs/chip-energy-precision.md, "The kernel since 2026-12-16"): the constraint
# rows' A x sums; the constraint neurons' updates as branch-free passes over contiguous arrays
# (they vectorise); A' gamma as a scatter or a gather (see `KernelPattern.scatter_duals`); the
# variable updates and the counters as passes of their own.

@_njit
def fixed_iterations(j0, j1, n, m_eq, m, wx_ptr, wx_idx, wx_dat, wd_ptr, wd_idx, wd_dat,
                     scatter_duals, bias, acc, x, w, gamma, lb, ub, has_bounds, q_diagonal,
                     row_shift, c_shift, alpha_m, alpha_shift, halvings,
                     beta_m, beta_shift, doublings, first_products,
                     count, fan_x, fan_g, axons_x, axons_g, tally, flags, sent_g,
                     acc_g, sigma_delta, threshold0, halving_iterations, x_sent, gamma_sent,
                     run_row, run_col, run_len, run_off, run_w, run_wd, csr_rows, x32, g32):
    """Iterations [j0, j1) of the integer engine, in place on x, w, gamma (int64).

    wx_*: CSR of W_x = [Q; A; G] less the entries on diagonal runs (run_*: see
    `interleaving.DiagonalRuns`; run_w and run_wd their W_x and W_dual weights), which add
    A x and A' gamma along contiguous rows and columns; csr_rows lists the constraint rows that
    keep CSR entries (in the interleaved layout most keep none). Weights are int32 or int64.
    x32 and g32 (int32, n and m) are scratch: with plain coding the runs read int32 copies of the
    states while every state fits (a 32 x 32-bit product is one instruction where a 64-bit one is
    three), and the int64 states themselves once one does not. The A' gamma product of the CSR
    entries, by `scatter_duals`: True, each constraint row scatters its gamma along the entries
    it gathered x from (wd_dat: W_dual's weights in the order of W_x's A and G entries; wd_ptr,
    wd_idx unused), skipped for a zero gamma; False, each variable neuron gathers along its row
    of W_dual (wd_*: that CSR). Integer sums are exact in any order, so both give what scipy's
    csc_matvec gives.

    tally[:, j] holds iteration j's messages (variable, equality, inequality neurons), synaptic
    operations and routed packets (one per connection process a message enters). flags[0]
    accumulates out-of-range state values; flags[1] holds the first iteration with a zero alpha
    mantissa (-1 until then); flags[2] accumulates the messages plain coding would have sent.
    sent_g and acc_g (int64, m) are scratch: the constraint neurons' sent flags and dendritic
    sums of the current iteration.

    Sigma-delta coding (extension): with `sigma_delta`, the receivers integrate deltas, so what
    they hold of a sender is its state at its last message (x_sent, gamma_sent; the products use
    those). A neuron sends when its state has moved by more than the threshold since then; the
    threshold halves every `halving_iterations` iterations (0: never). Without it, x_sent and
    gamma_sent are x and gamma themselves and every non-zero state is sent.
    """
    hi_state = STATE_MAX
    lo_state = STATE_MIN
    offset = wx_ptr[n]
    shadow = not sigma_delta and run_row.shape[0] > 0
    x_narrow = False
    if shadow:
        x_hi = 0
        x_lo = 0
        for i in range(n):
            v = x_sent[i]
            x32[i] = v
            x_hi = max(x_hi, v)
            x_lo = min(x_lo, v)
        x_narrow = x_hi <= _INT32_MAX and x_lo >= _INT32_MIN
    for j in range(j0, j1):
        products = j > 0 or first_products
        threshold = threshold0
        if halving_iterations > 0:
            threshold = threshold0 >> min(j // halving_iterations, 62)
        plain = 0
        # t = 2j+1, variable neurons: acc = P + Q x_j (A' gamma_j is added below)
        if not products:
            for i in range(n):
                acc[i] = bias[i]
        elif q_diagonal:
            for i in range(n):
                acc[i] = bias[i] + wx_dat[i] * x_sent[i]
        else:
            _row_products(acc, n, bias, 0, wx_ptr, 0, wx_idx, wx_dat, x_sent, n)
        # t = 2j+1, constraint neurons: e = A x - K, omega, w, gamma
        for c in range(m):
            acc_g[c] = bias[n + c]
        if products:
            for t in range(csr_rows.shape[0]):
                c = csr_rows[t]
                s = acc_g[c]
                p0 = wx_ptr[n + c]
                p1 = wx_ptr[n + c + 1]
                if p1 - p0 >= LONG_ROW:
                    for jj in range(p0, p1):
                        s += wx_dat[jj] * x_sent[wx_idx[jj]]
                else:
                    for jj in range(p0, p1):
                        col = wx_idx[jj]
                        if col >= n:
                            break
                        s += wx_dat[jj] * x_sent[col]
                acc_g[c] = s
            if x_narrow:
                _add_runs(acc_g, run_row, x32, run_col, run_len, run_off, run_w)
            else:
                _add_runs(acc_g, run_row, x_sent, run_col, run_len, run_off, run_w)
        b = beta_m << doublings[j]
        for c in range(m_eq):
            om = ((acc_g[c] >> row_shift) * b) >> beta_shift
            wc = w[c] + om
            w[c] = wc
            gamma[c] = wc + om
        for c in range(m_eq, m):  # extension: ReLU
            om = ((acc_g[c] >> row_shift) * b) >> beta_shift
            wc = max(w[c] + om, 0)
            w[c] = wc
            gamma[c] = max(wc + om, 0)
        g_hi = 0
        g_lo = 0
        if sigma_delta:
            for c in range(m):
                g = gamma[c]
                plain += 1 if g != 0 else 0
                sent = 1 if abs(g - gamma_sent[c]) > threshold else 0
                gamma_sent[c] = g if sent else gamma_sent[c]
                sent_g[c] = sent
        elif shadow:
            for c in range(m):
                g = gamma[c]
                sent_g[c] = 1 if g != 0 else 0
                g32[c] = g
                g_hi = max(g_hi, g)
                g_lo = min(g_lo, g)
        else:
            for c in range(m):
                sent_g[c] = 1 if gamma[c] != 0 else 0
        g_narrow = shadow and g_hi <= _INT32_MAX and g_lo >= _INT32_MIN
        # t = 2j+2: gamma arrives on the variable accumulators along A'
        if scatter_duals:
            for t in range(csr_rows.shape[0]):
                c = csr_rows[t]
                held = gamma_sent[c]
                if held != 0:
                    for jj in range(wx_ptr[n + c], wx_ptr[n + c + 1]):
                        col = wx_idx[jj]
                        if col >= n:
                            break
                        acc[col] += wd_dat[jj - offset] * held
        else:
            _row_products(acc, n, acc, 0, wd_ptr, 0, wd_idx, wd_dat, gamma_sent, m)
        if g_narrow:
            _add_runs(acc, run_col, g32, run_row, run_len, run_off, run_wd)
        else:
            _add_runs(acc, run_col, gamma_sent, run_row, run_len, run_off, run_wd)
        sent_eq = 0
        sent_in = 0
        ops = 0
        packets = 0
        top = lo_state
        bottom = hi_state
        if count:
            sent_eq, sent_in, ops, packets, top, bottom = _tally_duals(
                m_eq, m, sent_g, w, gamma, fan_g, axons_g, top, bottom)
        # t = 2j+2, variable neurons: x -= alpha floor(acc); clip (extension); send x
        a = alpha_m >> halvings[j]
        if a == 0 and flags[1] < 0:
            flags[1] = j
        sent_x = 0
        x_hi = 0
        x_lo = 0
        if count and not sigma_delta:  # plain coding: update, count and range in one pass
            for i in range(n):
                xi = x[i] - (((acc[i] >> c_shift) * a) >> alpha_shift)
                if has_bounds:
                    xi = max(min(xi, ub[i]), lb[i])
                x[i] = xi
                if shadow:
                    x32[i] = xi
                x_hi = max(x_hi, xi)
                x_lo = min(x_lo, xi)
                sent = 1 if xi != 0 else 0
                sent_x += sent
                ops += fan_x[i] * sent
                packets += axons_x[i] * sent
            top = max(top, x_hi)  # x's extremes join the duals' (0 is in range either way)
            bottom = min(bottom, x_lo)
        else:
            if has_bounds:
                for i in range(n):
                    x[i] = max(min(x[i] - (((acc[i] >> c_shift) * a) >> alpha_shift), ub[i]),
                               lb[i])
            else:
                for i in range(n):
                    x[i] = x[i] - (((acc[i] >> c_shift) * a) >> alpha_shift)
            if shadow:
                for i in range(n):
                    xi = x[i]
                    x32[i] = xi
                    x_hi = max(x_hi, xi)
                    x_lo = min(x_lo, xi)
            if sigma_delta:
                for i in range(n):
                    xi = x[i]
                    plain += 1 if xi != 0 else 0
                    sent = 1 if abs(xi - x_sent[i]) > threshold else 0
                    x_sent[i] = xi if sent else x_sent[i]
                    sent_x += sent
                    ops += fan_x[i] * sent
                    packets += axons_x[i] * sent
                    top = max(top, xi)
                    bottom = min(bottom, xi)
        x_narrow = shadow and x_hi <= _INT32_MAX and x_lo >= _INT32_MIN
        if count:
            tally[0, j] = sent_x
            tally[1, j] = sent_eq
            tally[2, j] = sent_in
            tally[3, j] = ops
            tally[4, j] = packets
            flags[2] += plain
            if not (top <= hi_state and bottom >= lo_state):  # NaN included
                flags[0] += _count_out_of_range(x, w, gamma, lo_state, hi_state)


@_njit
def float_iterations(j0, j1, n, m_eq, m, wx_ptr, wx_idx, wx_dat, wd_ptr, wd_idx, wd_dat,
                     scatter_duals, bias, acc, x, w, gamma, lb, ub, has_bounds, q_diagonal,
                     alphas, betas, first_products, count, fan_x, fan_g, axons_x, axons_g,
                     tally, flags, sent_g, acc_g):
    """Iterations [j0, j1) of the float twin (float64 states, per-iteration alpha_j, beta_j).

    The passes of `fixed_iterations` in scipy's order of additions: each accumulator receives
    its bias, then its row's products in stored order (csr_matvec), then the A' gamma terms by
    ascending c (csc_matvec; the scatter runs the rows in that order, the gather walks W_dual's
    rows sorted by column), so it stays bit-identical to the scipy path. Unlike the integer
    kernel it scatters zero duals too (adding a zero product can change the sign of a zero
    accumulator). The ReLU and the clip keep a NaN as np.maximum/np.minimum do."""
    hi_state = float(STATE_MAX)
    lo_state = float(STATE_MIN)
    offset = wx_ptr[n]
    for j in range(j0, j1):
        products = j > 0 or first_products
        if not products:
            for i in range(n):
                acc[i] = bias[i]
        elif q_diagonal:
            for i in range(n):
                acc[i] = bias[i] + wx_dat[i] * x[i]
        else:
            _row_products(acc, n, bias, 0, wx_ptr, 0, wx_idx, wx_dat, x, n)
        if not products:
            for c in range(m):
                acc_g[c] = bias[n + c]
        else:
            _row_products(acc_g, m, bias, n, wx_ptr, n, wx_idx, wx_dat, x, n)
        b = betas[j]
        for c in range(m_eq):
            om = acc_g[c] * b
            wc = w[c] + om
            w[c] = wc
            gamma[c] = wc + om
        for c in range(m_eq, m):
            om = acc_g[c] * b
            wc = w[c] + om
            wc = 0.0 if wc < 0.0 else wc
            w[c] = wc
            g = wc + om
            gamma[c] = 0.0 if g < 0.0 else g
        for c in range(m):
            sent_g[c] = 1 if gamma[c] != 0 else 0
        if scatter_duals:
            for c in range(m):
                g = gamma[c]
                for jj in range(wx_ptr[n + c], wx_ptr[n + c + 1]):
                    col = wx_idx[jj]
                    if col >= n:
                        break
                    acc[col] += wd_dat[jj - offset] * g
        else:
            _row_products(acc, n, acc, 0, wd_ptr, 0, wd_idx, wd_dat, gamma, m)
        sent_eq = 0
        sent_in = 0
        ops = 0
        packets = 0
        top = lo_state
        bottom = hi_state
        if count:
            sent_eq, sent_in, ops, packets, top, bottom = _tally_duals(
                m_eq, m, sent_g, w, gamma, fan_g, axons_g, top, bottom)
        a = alphas[j]
        for i in range(n):
            xi = x[i] - acc[i] * a
            if has_bounds:
                xi = ub[i] if xi > ub[i] else xi
                xi = lb[i] if xi < lb[i] else xi
            x[i] = xi
        if count:
            sent_x = 0
            for i in range(n):
                sent = 1 if x[i] != 0 else 0
                sent_x += sent
                ops += fan_x[i] * sent
                packets += axons_x[i] * sent
                top = max(top, x[i])
                bottom = min(bottom, x[i])
            tally[0, j] = sent_x
            tally[1, j] = sent_eq
            tally[2, j] = sent_in
            tally[3, j] = ops
            tally[4, j] = packets
            if not (top <= hi_state and bottom >= lo_state):  # NaN included
                flags[0] += _count_out_of_range(x, w, gamma, lo_state, hi_state)


@dataclass(frozen=True)
class KernelPattern:
    """The index arrays the kernel walks, built once per network (the patterns are fixed).

    Attributes:
        wx_ptr, wx_idx: CSR of W_x = [Q; A; G] (rows: receivers at t = 2j+1), in the kernel's
            neuron order, less the entries on `runs`.
        scatter_duals: how the kernel forms A' gamma over those CSR entries. True when most
            constraint entries sit in rows shorter than `LONG_ROW` (sparse stage couplings,
            many inactive inequalities), and always with a stage-interleaved order (few CSR
            entries are left): each row scatters its gamma along its own entries, a zero gamma
            costs nothing. False (long, dense dynamics rows): each variable gathers along its
            row of W_dual, which vectorises.
        wd_ptr, wd_idx: CSR of W_dual (its rows: the variable neurons; entries by ascending
            column, the order scipy's csc_matvec adds them in); used when not scatter_duals.
        wx_positions: W_x.data[wx_positions] lists the CSR's weights; None: W_x.data itself.
        csr_rows: the constraint rows holding CSR entries (uint32).
        wd_order: W_dual.data[wd_order] lists W_dual's weights in the order the kernel reads
            them (W_x's constraint entries when scattering, the CSR above when gathering); None
            when that is W_dual's own order, so no copy is made per solve.
        order: the kernel's neuron order (`interleaving.NeuronOrder`); None: the stored order.
        runs: the diagonal runs of the constraint rows in that order (`interleaving.DiagonalRuns`,
            positions into W_x.data in `runs.entries`); run_dual the W_dual.data positions of
            their entries. Empty in the stored order.
        q_diagonal: every row of Q holds exactly its diagonal entry (the MPC cost), so Q x is
            one pass over the diagonal.
        fan_x, fan_g: the senders' fan-outs (int64), in the kernel's order.
        axons_x, axons_g: the connection processes each sender feeds, in the kernel's order.
    """

    wx_ptr: np.ndarray
    wx_idx: np.ndarray
    scatter_duals: bool
    wd_ptr: np.ndarray
    wd_idx: np.ndarray
    wd_order: np.ndarray | None
    q_diagonal: bool
    fan_x: np.ndarray
    fan_g: np.ndarray
    axons_x: np.ndarray
    axons_g: np.ndarray
    wx_positions: np.ndarray | None = None
    csr_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.uint32))
    order: NeuronOrder | None = None
    runs: DiagonalRuns | None = None
    run_dual: np.ndarray | None = None

    @classmethod
    def of(cls, W_x: sp.csr_matrix, W_dual: sp.csc_matrix, fanout_variable: np.ndarray,
           fanout_dual: np.ndarray, axons_variable: np.ndarray,
           axons_dual: np.ndarray, order: NeuronOrder | None = None) -> KernelPattern:
        """The stored order's pattern, or with `order` the interleaved one: its constraint
        entries on diagonal runs summed along the runs, the others by the CSR rows."""
        n = W_x.shape[1]
        fan_x = np.rint(fanout_variable).astype(np.int64)
        fan_g = np.rint(fanout_dual).astype(np.int64)
        axons_x = np.asarray(axons_variable, dtype=np.int64)
        axons_g = np.asarray(axons_dual, dtype=np.int64)
        if order is not None:
            return cls._interleaved(W_x, W_dual, fan_x, fan_g, axons_x, axons_g, order)
        q_diagonal = _q_is_diagonal(W_x.indptr, W_x.indices, n)
        lengths = np.diff(W_x.indptr[n:])
        scatter = bool(2 * lengths[lengths < LONG_ROW].sum() > lengths.sum())
        if scatter:
            wd_ptr = wd_idx = np.zeros(1, dtype=np.uint32)
            dual = dual_order(W_x, W_dual)
        else:
            positions = sp.csc_matrix((np.arange(W_dual.nnz, dtype=np.int64), W_dual.indices,
                                       W_dual.indptr), shape=W_dual.shape).tocsr()
            positions.sort_indices()
            wd_ptr = unsigned_indices(positions.indptr)
            wd_idx = unsigned_indices(positions.indices)
            dual = np.asarray(positions.data, dtype=np.int64)
        return cls(wx_ptr=unsigned_indices(W_x.indptr), wx_idx=unsigned_indices(W_x.indices),
                   scatter_duals=scatter, wd_ptr=wd_ptr, wd_idx=wd_idx, wd_order=dual,
                   q_diagonal=q_diagonal, fan_x=fan_x, fan_g=fan_g, axons_x=axons_x,
                   axons_g=axons_g, csr_rows=_rows_with_entries(W_x.indptr, n))

    @classmethod
    def _interleaved(cls, W_x: sp.csr_matrix, W_dual: sp.csc_matrix, fan_x: np.ndarray,
                     fan_g: np.ndarray, axons_x: np.ndarray, axons_g: np.ndarray,
                     order: NeuronOrder) -> KernelPattern:
        """W_x's pattern permuted into `order` (each entry remembered by its position in
        W_x.data), split into the constraint rows' diagonal runs and the CSR entries left; the
        dual weights located through `dual_order`; the fan-outs permuted."""
        n = W_x.shape[1]
        first = int(W_x.indptr[n])
        dual = dual_order(W_x, W_dual)
        if dual is None:
            dual = np.arange(W_x.nnz - first, dtype=np.int64)
        # positions of W_x.data in the new order: a CSR matrix holding positions as its values
        # (one-based, so that no position is a zero that indexing might drop)
        positions = sp.csr_matrix((np.arange(1, W_x.nnz + 1, dtype=np.int64), W_x.indices,
                                   W_x.indptr), shape=W_x.shape)[order.accumulators][:, order.variables]
        positions.sort_indices()
        if positions.nnz != W_x.nnz:
            raise ValueError(f"the neuron order keeps {positions.nnz} of W_x's {W_x.nnz} entries")
        ptr, idx, pos = positions.indptr, positions.indices, positions.data - 1
        head = int(ptr[n])
        runs = diagonal_runs(ptr[n:] - head, idx[head:])
        keep = np.concatenate([np.ones(head, dtype=bool), ~runs.in_run])
        row_of = np.repeat(np.arange(ptr.size - 1), np.diff(ptr))
        kept_ptr = np.concatenate([[0], np.cumsum(np.bincount(row_of[keep],
                                                              minlength=ptr.size - 1))])
        kept_pos = pos[keep]
        run_pos = pos[head:][runs.entries]
        runs = replace(runs, entries=run_pos)
        return cls(wx_ptr=unsigned_indices(kept_ptr), wx_idx=unsigned_indices(idx[keep]),
                   scatter_duals=True, wd_ptr=np.zeros(1, dtype=np.uint32),
                   wd_idx=np.zeros(1, dtype=np.uint32),
                   wd_order=dual[kept_pos[int(kept_ptr[n]):] - first],
                   q_diagonal=_q_is_diagonal(kept_ptr, idx[keep], n),
                   fan_x=fan_x[order.variables], fan_g=fan_g[order.rows],
                   axons_x=axons_x[order.variables], axons_g=axons_g[order.rows],
                   wx_positions=kept_pos, csr_rows=_rows_with_entries(kept_ptr, n),
                   order=order, runs=runs, run_dual=dual[run_pos - first])

    def weights(self, W_x: sp.csr_matrix, W_dual: sp.csc_matrix
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The kernel's weights from the network's current values (they change per QP): the
        CSR's, the A' products', and the runs' W_x and W_dual weights, narrowed when they fit."""
        picks = [(W_x.data, self.wx_positions), (W_dual.data, self.wd_order)]
        if self.runs is not None:
            picks += [(W_x.data, self.runs.entries), (W_dual.data, self.run_dual)]
        taken = [narrow_take(values, positions) for values, positions in picks]
        if len({w.dtype for w in taken}) > 1:  # one width for all: one compiled kernel each
            taken = [w.astype(np.int64) for w in taken]
        if self.runs is None:
            taken += [taken[0][:0], taken[0][:0]]
        wx, wd, run_w, run_wd = taken
        return wx, wd, run_w, run_wd

    def run_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, length, offset) of the runs; empty arrays in the stored order."""
        if self.runs is None:
            empty = np.zeros(0, dtype=np.uint64)
            return empty, empty, empty, empty
        r = self.runs
        return r.row, r.col, r.length, r.offset

    def dual_weights(self, W_dual: sp.csc_matrix) -> np.ndarray:
        """W_dual's values in the order the kernel reads them (the values change per QP)."""
        return W_dual.data if self.wd_order is None else W_dual.data[self.wd_order]


def _rows_with_entries(indptr: np.ndarray, n: int) -> np.ndarray:
    """The constraint rows (rows n, n + 1, ... of a CSR pattern, numbered from 0) with entries."""
    return np.flatnonzero(np.diff(np.asarray(indptr[n:], dtype=np.int64)) > 0).astype(np.uint32)


def _q_is_diagonal(indptr: np.ndarray, indices: np.ndarray, n: int) -> bool:
    """Every one of the first n rows holds exactly its diagonal entry."""
    return bool(np.array_equal(indptr[: n + 1], np.arange(n + 1))
                and np.array_equal(indices[:n], np.arange(n)))


def dual_order(W_x: sp.csr_matrix, W_dual: sp.csc_matrix) -> np.ndarray | None:
    """Positions in W_dual.data of the entries of W_x's constraint rows, in W_x's order (None:
    the identity). W_dual is [A; G]', so its column c is W_x's row n + c.

    Raises:
        ValueError: the two matrices do not hold the same constraint pattern.
    """
    n = W_x.shape[1]
    first = int(W_x.indptr[n])
    rows_ptr = W_x.indptr[n:] - first
    rows_idx = W_x.indices[first:]
    if (np.array_equal(rows_ptr, W_dual.indptr) and np.array_equal(rows_idx, W_dual.indices)):
        return None
    m = W_dual.shape[1]
    if W_dual.shape[0] != n or rows_ptr.size != m + 1 or rows_idx.size != W_dual.nnz:
        raise ValueError(f"W_dual {W_dual.shape} with {W_dual.nnz} entries is not the transpose "
                         f"of W_x's constraint rows ({m} rows, {rows_idx.size} entries)")
    row_of_x = np.repeat(np.arange(m), np.diff(rows_ptr))
    col_of_d = np.repeat(np.arange(m), np.diff(W_dual.indptr))
    order_x = np.lexsort((rows_idx, row_of_x))
    order_d = np.lexsort((W_dual.indices, col_of_d))
    if not (np.array_equal(row_of_x[order_x], col_of_d[order_d])
            and np.array_equal(rows_idx[order_x], W_dual.indices[order_d])):
        raise ValueError("W_dual is not the transpose of W_x's constraint rows")
    positions = np.empty(rows_idx.size, dtype=np.int64)
    positions[order_x] = order_d
    return positions


def narrow_weights(weights: np.ndarray) -> np.ndarray:
    """Integer weights as int32 when every one fits (the usual case: 8-bit mantissas aligned to a
    shared exponent), else unchanged: the gathers then stream half the bytes, and the products
    are still formed and summed in int64 (numba widens int32 * int64), so the sums are the same.
    Float weights are returned as they are."""
    if weights.dtype != np.int64 or weights.size == 0:
        return weights
    if int(weights.max()) > _INT32_MAX or int(weights.min()) < _INT32_MIN:
        return weights
    return weights.astype(np.int32)


@_njit
def _take_int32(values, positions, out):
    """out[i] = values[positions[i]] while every value fits int32; False at the first that
    does not."""
    for i in range(positions.shape[0]):
        v = values[positions[i]]
        if v > _INT32_MAX or v < _INT32_MIN:
            return False
        out[i] = v
    return True


def narrow_take(values: np.ndarray, positions: np.ndarray | None) -> np.ndarray:
    """values[positions] (values itself for None) as `narrow_weights` would give it, in one
    compiled pass for int64 values (this runs at every solve)."""
    if positions is None:
        return narrow_weights(values)
    if values.dtype != np.int64 or numba is None:
        return narrow_weights(values[positions])
    out = np.empty(positions.shape[0], dtype=np.int32)
    return out if _take_int32(values, positions, out) else values[positions]


def unsigned_indices(indices: np.ndarray) -> np.ndarray:
    """CSR/CSC index arrays as unsigned integers: numba then skips the negative-index wraparound
    test on every access (measured 2x on the gathers at N = 100)."""
    dtype = np.uint32 if indices.size == 0 or int(indices.max()) < 2**32 else np.uint64
    return np.ascontiguousarray(indices, dtype=dtype)
