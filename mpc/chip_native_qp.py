"""The chip-native QP: the MPC problem in the class Loihi 2's published solver accepts, equality rows
only (no inequalities, no bounds), with a sparsity pattern fixed at construction. How the hard QP
(mpc.centroidal_qp) becomes one, piece by piece and why: docs/chip-native-formulation.md.

Variables: deviations dz = [dx_0, df_0, ..., dx_{N-1}, df_{N-1}, dx_N] around the linearisation
point (x_bar, f_bar, qd_bar), 36 N + 24; the joint velocities are projected out through the
foot-velocity equalities (mpc.foot_projection, qd = qd_bar + E dx) and swing forces with them.
Equality rows (named blocks):
    initial_state   dx_0 = x_measured - x_bar_0                                       24 rows
    dynamics        dx_{k+1} - (A_k + B_qd,k E_k) dx_k - B_f,k S_k df_k = d_k          24 N rows
with S_k the stance mask of the force columns and d_k = A_k x_bar_k + B_k u_bar_k + c_k - x_bar_{k+1}
the linearisation point's defect. Cost: the hard formulation's tracking cost with qd eliminated,
plus barrier_weight * dt * sum_{stance feet} [p(h_cone(f)) + p(f_z)] in its quadratic model
(mpc.relaxed_barrier); `metadata["objective_constant"]` is the tracking cost at dz = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from mpc import centroidal_indices as ix
from mpc.centroidal_qp import FORCE_UNIT_FRACTION, CostWeights, StagePatterns
from mpc.chip_native_loops import cost_values, dynamics_values
from mpc.exceptions import MpcError
from mpc.foot_projection import project_joint_velocities
from mpc.formulation import (
    MAX_TILT_LIN_RAD,
    FormulatedQP,
    FormulationContext,
    TickProblem,
    nominal_stance_inputs,
    solve_equality_rows,
)
from mpc.qp_pattern import (
    check_pattern,
    coo_to_csc_permutation,
    outside_entries,
    outside_pattern_error,
)
from mpc.relaxed_barrier import RelaxedBarrier, expand_force_barriers
from mpc.stage_layout import StageLayout
from qp.problem import (
    HORIZON_KEY,
    OBJECTIVE_CONSTANT_KEY,
    QP,
    STAGE_N_INPUT_KEY,
    STAGE_N_STAGE_EQ_KEY,
    STAGE_N_STATE_KEY,
    VARIABLE_SCALE_KEY,
)

NX = ix.N_STATE
NF = ix.N_FEET * ix.FORCE_DIM  # force inputs per stage
LINEARIZATIONS = ("shooting", "rollout")
UNLOADED_FRACTION = 0.2  # a stance foot below this share of its nominal load starts from it
# The blocks the compiled fill checks against the fixed pattern, by its block numbers.
CHECKED_BLOCKS = {1: "projection E", 2: "projected dynamics A + B_qd E", 3: "dynamics B (forces)",
                  4: "state cost (with E' R_qd E)"}


@dataclass(frozen=True)
class SoftContactSettings:
    """The relaxed-barrier penalties on the stance forces (OCS2's legged_robot values): the eps
    [N^2] of h = mu f_z - sqrt(f_x^2 + f_y^2 + eps), and the weight per second of horizon relative
    to our tracking cost (2: OCS2's ratio)."""

    barrier: RelaxedBarrier = field(default_factory=RelaxedBarrier)
    cone_regularization_n2: float = 25.0
    weight: float = 2.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.cone_regularization_n2) and self.cone_regularization_n2 > 0):
            raise MpcError("SoftContactSettings.cone_regularization_n2 must be finite and > 0, "
                           f"got {self.cone_regularization_n2!r}")
        if not (np.isfinite(self.weight) and self.weight > 0):
            raise MpcError(f"SoftContactSettings.weight must be finite and > 0, got {self.weight!r}")


