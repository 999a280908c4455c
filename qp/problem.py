"""The one QP type every solver adapter consumes.

    minimise    1/2 z' P z + q' z
    subject to  A z  = b          (equality rows)
                G z <= h          (inequality rows)
                lb <= z <= ub     (variable bounds, +-inf where absent)

Names follow qpsolvers' `Problem` (and its .npz layout) so files move between tools. Row blocks
(`eq_blocks`, `ineq_blocks`) name contiguous row ranges ("dynamics", "friction_cone", ...), so a
residual can be reported per constraint family.

What a solver needs to know from the application that built the QP travels in `metadata`, under
the keys below, never by recognising the QP's shape or block names:
    "variable_scale"      (n,) z = diag(s) z_scaled, a better-conditioned unit per variable
    "objective_constant"  c, the constant the objective drops (J + c is the application's cost)
    "bound_groups"        name -> variable indices, so bound violations are reported per unit
    "horizon", "stage_n_state", "stage_n_input", "stage_n_stage_eq"
                          an MPC QP's stage structure (see the constants below)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from qp.exceptions import QPFormatError

RowBlocks = tuple[tuple[str, int, int], ...]  # (name, first row, one past last row)

VARIABLE_SCALE_KEY = "variable_scale"
OBJECTIVE_CONSTANT_KEY = "objective_constant"
# An MPC QP's number of stages: its variables and row blocks repeat stage after stage (solvers may
# lay out their data by stage; the emulator's compiled kernel does).
HORIZON_KEY = "horizon"
# The stage structure an exact stage-wise solver (qp.riccati_adapter) reads, with HORIZON_KEY: the
# variables are [x_0, u_0, ..., x_{N-1}, u_{N-1}, x_N] with this many states and inputs per stage,
# the equality rows [initial state (n_state); dynamics (n_state per stage); then this many
# stage-wise rows per stage]. Plain ints, so a QP file's JSON metadata keeps them. The first
# (N + 1) n_state equality rows define the states (x_0 = b_0; x_{k+1} from stage k, with an identity
# on x_{k+1}), so the emulator's host may also eliminate states through them (its condensing).
STAGE_N_STATE_KEY = "stage_n_state"
STAGE_N_INPUT_KEY = "stage_n_input"
STAGE_N_STAGE_EQ_KEY = "stage_n_stage_eq"


@dataclass(frozen=True, eq=False)
class QP:
    """A convex QP in named blocks. P is the full symmetric matrix (both triangles), CSC."""

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    G: sp.csc_matrix
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    eq_blocks: RowBlocks = ()
    ineq_blocks: RowBlocks = ()
    name: str = ""
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.q.shape[0]
        checks = [
            ("P", self.P.shape, (n, n)),
            ("A", self.A.shape, (self.b.shape[0], n)),
            ("G", self.G.shape, (self.h.shape[0], n)),
            ("lb", self.lb.shape, (n,)),
            ("ub", self.ub.shape, (n,)),
        ]
        for name, got, want in checks:
            if got != want:
                raise QPFormatError(f"QP {self.name!r}: {name} has shape {got}, expected {want}")
        if np.any(self.lb > self.ub):
            i = int(np.argmax(self.lb > self.ub))
            raise QPFormatError(
                f"QP {self.name!r}: lb[{i}] = {self.lb[i]} exceeds ub[{i}] = {self.ub[i]}"
            )

    @property
    def n_variables(self) -> int:
        return self.q.shape[0]

    @property
    def n_eq(self) -> int:
        return self.b.shape[0]

    @property
    def n_ineq(self) -> int:
        return self.h.shape[0]

    def objective(self, z: np.ndarray) -> float:
        return float(0.5 * z @ (self.P @ z) + self.q @ z)

    def violations(self, z: np.ndarray) -> dict[str, float]:
        """Max violation per family in the QP's own units: eq |Az-b|, ineq (Gz-h)+, bounds."""
        return self._violations(z, self.A @ z, self.G @ z)

    def _violations(self, z: np.ndarray, Az: np.ndarray, Gz: np.ndarray) -> dict[str, float]:
        eq = float(np.max(np.abs(Az - self.b), initial=0.0))
        ineq = float(np.max(Gz - self.h, initial=0.0))
        bound = float(max(np.max(self.lb - z, initial=0.0), np.max(z - self.ub, initial=0.0)))
        return {"eq": eq, "ineq": max(ineq, 0.0), "bound": max(bound, 0.0)}

    def relative_equality_residual(self, z: np.ndarray) -> np.ndarray | float:
        """||A z - b||_2 / ||b||_2 for one point (n,) or each row of a stack (k, n): the
        precision floor's measure (docs/convergence-lab.md), scale-free and 1 at z = 0."""
        z = np.asarray(z, dtype=float)
        residual = (self.A @ z.T).T - self.b
        norm = np.linalg.norm(residual, axis=-1) / max(float(np.linalg.norm(self.b)), 1e-12)
        return float(norm) if z.ndim == 1 else norm

    def primal_residual(self, z: np.ndarray) -> float:
        """Largest constraint violation (infinity norm over all rows and bounds)."""
        return max(self.violations(z).values())

    def relative_primal_residual(self, z: np.ndarray) -> float:
        """primal_residual / (1 + max(|b|, |h finite|, |Az|, |Gz|)), a scale-free feasibility measure."""
        return self.primal_residuals(z)[1]

    def primal_residuals(self, z: np.ndarray) -> tuple[float, float]:
        """(primal_residual, relative_primal_residual) from one product with A and one with G
        (a solver reporting both per solve pays for the products once)."""
        Az, Gz = self.A @ z, self.G @ z
        residual = max(self._violations(z, Az, Gz).values())
        scale = max(
            np.max(np.abs(self.b), initial=0.0),
            np.max(np.abs(self.h[np.isfinite(self.h)]), initial=0.0),
            np.max(np.abs(Az), initial=0.0),
            np.max(np.abs(Gz), initial=0.0),
        )
        return residual, residual / (1.0 + scale)

    def variable_scale(self) -> np.ndarray | None:
        """The metadata's variable scale s (z = diag(s) z_scaled), or None when none was given.

        Raises:
            QPFormatError: it is not (n,) finite and positive.
        """
        s = self.metadata.get(VARIABLE_SCALE_KEY) if self.metadata else None
        if s is None:
            return None
        s = np.asarray(s, dtype=float)
        if s.shape != (self.n_variables,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise QPFormatError(f"QP {self.name!r}: metadata[{VARIABLE_SCALE_KEY!r}] must be "
                                f"({self.n_variables},) finite and > 0")
        return s

    def objective_constant(self) -> float:
        """c such that objective(z) + c is the application's cost (0 when not given)."""
        return float(self.metadata.get(OBJECTIVE_CONSTANT_KEY, 0.0)) if self.metadata else 0.0

    def unconstrained_minimiser(self) -> np.ndarray | None:
        """z_ref with P z_ref = -q, the objective's minimiser without constraints (on an MPC QP
        the tracking reference in the QP's variables); None when P is singular."""
        import scipy.sparse.linalg as spla

        try:
            z_ref = spla.splu(self.P.tocsc()).solve(-self.q)
        except RuntimeError:  # exactly singular
            return None
        if not np.all(np.isfinite(z_ref)) or np.max(np.abs(self.P @ z_ref + self.q), initial=0.0) > (
                1e-8 * (1.0 + np.max(np.abs(self.q), initial=0.0))):
            return None
        return z_ref


def make_qp(
    P: sp.spmatrix | np.ndarray,
    q: np.ndarray,
    A: sp.spmatrix | np.ndarray | None = None,
    b: np.ndarray | None = None,
    G: sp.spmatrix | np.ndarray | None = None,
    h: np.ndarray | None = None,
    lb: np.ndarray | None = None,
    ub: np.ndarray | None = None,
    **kwargs,
) -> QP:
    """Build a QP from possibly-absent parts (None becomes an empty block or infinite bound)."""
    q = np.asarray(q, dtype=float).ravel()
    n = q.shape[0]

    def mat(M, rows_vec, name):
        if M is None:
            if rows_vec is not None and np.size(rows_vec) > 0:
                raise QPFormatError(f"{name} vector given without its matrix")
            return sp.csc_matrix((0, n)), np.zeros(0)
        M = sp.csc_matrix(M, dtype=float)
        if rows_vec is None:
            raise QPFormatError(f"{name} matrix given without its right-hand side")
        return M, np.asarray(rows_vec, dtype=float).ravel()

    A_, b_ = mat(A, b, "A/b")
    G_, h_ = mat(G, h, "G/h")
    lb_ = np.full(n, -np.inf) if lb is None else np.asarray(lb, dtype=float).ravel()
    ub_ = np.full(n, np.inf) if ub is None else np.asarray(ub, dtype=float).ravel()
    return QP(
        P=sp.csc_matrix(P, dtype=float), q=q, A=A_, b=b_, G=G_, h=h_, lb=lb_, ub=ub_, **kwargs
    )
