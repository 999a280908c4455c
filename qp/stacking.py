"""Stack a QP's named blocks into the single two-sided form l <= C z <= u that OSQP-like solvers take.

The stacking keeps a fixed sparsity pattern across ticks: the pattern of [A; G; I_bounded] and of
triu(P) is fixed at the first call, and later calls only write the new data arrays into it.

Optionally the stacked problem is scaled (the solver then sees a better-conditioned QP; the values
only, never the pattern, change):
    z = D z_s            variable scale D
    C_s = E C D          row scale E
    P_s = D P D, q_s = D q, l_s = E l, u_s = E u;   x = D x_s,  y = E y_s.

Two ways to choose D, E and c (`StackedQP.from_qp(..., fixed_scaling=...)`):
  * per load (fixed_scaling=False): D is the variable scale given at setup (e.g. contact forces in
    units of 100 N), c = 1, and E normalises every row of C to unit infinity norm, recomputed at
    every load; the solver is expected to equilibrate further itself (OSQP's Ruiz scaling, which
    OSQP then redoes at every matrix update).
  * fixed (fixed_scaling=True): at setup, the variable scale and the row normalisation of the
    setup QP, then `ruiz_iterations` of modified Ruiz equilibration with cost scaling (the
    algorithm of the OSQP paper, Stellato et al. 2020, section 5.1) on top, folded into fixed
    D and E. A load is then one scatter-multiply of the changed values into the solver's arrays
    (the scale of every stored entry is precomputed) and the solver's own scaling can be switched
    off: no per-update re-equilibration, and the scaled P stays constant while the QP's P does.
    The cost scale c of the equilibration is not applied to the data: an ADMM solver on
    (c P_s, c q_s) with penalties (rho, sigma) runs the same iterates as on (P_s, q_s) with
    (rho / c, sigma / c), so the solver divides its penalties by `cost_scale` instead and its
    residuals (hence its termination test) stay in the QP's cost units, as with the solver's
    own scaling.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from qp.exceptions import SolverError
from qp.problem import QP
from qp.stacking_loops import (
    any_finite_at,
    load_scaled_vectors,
    residual_products,
    same_pattern,
    scatter_scaled,
)

MIN_SCALING = 1e-4  # Ruiz factors and cost scale clipped to [MIN_SCALING, MAX_SCALING]
MAX_SCALING = 1e4


def _same_pattern(a: sp.csc_matrix, b: sp.csc_matrix) -> bool:
    return a.shape == b.shape and same_pattern(a.indptr, a.indices, b.indptr, b.indices)


def _floats(a: np.ndarray) -> np.ndarray:
    """A contiguous float64 view (or copy) for the compiled loops."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _marker_matrix(pattern: sp.csc_matrix, offset: int) -> sp.csc_matrix:
    """Same pattern as `pattern`, data = offset + 1 + index of each stored entry (explicit zeros kept)."""
    m = sp.csc_matrix(
        (np.arange(offset + 1, offset + 1 + pattern.nnz, dtype=float), pattern.indices, pattern.indptr),
        shape=pattern.shape,
    )
    return m


def _triu_keep_zeros(P: sp.csc_matrix) -> sp.csc_matrix:
    coo = P.tocoo()
    keep = coo.row <= coo.col
    return sp.csc_matrix((coo.data[keep], (coo.row[keep], coo.col[keep])), shape=P.shape)


def _column_inf_norms(M: sp.csc_matrix) -> np.ndarray:
    return np.asarray(abs(M).max(axis=0).todense()).ravel() if M.shape[0] else np.zeros(M.shape[1])


def _limit_scaling(v: np.ndarray) -> np.ndarray:
    """Norms below MIN_SCALING count as 1 (an empty row or column is left alone), then clipped."""
    v = np.where(v < MIN_SCALING, 1.0, v)
    return np.clip(v, MIN_SCALING, MAX_SCALING)