@dataclass(frozen=True)
class ChipNativeLinearization:
    """What one tick's chip-native QP is built from, stacked over the N stages: the point x_bar
    (N+1, 24), u_bar (N, 24) (its joint velocities the projection's qd_bar), the inputs u_lin the
    model was linearised at, the discrete model A, B, c, the projection E (N, 12, 24), and for the
    variant that keeps the foot-velocity rows V_x dx + D dqd = rhs their V_x (N, 12, 24), D
    (N, 12, 12), the foot velocities v_bar there and their references v_ref (N, 12)."""

    x_bar: np.ndarray
    u_bar: np.ndarray
    u_lin: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    E: np.ndarray
    foot_vel_x: np.ndarray
    foot_vel_qd: np.ndarray
    foot_vel: np.ndarray
    foot_vel_ref: np.ndarray

    @property
    def foot_vel_rhs(self) -> np.ndarray:
        """(N, 12) rhs = v_ref - v_bar - D (qd_bar - qd_lin) of the kept foot-velocity rows (only
        that variant reads it: computed on demand)."""
        dqd = self.u_bar[:, ix.JOINT_VEL] - self.u_lin[:, ix.JOINT_VEL]
        return (self.foot_vel_ref - self.foot_vel) - np.einsum("kij,kj->ki", self.foot_vel_qd, dqd)


def _projection_mask(patterns: StagePatterns) -> np.ndarray:
    """Structural non-zeros of E = -D^-1 V_x: every row may reach every state column that any
    foot-velocity row depends on (D^-1 mixes the rows)."""
    cols = patterns.foot_vel_x.any(axis=0)
    return np.broadcast_to(cols, (NF, NX)).copy()


def _csc_positions(rows: list[np.ndarray], cols: list[np.ndarray], shape: tuple[int, int]
                   ) -> tuple[sp.csc_matrix, np.ndarray]:
    """The CSC pattern of the COO entries (rows, cols concatenated) and each entry's position in
    its data array."""
    pattern, perm = coo_to_csc_permutation(np.concatenate(rows), np.concatenate(cols), shape)
    positions = np.empty_like(perm)
    positions[perm] = np.arange(perm.size)
    return pattern, positions


def _csc_with(pattern: sp.csc_matrix, data: np.ndarray) -> sp.csc_matrix:
    """A matrix of the fixed pattern with these values, its index arrays its own (a QP kept from
    an earlier tick keeps its values; some solvers need the indices writeable)."""
    M = sp.csc_matrix((data, pattern.indices.copy(), pattern.indptr.copy()), shape=pattern.shape)
    M.has_sorted_indices = True  # the pattern's order: spares every reader a scan
    return M


def _c(values: np.ndarray) -> np.ndarray:
    """`values` as the compiled loops' declared type, C-ordered float64 (a copy only if not)."""
    return np.ascontiguousarray(values, dtype=np.float64)


