"""Host-side Ruiz preconditioning and the 2**s scale, exactly as lava-optimization 0.5.0 does it.

docs/loihi2-fixed-point.md, section 3.1: each Ruiz pass takes the row 2-norms of the current scaled matrix,
`d_l = 1/sqrt(row_norm)`, and (non-square) `d_r = 1/sqrt(col_norm)` (square: `d_r = d_l`), then
replaces M by diag(d_l) M diag(d_r). Only the left factors are accumulated:

    D = left factor of Ruiz(Q):  Q_pre = D Q D,    p_pre = D p,    x = D x_pre
    E = left factor of Ruiz(A):  A_pre = E A D,    k_pre = E k

Our extensions (not in Intel's solver) follow the same rule, decided here:

    F = 1 / row 2-norms of G D:   G_pre = F G D,   h_pre = F h      (F > 0 keeps G z <= h)
    bounds:  lb_pre = lb / D,  ub_pre = ub / D                      (x = D x_pre, D > 0)

Option (not what lava does, off by default): `equilibrate_A_after_D` computes E by Ruiz on A D
instead of the raw A. On MPC QPs whose cost weights span 1e-3..1e3, D spans 0.03..160 and the
reference's A_pre = E A D has row norms from 0.16 to 16: one 8-bit block exponent then rounds the
small rows to 0 or -2**e, and the fixed mode converges to a visibly different problem.

G gets its own scaling rather than sharing E with A, so lava's path for A is unchanged when
inequalities are added. Unlike A (whose E the library computes by Ruiz on the raw A), F
normalises the rows of G D, the matrix the constraint neurons actually see: with MPC cost
weights spanning 1e-3..50, Ruiz on the raw G (or on G D, whose discarded column factors undo the
row balance) left sigma(G_pre'G_pre) at 80..2000, starving beta. Unit rows keep every
inequality row's dual on the same scale as the equality rows'.

Option `method="kkt"` (NOT what lava does; host-side only, the chip runs the resulting weights
unchanged): D from OSQP's modified Ruiz (infinity norms) on the KKT matrix [[Q, A'], [A, 0]],
so D balances the cost AND the equality columns, then E = `UNIT_ROW_NORM` / row 2-norms of A D
(unit rows, the rule F uses for G). On the closed-loop MPC QPs (N = 25) lava's path leaves
sigma(A_pre'A_pre) ~ 870 with row norms 0.16..16 (beta_0 ~ 4e-5, the dual barely moves in 300
iterations, small rows quantise to 0); "kkt" gives sigma ~ 6, beta_0 ~ 2e-3 and a 7x smaller
relative primal residual in fixed precision (see docs/neuro-closed-loop.md).

The host scale multiplies every right-hand side (p, k, h, bounds) by
2**s, which scales the solution by 2**s; `to_original` divides it out.

All operations work on CSR data arrays with the sparsity pattern fixed at construction, so
`refresh` (the MPC's per-tick update) re-runs Ruiz vectorised without rebuilding structure.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from neuro_solver.exceptions import PreconditioningError, SparsityPatternError
from qp.problem import QP

try:  # scipy's compiled products on bare CSR arrays: no matrix object (and its checks) per call
    from scipy.sparse import _sparsetools
except ImportError:  # pragma: no cover - private module; the public operators then
    _sparsetools = None

try:  # the Ruiz passes and the CSC -> CSR sort compiled (every set-up and update runs them)
    import numba
except ImportError:  # pragma: no cover - numba is a dependency
    numba = None


@dataclass(frozen=True)
class CsrPattern:
    """The fixed sparsity of one matrix, with each stored entry's row index (for bincount).

    A QP's matrices are CSC (`qp.problem.QP`); for a canonical CSC source the pattern also keeps
    that CSC's arrays and where each of its entries lands in the CSR, so `data_of` on a matrix
    with the same CSC pattern (every per-tick update) is one gather, not a conversion.
    """

    shape: tuple[int, int]
    indptr: np.ndarray
    indices: np.ndarray
    rows: np.ndarray
    csc_indptr: np.ndarray | None = None
    csc_indices: np.ndarray | None = None
    csc_to_csr: np.ndarray | None = None

    @classmethod
    def of(cls, matrix: sp.spmatrix) -> CsrPattern:
        if sp.issparse(matrix) and matrix.format == "csc" and matrix.has_canonical_format:
            return cls._of_canonical_csc(matrix)
        m = sp.csr_matrix(matrix)
        m.sum_duplicates()
        m.sort_indices()
        rows = np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(m.indptr))
        return cls(shape=m.shape, indptr=m.indptr.copy(), indices=m.indices.copy(), rows=rows)

    @classmethod
    def _of_canonical_csc(cls, matrix: sp.csc_matrix) -> CsrPattern:
        """The CSR pattern of a CSC matrix without duplicates and with sorted rows: a stable
        sort of its entries by row keeps each row's columns ascending (a counting sort, compiled
        when numba is there: every emulator set-up reads three matrices)."""
        n_rows, n_cols = matrix.shape
        csc_indptr = np.asarray(matrix.indptr)
        csc_indices = np.asarray(matrix.indices)
        if _csc_to_csr is None:  # pragma: no cover - numba is a dependency
            order = np.argsort(csc_indices, kind="stable")
            columns = np.repeat(np.arange(n_cols, dtype=csc_indices.dtype),
                                np.diff(csc_indptr))[order]
            counts = np.bincount(csc_indices, minlength=n_rows)
            indptr = np.zeros(n_rows + 1, dtype=csc_indptr.dtype)
            np.cumsum(counts, out=indptr[1:])
            rows = np.repeat(np.arange(n_rows, dtype=np.int64), counts)
        else:
            indptr = np.zeros(n_rows + 1, dtype=csc_indptr.dtype)
            columns = np.empty(csc_indices.shape[0], dtype=csc_indices.dtype)
            rows = np.empty(csc_indices.shape[0], dtype=np.int64)
            order = np.empty(csc_indices.shape[0], dtype=np.int64)
            _csc_to_csr(csc_indptr, csc_indices, n_rows, indptr, columns, rows, order)
        return cls(shape=matrix.shape, indptr=indptr, indices=columns, rows=rows,
                   csc_indptr=csc_indptr.copy(), csc_indices=csc_indices.copy(),
                   csc_to_csr=order.astype(np.int64, copy=False))

    @property
    def nnz(self) -> int:
        return int(self.indices.shape[0])

    def data_of(self, matrix: sp.spmatrix, name: str) -> np.ndarray:
        """The data array of `matrix` laid out in this pattern.

        Raises:
            SparsityPatternError: the matrix has a different shape or sparsity pattern.
        """
        if (self.csc_to_csr is not None and sp.issparse(matrix) and matrix.format == "csc"
                and matrix.shape == self.shape and np.array_equal(matrix.indptr, self.csc_indptr)
                and np.array_equal(matrix.indices, self.csc_indices)):
            return np.asarray(matrix.data, dtype=float)[self.csc_to_csr]
        m = sp.csr_matrix(matrix, dtype=float)
        m.sum_duplicates()
        m.sort_indices()
        if (m.shape != self.shape or m.nnz != self.nnz or not np.array_equal(m.indptr, self.indptr)
                or not np.array_equal(m.indices, self.indices)):
            raise SparsityPatternError(
                f"the sparsity pattern of {name} changed since setup (shape {self.shape} -> "
                f"{m.shape}, nnz {self.nnz} -> {m.nnz}); call setup again"
            )
        return np.asarray(m.data, dtype=float)

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        return sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape)

    def matvec(self, data: np.ndarray, x: np.ndarray) -> np.ndarray:
        """M x for M = (this pattern, data), float64."""
        x = np.ascontiguousarray(x, dtype=float)
        if _sparsetools is None:  # pragma: no cover
            return self.matrix(data) @ x
        out = np.zeros(self.shape[0])
        _sparsetools.csr_matvec(self.shape[0], self.shape[1], self.indptr, self.indices,
                                np.ascontiguousarray(data, dtype=float), x, out)
        return out

    def rmatvec(self, data: np.ndarray, y: np.ndarray) -> np.ndarray:
        """M' y for M = (this pattern, data), float64 (CSR arrays of M are CSC arrays of M')."""
        y = np.ascontiguousarray(y, dtype=float)
        if _sparsetools is None:  # pragma: no cover
            return self.matrix(data).T @ y
        out = np.zeros(self.shape[1])
        _sparsetools.csc_matvec(self.shape[1], self.shape[0], self.indptr, self.indices,
                                np.ascontiguousarray(data, dtype=float), y, out)
        return out


def _csc_to_csr_py(csc_indptr, csc_indices, n_rows, indptr, columns, rows, order):
    """Counting sort of a CSC pattern's entries by row, stable (columns ascend within a row):
    the CSR indptr, each entry's column and row, and the CSC position of each CSR entry."""
    for k in range(csc_indices.shape[0]):
        indptr[csc_indices[k] + 1] += 1
    for i in range(n_rows):
        indptr[i + 1] += indptr[i]
    fill = indptr[:-1].copy()
    for j in range(csc_indptr.shape[0] - 1):
        for k in range(csc_indptr[j], csc_indptr[j + 1]):
            i = csc_indices[k]
            pos = fill[i]
            fill[i] = pos + 1
            columns[pos] = j
            rows[pos] = i
            order[pos] = k


