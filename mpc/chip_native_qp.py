"""The chip-native QP: the MPC problem in the class Loihi 2's published solver accepts, equality rows
only (no inequalities, no bounds), with a sparsity pattern fixed at construction.

How the hard-constrained QP (mpc.centroidal_qp) becomes one:
  * deviation coordinates around the tick's linearisation point (x_bar, f_bar, qd_bar):
    the variables are dz = [dx_0, df_0, ..., dx_{N-1}, df_{N-1}, dx_N], 36 N + 24 of them;
  * the foot-velocity equalities are projected out (mpc.foot_projection): qd = qd_bar + E dx;
  * swing-foot forces are projected out too: a swing foot's force column is zero in the
    dynamics and its force is taken as zero (the variable stays in the fixed layout, decoupled,
    with a positive weight, so its optimum is 0);
  * the friction cone and the unilateral constraint of stance feet become OCS2's relaxed-barrier
    penalties, expanded to second order at f_bar (mpc.relaxed_barrier);
  * joint-angle and joint-velocity limits are left out (the hard formulation's are far from the
    gait's motion; see docs/chip-native-formulation.md).

Equality rows (named blocks):
    initial_state   dx_0 = x_measured - x_bar_0                                       24 rows
    dynamics        dx_{k+1} - (A_k + B_qd,k E_k) dx_k - B_f,k S_k df_k = d_k          24 N rows
with A_k, B_k the stage's discrete affine model at the linearisation point, S_k the stance mask of
the force columns and d_k = A_k x_bar_k + B_k u_bar_k + c_k - x_bar_{k+1} the defect of the
linearisation point (zero for a rollout of the model, as in the paper's QPs, where k = 0).

Cost: the hard formulation's tracking cost written in dz with qd eliminated,
    sum_k dt [(x - r)'Q(x - r) + (f - s)'R_f(f - s) + qd'R_qd qd] + (x_N - r_N)'Q_N(x_N - r_N),
plus barrier_weight * dt * sum_{stance feet} [p(h_cone(f)) + p(f_z)] in its quadratic model
(the weight 2 keeps OCS2's ratio of penalty to tracking cost: OCS2 writes the tracking cost with
a 1/2). As 1/2 dz'P dz + q'dz; `metadata["objective_constant"]` is the tracking cost at dz = 0,
so J + c is the tracking cost plus the change of the barrier model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from mpc import centroidal_indices as ix
from mpc.centroidal_qp import FORCE_UNIT_FRACTION, CostWeights, StagePatterns
from mpc.discretization import discretize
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
from mpc.qp_pattern import check_pattern, coo_to_csc_permutation, outside_entries
from mpc.relaxed_barrier import RelaxedBarrier, expand_force_barriers
from mpc.stage_layout import StageLayout
from qp.problem import (
    HORIZON_KEY,
    OBJECTIVE_CONSTANT_KEY,
    QP,
    STAGE_STATES_KEY,
    VARIABLE_SCALE_KEY,
)

NX = ix.N_STATE
NF = ix.N_FEET * ix.FORCE_DIM  # force inputs per stage
LINEARIZATIONS = ("shooting", "rollout")
UNLOADED_FRACTION = 0.2  # a stance foot below this share of its nominal load starts from it


@dataclass(frozen=True)
class SoftContactSettings:
    """The relaxed-barrier penalties on the stance forces (OCS2's legged_robot values).

    Attributes:
        barrier: mu_b and delta of the relaxed log barrier.
        cone_regularization_n2: eps of h = mu f_z - sqrt(f_x^2 + f_y^2 + eps) [N^2].
        weight: penalty per second of horizon, relative to our tracking cost (2: OCS2's ratio).
    """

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
    """What one tick's chip-native QP is built from (stacked over k = 0..N-1).

    Attributes:
        x_bar: (N+1, 24) linearisation states; u_bar: (N, 24) inputs (forces, and joint
            velocities that meet the foot-velocity references: the projection's qd_bar).
        u_lin: (N, 24) the inputs the model was linearised at (x_bar, u_lin).
        A, B, c: (N, 24, 24), (N, 24, 24), (N, 24) the discrete affine model at each stage.
        E: (N, 12, 24) joint-velocity sensitivity qd = qd_bar + E dx.
        foot_vel_x, foot_vel_qd: (N, 12, 24), (N, 12, 12) the foot-velocity Jacobians V_x and
            D, and foot_vel_rhs (N, 12) v_ref - v_bar - D (qd_bar - qd_lin): the rows
            V_x dx + D dqd = rhs of the variant that keeps them (zero where D was inverted).
    """

    x_bar: np.ndarray
    u_bar: np.ndarray
    u_lin: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    E: np.ndarray
    foot_vel_x: np.ndarray
    foot_vel_qd: np.ndarray
    foot_vel_rhs: np.ndarray

    @property
    def defects(self) -> np.ndarray:
        """(N, 24) d_k = A x_bar_k + B u_bar_k + c_k - x_bar_{k+1}."""
        pred = (np.einsum("kij,kj->ki", self.A, self.x_bar[:-1])
                + np.einsum("kij,kj->ki", self.B, self.u_bar) + self.c)
        return pred - self.x_bar[1:]


def _projection_mask(patterns: StagePatterns) -> np.ndarray:
    """Structural non-zeros of E = -D^-1 V_x: every row may reach every state column that any
    foot-velocity row depends on (D^-1 mixes the rows)."""
    cols = patterns.foot_vel_x.any(axis=0)
    return np.broadcast_to(cols, (NF, NX)).copy()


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
        if not self.stage_dt_s > 0:
            raise MpcError(f"stage_dt_s must be > 0, got {self.stage_dt_s}")
        if not self.friction_coefficient > 0:
            raise MpcError(f"friction coefficient must be > 0, got {self.friction_coefficient}")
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

    # ---- patterns -------------------------------------------------------------------------
    def _check(self, name: str, values: np.ndarray, mask_name: str) -> None:
        """`check_pattern` of a block against one of the masks, with its outside entries."""
        check_pattern(name, values, getattr(self, mask_name), self._outside[mask_name])

    def _build_patterns(self) -> None:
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
        self._A_pattern, self._A_perm = coo_to_csc_permutation(
            np.concatenate(rows), np.concatenate(cols), (lay.n_eq, lay.n_variables))
        rx, cx = np.nonzero(self._mask_Px)
        rf, cf = np.nonzero(self._mask_Pf)
        rows, cols = [], []
        for k in range(n):
            rows += [lay.x_start(k) + rx, lay.u_start(k) + rf]
            cols += [lay.x_start(k) + cx, lay.u_start(k) + cf]
        rows.append(lay.x_start(n) + np.arange(NX))
        cols.append(lay.x_start(n) + np.arange(NX))
        self._P_pattern, self._P_perm = coo_to_csc_permutation(
            np.concatenate(rows), np.concatenate(cols), (lay.n_variables, lay.n_variables))
        self._idx = (ra, ca, rb, cb, rx, cx, rf, cf)

    # ---- per tick --------------------------------------------------------------------------
    def build(self, x_measured: np.ndarray, lin: ChipNativeLinearization, contact: np.ndarray,
              x_ref: np.ndarray, u_ref: np.ndarray, name: str = "") -> QP:
        """One tick's chip-native QP.

        Args:
            x_measured: (24,) measured state (the initial-state row's right-hand side is
                x_measured - x_bar_0).
            lin: the linearisation point, its discrete model and projection.
            contact: (N, 4) bool stance flags per stage.
            x_ref: (N+1, 24) and u_ref: (N, 24) the tracking reference (u_ref's joint
                velocities are the reference of the eliminated joint velocities).
        """
        lay, n, w, dt = self.layout, self.layout.horizon, self.weights, self.stage_dt_s
        contact = np.asarray(contact, dtype=bool)
        if contact.shape != (n, ix.N_FEET):
            raise MpcError(f"contact schedule has shape {contact.shape}, expected {(n, ix.N_FEET)}")
        ra, ca, rb, cb, rx, cx, rf, cf = self._idx
        b_qd = lin.B[:, :, ix.JOINT_VEL]
        E = np.zeros_like(lin.E) if self.keeps_foot_rows else lin.E
        self._check("projection E", E, "_mask_E")
        a_tilde = lin.A + b_qd @ E
        self._check("projected dynamics A + B_qd E", a_tilde, "_mask_A")
        stance_cols = np.repeat(contact, ix.FORCE_DIM, axis=1)  # (N, 12)
        b_f = lin.B[:, :, ix.FORCES] * stance_cols[:, None, :]
        self._check("dynamics B (forces)", b_f, "_mask_Bf")

        dyn = np.concatenate([-a_tilde[:, ra, ca], -b_f[:, rb, cb], np.ones((n, NX))], axis=1)
        parts = [np.ones(NX), dyn.ravel()]
        b_parts = [np.asarray(x_measured, dtype=float) - lin.x_bar[0], lin.defects.ravel()]
        if self.keeps_foot_rows:
            rq, cq, rvx, cvx, rd, cd = self._row_idx
            self._check("dynamics B (joint velocities)", b_qd, "_mask_Bqd")
            self._check("foot-velocity Jacobian (x)", lin.foot_vel_x, "_mask_Vx")
            self._check("foot-velocity Jacobian (qd)", lin.foot_vel_qd, "_mask_D")
            parts += [(-b_qd[:, rq, cq]).ravel(),
                      np.concatenate([lin.foot_vel_x[:, rvx, cvx], lin.foot_vel_qd[:, rd, cd]],
                                     axis=1).ravel()]
            b_parts.append(lin.foot_vel_rhs.ravel())
        A = self._A_pattern.copy()
        A.data = np.concatenate(parts)[self._A_perm]
        b = np.concatenate(b_parts)

        q_state = 2.0 * dt * w.state_diagonal()
        r_qd = 2.0 * dt * self.joint_velocity_weight
        r_f = 2.0 * dt * w.contact_force
        x_bar, u_bar = lin.x_bar, lin.u_bar
        f_bar = u_bar[:, ix.FORCES] * stance_cols
        qd_bar = u_bar[:, ix.JOINT_VEL]
        qd_err = qd_bar - u_ref[:, ix.JOINT_VEL]
        f_err = f_bar - u_ref[:, ix.FORCES] * stance_cols
        x_err = x_bar - x_ref
        q_terminal = 2.0 * w.terminal_factor * w.state_diagonal()

        etr = np.einsum("kji,jl->kil", E, r_qd)  # E' R_qd, (N, 24, 12)
        p_x = etr @ E
        p_x[:, np.arange(NX), np.arange(NX)] += q_state
        self._check("state cost (with E' R_qd E)", p_x, "_mask_Px")
        barrier = expand_force_barriers(
            f_bar.reshape(n, ix.N_FEET, 3), contact, self.friction_coefficient,
            self.soft.cone_regularization_n2, self.soft.barrier, self.soft.weight * dt)
        nu = lay.n_input
        p_f = np.zeros((n, nu, nu))
        for foot in range(ix.N_FEET):
            sl = slice(3 * foot, 3 * foot + 3)
            p_f[:, sl, sl] = barrier.hess[:, foot]
        p_f[:, np.arange(NF), np.arange(NF)] += r_f
        if self.keeps_foot_rows:
            p_f[:, NF:, NF:] = r_qd
        P = self._P_pattern.copy()
        P.data = np.concatenate([np.concatenate([p_x[:, rx, cx], p_f[:, rf, cf]], axis=1).ravel(),
                                 q_terminal])[self._P_perm]

        q = np.empty(lay.n_variables)
        x_idx, u_idx = lay.x_indices(), lay.u_indices()
        q[x_idx[:-1]] = q_state * x_err[:-1] + np.einsum("kij,kj->ki", etr, qd_err)
        q[x_idx[-1]] = q_terminal * x_err[-1]
        q[u_idx[:, :NF]] = r_f * f_err + barrier.grad.reshape(n, NF)
        if self.keeps_foot_rows:
            q[u_idx[:, NF:]] = qd_err @ r_qd
        constant = 0.5 * float(np.sum(q_state * x_err[:-1] ** 2) + np.sum(r_f * f_err**2)
                               + np.einsum("ki,ij,kj->", qd_err, r_qd, qd_err)
                               + np.sum(q_terminal * x_err[-1] ** 2))
        return QP(P=P, q=q, A=A, b=b, G=sp.csc_matrix((0, lay.n_variables)), h=np.zeros(0),
                  lb=np.full(lay.n_variables, -np.inf), ub=np.full(lay.n_variables, np.inf),
                  eq_blocks=lay.eq_blocks, ineq_blocks=(), name=name,
                  metadata=self._metadata(constant, barrier))

    def _metadata(self, constant: float, barrier: Any) -> dict[str, Any]:
        return {VARIABLE_SCALE_KEY: self._variable_scale, OBJECTIVE_CONSTANT_KEY: constant,
                HORIZON_KEY: self.layout.horizon, STAGE_STATES_KEY: NX,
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
               u_bar: np.ndarray, u_lin: np.ndarray, v_ref: np.ndarray) -> dict[str, np.ndarray]:
    """The foot-velocity rows V_x dx + D dqd = v_ref - v_bar - D (qd_bar - qd_lin) in deviation
    coordinates around (x_bar, u_bar), for the variant that keeps them."""
    n = foot_vel.shape[0]
    D = foot_vel_u.reshape(n, 12, ix.N_INPUT)[:, :, ix.JOINT_VEL]
    dqd = u_bar[:, ix.JOINT_VEL] - u_lin[:, ix.JOINT_VEL]
    rhs = (v_ref - foot_vel).reshape(n, 12) - np.einsum("kij,kj->ki", D, dqd)
    return {"foot_vel_x": foot_vel_x.reshape(n, 12, ix.N_STATE), "foot_vel_qd": D,
            "foot_vel_rhs": rhs}


class ChipNativeFormulation:
    """The formulation of this module's docstring: deviation coordinates around a linearisation
    point whose swing forces are zero and whose joint velocities meet the foot-velocity references
    (the projection); its states are the shifted plan ("shooting": the dynamics rows carry its
    defects) or a rollout of the discrete model from the measured state ("rollout": every defect
    is zero, k = 0 as in the paper's QPs). The solver starts from zero, the linearisation point."""

    name = "chip_native"

    def __init__(self, builder: ChipNativeQpBuilder, model: Any, linearization: str,
                 stage_dt_s: float, mass_kg: float) -> None:
        if linearization not in LINEARIZATIONS:
            raise MpcError(f"linearization must be one of {LINEARIZATIONS}, got {linearization!r}")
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
        contact, lins, disc = problem.contact, problem.model, problem.discrete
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
            return ChipNativeLinearization(x_bar=xs_lin, u_bar=us, u_lin=us_lin, A=disc.a_d,
                                           B=disc.b_d, c=disc.c_d, E=proj.E,
                                           **_foot_rows(lins.foot_vel_world_mps, lins.foot_vel_x,
                                                        lins.foot_vel_u, us, us_lin, vel_ref))
        n = self.layout.horizon
        xs = np.empty((n + 1, ix.N_STATE))
        xs[0] = problem.x_measured
        A = np.empty((n, ix.N_STATE, ix.N_STATE))
        B = np.empty((n, ix.N_STATE, ix.N_INPUT))
        c = np.empty((n, ix.N_STATE))
        E = np.empty((n, ix.N_FEET * 3, ix.N_STATE))
        u_lin = us.copy()
        rows = {"foot_vel_x": np.empty((n, 12, ix.N_STATE)), "foot_vel_qd": np.empty((n, 12, 12)),
                "foot_vel_rhs": np.empty((n, 12))}
        for k in range(n):
            lin = self.model.evaluate(xs[k], us[k])
            d = discretize(lin, xs[k], us[k], self.stage_dt_s)
            u_lin[k] = us[k]
            proj = project_joint_velocities(lin.foot_vel_world_mps[None], lin.foot_vel_x[None],
                                            lin.foot_vel_u[None], us[k][None], vel_ref[k][None])
            self.damped_projection_stages += int(proj.damped[0])
            us[k, ix.JOINT_VEL] = proj.qd_bar[0]
            A[k], B[k], c[k], E[k] = d.a_d, d.b_d, d.c_d, proj.E[0]
            for key, value in _foot_rows(lin.foot_vel_world_mps[None], lin.foot_vel_x[None],
                                         lin.foot_vel_u[None], us[k][None], u_lin[k][None],
                                         vel_ref[k][None]).items():
                rows[key][k] = value[0]
            xs[k + 1] = A[k] @ xs[k] + B[k] @ us[k] + c[k]
            # keep the next linearisation inside the model's domain (breaks k = 0 there only)
            xs[k + 1, [ix.PITCH, ix.ROLL]] = np.clip(xs[k + 1, [ix.PITCH, ix.ROLL]],
                                                     -MAX_TILT_LIN_RAD, MAX_TILT_LIN_RAD)
        return ChipNativeLinearization(x_bar=xs, u_bar=us, u_lin=u_lin, A=A, B=B, c=c, E=E,
                                       **rows)