def ruiz_equilibration(P: sp.csc_matrix, q: np.ndarray, C: sp.csc_matrix,
                       iterations: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Modified Ruiz equilibration of the KKT matrix [[P, C'], [C, 0]] with cost scaling.

    The algorithm of the OSQP paper (Stellato et al. 2020, section 5.1): each iteration divides
    every column of the KKT matrix by the square root of its infinity norm, then scales the cost
    by 1 / max(mean column norm of P, ||q||_inf).

    Args:
        P: (n, n) the full symmetric cost matrix (both triangles).
        q: (n,) linear cost.
        C: (m, n) constraint matrix.
        iterations: equilibration passes (OSQP's `scaling` setting; 0: none).

    Returns:
        (d, e, c): the equilibrated problem is P_s = c D P D, q_s = c D q, C_s = E C D with
        D = diag(d), E = diag(e).
    """
    n, m = P.shape[0], C.shape[0]
    d, e, c = np.ones(n), np.ones(m), 1.0
    P_s, q_s, C_s = sp.csc_matrix(P, copy=True), np.asarray(q, dtype=float).copy(), sp.csc_matrix(C, copy=True)
    for _ in range(iterations):
        col = np.maximum(_column_inf_norms(P_s), _column_inf_norms(C_s))
        row = _column_inf_norms(sp.csc_matrix(C_s.T))
        d_step = 1.0 / np.sqrt(_limit_scaling(col))
        e_step = 1.0 / np.sqrt(_limit_scaling(row))
        D, E = sp.diags(d_step), sp.diags(e_step)
        P_s = sp.csc_matrix(D @ P_s @ D)
        C_s = sp.csc_matrix(E @ C_s @ D)
        q_s = d_step * q_s
        d, e = d * d_step, e * e_step
        mean_p = float(np.mean(_column_inf_norms(P_s))) if n else 0.0
        gamma = 1.0 / float(_limit_scaling(np.array([max(mean_p, float(np.max(np.abs(q_s), initial=0.0)))]))[0])
        P_s = gamma * P_s
        q_s = gamma * q_s
        c *= gamma
    return d, e, c


@dataclass
class StackedQP:
    """Index maps from a QP's blocks to the stacked (P_upper, C, l, u) arrays, and their scaling."""

    P_upper: sp.csc_matrix
    C: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray
    bounded: np.ndarray  # indices of variables with a finite bound at setup (rows of I)
    _pattern_P: sp.csc_matrix
    _pattern_A: sp.csc_matrix
    _pattern_G: sp.csc_matrix
    _perm_P: np.ndarray
    _perm_C: np.ndarray
    q: np.ndarray = None  # scaled linear cost D q
    col_scale: np.ndarray = None  # D (n,)
    row_scale: np.ndarray = None  # E (rows of C,), recomputed by `load` when normalising per load
    cost_scale: float = 1.0  # c of the fixed equilibration (not applied to the data, see above)
    normalize_rows: bool = False
    fixed_scaling: bool = False
    P_changed: bool = True  # the last load changed the scaled P (the solver needs its new values)
    _P_scale: np.ndarray = None  # D_i D_j per stored entry of P_upper
    _C_col_scale: np.ndarray = None  # D_j per stored entry of C (per-load scaling)
    _row_order: np.ndarray = None  # C's data in row-major order (for row norms)
    _row_starts: np.ndarray = None
    _row_nonempty: np.ndarray = None
    _pos_A: np.ndarray = None  # fixed scaling: where each stored entry of A / G goes in C.data
    _pos_G: np.ndarray = None
    _scale_A: np.ndarray = None  # ... and the scale E_i D_j it gets there
    _scale_G: np.ndarray = None
    _q_scale: np.ndarray = None  # D
    _last_P_data: np.ndarray = None
    _free: np.ndarray = None  # variables without a bound row (checked to stay unbounded)
    _loaded_P: sp.csc_matrix = None  # the last loaded QP's P, as CSC with sorted indices

    @classmethod
    def from_qp(cls, qp: QP, variable_scale: np.ndarray | None = None,
                normalize_rows: bool = False, fixed_scaling: bool = False,
                ruiz_iterations: int = 0) -> StackedQP:
        """The stacked arrays of `qp`, with their pattern fixed for later `load`s.

        Args:
            qp: the setup QP.
            variable_scale: (n,) D0, z = D0 z_s (None: 1).
            normalize_rows: scale every row of C to unit infinity norm (per load, or once at setup
                with fixed_scaling).
            fixed_scaling: fold the variable scale, the row normalisation and `ruiz_iterations`
                of Ruiz equilibration of this QP into a scaling fixed for every later load.
            ruiz_iterations: Ruiz passes at setup (fixed_scaling only).
        """
        P = sp.csc_matrix(qp.P)
        P.sort_indices()
        A = sp.csc_matrix(qp.A)
        A.sort_indices()
        G = sp.csc_matrix(qp.G)
        G.sort_indices()
        bounded = np.flatnonzero(np.isfinite(qp.lb) | np.isfinite(qp.ub))
        n = qp.n_variables
        eye = sp.csc_matrix(
            (np.ones(len(bounded)), (np.arange(len(bounded)), bounded)), shape=(len(bounded), n)
        )
        # Permutation of P's data into its upper triangle, preserving explicit zeros.
        pu = _triu_keep_zeros(_marker_matrix(P, 0))
        pu.sort_indices()
        perm_P = pu.data.astype(np.int64) - 1
        c_marker = sp.vstack(
            [_marker_matrix(A, 0), _marker_matrix(G, A.nnz), _marker_matrix(eye, A.nnz + G.nnz)],
            format="csc",
        )
        c_marker.sort_indices()
        perm_C = c_marker.data.astype(np.int64) - 1
        stacked = cls(
            P_upper=sp.csc_matrix((np.zeros(pu.nnz), pu.indices, pu.indptr), shape=P.shape),
            C=sp.csc_matrix((np.zeros(c_marker.nnz), c_marker.indices, c_marker.indptr),
                            shape=c_marker.shape),
            l=np.zeros(c_marker.shape[0]),
            u=np.zeros(c_marker.shape[0]),
            bounded=bounded,
            _pattern_P=P,
            _pattern_A=A,
            _pattern_G=G,
            _perm_P=perm_P,
            _perm_C=perm_C,
            normalize_rows=normalize_rows,
        )
        stacked._set_scaling(n, variable_scale)
        stacked.load(qp)
        if fixed_scaling:
            stacked._fix_scaling(qp, ruiz_iterations)
            stacked.load(qp)
        return stacked

    def _set_scaling(self, n: int, variable_scale: np.ndarray | None) -> None:
        d = np.ones(n) if variable_scale is None else np.asarray(variable_scale, dtype=float).copy()
        if d.shape != (n,) or not np.all(np.isfinite(d)) or np.any(d <= 0):
            raise SolverError(f"variable scale must be ({n},) finite and > 0")
        self.col_scale = d
        pu, C = self.P_upper, self.C
        p_cols = np.repeat(np.arange(n), np.diff(pu.indptr))
        self._P_scale = d[pu.indices] * d[p_cols]
        self._C_col_scale = d[np.repeat(np.arange(n), np.diff(C.indptr))]
        self._row_order = np.argsort(C.indices, kind="stable")
        counts = np.bincount(C.indices, minlength=C.shape[0])
        self._row_nonempty = counts > 0
        self._row_starts = (np.cumsum(counts) - counts)[self._row_nonempty]
        self.row_scale = np.ones(C.shape[0])
        self.q = np.zeros(n)

    def _fix_scaling(self, qp: QP, ruiz_iterations: int) -> None:
        """Fold the setup load's scaling and Ruiz equilibration on top of it into fixed scales."""
        if ruiz_iterations < 0:
            raise SolverError(f"ruiz_iterations must be >= 0, got {ruiz_iterations}")
        n = qp.n_variables
        P_full = sp.csc_matrix(self.P_upper + sp.triu(self.P_upper, 1).T)
        d, e, c = ruiz_equilibration(P_full, self.q, self.C, ruiz_iterations)
        col = self.col_scale * d
        row = self.row_scale * e
        self.fixed_scaling, self.normalize_rows = True, False
        self.col_scale, self.row_scale, self.cost_scale = col, row, float(c)
        self._q_scale = col
        pu, C = self.P_upper, self.C
        p_cols = np.repeat(np.arange(n), np.diff(pu.indptr))
        self._P_scale = col[pu.indices] * col[p_cols]
        entry_scale = row[C.indices] * col[np.repeat(np.arange(n), np.diff(C.indptr))]
        where = np.empty_like(self._perm_C)
        where[self._perm_C] = np.arange(len(self._perm_C))  # source entry -> position in C.data
        n_a, n_g = self._pattern_A.nnz, self._pattern_G.nnz
        self._pos_A, self._pos_G = where[:n_a], where[n_a:n_a + n_g]
        self._scale_A, self._scale_G = entry_scale[self._pos_A], entry_scale[self._pos_G]
        pos_I = where[n_a + n_g:]
        self.C.data[pos_I] = entry_scale[pos_I]  # the bound rows' identity never changes
        self._last_P_data = None

    @property
    def scaled(self) -> bool:
        return self.fixed_scaling or self.normalize_rows or bool(np.any(self.col_scale != 1.0))

    def x_to_solver(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float) / self.col_scale

    def x_from_solver(self, x_s: np.ndarray) -> np.ndarray:
        return np.asarray(x_s, dtype=float) * self.col_scale

    def y_to_solver(self, y: np.ndarray) -> np.ndarray:
        return np.asarray(y, dtype=float) / self.row_scale

    def y_from_solver(self, y_s: np.ndarray) -> np.ndarray:
        return np.asarray(y_s, dtype=float) * self.row_scale

    def stack_duals(self, y_eq: np.ndarray | None, y_ineq: np.ndarray | None,
                    y_bound: np.ndarray | None, qp: QP) -> np.ndarray:
        """The stacked dual (QP units) of per-family duals; a missing family is zero."""
        m_eq, m_in = qp.n_eq, qp.n_ineq
        y = np.zeros(self.C.shape[0])
        for name, part, start, size in (("y_eq", y_eq, 0, m_eq), ("y_ineq", y_ineq, m_eq, m_in)):
            if part is not None:
                part = np.asarray(part, dtype=float).ravel()
                if part.shape != (size,):
                    raise SolverError(f"{name} has {part.shape[0]} entries, expected {size}")
                y[start:start + size] = part
        if y_bound is not None:
            y_bound = np.asarray(y_bound, dtype=float).ravel()
            if y_bound.shape != (qp.n_variables,):
                raise SolverError(f"y_bound has {y_bound.shape[0]} entries, expected {qp.n_variables}")
            y[m_eq + m_in:] = y_bound[self.bounded]
        return y

    def _checked_matrices(self, qp: QP) -> tuple[sp.csc_matrix, sp.csc_matrix, sp.csc_matrix]:
        mats = []
        for name, pattern, mat in (("P", self._pattern_P, qp.P), ("A", self._pattern_A, qp.A),
                                   ("G", self._pattern_G, qp.G)):
            if not isinstance(mat, sp.csc_matrix):
                mat = sp.csc_matrix(mat)
            if not mat.has_sorted_indices:
                mat = mat.sorted_indices()
            if not _same_pattern(pattern, mat):
                raise SolverError(
                    f"QP {qp.name!r}: the sparsity pattern of {name} changed since setup "
                    f"(nnz {pattern.nnz} -> {mat.nnz}); call setup again"
                )
            mats.append(mat)
        if self._free is None:
            free = np.ones(qp.n_variables, dtype=bool)
            free[self.bounded] = False
            self._free = np.flatnonzero(free)
        lb, ub = np.asarray(qp.lb, dtype=float), np.asarray(qp.ub, dtype=float)
        if lb.shape != (qp.n_variables,) or ub.shape != lb.shape:
            raise SolverError(f"QP {qp.name!r}: lb / ub must have {qp.n_variables} entries")
        if any_finite_at(lb, ub, self._free):
            raise SolverError(f"QP {qp.name!r}: a variable gained a finite bound after setup")
        self._loaded_P = mats[0]
        return mats[0], mats[1], mats[2]

    def load(self, qp: QP) -> None:
        """Copy a QP's values into the stacked arrays; the QP must have the setup's pattern."""
        P, A, G = self._checked_matrices(qp)
        if self.fixed_scaling:
            self._load_fixed(qp, P, A, G)
            return
        self.P_changed = True
        self.P_upper.data[:] = P.data[self._perm_P]
        self.C.data[:] = np.concatenate([A.data, G.data, np.ones(len(self.bounded))])[self._perm_C]
        m_eq, m_in = qp.n_eq, qp.n_ineq
        self.l[:m_eq] = qp.b
        self.u[:m_eq] = qp.b
        self.l[m_eq:m_eq + m_in] = -np.inf
        self.u[m_eq:m_eq + m_in] = qp.h
        self.l[m_eq + m_in:] = qp.lb[self.bounded]
        self.u[m_eq + m_in:] = qp.ub[self.bounded]
        self.q[:] = qp.q
        if self.col_scale is None or not self.scaled:
            return
        self.P_upper.data *= self._P_scale
        self.q *= self.col_scale
        self.C.data *= self._C_col_scale
        if self.normalize_rows:
            norms = np.ones(self.C.shape[0])
            absd = np.abs(self.C.data)[self._row_order]
            norms[self._row_nonempty] = np.maximum.reduceat(absd, self._row_starts)
            norms[norms <= 1e-12] = 1.0
            r = 1.0 / norms
            self.row_scale[:] = r
            self.C.data *= r[self.C.indices]
            self.l *= r
            self.u *= r

    def _load_fixed(self, qp: QP, P: sp.csc_matrix, A: sp.csc_matrix, G: sp.csc_matrix) -> None:
        """Fixed scaling: every value lands scaled in its solver position in one multiply."""
        self.P_changed = self._last_P_data is None or not np.array_equal(P.data, self._last_P_data)
        if self.P_changed:
            self.P_upper.data[:] = P.data[self._perm_P] * self._P_scale
            self._last_P_data = P.data.copy()
        scatter_scaled(self.C.data, self._pos_A, _floats(A.data), self._scale_A)
        scatter_scaled(self.C.data, self._pos_G, _floats(G.data), self._scale_G)
        load_scaled_vectors(_floats(qp.b), _floats(qp.h), _floats(qp.lb), _floats(qp.ub),
                            self.bounded, self.row_scale, _floats(qp.q), self._q_scale, self.l,
                            self.u, self.q)

    def solution_residuals(self, x_s: np.ndarray, y_s: np.ndarray, qp: QP
                           ) -> tuple[float, float, float]:
        """(primal residual, dual residual, objective) of the solver's (x_s, y_s), in the QP's units.

        The same quantities as `QP.primal_residual`, `qp.residuals.dual_residual` and
        `QP.objective` of the unscaled solution, from two products with the stacked matrix that
        the solver already holds: C z = E^-1 C_s x_s (rows [A; G; I_b]) and
        A'y_eq + G'y_ineq + y_bound = C'y = D^-1 C_s' y_s.
        The QP must be the one last loaded.
        """
        P = self._loaded_P if self._loaded_P is not None else self._checked_matrices(qp)[0]
        C, n = self.C, qp.n_variables
        x, px, cz = np.empty(n), np.empty(n), np.empty(C.shape[0])
        primal, dual = residual_products(
            C.data, C.indices, C.indptr, _floats(x_s), _floats(y_s), self.col_scale,
            self.row_scale, _floats(P.data), P.indices, P.indptr, _floats(qp.q), _floats(qp.b),
            _floats(qp.h), _floats(qp.lb), _floats(qp.ub), x, cz, px)
        objective = float(0.5 * x @ px + qp.q @ x)
        return float(primal), float(dual), objective

    def solution_residuals_numpy(self, x_s: np.ndarray, y_s: np.ndarray, qp: QP
                                 ) -> tuple[float, float, float]:
        """`solution_residuals` in NumPy and scipy: the reference of the compiled loops."""
        C = self.C  # a CSC matrix's arrays read as CSR are its transpose
        C_transposed = sp.csr_matrix((C.data, C.indices, C.indptr), shape=(C.shape[1], C.shape[0]),
                                     copy=False)
        m_eq, m_in = qp.n_eq, qp.n_ineq
        x = x_s * self.col_scale
        cz = (self.C @ x_s) / self.row_scale
        primal = max(float(np.max(np.abs(cz[:m_eq] - qp.b), initial=0.0)),
                     float(np.max(cz[m_eq:m_eq + m_in] - qp.h, initial=0.0)),
                     float(np.max(qp.lb - x, initial=0.0)), float(np.max(x - qp.ub, initial=0.0)))
        px = qp.P @ x
        r = px + qp.q + (C_transposed @ y_s) / self.col_scale
        objective = float(0.5 * x @ px + qp.q @ x)
        return primal, float(np.max(np.abs(r), initial=0.0)), objective

    def split_duals(self, y: np.ndarray, qp: QP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y_eq, y_ineq, y_bound over all variables) from the stacked dual vector."""
        m_eq, m_in = qp.n_eq, qp.n_ineq
        y_bound = np.zeros(qp.n_variables)
        y_bound[self.bounded] = y[m_eq + m_in:]
        return y[:m_eq], y[m_eq:m_eq + m_in], y_bound