_csc_to_csr = (None if numba is None else
               numba.njit(cache=True, nogil=True)(_csc_to_csr_py))


def ruiz_left_factor(pattern: CsrPattern, data: np.ndarray, iterations: int,
                     name: str) -> np.ndarray:
    """Accumulated left Ruiz factor of a matrix given by (pattern, data), 2-norms (lava's
    preconditioner; every emulator setup runs it, so its passes are compiled when numba is there).

    Columns without stored entries get a right factor of 1 (their 1/sqrt(0) never multiplies a
    stored value, so this equals the dense computation).

    Raises:
        PreconditioningError: a row is zero (its factor would be 1/sqrt(0)); names the row.
    """
    n_rows, n_cols = pattern.shape
    data = np.ascontiguousarray(data, dtype=float)
    if data.shape != pattern.rows.shape:  # the compiled passes would read past the array
        raise PreconditioningError(f"Ruiz equilibration of {name}: {data.shape[0]} values for "
                                   f"{pattern.nnz} stored entries")
    iterations = operator.index(iterations)
    if iterations == 0 or n_rows == 0:
        return np.ones(n_rows)
    if _ruiz_left_passes is None:  # pragma: no cover - numba is a dependency
        return ruiz_left_factor_numpy(pattern, data, iterations, name)
    left, zero_row = _ruiz_left_passes(pattern.rows, pattern.indices, data, n_rows, n_cols,
                                       iterations)
    if zero_row >= 0:
        raise _zero_row_error(name, zero_row)
    return left


