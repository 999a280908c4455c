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
instead of the raw A: on MPC QPs whose cost weights span many decades, A_pre = E A D otherwise
has rows of very different norms, and one 8-bit block exponent rounds the small ones away.

G gets its own scaling rather than sharing E with A, so lava's path for A is unchanged when
inequalities are added. F normalises the rows of G D, the matrix the constraint neurons actually
see (Ruiz on the raw G, or on G D, whose discarded column factors undo the row balance, leaves
sigma(G_pre'G_pre) large and starves beta); unit rows keep every inequality row's dual on the
scale of the equality rows'.

Option `method="kkt"` (NOT what lava does; host-side only, the chip runs the resulting weights
unchanged): D from OSQP's modified Ruiz (infinity norms) on the KKT matrix [[Q, A'], [A, 0]],
so D balances the cost AND the equality columns, then E = `UNIT_ROW_NORM` / row 2-norms of A D
(unit rows, the rule F uses for G). On the closed-loop MPC QPs it lowers sigma(A_pre'A_pre) by
two orders of magnitude and the fixed-point residual several times (docs/neuro-closed-loop.md,
section 3).

The host scale multiplies every right-hand side (p, k, h, bounds) by 2**s, which scales the
solution by 2**s; `to_original` divides it out.

All operations work on CSR data arrays with the sparsity pattern fixed at construction, so
`Preconditioner.apply` (every closed-loop update) re-runs Ruiz on new values without rebuilding
structure; the passes over the entries are compiled (`neuro_solver.preconditioning_loops`).
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from functools import cached_property
from typing import get_args

import numpy as np
import scipy.sparse as sp

# scipy's compiled products on bare CSR arrays: no matrix object (and its checks) per call
from scipy.sparse import _sparsetools

from neuro_solver import preconditioning_loops as loops
from neuro_solver.exceptions import PreconditioningError, SparsityPatternError
from neuro_solver.settings import PreconditionerMethod
from qp.problem import QP


@dataclass(frozen=True)
class CsrPattern:
    """The fixed sparsity of one matrix, with each stored entry's row index (for bincount).

    A QP's matrices are CSC (`qp.problem.QP`); for a canonical CSC source the pattern also keeps
    that CSC's arrays and where each of its entries lands in the CSR, so `data_of` on a matrix
    with the same CSC pattern (every per-tick update) is one gather, not a conversion. Index
    arrays are int64 whatever scipy's index dtype, so the compiled passes have one signature.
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
        return cls(shape=m.shape, indptr=np.array(m.indptr, dtype=np.int64),
                   indices=np.array(m.indices, dtype=np.int64), rows=rows)

    @classmethod
    def _of_canonical_csc(cls, matrix: sp.csc_matrix) -> CsrPattern:
        """The CSR pattern of a CSC matrix without duplicates and with sorted rows: a stable
        counting sort of its entries by row keeps each row's columns ascending."""
        n_rows = matrix.shape[0]
        # the pattern keeps its own copies (as int64) to compare later updates with
        csc_indptr = np.array(matrix.indptr, dtype=np.int64)
        csc_indices = np.array(matrix.indices, dtype=np.int64)
        nnz = csc_indices.shape[0]
        indptr = np.zeros(n_rows + 1, dtype=np.int64)
        columns = np.empty(nnz, dtype=np.int64)
        rows = np.empty(nnz, dtype=np.int64)
        order = np.empty(nnz, dtype=np.int64)
        loops.csc_to_csr(csc_indptr, csc_indices, n_rows, indptr, columns, rows, order)
        return cls(shape=matrix.shape, indptr=indptr, indices=columns, rows=rows,
                   csc_indptr=csc_indptr, csc_indices=csc_indices, csc_to_csr=order)

    @property
    def nnz(self) -> int:
        return int(self.indices.shape[0])

    @cached_property
    def column_order(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(column pointers, row of each entry, its CSR position) with the entries column by
        column: the CSC view of this pattern, for loops that keep a column's maximum in a
        register."""
        order = np.lexsort((self.rows, self.indices)).astype(np.int64)
        ptr = np.searchsorted(self.indices[order], np.arange(self.shape[1] + 1)).astype(np.int64)
        return ptr, self.rows[order], order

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
        out = np.zeros(self.shape[0])
        _sparsetools.csr_matvec(self.shape[0], self.shape[1], self.indptr, self.indices,
                                np.ascontiguousarray(data, dtype=float), x, out)
        return out

    def rmatvec(self, data: np.ndarray, y: np.ndarray) -> np.ndarray:
        """M' y for M = (this pattern, data), float64 (CSR arrays of M are CSC arrays of M')."""
        y = np.ascontiguousarray(y, dtype=float)
        out = np.zeros(self.shape[1])
        _sparsetools.csc_matvec(self.shape[1], self.shape[0], self.indptr, self.indices,
                                np.ascontiguousarray(data, dtype=float), y, out)
        return out


def ruiz_left_factor(pattern: CsrPattern, data: np.ndarray, iterations: int,
                     name: str) -> np.ndarray:
    """Accumulated left Ruiz factor of a matrix given by (pattern, data), 2-norms (lava's
    preconditioner).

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
    left, zero_row = loops.ruiz_left_passes(pattern.rows, pattern.indices, data, n_rows, n_cols,
                                            iterations)
    if zero_row >= 0:
        raise PreconditioningError(
            f"Ruiz equilibration of {name}: row {zero_row} is zero (or not finite), so its "
            f"factor 1/sqrt(row norm) is undefined (lava's preconditioner); remove the row, "
            f"give it a non-zero entry, or use the kkt preconditioner, which takes zero rows")
    return left


# Target row 2-norm of A_pre under method="kkt": just below 1, so a single-entry row (the initial
# state's identity rows) stays below 2**0 and its 8-bit mantissa fits (1.0 would floor to 128).
UNIT_ROW_NORM = 0.99


def kkt_ruiz_factors(Q_pattern: CsrPattern, Q: np.ndarray, A_pattern: CsrPattern, A: np.ndarray,
                     iterations: int) -> np.ndarray:
    """Variable factor D of OSQP's modified Ruiz on [[Q, A'], [A, 0]] (infinity norms).

    Each pass divides every KKT column j <= n by sqrt(max(|Q_s[:, j]|_inf, |A_s[:, j]|_inf)) and
    every row block of A by sqrt(|A_s[i, :]|_inf); only D is returned (E is chosen afterwards
    as unit rows of A D). Empty columns keep a factor of 1.
    """
    q_ptr, q_rows, q_order = Q_pattern.column_order
    a_ptr, a_rows, a_order = A_pattern.column_order
    abs_q, abs_a = np.abs(Q), np.abs(A)
    return loops.kkt_ruiz_passes(q_ptr, q_rows, abs_q[q_order], A_pattern.indptr,
                                 A_pattern.indices, abs_a, a_ptr, a_rows, abs_a[a_order],
                                 Q_pattern.shape[0], A_pattern.shape[0], iterations)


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
    method: PreconditionerMethod = "lava"
    powers_of_two: bool = False

    def __post_init__(self) -> None:
        if self.method not in get_args(PreconditionerMethod):
            raise PreconditioningError(f"preconditioner method must be one of "
                                       f"{get_args(PreconditionerMethod)}, got {self.method!r}")

    @classmethod
    def for_qp(cls, qp: QP, ruiz_iterations: int, scale_exponent: int,
               equilibrate_A_after_D: bool = False,
               method: PreconditionerMethod = "lava") -> Preconditioner:
        return cls(CsrPattern.of(qp.P), CsrPattern.of(qp.A), CsrPattern.of(qp.G),
                   ruiz_iterations, scale_exponent, equilibrate_A_after_D, method)

    def apply(self, qp: QP, factors: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
              ) -> PreconditionedProblem:
        """Ruiz-precondition and scale a QP with this family's sparsity; with `factors` (D, E, F
        of an earlier QP of the family) those are used instead of computing new ones.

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
        if factors is not None:
            D, E, F = factors
        elif self.method == "kkt":
            D = kkt_ruiz_factors(self.Q_pattern, Q, self.A_pattern, A, it)
            E = UNIT_ROW_NORM * row_normaliser(
                self.A_pattern, scale_data(self.A_pattern, A, np.ones(len(qp.b)), D), "A D")
        else:
            D = ruiz_left_factor(self.Q_pattern, Q, it, "P (Q)")
            A_seen = (scale_data(self.A_pattern, A, np.ones(len(qp.b)), D)
                      if self.equilibrate_A_after_D else A)
            E = ruiz_left_factor(self.A_pattern, A_seen, it, "A")
        if factors is None:
            if self.powers_of_two:  # the nearest power of two: a factor moves only by doublings
                D, E = 2.0 ** np.round(np.log2(D)), 2.0 ** np.round(np.log2(E))
            F = row_normaliser(self.G_pattern,
                               scale_data(self.G_pattern, G, np.ones(len(qp.h)), D), "G")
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
