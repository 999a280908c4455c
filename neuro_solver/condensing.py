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
class _Tiles:
    """Dense tiles of one condensed matrix and the fixed CSC pattern gathered from them."""

    offsets: np.ndarray  # where each tile starts in the flat buffer
    shapes: tuple[tuple[int, int], ...]
    indptr: np.ndarray
    indices: np.ndarray
    gather: np.ndarray  # buffer position of every CSC entry
    shape: tuple[int, int]

    @classmethod
    def build(cls, tiles: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
              shape: tuple[int, int]) -> _Tiles:
        """From (row indices, column indices, values) of every tile, the pattern of the
        entries whose value is non-zero (values from random data: the structural pattern)."""
        offsets, shapes, rows, cols, pos = [], [], [], [], []
        start = 0
        for r, c, v in tiles:
            offsets.append(start)
            shapes.append(v.shape)
            i, j = np.nonzero(v)
            rows.append(r[i])
            cols.append(c[j])
            pos.append(start + i * v.shape[1] + j)
            start += v.size
        rows_a, cols_a, pos_a = (np.concatenate(a) for a in (rows, cols, pos))
        order = np.lexsort((rows_a, cols_a))
        rows_a, cols_a, pos_a = rows_a[order], cols_a[order], pos_a[order]
        key = cols_a * shape[0] + rows_a
        if key.size and np.any(np.diff(key) == 0):
            raise CondensingError("condensed tiles overlap (an internal error)")
        indptr = np.zeros(shape[1] + 1, dtype=np.int64)
        np.add.at(indptr, cols_a + 1, 1)
        return cls(np.array(offsets + [start], dtype=np.int64), tuple(shapes),
                   np.cumsum(indptr), rows_a.astype(np.int64), pos_a.astype(np.int64), shape)

    def matrix(self, values: list[np.ndarray]) -> sp.csc_matrix:
        buffer = np.concatenate([v.ravel() for v in values]) if values else np.zeros(0)
        return sp.csc_matrix((buffer[self.gather], self.indices, self.indptr), shape=self.shape)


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
        rng = np.random.default_rng(_PATTERN_SEED)
        a_rand = rng.uniform(0.5, 1.5, self._A_pattern.nnz) * rng.choice([-1.0, 1.0],
                                                                       self._A_pattern.nnz)
        a_rand[self._id_sel] = 1.0
        p_rand = rng.uniform(0.5, 1.5, self._P_pattern.nnz)
        tiles = self._tiles(a_rand, p_rand, np.zeros(qp.n_variables), np.zeros(qp.n_eq))
        self._Q_tiles = _Tiles.build(tiles.q_tiles, (self.n_free, self.n_free))
        self._A_tiles = _Tiles.build(tiles.a_tiles, (self.kept_rows.size, self.n_free))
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
        self._f_pos = ((block_r[f_entry] - 1) * nx + local_r[f_entry]) * S + local_c[f_entry]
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
        self._r_pos = r_other * S + local_c[other]
        self._n_other = other_rows.size
        p_stage_r, p_stage_c = s.stage_of(P.rows), s.stage_of(P.indices)
        if np.any(p_stage_r != p_stage_c):
            raise CondensingError(f"QP {qp.name!r}: P couples two stages")
        self._p_pos = (p_stage_r * S * S + (P.rows - p_stage_r * S) * S
                       + (P.indices - p_stage_c * S))
        kept_def = np.concatenate([np.arange(j * nx, (j + 1) * nx)
                                   for j in self.kept_state_stages])
        self.kept_rows = np.concatenate([kept_def, other_rows]).astype(np.int64)
        kept_index = np.full(qp.n_eq, -1, dtype=np.int64)
        kept_index[self.kept_rows] = np.arange(self.kept_rows.size)
        self._stage_other_rows = [np.flatnonzero(self._other_stage == k) for k in range(n + 1)]
        self._stage_other_index = [kept_index[n_def + r] for r in self._stage_other_rows]
        self._defining_index = {int(j): kept_index[j * nx:(j + 1) * nx]
                                for j in self.kept_state_stages}

    # ---- per update ---------------------------------------------------------------------------
    def _tiles(self, a: np.ndarray, p: np.ndarray, q: np.ndarray, b: np.ndarray) -> _Maps:
        """The stage maps v_k = M_k y_block + t_k and the condensed tiles from A's and P's data
        (CSR order), q and b."""
        s = self.structure
        n, nx, S = s.horizon, s.n_states, s.stage_size
        F = np.zeros(n * nx * S)
        F[self._f_pos] = a[self._f_sel]
        F = F.reshape(n, nx, S)
        R = np.zeros(self._n_other * S)
        R[self._r_pos] = a[self._r_sel]
        R = R.reshape(self._n_other, S)
        Pst = np.zeros((n + 1) * S * S)
        Pst[self._p_pos] = p
        Pst = Pst.reshape(n + 1, S, S)
        n_def = (n + 1) * nx
        M: list[np.ndarray] = []
        t: list[np.ndarray] = []
        q_tiles, a_tiles = [], []
        g = np.zeros(self.n_free)
        b_kept = np.zeros(self.kept_rows.size)
        for blk, (lo, hi) in enumerate(self.blocks):
            cols = self.block_columns[blk]
            width = cols.size
            H = np.zeros((width, width))
            for k in range(lo, min(hi, n + 1)):
                size = s.size(k)
                Mk = np.zeros((size, width))
                tk = np.zeros(size)
                if k == lo and lo >= 1:
                    Mk[:nx, :nx] = np.eye(nx)
                elif k == 0:
                    tk[:nx] = b[:nx]
                else:
                    Fk = F[k - 1]
                    Mk[:nx] = -Fk @ M[k - 1]
                    tk[:nx] = b[k * nx:(k + 1) * nx] - Fk @ t[k - 1]
                if k < n:
                    off = self._input_offset[k]
                    Mk[nx:, off:off + S - nx] = np.eye(S - nx)
                M.append(Mk)
                t.append(tk)
                Pk = Pst[k, :size, :size]
                PM = Pk @ Mk
                H += Mk.T @ PM
                g[cols] += Mk.T @ (Pk @ tk + q[k * S:k * S + size])
                rows_k = self._stage_other_rows[k]
                if rows_k.size:
                    Rk = R[rows_k, :size]
                    idx = self._stage_other_index[k]
                    a_tiles.append((idx, cols, Rk @ Mk))
                    b_kept[idx] = b[n_def + rows_k] - Rk @ tk
            q_tiles.append((cols, cols, 0.5 * (H + H.T)))
            if lo >= 1:  # the kept state's defining rows reach the previous block
                Fk = F[lo - 1]
                idx = self._defining_index[lo]
                prev_cols = self.block_columns[blk - 1]
                a_tiles.append((idx, prev_cols, Fk @ M[lo - 1]))
                a_tiles.append((idx, cols[:nx], np.eye(nx)))
                b_kept[idx] = b[lo * nx:(lo + 1) * nx] - Fk @ t[lo - 1]
        return _Maps(M=M, t=t, F=F, R=R, q_tiles=q_tiles, a_tiles=a_tiles, g=g, b=b_kept)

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
        maps = self._tiles(a, p, qp.q, qp.b)
        self._maps, self._qp = maps, qp
        n = self.n_free
        P = self._Q_tiles.matrix([v for _, _, v in maps.q_tiles])
        A = self._A_tiles.matrix([v for _, _, v in maps.a_tiles])
        return QP(P=P, q=maps.g, A=A, b=maps.b, G=sp.csc_matrix((0, n)), h=np.zeros(0),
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
        z = np.empty(y.shape[:-1] + (qp.n_variables,))
        for k in range(s.horizon + 1):
            cols = self.block_columns[self.block_of[k]]
            lo = k * s.stage_size
            z[..., lo:lo + s.size(k)] = y[..., cols] @ maps.M[k].T + maps.t[k]
        return z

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
    """One update's stage maps and condensed tiles."""

    M: list[np.ndarray]
    t: list[np.ndarray]
    F: np.ndarray
    R: np.ndarray
    q_tiles: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    a_tiles: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    g: np.ndarray
    b: np.ndarray