def _zero_row_error(name: str, row: int) -> PreconditioningError:
    return PreconditioningError(
        f"Ruiz equilibration of {name}: row {row} is zero (or not finite), so its "
        f"factor 1/sqrt(row norm) is undefined (lava's preconditioner); remove the row, "
        f"give it a non-zero entry, or use the kkt preconditioner, which takes zero rows"
    )


def ruiz_left_factor_numpy(pattern: CsrPattern, data: np.ndarray, iterations: int,
                           name: str) -> np.ndarray:
    """`ruiz_left_factor` in NumPy: the reference its compiled passes are tested against."""
    n_rows, n_cols = pattern.shape
    left = np.ones(n_rows)
    if iterations == 0 or n_rows == 0:
        return left
    square = n_rows == n_cols
    current = np.array(data, dtype=float)
    for _ in range(iterations):
        row_norm = np.sqrt(np.bincount(pattern.rows, current * current, minlength=n_rows))
        if not np.all(row_norm > 0):
            raise _zero_row_error(name, int(np.flatnonzero(~(row_norm > 0))[0]))
        d_left = 1.0 / np.sqrt(row_norm)
        if square:
            d_right = d_left
        else:
            col_norm = np.sqrt(np.bincount(pattern.indices, current * current, minlength=n_cols))
            d_right = np.ones(n_cols)
            has = col_norm > 0
            d_right[has] = 1.0 / np.sqrt(col_norm[has])
        current = current * d_left[pattern.rows] * d_right[pattern.indices]
        left = left * d_left
    return left