@dataclass
class ChipNativeQpBuilder:
    """Fills the chip-native QP of the module docstring each tick. Construct once."""

    layout: StageLayout
    patterns: StagePatterns
    weights: CostWeights
    stage_dt_s: float
    friction_coefficient: float
    max_normal_force_n: float
    joint_velocity_weight: np.ndarray  # (12, 12) R block on joint velocities
    soft: SoftContactSettings = field(default_factory=SoftContactSettings)

    def __post_init__(self) -> None:
        lay = self.layout
        projected = lay.n_input == NF and not lay.foot_velocity_rows
        rows_kept = lay.n_input == ix.N_INPUT and lay.foot_velocity_rows
        if lay.cone_rows or not (projected or rows_kept):
            raise MpcError("the chip-native QP needs StageLayout.chip_native (foot velocities "
                           "projected out) or StageLayout.chip_native_with_foot_rows, got "
                           f"{lay}")
        self.keeps_foot_rows = rows_kept
        p = self.patterns
        b_qd = p.B[:, ix.JOINT_VEL]
        r_mask = self.joint_velocity_weight != 0
        self._mask_Bf = p.B[:, ix.FORCES].copy()
        self._mask_Pf = np.kron(np.eye(ix.N_FEET, dtype=bool), np.ones((3, 3), dtype=bool))
        if self.keeps_foot_rows:
            self._mask_E = np.zeros((NF, NX), dtype=bool)
            self._mask_A = p.A.copy()
            self._mask_Px = np.eye(NX, dtype=bool)
            self._mask_Bqd = b_qd.copy()
            self._mask_Vx = p.foot_vel_x.copy()
            self._mask_D = p.foot_vel_u[:, ix.JOINT_VEL].copy()
            # stage inputs [forces | joint velocities]: force blocks and the R_qd pattern
            self._mask_Pf = np.block([[self._mask_Pf, np.zeros((NF, NF), dtype=bool)],
                                      [np.zeros((NF, NF), dtype=bool), r_mask]])
        else:
            self._mask_E = _projection_mask(p)
            self._mask_A = p.A | ((b_qd.astype(np.int64) @ self._mask_E.astype(np.int64)) > 0)
            etre = (self._mask_E.T.astype(np.int64) @ r_mask.astype(np.int64)
                    @ self._mask_E.astype(np.int64)) > 0
            self._mask_Px = etre | np.eye(NX, dtype=bool)
        # the entries outside each mask, found once for the per-tick checks
        self._outside = {name: outside_entries(mask) for name, mask in vars(self).items()
                         if name.startswith("_mask_")}
        self._build_patterns()
        scale = lay.force_scale(self.max_normal_force_n * FORCE_UNIT_FRACTION)
        scale.flags.writeable = False
        self._variable_scale = scale
        self._no_rows = sp.csc_matrix((0, lay.n_variables))  # G and h: shared, nothing to change
        w, dt = self.weights, self.stage_dt_s
        self._weights = (2.0 * dt * w.state_diagonal(), 2.0 * w.terminal_factor * w.state_diagonal(),
                         2.0 * dt * self.joint_velocity_weight, 2.0 * dt * w.contact_force)
        self._no_rows_rhs = np.zeros(0)

    # ---- patterns -------------------------------------------------------------------------
    def _check(self, name: str, values: np.ndarray, mask_name: str) -> None:
        """`check_pattern` of a block against one of the masks, with its outside entries."""
        check_pattern(name, values, getattr(self, mask_name), self._outside[mask_name])

    def _build_patterns(self) -> None:
        """The fixed CSC patterns of A and P and, for each stage's entries in the order the
        compiled fill writes them, their positions in the CSC data arrays."""
        lay, n = self.layout, self.layout.horizon
        ra, ca = np.nonzero(self._mask_A)
        rb, cb = np.nonzero(self._mask_Bf)
        rows, cols = [np.arange(NX)], [np.arange(NX)]
        for k in range(n):
            r0 = NX + NX * k
            rows += [r0 + ra, r0 + rb, r0 + np.arange(NX)]
            cols += [lay.x_start(k) + ca, lay.u_start(k) + cb, lay.x_start(k + 1) + np.arange(NX)]
        self._row_idx: tuple[np.ndarray, ...] = ()
        if self.keeps_foot_rows:
            rq, cq = np.nonzero(self._mask_Bqd)
            rvx, cvx = np.nonzero(self._mask_Vx)
            rd, cd = np.nonzero(self._mask_D)
            for k in range(n):
                rows.append(NX + NX * k + rq)
                cols.append(lay.u_start(k) + NF + cq)
            for k in range(n):
                r0 = NX + NX * n + NF * k
                rows += [r0 + rvx, r0 + rd]
                cols += [lay.x_start(k) + cvx, lay.u_start(k) + NF + cd]
            self._row_idx = (rq, cq, rvx, cvx, rd, cd)
        self._A_pattern, positions = _csc_positions(rows, cols, (lay.n_eq, lay.n_variables))
        per_stage = len(ra) + len(rb) + NX
        self._A_initial = positions[:NX]
        self._A_stage = positions[NX:NX + n * per_stage].reshape(n, per_stage)
        self._A_rows_kept = positions[NX + n * per_stage:]  # the kept rows' entries, if any
        self._a_inside = ra * NX + ca
        self._bf_inside = rb * NF + cb

        rx, cx = np.nonzero(self._mask_Px)
        forces = (self._mask_Pf & (np.arange(lay.n_input) < NF)[:, None]
                  & (np.arange(lay.n_input) < NF)[None, :])
        rf, cf = np.nonzero(forces)
        rr, cr = np.nonzero(self._mask_Pf & ~forces)  # R_qd, with the joint velocities kept
        rows, cols = [], []
        for k in range(n):
            rows += [lay.x_start(k) + rx, lay.u_start(k) + rf]
            cols += [lay.x_start(k) + cx, lay.u_start(k) + cf]
        for k in range(n):
            rows.append(lay.u_start(k) + rr)
            cols.append(lay.u_start(k) + cr)
        rows.append(lay.x_start(n) + np.arange(NX))
        cols.append(lay.x_start(n) + np.arange(NX))
        self._P_pattern, positions = _csc_positions(rows, cols, (lay.n_variables, lay.n_variables))
        per_stage = len(rx) + len(rf)
        self._P_stage = positions[:n * per_stage].reshape(n, per_stage)
        self._P_r_qd = positions[n * per_stage:n * (per_stage + len(rr))]
        self._P_terminal = positions[n * (per_stage + len(rr)):]
        self._px_inside = rx * NX + cx
        self._pf_inside = rf * NF + cf
        self._r_qd_values = np.tile((2.0 * self.stage_dt_s * self.joint_velocity_weight)[
            rr - NF, cr - NF], n)
        self._px_outside = outside_entries(self._mask_Px)
        self._a_outside = outside_entries(self._mask_A)
        self._bf_outside = outside_entries(self._mask_Bf)
        self._e_outside = outside_entries(self._mask_E)

    # ---- per tick --------------------------------------------------------------------------
    def build(self, x_measured: np.ndarray, lin: ChipNativeLinearization, contact: np.ndarray,
              x_ref: np.ndarray, u_ref: np.ndarray, name: str = "") -> QP:
        """One tick's chip-native QP from the measured state (24,), the linearisation, the (N, 4)
        stance flags and the tracking reference x_ref (N+1, 24), u_ref (N, 24) (u_ref's joint
        velocities are the reference of the eliminated ones). The values come from the compiled
        fill (`mpc.chip_native_loops`)."""
        lay, n, dt = self.layout, self.layout.horizon, self.stage_dt_s
        contact = np.asarray(contact, dtype=bool)
        if contact.shape != (n, ix.N_FEET):
            raise MpcError(f"contact schedule has shape {contact.shape}, expected {(n, ix.N_FEET)}")
        stance_cols = np.repeat(contact, ix.FORCE_DIM, axis=1).astype(float)  # (N, 12)
        E = np.zeros_like(lin.E) if self.keeps_foot_rows else lin.E
        x_bar, u_bar = _c(lin.x_bar), _c(lin.u_bar)
        A_data, b, block, size = dynamics_values(
            _c(lin.A), _c(lin.B), _c(lin.c), _c(E), x_bar,
            u_bar, _c(x_measured), stance_cols, ix.FORCES.start, ix.JOINT_VEL.start,
            self._a_inside, self._a_outside, self._bf_inside, self._bf_outside, self._e_outside,
            self._A_stage, self._A_initial, self._A_pattern.nnz, lay.n_eq)
        if block:
            raise outside_pattern_error(CHECKED_BLOCKS[block], size)
        if self.keeps_foot_rows:
            rq, cq, rvx, cvx, rd, cd = self._row_idx
            b_qd = lin.B[:, :, ix.JOINT_VEL]
            self._check("dynamics B (joint velocities)", b_qd, "_mask_Bqd")
            self._check("foot-velocity Jacobian (x)", lin.foot_vel_x, "_mask_Vx")
            self._check("foot-velocity Jacobian (qd)", lin.foot_vel_qd, "_mask_D")
            A_data[self._A_rows_kept] = np.concatenate([
                (-b_qd[:, rq, cq]).ravel(),
                np.concatenate([lin.foot_vel_x[:, rvx, cvx], lin.foot_vel_qd[:, rd, cd]],
                               axis=1).ravel()])
            b[NX * (n + 1):] = lin.foot_vel_rhs.ravel()
        A = _csc_with(self._A_pattern, A_data)

        q_state, q_terminal, r_qd, r_f = self._weights
        f_bar = u_bar[:, ix.FORCES] * stance_cols
        barrier = expand_force_barriers(f_bar.reshape(n, ix.N_FEET, 3), contact,
                                        self.friction_coefficient,
                                        self.soft.cone_regularization_n2, self.soft.barrier,
                                        self.soft.weight * dt)
        P_data, q, block, size, constant = cost_values(
            _c(E), r_qd, q_state, r_f, q_terminal, barrier.hess, barrier.grad.reshape(n, NF),
            x_bar, _c(x_ref), u_bar, _c(u_ref), stance_cols, ix.FORCES.start, ix.JOINT_VEL.start,
            self._px_inside, self._px_outside, self._pf_inside, self._P_stage, self._P_terminal,
            lay.stage_size, lay.n_variables, self._P_pattern.nnz)
        if block:
            raise outside_pattern_error(CHECKED_BLOCKS[block], size)
        if self.keeps_foot_rows:
            P_data[self._P_r_qd] = self._r_qd_values
            qd_err = u_bar[:, ix.JOINT_VEL] - u_ref[:, ix.JOINT_VEL]
            q[lay.u_indices()[:, NF:]] = qd_err @ r_qd
        P = _csc_with(self._P_pattern, P_data)
        return QP(P=P, q=q, A=A, b=b, G=self._no_rows, h=self._no_rows_rhs,
                  lb=np.full(lay.n_variables, -np.inf), ub=np.full(lay.n_variables, np.inf),
                  eq_blocks=lay.eq_blocks, ineq_blocks=(), name=name,
                  metadata=self._metadata(constant, barrier))

    def _metadata(self, constant: float, barrier: Any) -> dict[str, Any]:
        """What solvers read of the QP, the stage structure among it (qp.riccati_adapter)."""
        lay = self.layout
        return {VARIABLE_SCALE_KEY: self._variable_scale, OBJECTIVE_CONSTANT_KEY: constant,
                HORIZON_KEY: lay.horizon, STAGE_N_STATE_KEY: NX, STAGE_N_INPUT_KEY: lay.n_input,
                STAGE_N_STAGE_EQ_KEY: (lay.n_eq - NX * (lay.horizon + 1)) // lay.horizon,
                "formulation": "chip_native_foot_rows" if self.keeps_foot_rows else "chip_native",
                "barrier_value_at_linearization": float(np.sum(barrier.value))}

    def plan(self, dz: np.ndarray, lin: ChipNativeLinearization, contact: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
        """The full plan (xs (N+1, 24), us (N, 24)) of a QP solution dz: x = x_bar + dx,
        f = S (f_bar + df) (swing forces zero), qd = qd_bar + E dx."""
        lay = self.layout
        dx, du = lay.split(dz)
        stance_cols = np.repeat(np.asarray(contact, dtype=bool), ix.FORCE_DIM, axis=1)
        xs = lin.x_bar + dx
        us = np.empty_like(lin.u_bar)
        us[:, ix.FORCES] = (lin.u_bar[:, ix.FORCES] + du[:, :NF]) * stance_cols
        dqd = du[:, NF:] if self.keeps_foot_rows else np.einsum("kij,kj->ki", lin.E, dx[:-1])
        us[:, ix.JOINT_VEL] = lin.u_bar[:, ix.JOINT_VEL] + dqd
        return xs, us


def _foot_rows(foot_vel: np.ndarray, foot_vel_x: np.ndarray, foot_vel_u: np.ndarray,
               v_ref: np.ndarray) -> dict[str, np.ndarray]:
    """What the linearisation record keeps of the foot-velocity rows V_x dx + D dqd = rhs (views,
    nothing computed: `ChipNativeLinearization.foot_vel_rhs` forms the rhs on demand)."""
    n = foot_vel.shape[0]
    return {"foot_vel_x": foot_vel_x.reshape(n, 12, ix.N_STATE),
            "foot_vel_qd": foot_vel_u.reshape(n, 12, ix.N_INPUT)[:, :, ix.JOINT_VEL],
            "foot_vel": foot_vel.reshape(n, 12), "foot_vel_ref": v_ref.reshape(n, 12)}


class ChipNativeFormulation:
    """The formulation of this module's docstring: deviation coordinates around a linearisation
    point whose swing forces are zero and whose joint velocities meet the foot-velocity references
    (the projection); its states are the shifted plan ("shooting": the dynamics rows carry its
    defects) or a rollout of the discrete model from the measured state ("rollout": every defect
    is zero, k = 0 as in the paper's QPs). The solver starts from zero, the linearisation point."""

    name = "chip_native"

    def __init__(self, builder: ChipNativeQpBuilder, model: Any, linearization: str,
                 stage_dt_s: float, mass_kg: float) -> None:
        self.builder, self.model, self.linearization = builder, model, linearization
        self.layout = builder.layout
        self.stage_dt_s, self.mass_kg = stage_dt_s, mass_kg
        self.damped_projection_stages = 0

    @classmethod
    def from_context(cls, context: FormulationContext) -> ChipNativeFormulation:
        cfg = context.config
        layout = (StageLayout.chip_native(cfg.horizon) if cfg.project_foot_velocities
                  else StageLayout.chip_native_with_foot_rows(cfg.horizon))
        builder = ChipNativeQpBuilder(
            layout=layout, patterns=context.patterns, weights=cfg.weights,
            stage_dt_s=cfg.stage_dt_s, friction_coefficient=cfg.friction_coefficient,
            max_normal_force_n=cfg.max_normal_force_n,
            joint_velocity_weight=context.joint_velocity_weight, soft=cfg.soft_contact)
        return cls(builder, context.model, cfg.linearization, cfg.stage_dt_s, context.mass_kg)

    def build(self, problem: TickProblem) -> FormulatedQP:
        lin = self.linearize(problem)
        qp = self.builder.build(problem.x_measured, lin, problem.contact, problem.x_ref,
                                problem.u_ref, name=problem.name)
        return FormulatedQP(qp=qp, start=np.zeros(self.layout.n_variables),
                            contact=problem.contact, linearization=lin)

    def plan(self, formulated: FormulatedQP, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.builder.plan(z, formulated.linearization, formulated.contact)

    def feasible_point(self, formulated: FormulatedQP, z: np.ndarray) -> np.ndarray:
        """z's force deviations kept, its state deviations (and, with the foot-velocity rows kept,
        its joint-velocity deviations) solved from the equality rows: the rollout of its forces
        through the QP's dynamics from the measured state. Every row holds, so its cost is at
        least the optimum's."""
        lay = self.layout
        dependent = [lay.x_indices().ravel()]
        if self.builder.keeps_foot_rows:
            dependent.append(lay.u_indices()[:, NF:].ravel())
        return solve_equality_rows(formulated.qp, z, np.concatenate(dependent))

    def counters(self) -> dict[str, int]:
        return {"damped_projection_stages": self.damped_projection_stages}

    def linearize(self, problem: TickProblem) -> ChipNativeLinearization:
        """The chip-native QP's linearisation point (see the class docstring)."""
        contact, lins = problem.contact, problem.model
        xs_lin, us_lin, vel_ref = problem.xs_lin, problem.us_lin, problem.foot_vel_ref_world_mps
        us = us_lin.copy()
        us[:, ix.FORCES] *= np.repeat(contact, ix.FORCE_DIM, axis=1)
        # A foot the shifted plan never loaded (the repeated last stage after a touchdown)
        # starts from its nominal share of the weight, not from zero.
        nominal = nominal_stance_inputs(contact, self.mass_kg)[:, ix.FORCES].reshape(
            -1, ix.N_FEET, 3)
        forces = us[:, ix.FORCES].reshape(-1, ix.N_FEET, 3)
        unloaded = contact & (forces[..., 2] < UNLOADED_FRACTION * nominal[..., 2])
        forces[unloaded] = nominal[unloaded]
        us[:, ix.FORCES] = forces.reshape(-1, ix.FORCE_DIM * ix.N_FEET)
        if self.linearization == "shooting":
            proj = project_joint_velocities(lins.foot_vel_world_mps, lins.foot_vel_x,
                                            lins.foot_vel_u, us_lin, vel_ref)
            us[:, ix.JOINT_VEL] = proj.qd_bar
            self.damped_projection_stages += int(np.sum(proj.damped))
            return ChipNativeLinearization(x_bar=xs_lin, u_bar=us, u_lin=us_lin, A=lins.a_d,
                                           B=lins.b_d, c=lins.c_d, E=proj.E,
                                           **_foot_rows(lins.foot_vel_world_mps, lins.foot_vel_x,
                                                        lins.foot_vel_u, vel_ref))
        n = self.layout.horizon
        xs = np.empty((n + 1, ix.N_STATE))
        xs[0] = problem.x_measured
        A = np.empty((n, ix.N_STATE, ix.N_STATE))
        B = np.empty((n, ix.N_STATE, ix.N_INPUT))
        c = np.empty((n, ix.N_STATE))
        E = np.empty((n, ix.N_FEET * 3, ix.N_STATE))
        u_lin = us.copy()
        rows = {"foot_vel_x": np.empty((n, 12, ix.N_STATE)), "foot_vel_qd": np.empty((n, 12, 12)),
                "foot_vel": np.empty((n, 12)), "foot_vel_ref": np.empty((n, 12))}
        for k in range(n):
            lin = self.model.evaluate(xs[k], us[k], self.stage_dt_s)
            u_lin[k] = us[k]
            proj = project_joint_velocities(lin.foot_vel_world_mps[None], lin.foot_vel_x[None],
                                            lin.foot_vel_u[None], us[k][None], vel_ref[k][None])
            self.damped_projection_stages += int(proj.damped[0])
            us[k, ix.JOINT_VEL] = proj.qd_bar[0]
            A[k], B[k], c[k], E[k] = lin.a_d, lin.b_d, lin.c_d, proj.E[0]
            for key, value in _foot_rows(lin.foot_vel_world_mps[None], lin.foot_vel_x[None],
                                         lin.foot_vel_u[None], vel_ref[k][None]).items():
                rows[key][k] = value[0]
            xs[k + 1] = A[k] @ xs[k] + B[k] @ us[k] + c[k]
            # keep the next linearisation inside the model's domain (breaks k = 0 there only)
            xs[k + 1, [ix.PITCH, ix.ROLL]] = np.clip(xs[k + 1, [ix.PITCH, ix.ROLL]],
                                                     -MAX_TILT_LIN_RAD, MAX_TILT_LIN_RAD)
        return ChipNativeLinearization(x_bar=xs, u_bar=us, u_lin=u_lin, A=A, B=B, c=c, E=E,
                                       **rows)
