"""Partial condensing: the states inside every block of c stages eliminated through their own
dynamics rows, so the chip solves a chain of N / c blocks instead of N stages.

An MPC QP that declares its horizon N and its states per stage n_x (`qp.problem.HORIZON_KEY`,
`STAGE_N_STATE_KEY`) stores z = [x_0, u_0, ..., x_{N-1}, u_{N-1}, x_N], and its first (N + 1) n_x
equality rows define the states: row block 0 is x_0 = b_0, row block j >= 1 is
x_j + F_j [x_{j-1}; u_{j-1}] = b_j (an exact identity on x_j). Keeping x_c, x_2c, ..., x_N and
every input as variables y and rolling the other states out inside their block gives z = T y + t
and the same QP in y:

    min ½ y'(T'PT) y + (T'(P t + q))'y   s.t.   A_kept T y = b_kept - A_kept t

(same optimum; the kept rows keep their multipliers; the eliminated rows' multipliers follow from
stationarity by back substitution, `expand_duals`). Why: PIPG's dual converges at a rate set by
the conditioning of A, and a dynamics chain's smallest singular value falls like 1 / N: a chain
of N / c blocks converges far faster per iteration (docs/convergence-lab.md). The chip runs the
published solver on the condensed QP: a host-side reparametrisation, like the preconditioner.
Each block's Hessian is dense (n_x + c n_u square), and so are the kept rows on the two blocks
they touch: more synapses per block, fewer neurons and rows.

Requirements, checked at set-up (a `CondensingError` names the first one broken): equality rows
only (no inequality rows, no finite bounds), the defining rows as above, every other equality
row within one stage (e.g. foot-velocity rows), P within stages. The sparsity pattern of the
condensed QP is the structural closure of the set-up QP's patterns, fixed for later updates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from neuro_solver import condensing_loops as loops
from neuro_solver.exceptions import CondensingError
from neuro_solver.preconditioning import CsrPattern
from qp.problem import HORIZON_KEY, QP, STAGE_N_STATE_KEY

_PATTERN_SEED = 20250  # the random values that find the structural pattern at set-up


@dataclass(frozen=True)
class StageStructure:
    """Where stage k's variables are: [k S, k S + S) for k < N, [N S, N S + n_x) for x_N."""

    horizon: int
    n_states: int
    stage_size: int

    @classmethod
    def of(cls, qp: QP) -> StageStructure:
        """The structure the QP declares in its metadata.

        Raises:
            CondensingError: no horizon or states per stage declared, or sizes that do not fit.
        """
        meta = qp.metadata or {}
        horizon, n_states = meta.get(HORIZON_KEY), meta.get(STAGE_N_STATE_KEY)
        if not isinstance(horizon, (int, np.integer)) or not isinstance(n_states,
                                                                       (int, np.integer)):
            raise CondensingError(f"QP {qp.name!r} declares no {HORIZON_KEY!r} and "
                                  f"{STAGE_N_STATE_KEY!r} in its metadata: not a stage-ordered "
                                  f"MPC QP that can be condensed")
        horizon, n_states = int(horizon), int(n_states)
        stage, rest = divmod(qp.n_variables - n_states, max(horizon, 1))
        if horizon < 1 or n_states < 1 or rest or stage <= n_states:
            raise CondensingError(f"QP {qp.name!r}: {qp.n_variables} variables do not make "
                                  f"{horizon} stages of {n_states} states plus inputs and a "
                                  f"terminal state")
        if qp.n_eq < (horizon + 1) * n_states:
            raise CondensingError(f"QP {qp.name!r}: {qp.n_eq} equality rows, fewer than the "
                                  f"{(horizon + 1) * n_states} that define the states")
        return cls(horizon, n_states, stage)

    def size(self, k: int) -> int:
        return self.n_states if k == self.horizon else self.stage_size

    def stage_of(self, column: np.ndarray) -> np.ndarray:
        return np.minimum(column // self.stage_size, self.horizon)


@dataclass(frozen=True)
class _Pattern:
    """One condensed matrix's fixed CSC pattern and the CSC position of each slot of the loop's
    flat tile layout (-1: not in the pattern)."""

    indptr: np.ndarray
    indices: np.ndarray
    target: np.ndarray
    shape: tuple[int, int]

    @classmethod
    def of(cls, dense: np.ndarray, rows: np.ndarray, cols: np.ndarray,
           shape: tuple[int, int]) -> _Pattern:
        """From the slots' values (random data: the structural pattern) and their (row, column)
        in the condensed matrix."""
        slot = np.flatnonzero(dense)
        r, c = rows[slot], cols[slot]
        order = np.lexsort((r, c))
        slot, r, c = slot[order], r[order], c[order]
        key = c * shape[0] + r
        if key.size and np.any(np.diff(key) == 0):
            raise CondensingError("condensed tiles overlap (an internal error)")
        indptr = np.zeros(shape[1] + 1, dtype=np.int64)
        np.add.at(indptr, c + 1, 1)
        target = np.full(dense.size, -1, dtype=np.int64)
        target[slot] = np.arange(slot.size)
        return cls(np.cumsum(indptr), r.astype(np.int64), target, shape)

    @property
    def nnz(self) -> int:
        return int(self.indices.size)

    def matrix(self, data: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


class Condensing:
    """The map z = T y + t of one QP family (sparsity fixed at construction) and the condensed
    QP of each update (see the module docstring).

    Args:
        qp: the set-up QP (its patterns fix the condensed patterns).
        block_stages: c >= 1; the states of stages c, 2c, ... and N stay variables (c = 1 only
            eliminates x_0, which the initial-state rows fix).

    Raises:
        CondensingError: the QP does not have the required structure.
    """

    def __init__(self, qp: QP, block_stages: int) -> None:
        if not isinstance(block_stages, int) or block_stages < 1:
            raise CondensingError(f"block_stages must be an int >= 1, got {block_stages!r}")
        if qp.n_ineq or np.any(np.isfinite(qp.lb)) or np.any(np.isfinite(qp.ub)):
            raise CondensingError(f"QP {qp.name!r}: condensing takes equality rows only (no "
                                  f"inequality rows, no finite bounds)")
        self.structure = s = StageStructure.of(qp)
        self.block_stages = block_stages
        n, nx, S = s.horizon, s.n_states, s.stage_size
        kept_stages = sorted({j for j in range(block_stages, n + 1, block_stages)} | {n})
        starts = [0] + kept_stages
        self.blocks = [(starts[b], starts[b + 1] if b + 1 < len(starts) else n + 1)
                       for b in range(len(starts))]
        self.block_of = np.empty(n + 1, dtype=np.int64)
        for b, (lo, hi) in enumerate(self.blocks):
            self.block_of[lo:hi] = b
        # free variables, block by block: the kept state, then the block's inputs
        free: list[np.ndarray] = []
        self.block_columns: list[np.ndarray] = []
        self._input_offset = np.zeros(n, dtype=np.int64)  # a stage's first input in its block
        start = 0
        for lo, hi in self.blocks:
            cols = [np.arange(lo * S, lo * S + nx)] if lo >= 1 else []
            width = nx if lo >= 1 else 0
            for k in range(lo, min(hi, n)):
                self._input_offset[k] = width
                cols.append(np.arange(k * S + nx, k * S + S))
                width += S - nx
            free.append(np.concatenate(cols))
            self.block_columns.append(np.arange(start, start + width))
            start += width
        self.free = np.concatenate(free).astype(np.int64)
        self.kept_state_stages = np.array(kept_stages, dtype=np.int64)
        self._dependent = np.ones(n + 1, dtype=bool)
        self._dependent[kept_stages] = False
        self._classify_entries(qp)
        self._layout()
        rng = np.random.default_rng(_PATTERN_SEED)
        a_rand = rng.uniform(0.5, 1.5, self._A_pattern.nnz) * rng.choice([-1.0, 1.0],
                                                                       self._A_pattern.nnz)
        a_rand[self._id_sel] = 1.0
        p_rand = rng.uniform(0.5, 1.5, self._P_pattern.nnz)
        q_slots, a_slots = self._q_slots[0].size, self._a_slots[0].size
        q_dense, a_dense, *_ = self._values(  # every slot its own target: the dense tiles
            a_rand, p_rand, np.zeros(qp.n_variables), np.zeros(qp.n_eq),
            np.arange(q_slots, dtype=np.int64), q_slots, np.arange(a_slots, dtype=np.int64),
            a_slots)
        self._P_out = _Pattern.of(q_dense, *self._q_slots, (self.n_free, self.n_free))
        self._A_out = _Pattern.of(a_dense, *self._a_slots, (self.kept_rows.size, self.n_free))
        self._maps: _Maps | None = None
        self._qp: QP | None = None
        self.eq_blocks = tuple(
            (name, int(np.searchsorted(self.kept_rows, lo)), int(np.searchsorted(self.kept_rows, hi)))
            for name, lo, hi in qp.eq_blocks
            if np.searchsorted(self.kept_rows, hi) > np.searchsorted(self.kept_rows, lo))

    @property
    def n_free(self) -> int:
        return int(self.free.size)

    # ---- structure ----------------------------------------------------------------------------
    def _classify_entries(self, qp: QP) -> None:
        """Where every stored entry of A and P goes: the identity on x_j, F_j, a stage's other
        rows R, a stage's cost block."""
        s = self.structure
        n, nx, S = s.horizon, s.n_states, s.stage_size
        n_def = (n + 1) * nx
        self._A_pattern = A = CsrPattern.of(qp.A)
        self._P_pattern = P = CsrPattern.of(qp.P)
        rows, cols = A.rows, A.indices
        stage_c = s.stage_of(cols)
        local_c = cols - stage_c * S
        defining = rows < n_def
        block_r = np.where(defining, rows // nx, -1)
        local_r = rows % nx
        identity = defining & (stage_c == block_r) & (local_c < nx)
        if np.any(identity & (local_c != local_r)):
            raise CondensingError(f"QP {qp.name!r}: a state-defining row has an off-diagonal "
                                  f"entry on its own state")
        f_entry = defining & (block_r >= 1) & (stage_c == block_r - 1)
        if np.any(defining & ~identity & ~f_entry):
            r = int(rows[np.flatnonzero(defining & ~identity & ~f_entry)[0]])
            raise CondensingError(f"QP {qp.name!r}: row {r} defines a state but reaches beyond "
                                  f"the previous stage")
        n_identity = np.zeros(n_def, dtype=np.int64)
        np.add.at(n_identity, rows[identity], 1)
        if np.any(n_identity != 1):
            raise CondensingError(f"QP {qp.name!r}: row {int(np.argmax(n_identity != 1))} does "
                                  f"not hold the identity on its own state")
        self._id_sel = np.flatnonzero(identity)
        self._f_sel = np.flatnonzero(f_entry)
        self._f_local = np.stack([local_r[f_entry], local_c[f_entry]], axis=1)
        other_rows = np.arange(n_def, qp.n_eq)
        other = ~defining
        self._other_stage = np.full(other_rows.size, -1, dtype=np.int64)
        r_other = rows[other] - n_def
        for i, st in zip(r_other, stage_c[other]):
            if self._other_stage[i] not in (-1, st):
                raise CondensingError(f"QP {qp.name!r}: equality row {n_def + int(i)} spans "
                                      f"two stages")
            self._other_stage[i] = st
        if np.any(self._other_stage < 0):
            raise CondensingError(f"QP {qp.name!r}: equality row "
                                  f"{n_def + int(np.argmax(self._other_stage < 0))} is empty")
        self._r_sel = np.flatnonzero(other)
        self._r_col = local_c[other]
        self._n_other = other_rows.size
        p_stage_r, p_stage_c = s.stage_of(P.rows), s.stage_of(P.indices)
        if np.any(p_stage_r != p_stage_c):
            raise CondensingError(f"QP {qp.name!r}: P couples two stages")
        kept_def = np.concatenate([np.arange(j * nx, (j + 1) * nx)
                                   for j in self.kept_state_stages])
        self.kept_rows = np.concatenate([kept_def, other_rows]).astype(np.int64)
        kept_index = np.full(qp.n_eq, -1, dtype=np.int64)
        kept_index[self.kept_rows] = np.arange(self.kept_rows.size)
        self._defining_index = {int(j): kept_index[j * nx:(j + 1) * nx]
                                for j in self.kept_state_stages}

    def _layout(self) -> None:
        """The loop's index arrays: the blocks, F's, P's and the other rows' entries per stage,
        and each tile slot's (row, column) in the condensed matrices."""
        s = self.structure
        n, nx, S = s.horizon, s.n_states, s.stage_size
        n_def = (n + 1) * nx
        A, P = self._A_pattern, self._P_pattern
        starts = np.array([c[0] if c.size else 0 for c in self.block_columns], dtype=np.int64)
        widths = np.array([c.size for c in self.block_columns], dtype=np.int64)
        self._blocks = np.array([(lo, hi, st, w) for (lo, hi), st, w
                                 in zip(self.blocks, starts, widths)], dtype=np.int64)
        stages = np.arange(n + 2)
        self._f_ptr = np.searchsorted(A.rows[self._f_sel] // nx, stages).astype(np.int64)
        self._f_entries = np.concatenate([self._f_local, self._f_sel[:, None]], axis=1)
        p_stage = s.stage_of(P.rows)
        self._p_ptr = np.searchsorted(p_stage, stages).astype(np.int64)
        self._p_entries = np.stack([P.rows - p_stage * S, P.indices - p_stage * S,
                                    np.arange(P.nnz)], axis=1)
        r_row = A.rows[self._r_sel] - n_def
        entry_ptr = np.searchsorted(r_row, np.arange(self._n_other + 1))
        order = np.argsort(self._other_stage, kind="stable")
        n_kept_def = self.kept_rows.size - self._n_other
        self._o_ptr = np.searchsorted(self._other_stage[order], stages).astype(np.int64)
        self._o_rows = np.stack([n_kept_def + order, n_def + order, entry_ptr[order],
                                 entry_ptr[order + 1]], axis=1).astype(np.int64)
        self._oe_entries = np.stack([self._r_col, self._r_sel], axis=1).astype(np.int64)
        self._def_kept = np.full(n + 1, -1, dtype=np.int64)
        for j, index in self._defining_index.items():
            self._def_kept[j] = index[0]
        W = int(widths.max())
        q_block, q_i, q_j = np.unravel_index(np.arange(len(self.blocks) * W * W),
                                             (len(self.blocks), W, W))
        self._q_slots = (starts[q_block] + q_i, starts[q_block] + q_j)
        row_block = np.empty(self.kept_rows.size, dtype=np.int64)
        for j, index in self._defining_index.items():
            row_block[index] = self.block_of[j]
        row_block[n_kept_def:] = self.block_of[self._other_stage]
        a_row, half, a_j = np.unravel_index(np.arange(self.kept_rows.size * 2 * W),
                                            (self.kept_rows.size, 2, W))
        a_block = np.maximum(row_block[a_row] - 1 + half, 0)
        self._a_slots = (a_row, starts[a_block] + a_j)

    # ---- per update ---------------------------------------------------------------------------
    def _values(self, a: np.ndarray, p: np.ndarray, q: np.ndarray, b: np.ndarray,
                q_target: np.ndarray, nnz_q: int, a_target: np.ndarray,
                nnz_a: int) -> tuple[np.ndarray, ...]:
        """The compiled pass (`condensing_loops.condensed_values`) on A's and P's data (CSR
        order), q and b, writing each tile slot to its target (see the loop's docstring)."""
        s = self.structure
        return loops.condensed_values(
            np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(p, dtype=float),
            np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(b, dtype=float),
            s.horizon, s.n_states, s.stage_size, self._blocks, self._input_offset, self._f_ptr,
            self._f_entries, self._p_ptr, self._p_entries, self._o_ptr, self._o_rows,
            self._oe_entries, self._def_kept, q_target, nnz_q, a_target, nnz_a)

    def reduce(self, qp: QP) -> QP:
        """This update's condensed QP (the set-up's patterns; names of the kept row blocks).

        Raises:
            SparsityPatternError: A or P changed pattern since set-up.
            CondensingError: a state-defining row's identity entry is not exactly 1.
        """
        a = self._A_pattern.data_of(qp.A, "A")
        if not np.all(a[self._id_sel] == 1.0):
            raise CondensingError(f"QP {qp.name!r}: a state-defining row's entry on its own "
                                  f"state is not 1")
        p = self._P_pattern.data_of(qp.P, "P")
        P_data, A_data, q_c, b_c, M, t, F = self._values(
            a, p, qp.q, qp.b, self._P_out.target, self._P_out.nnz, self._A_out.target,
            self._A_out.nnz)
        self._maps, self._qp = _Maps(M=M, t=t, F=F), qp
        n = self.n_free
        P, A = self._P_out.matrix(P_data), self._A_out.matrix(A_data)
        return QP(P=P, q=q_c, A=A, b=b_c, G=sp.csc_matrix((0, n)), h=np.zeros(0),
                  lb=np.full(n, -np.inf), ub=np.full(n, np.inf), eq_blocks=self.eq_blocks,
                  name=f"{qp.name} (condensed, {self.block_stages} stages per block)")

    # ---- maps between the two QPs --------------------------------------------------------------
    def _current(self) -> tuple[_Maps, QP]:
        if self._maps is None or self._qp is None:
            raise CondensingError("condensing maps used before reduce")
        return self._maps, self._qp

    def restrict(self, z: np.ndarray) -> np.ndarray:
        """The condensed variables of a point z of the original QP (its kept states and inputs)."""
        return np.asarray(z, dtype=float)[..., self.free]

    def restrict_duals(self, y_eq: np.ndarray) -> np.ndarray:
        """The kept rows' multipliers."""
        return np.asarray(y_eq, dtype=float)[self.kept_rows]

    def expand(self, y: np.ndarray) -> np.ndarray:
        """z = T y + t for one point (n_free,) or a stack of points (k, n_free)."""
        maps, qp = self._current()
        s = self.structure
        y = np.asarray(y, dtype=float)
        stack = np.ascontiguousarray(y.reshape(-1, y.shape[-1]))
        z = loops.expanded(stack, maps.M, maps.t, self._blocks, s.horizon, s.n_states,
                           s.stage_size, qp.n_variables)
        return z.reshape(y.shape[:-1] + (qp.n_variables,))

    def expand_duals(self, z: np.ndarray, y_kept: np.ndarray) -> np.ndarray:
        """Multipliers of every equality row of the original QP: the kept rows' as given, the
        eliminated defining rows' from stationarity in their states, back to front per block."""
        maps, qp = self._current()
        s = self.structure
        nx = s.n_states
        y = np.zeros(qp.n_eq)
        y[self.kept_rows] = y_kept
        h = qp.P @ z + qp.q + qp.A.T @ y
        for lo, hi in self.blocks:
            for k in range(min(hi, s.horizon + 1) - 1, lo - 1, -1):
                if not self._dependent[k]:
                    continue
                yk = -h[k * s.stage_size:k * s.stage_size + nx]
                if k + 1 <= s.horizon and self._dependent[k + 1]:
                    yk -= maps.F[k][:, :nx].T @ y[(k + 1) * nx:(k + 2) * nx]
                y[k * nx:(k + 1) * nx] = yk
        return y


@dataclass(frozen=True)
class _Maps:
    """One update's stage maps v_k = M[k, :size, :width] y_block + t[k, :size] and the dynamics'
    F[k - 1] = the defining rows of x_k on stage k - 1."""

    M: np.ndarray
    t: np.ndarray
    F: np.ndarray