def _ruiz_left_passes_py(rows, cols, data, n_rows, n_cols, iterations):
    """`ruiz_left_factor_numpy`'s passes as loops over the entries, with its order of operations
    (np.bincount adds the squares in entry order; (v d_i) d_j), so both give the same factor bit
    for bit. Returns (left, the first zero or non-finite row of the failing pass, or -1)."""
    left = np.ones(n_rows)
    current = data.copy()
    row_norm = np.zeros(n_rows)
    col_norm = np.zeros(n_cols)
    d_left = np.ones(n_rows)
    d_right = np.ones(n_cols)
    square = n_rows == n_cols
    for _ in range(iterations):
        row_norm[:] = 0.0
        col_norm[:] = 0.0
        for k in range(rows.shape[0]):
            sq = current[k] * current[k]
            row_norm[rows[k]] += sq
            col_norm[cols[k]] += sq
        for i in range(n_rows):
            r = np.sqrt(row_norm[i])
            if not r > 0:
                return left, i
            d_left[i] = 1.0 / np.sqrt(r)
        if square:
            d_right[:] = d_left
        else:
            for j in range(n_cols):
                c = np.sqrt(col_norm[j])
                d_right[j] = 1.0 / np.sqrt(c) if c > 0 else 1.0
        for k in range(rows.shape[0]):
            current[k] = current[k] * d_left[rows[k]] * d_right[cols[k]]
        for i in range(n_rows):
            left[i] = left[i] * d_left[i]
    return left, -1


_ruiz_left_passes = (None if numba is None else
                     numba.njit(cache=True, nogil=True)(_ruiz_left_passes_py))


# Target row 2-norm of A_pre under method="kkt": just below 1, so a single-entry row (the initial
# state's identity rows) stays below 2**0 and its 8-bit mantissa fits (1.0 would floor to 128).
UNIT_ROW_NORM = 0.99
PRECONDITIONER_METHODS: tuple[str, ...] = ("lava", "kkt")


def kkt_ruiz_factors(Q_pattern: CsrPattern, Q: np.ndarray, A_pattern: CsrPattern, A: np.ndarray,
                     iterations: int) -> np.ndarray:
    """Variable factor D of OSQP's modified Ruiz on [[Q, A'], [A, 0]] (infinity norms).

    Each pass divides every KKT column j <= n by sqrt(max(|Q_s[:, j]|_inf, |A_s[:, j]|_inf)) and
    every row block of A by sqrt(|A_s[i, :]|_inf); only D is returned (E is chosen afterwards
    as unit rows of A D). Empty columns keep a factor of 1.
    """
    n = Q_pattern.shape[0]
    m = A_pattern.shape[0]
    absQ, absA = np.abs(Q), np.abs(A)
    if _kkt_ruiz_passes is not None:
        return _kkt_ruiz_passes(Q_pattern.rows, Q_pattern.indices, absQ, A_pattern.rows,
                                A_pattern.indices, absA, n, m, iterations)
    return kkt_ruiz_factors_numpy(Q_pattern, absQ, A_pattern, absA, iterations)


def kkt_ruiz_factors_numpy(Q_pattern: CsrPattern, absQ: np.ndarray, A_pattern: CsrPattern,
                           absA: np.ndarray, iterations: int) -> np.ndarray:
    """`kkt_ruiz_factors` in NumPy (without numba, and the reference its compiled passes are
    tested against), from the entries' magnitudes."""
    n = Q_pattern.shape[0]
    m = A_pattern.shape[0]
    D = np.ones(n)
    E = np.ones(m)
    for _ in range(iterations):
        q_s = absQ * D[Q_pattern.rows] * D[Q_pattern.indices]
        a_s = absA * E[A_pattern.rows] * D[A_pattern.indices]
        col = np.zeros(n)
        np.maximum.at(col, Q_pattern.indices, q_s)
        np.maximum.at(col, A_pattern.indices, a_s)
        row = np.zeros(m)
        np.maximum.at(row, A_pattern.rows, a_s)
        col[col <= 0] = 1.0
        row[row <= 0] = 1.0
        D /= np.sqrt(col)
        E /= np.sqrt(row)
    return D


