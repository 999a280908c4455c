"""The hard-constrained MPC QP from per-stage linearisations, with a sparsity pattern fixed at
construction so solvers are set up once and only updated afterwards (why each choice: README's
design notes, docs/osqp-settings.md).

Variables z = [x0, u0, x1, u1, ..., x_{N-1}, u_{N-1}, xN], 48 N + 24. Equality rows:
    initial_state   x0 = x_measured                                     24 rows
    dynamics        x_{k+1} - A_k x_k - B_k u_k = c_k                   24 N rows
    foot_velocity   V^x_k x_k + V^u_k u_k = v_ref_k - (v_k - V^x_k xbar_k - V^u_k ubar_k)
                    (stance: v_ref = 0; swing: the swing profile)       12 N rows
Inequality rows:
    friction_cone   +-f_x - mu f_z <= 0, +-f_y - mu f_z <= 0 per foot   16 N rows
Bounds: stance feet 0 <= f_z <= f_z_max, |f_x|, |f_y| <= mu f_z_max; swing feet |f| <= 0.05 N;
joint velocities within +-qd_max; joint angles of x1..xN within the joint range widened to what
x0 reaches at +-qd_max. Cost: sum_k dt [(x_k - r_k)' Q (x_k - r_k) + (u_k - s_k)' R (u_k - s_k)]
+ (x_N - r_N)' Q_N (x_N - r_N), as 1/2 z' P z + q' z (P = 2 blocks, q = -P z_ref).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from mpc import centroidal_indices as ix
from mpc.exceptions import MpcError
from mpc.formulation import FormulatedQP, FormulationContext, TickProblem, solve_equality_rows
from mpc.qp_pattern import check_pattern, coo_to_csc_permutation, outside_entries
from mpc.stage_layout import FOOT_VEL_ROWS, StageLayout
from qp.problem import HORIZON_KEY, OBJECTIVE_CONSTANT_KEY, QP, VARIABLE_SCALE_KEY
from qp.residuals import BOUND_GROUPS_KEY

NX, NU = ix.N_STATE, ix.N_INPUT
FORCE_UNIT_FRACTION = 1.0 / 6.0  # solver unit of contact forces: max_normal_force_n / 6 (~m g / 4)


@dataclass(frozen=True)
class CostWeights:
    """Diagonal tracking weights (OCS2's ANYmal C values by default); per second of horizon."""

    momentum_lin: tuple[float, float, float] = (15.0, 15.0, 30.0)
    momentum_ang: tuple[float, float, float] = (5.0, 10.0, 10.0)
    base_position: tuple[float, float, float] = (500.0, 500.0, 500.0)
    euler_zyx: tuple[float, float, float] = (100.0, 200.0, 200.0)
    joint_angle: float = 20.0
    contact_force: float = 1e-3
    foot_velocity: float = 5.0
    terminal_factor: float = 1.0

    def state_diagonal(self) -> np.ndarray:
        q = np.zeros(NX)
        q[ix.MOMENTUM_LIN] = self.momentum_lin
        q[ix.MOMENTUM_ANG] = self.momentum_ang
        q[ix.BASE_POS] = self.base_position
        q[ix.EULER_ZYX] = self.euler_zyx
        q[ix.JOINTS] = self.joint_angle
        return q


@dataclass(frozen=True)
class StageLinearization:
    """Per-stage data the builder consumes (all stacked over k = 0..N-1).

    A (N,24,24), B (N,24,24), c (N,24): x_{k+1} = A x_k + B u_k + c.
    foot_vel (N,4,3): foot velocity at the linearisation point; foot_vel_x (N,4,3,24), foot_vel_u
    (N,4,3,24) its Jacobians; x_lin (N,24), u_lin (N,24) the linearisation point.
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    foot_vel: np.ndarray
    foot_vel_x: np.ndarray
    foot_vel_u: np.ndarray
    x_lin: np.ndarray
    u_lin: np.ndarray


@dataclass(frozen=True)
class StagePatterns:
    """Structural non-zeros (bool masks) of the per-stage blocks, fixed for the QP's lifetime."""

    A: np.ndarray  # (24, 24)
    B: np.ndarray  # (24, 24)
    foot_vel_x: np.ndarray  # (12, 24)
    foot_vel_u: np.ndarray  # (12, 24)


@dataclass
class CentroidalQpBuilder:
    """Fills a fixed-pattern QP each tick. Construct once per (horizon, patterns, weights)."""

    layout: StageLayout
    patterns: StagePatterns
    weights: CostWeights
    stage_dt_s: float
    friction_coefficient: float
    max_normal_force_n: float
    max_joint_velocity_radps: float
    joint_lower_rad: np.ndarray
    joint_upper_rad: np.ndarray
    joint_velocity_weight: np.ndarray  # (12, 12) R block on joint velocities
    swing_force_tolerance_n: float = 0.05  # |f| bound of a swing foot (see build)
    _eq_pattern: sp.csc_matrix = field(init=False)
    _eq_perm: np.ndarray = field(init=False)
    _G: sp.csc_matrix = field(init=False)
    _P: sp.csc_matrix = field(init=False)

    def __post_init__(self) -> None:
        self._build_eq_pattern()
        self._build_eq_gather()
        self._build_bound_indices()
        self._G = self._friction_matrix()
        self._P = self._cost_matrix()
        self._static_metadata = self._solver_metadata()
        pat = self.patterns
        self._outside = tuple(outside_entries(mask) for mask in
                              (pat.A, pat.B, pat.foot_vel_x, pat.foot_vel_u))

    # ---- patterns -------------------------------------------------------------------------
    def _build_eq_pattern(self) -> None:
        lay, pat = self.layout, self.patterns
        n = lay.horizon
        rows, cols = [np.arange(NX)], [np.arange(NX)]  # initial state identity
        ra, ca = np.nonzero(pat.A)
        rb, cb = np.nonzero(pat.B)
        rvx, cvx = np.nonzero(pat.foot_vel_x)
        rvu, cvu = np.nonzero(pat.foot_vel_u)
        for k in range(n):
            r0 = NX + NX * k
            rows += [r0 + ra, r0 + rb, r0 + np.arange(NX)]
            cols += [lay.x_start(k) + ca, lay.u_start(k) + cb, lay.x_start(k + 1) + np.arange(NX)]
        for k in range(n):
            r0 = NX + NX * n + FOOT_VEL_ROWS * k
            rows += [r0 + rvx, r0 + rvu]
            cols += [lay.x_start(k) + cvx, lay.u_start(k) + cvu]
        self._eq_pattern, self._eq_perm = coo_to_csc_permutation(
            np.concatenate(rows), np.concatenate(cols), (lay.n_eq, lay.n_variables))
        self._idx = (ra, ca, rb, cb, rvx, cvx, rvu, cvu)

    def _build_eq_gather(self) -> None:
        """Where each stored entry of the equality pattern takes its value from, in one source
        buffer per tick: [-A_0..-A_{N-1} (flat), -B (flat), V^x (flat), V^u (flat), 1]. The
        entries in CSC order are then `buffer[gather]`, one vectorised copy per tick."""
        n = self.layout.horizon
        ra, ca, rb, cb, rvx, cvx, rvu, cvu = self._idx
        k = np.arange(n)[:, None]
        size_a, size_b = NX * NX, NX * NU
        size_vx, size_vu = FOOT_VEL_ROWS * NX, FOOT_VEL_ROWS * NU
        off_b = n * size_a
        off_vx = off_b + n * size_b
        off_vu = off_vx + n * size_vx
        one = off_vu + n * size_vu  # the buffer's last entry holds 1.0
        # source of each COO entry, in the COO order of _build_eq_pattern
        dyn = np.concatenate([k * size_a + ra * NX + ca, off_b + k * size_b + rb * NU + cb,
                              np.full((n, NX), one)], axis=1)
        fv = np.concatenate([off_vx + k * size_vx + rvx * NX + cvx,
                             off_vu + k * size_vu + rvu * NU + cvu], axis=1)
        coo_source = np.concatenate([np.full(NX, one), dyn.ravel(), fv.ravel()])
        self._eq_gather = coo_source[self._eq_perm]
        self._eq_segments = (off_b, off_vx, off_vu, one)
        self._eq_buffer = np.empty(one + 1)
        self._eq_buffer[one] = 1.0
        self._eq_gather.flags.writeable = False

    def _build_bound_indices(self) -> None:
        """Variable indices of the bound families (fixed per layout), computed once."""
        lay = self.layout
        u_idx, x_idx = lay.u_indices(), lay.x_indices()[1:]
        self.force_indices = u_idx[:, ix.FORCES]  # (N, 12), read-only

        self._qd_idx = u_idx[:, ix.JOINT_VEL]
        self._q_idx = x_idx[:, ix.JOINTS]
        self._lb_template = np.full(lay.n_variables, -np.inf)
        self._ub_template = np.full(lay.n_variables, np.inf)
        self._lb_template[self._qd_idx] = -self.max_joint_velocity_radps
        self._ub_template[self._qd_idx] = self.max_joint_velocity_radps
        # Force bounds of a foot (fx, fy, fz), (stance, swing). Swing feet: |f| <= a tolerance
        # far below any contact force, not exactly zero, so a bound row never turns into an
        # equality when a foot lifts off: OSQP refactorises its KKT system whenever a row
        # changes between equality and inequality.
        ft_max = self.friction_coefficient * self.max_normal_force_n
        tol = self.swing_force_tolerance_n
        self._force_lb_per_foot = (np.array([-ft_max, -ft_max, 0.0]), np.array([-tol, -tol, 0.0]))
        self._force_ub_per_foot = (np.array([ft_max, ft_max, self.max_normal_force_n]),
                                   np.array([tol, tol, tol]))
        self._joint_reach_rad = (np.arange(1, lay.horizon + 1)[:, None] * self.stage_dt_s
                                 * self.max_joint_velocity_radps)

    def _equality_matrix(self, lin: StageLinearization, vx: np.ndarray, vu: np.ndarray
                         ) -> sp.csc_matrix:
        """The equality rows' matrix: the stage blocks written into one buffer, then gathered
        in CSC order into a fresh data array (a QP kept from an earlier tick keeps its values;
        its index arrays are its own copies too, some solvers need them writeable)."""
        buf = self._eq_buffer
        off_b, off_vx, off_vu, one = self._eq_segments
        np.negative(lin.A.reshape(-1), out=buf[:off_b])
        np.negative(lin.B.reshape(-1), out=buf[off_b:off_vx])
        buf[off_vx:off_vu] = vx.reshape(-1)
        buf[off_vu:one] = vu.reshape(-1)
        pattern = self._eq_pattern
        A = sp.csc_matrix((buf[self._eq_gather], pattern.indices.copy(), pattern.indptr.copy()),
                          shape=pattern.shape)
        A.has_sorted_indices = True  # the pattern's order: spares every reader a scan
        return A

    def _friction_matrix(self) -> sp.csc_matrix:
        lay, mu = self.layout, self.friction_coefficient
        rows, cols, vals = [], [], []
        row = 0
        for k in range(lay.horizon):
            for foot in range(ix.N_FEET):
                fx = lay.u_start(k) + ix.force_slice(foot).start
                for axis in (0, 1):
                    for sign in (1.0, -1.0):
                        rows += [row, row]
                        cols += [fx + axis, fx + 2]
                        vals += [sign, -mu]
                        row += 1
        return sp.csc_matrix((vals, (rows, cols)), shape=(lay.n_ineq, lay.n_variables))

    def _cost_matrix(self) -> sp.csc_matrix:
        lay, w, dt = self.layout, self.weights, self.stage_dt_s
        q_diag = 2.0 * dt * w.state_diagonal()
        r_force = np.full(12, 2.0 * dt * w.contact_force)
        r_qd = 2.0 * dt * self.joint_velocity_weight
        blocks = []
        for _ in range(lay.horizon):
            blocks.append(sp.diags(q_diag))
            blocks.append(sp.block_diag([sp.diags(r_force), sp.csc_matrix(r_qd)]))
        blocks.append(sp.diags(2.0 * w.terminal_factor * w.state_diagonal()))
        P = sp.block_diag(blocks, format="csc")
        P.sort_indices()
        return P

    def _solver_metadata(self) -> dict[str, Any]:
        """What solvers read from `QP.metadata`: the variable scale (contact forces in units of
        max_normal_force_n / 6, 100 N for 600 N) and the variables of each bound family."""
        lay = self.layout
        u_idx, x_idx = lay.u_indices(), lay.x_indices()[1:]
        scale = lay.force_scale(self.max_normal_force_n * FORCE_UNIT_FRACTION)
        scale.flags.writeable = False
        groups = {"force_n": u_idx[:, ix.FORCES].ravel(),
                  "joint_velocity_radps": u_idx[:, ix.JOINT_VEL].ravel(),
                  "joint_angle_rad": x_idx[:, ix.JOINTS].ravel()}
        for idx in groups.values():
            idx.flags.writeable = False
        return {VARIABLE_SCALE_KEY: scale, BOUND_GROUPS_KEY: groups, HORIZON_KEY: lay.horizon}

    # ---- per tick --------------------------------------------------------------------------
    def build(
        self,
        x_measured: np.ndarray,
        lin: StageLinearization,
        contact: np.ndarray,
        foot_vel_ref_world_mps: np.ndarray,
        x_ref: np.ndarray,
        u_ref: np.ndarray,
        name: str = "",
    ) -> QP:
        """One tick's QP from the measured state (24,), the stage linearisations, the (N, 4) stance
        flags, the (N, 4, 3) foot-velocity targets (zero in stance) and the tracking reference
        x_ref (N+1, 24), u_ref (N, 24)."""
        lay, n = self.layout, self.layout.horizon
        contact = np.asarray(contact, dtype=bool)
        if contact.shape != (n, ix.N_FEET):
            raise MpcError(f"contact schedule has shape {contact.shape}, expected {(n, ix.N_FEET)}")
        vx = lin.foot_vel_x.reshape(n, FOOT_VEL_ROWS, NX)
        vu = lin.foot_vel_u.reshape(n, FOOT_VEL_ROWS, NU)
        pat, outside = self.patterns, self._outside
        check_pattern("dynamics A", lin.A, pat.A, outside[0])
        check_pattern("dynamics B", lin.B, pat.B, outside[1])
        check_pattern("foot velocity Jacobian (x)", vx, pat.foot_vel_x, outside[2])
        check_pattern("foot velocity Jacobian (u)", vu, pat.foot_vel_u, outside[3])

        A = self._equality_matrix(lin, vx, vu)

        v_affine = (lin.foot_vel.reshape(n, FOOT_VEL_ROWS)
                    - np.einsum("kij,kj->ki", vx, lin.x_lin)
                    - np.einsum("kij,kj->ki", vu, lin.u_lin))
        v_target = np.asarray(foot_vel_ref_world_mps, dtype=float).reshape(n, FOOT_VEL_ROWS)
        b = np.concatenate([np.asarray(x_measured, dtype=float), lin.c.ravel(),
                            (v_target - v_affine).ravel()])

        # The joint-velocity bounds and the unbounded entries are fixed: copied from a template.
        lb, ub = self._lb_template.copy(), self._ub_template.copy()
        stance = contact[..., None]
        lb[self.force_indices] = np.where(stance, *self._force_lb_per_foot).reshape(n, 12)
        ub[self.force_indices] = np.where(stance, *self._force_ub_per_foot).reshape(n, 12)
        # Joint ranges on x1..xN, widened to what is reachable from x0 at the velocity limit:
        # a measured angle outside its range must not make the QP infeasible.
        reach = self._joint_reach_rad
        q0 = np.asarray(x_measured, dtype=float)[ix.JOINTS]
        lb[self._q_idx] = np.minimum(self.joint_lower_rad, q0 + reach)
        ub[self._q_idx] = np.maximum(self.joint_upper_rad, q0 - reach)

        z_ref = lay.stack(x_ref, u_ref)
        pz_ref = self._P @ z_ref
        # The QP drops the constant 1/2 z_ref' P z_ref of the tracking cost; it is kept in the
        # metadata so that J + constant is the tracking cost itself (>= 0), the right scale for
        # relative cost gaps (J* alone is dominated by the constant and near -|constant|).
        return QP(P=self._P, q=-pz_ref, A=A, b=b, G=self._G, h=np.zeros(lay.n_ineq), lb=lb,
                  ub=ub, eq_blocks=lay.eq_blocks, ineq_blocks=lay.ineq_blocks, name=name,
                  metadata={**self._static_metadata,
                            OBJECTIVE_CONSTANT_KEY: float(0.5 * z_ref @ pz_ref)})


class HardFormulation:
    """The formulation of this module's docstring: the variables are the plan itself, the solver
    starts from the linearisation point."""

    name = "hard"

    def __init__(self, builder: CentroidalQpBuilder) -> None:
        self.builder = builder
        self.layout = builder.layout

    @classmethod
    def from_context(cls, context: FormulationContext) -> HardFormulation:
        cfg = context.config
        return cls(CentroidalQpBuilder(
            layout=StageLayout(cfg.horizon), patterns=context.patterns, weights=cfg.weights,
            stage_dt_s=cfg.stage_dt_s, friction_coefficient=cfg.friction_coefficient,
            max_normal_force_n=cfg.max_normal_force_n,
            max_joint_velocity_radps=cfg.max_joint_velocity_radps,
            joint_lower_rad=context.joint_lower_rad, joint_upper_rad=context.joint_upper_rad,
            joint_velocity_weight=context.joint_velocity_weight))

    def build(self, problem: TickProblem) -> FormulatedQP:
        lins = problem.model
        stage_lin = StageLinearization(
            A=lins.a_d, B=lins.b_d, c=lins.c_d, foot_vel=lins.foot_vel_world_mps,
            foot_vel_x=lins.foot_vel_x, foot_vel_u=lins.foot_vel_u, x_lin=problem.xs_lin[:-1],
            u_lin=problem.us_lin)
        qp = self.builder.build(problem.x_measured, stage_lin, problem.contact,
                                problem.foot_vel_ref_world_mps, problem.x_ref, problem.u_ref,
                                name=problem.name)
        return FormulatedQP(qp=qp, start=self.layout.stack(problem.xs_lin, problem.us_lin),
                            contact=problem.contact)

    def plan(self, formulated: FormulatedQP, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.layout.split(z)

    def feasible_point(self, formulated: FormulatedQP, z: np.ndarray) -> np.ndarray:
        """The forces clipped into their bounds and each stance foot's pyramid (|f_x|, |f_y| <=
        mu f_z), then the states and joint velocities solved from the initial-state, dynamics
        and foot-velocity rows. The joint-angle and joint-velocity bounds are not enforced:
        their violation, if any, is reported beside the cost."""
        qp, lay = formulated.qp, self.layout
        out = np.clip(np.asarray(z, dtype=float), qp.lb, qp.ub)
        forces = out[self.builder.force_indices].reshape(lay.horizon, ix.N_FEET, 3)
        cap = self.builder.friction_coefficient * forces[..., 2:3]
        forces[..., :2] = np.clip(forces[..., :2], -cap, cap)
        out[self.builder.force_indices] = forces.reshape(lay.horizon, -1)
        dependent = np.concatenate([lay.x_indices().ravel(),
                                    lay.u_indices()[:, ix.JOINT_VEL].ravel()])
        return solve_equality_rows(qp, out, dependent)

    def counters(self) -> dict[str, int]:
        return {}