def _kkt_ruiz_passes_py(q_rows, q_cols, abs_q, a_rows, a_cols, abs_a, n, m, iterations):
    """`kkt_ruiz_factors`'s passes as one loop over the entries per pass, with NumPy's order of
    operations ((|v| D_i) D_j, then the column and row maxima, a NaN kept as np.maximum keeps
    it), so both give the same factors bit for bit."""
    D = np.ones(n)
    E = np.ones(m)
    col = np.zeros(n)
    row = np.zeros(m)
    for _ in range(iterations):
        col[:] = 0.0
        row[:] = 0.0
        for k in range(q_rows.shape[0]):
            j = q_cols[k]
            v = abs_q[k] * D[q_rows[k]] * D[j]
            if v > col[j] or v != v:
                col[j] = v if col[j] == col[j] else col[j]
        for k in range(a_rows.shape[0]):
            i = a_rows[k]
            j = a_cols[k]
            v = abs_a[k] * E[i] * D[j]
            if v > col[j] or v != v:
                col[j] = v if col[j] == col[j] else col[j]
            if v > row[i] or v != v:
                row[i] = v if row[i] == row[i] else row[i]
        for j in range(n):
            D[j] /= np.sqrt(col[j] if col[j] > 0 else 1.0) if col[j] == col[j] else np.nan
        for i in range(m):
            E[i] /= np.sqrt(row[i] if row[i] > 0 else 1.0) if row[i] == row[i] else np.nan
    return D


_kkt_ruiz_passes = (None if numba is None else
                    numba.njit(cache=True, nogil=True)(_kkt_ruiz_passes_py))


def row_normaliser(pattern: CsrPattern, data: np.ndarray, name: str) -> np.ndarray:
    """1 / row 2-norms (the extension's scaling of G D, and of A D under method="kkt"); a zero
    row keeps the factor 1 (its constraint neuron sees no synapses: 0 = k holds or it does not,
    which the status reports).

    Raises:
        PreconditioningError: a row norm is not finite; names the row.
    """
    row_norm = np.sqrt(np.bincount(pattern.rows, data * data, minlength=pattern.shape[0]))
    if not np.all(np.isfinite(row_norm)):
        row = int(np.flatnonzero(~np.isfinite(row_norm))[0])
        raise PreconditioningError(f"row scaling of {name}: row {row} is not finite")
    row_norm[row_norm == 0] = 1.0
    return 1.0 / row_norm


def scale_data(pattern: CsrPattern, data: np.ndarray, left: np.ndarray,
               right: np.ndarray) -> np.ndarray:
    """Data of diag(left) M diag(right), computed as (left_i * m_ij) * right_j like the dense code."""
    return left[pattern.rows] * data * right[pattern.indices]


@dataclass(frozen=True)
class PreconditionedProblem:
    """The problem the network solves, in float64: preconditioned and scaled by 2**s.

    Variables are x_s = 2**s D^-1 x (the chip's integer states approximate x_s). Vectors hold
    2**s times the preconditioned right-hand sides; h, lb, ub keep +-inf where absent.

    Attributes:
        Q, A, G: data arrays of Q_pre, A_pre, G_pre in the patterns `Q_pattern`, ...
        p, k, h, lb, ub: 2**s p_pre, 2**s k_pre, 2**s h_pre, 2**s lb/D, 2**s ub/D.
        D, E, F: accumulated Ruiz left factors of Q, A and G.
        scale: 2**s.
    """

    Q_pattern: CsrPattern
    A_pattern: CsrPattern
    G_pattern: CsrPattern
    Q: np.ndarray
    A: np.ndarray
    G: np.ndarray
    p: np.ndarray
    k: np.ndarray
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    D: np.ndarray
    E: np.ndarray
    F: np.ndarray
    scale: float

    @property
    def n_variables(self) -> int:
        return self.Q_pattern.shape[0]

    @property
    def n_eq(self) -> int:
        return self.A_pattern.shape[0]

    @property
    def n_ineq(self) -> int:
        return self.G_pattern.shape[0]

    @property
    def has_bounds(self) -> bool:
        return bool(np.any(np.isfinite(self.lb)) or np.any(np.isfinite(self.ub)))

    def Q_matrix(self) -> sp.csr_matrix:
        return self.Q_pattern.matrix(self.Q)

    def A_matrix(self) -> sp.csr_matrix:
        return self.A_pattern.matrix(self.A)

    def G_matrix(self) -> sp.csr_matrix:
        return self.G_pattern.matrix(self.G)

    def to_internal(self, x: np.ndarray) -> np.ndarray:
        """Original variables -> scaled preconditioned ones, x_s = 2**s x / D."""
        return self.scale * np.asarray(x, dtype=float) / self.D

    def to_original(self, x_internal: np.ndarray) -> np.ndarray:
        """Scaled preconditioned variables -> original ones, x = D x_s / 2**s."""
        return self.D * np.asarray(x_internal, dtype=float) / self.scale

    def duals_to_original(self, gamma_eq: np.ndarray,
                          gamma_ineq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Constraint-neuron duals -> multipliers of the original rows: y = E gamma / 2**s.

        From 2**s D (Q x + p) + D A' E gamma = 0 at a fixed point of the iteration.
        """
        return (self.E * np.asarray(gamma_eq, dtype=float) / self.scale,
                self.F * np.asarray(gamma_ineq, dtype=float) / self.scale)


@dataclass(frozen=True)
class Preconditioner:
    """Sparsity patterns of one QP family plus the settings: `apply` maps a QP's values."""

    Q_pattern: CsrPattern
    A_pattern: CsrPattern
    G_pattern: CsrPattern
    ruiz_iterations: int
    scale_exponent: int
    equilibrate_A_after_D: bool = False
    method: str = "lava"

    def __post_init__(self) -> None:
        if self.method not in PRECONDITIONER_METHODS:
            raise PreconditioningError(
                f"preconditioner method must be one of {PRECONDITIONER_METHODS}, got {self.method!r}")

    @classmethod
    def for_qp(cls, qp: QP, ruiz_iterations: int, scale_exponent: int,
               equilibrate_A_after_D: bool = False, method: str = "lava") -> Preconditioner:
        return cls(CsrPattern.of(qp.P), CsrPattern.of(qp.A), CsrPattern.of(qp.G),
                   ruiz_iterations, scale_exponent, equilibrate_A_after_D, method)

    def apply(self, qp: QP) -> PreconditionedProblem:
        """Ruiz-precondition and scale a QP with this family's sparsity.

        Raises:
            SparsityPatternError: changed sparsity.
            PreconditioningError: a zero row or non-finite matrix values.
        """
        Q = self.Q_pattern.data_of(qp.P, "P")
        A = self.A_pattern.data_of(qp.A, "A")
        G = self.G_pattern.data_of(qp.G, "G")
        for name, data in (("P", Q), ("A", A), ("G", G)):
            if not np.all(np.isfinite(data)):
                raise PreconditioningError(f"QP {qp.name!r}: {name} has non-finite entries")
        it = self.ruiz_iterations
        if self.method == "kkt":
            D = kkt_ruiz_factors(self.Q_pattern, Q, self.A_pattern, A, it)
            E = UNIT_ROW_NORM * row_normaliser(
                self.A_pattern, scale_data(self.A_pattern, A, np.ones(len(qp.b)), D), "A D")
        else:
            D = ruiz_left_factor(self.Q_pattern, Q, it, "P (Q)")
            A_seen = (scale_data(self.A_pattern, A, np.ones(len(qp.b)), D)
                      if self.equilibrate_A_after_D else A)
            E = ruiz_left_factor(self.A_pattern, A_seen, it, "A")
        F = row_normaliser(self.G_pattern, scale_data(self.G_pattern, G, np.ones(len(qp.h)), D),
                           "G")
        scale = 2.0**self.scale_exponent
        with np.errstate(invalid="ignore", divide="ignore"):
            lb = scale * qp.lb / D
            ub = scale * qp.ub / D
        return PreconditionedProblem(
            Q_pattern=self.Q_pattern, A_pattern=self.A_pattern, G_pattern=self.G_pattern,
            Q=scale_data(self.Q_pattern, Q, D, D),
            A=scale_data(self.A_pattern, A, E, D),
            G=scale_data(self.G_pattern, G, F, D),
            p=scale * (D * qp.q), k=scale * (E * qp.b), h=scale * (F * qp.h),
            lb=lb, ub=ub, D=D, E=E, F=F, scale=scale,
        )
