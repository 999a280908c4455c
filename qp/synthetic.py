"""Synthetic MPC-structured QPs with the centroidal MPC's layout (stage order, 24 states and 24
inputs per stage, mass-normalised momentum and forces, optional friction pyramid and bounds; the
blocks: docs/chip-energy-precision.md), built without `mpc` (which `qp` cannot import): the QP
source of `quadmpc bench solver` and of the solver tests. Deterministic from a seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from qp.problem import HORIZON_KEY, QP, STAGE_N_STATE_KEY, make_qp

N_STATES = 24
N_INPUTS = 24
MOMENTUM = slice(0, 6)
LINEAR_MOMENTUM = slice(0, 3)
ANGULAR_MOMENTUM = slice(3, 6)
BASE_POSE = slice(6, 12)
JOINT_POSITIONS = slice(12, 24)
FOOT_FORCES = slice(0, 12)
JOINT_VELOCITIES = slice(12, 24)
N_FEET = 4
VERTICAL_MOMENTUM_ROW = 2


@dataclass(frozen=True)
class SyntheticMpcSpec:
    """Physical constants of the synthetic quadruped (ANYmal-like orders of magnitude)."""

    horizon: int = 25
    dt_s: float = 0.02
    mass_kg: float = 30.0
    inertia_kg_m2: float = 1.2  # radius of gyration 0.2 m
    gravity_m_s2: float = 9.81
    friction_coefficient: float = 0.6
    fz_max_n: float = 400.0  # enters as fz_max / m
    joint_velocity_max_rad_s: float = 8.0
    friction: bool = True
    bounds: bool = True


def _skew(r: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def stage_dynamics(spec: SyntheticMpcSpec, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_k, B_k, c_k) of one stage with random foot positions."""
    dt = spec.dt_s
    A = np.eye(N_STATES)
    A[6:9, LINEAR_MOMENTUM] = dt * np.eye(3)
    A[9:12, ANGULAR_MOMENTUM] = dt * np.eye(3)
    A[9:12, 6:9] = 1e-3 * rng.standard_normal((3, 3))  # weak pose coupling
    B = np.zeros((N_STATES, N_INPUTS))
    feet_m = np.array([[0.35, 0.2, -0.5], [0.35, -0.2, -0.5], [-0.35, 0.2, -0.5],
                       [-0.35, -0.2, -0.5]]) + 0.02 * rng.standard_normal((N_FEET, 3))
    for i in range(N_FEET):
        B[LINEAR_MOMENTUM, 3 * i:3 * i + 3] = dt * np.eye(3)
        B[ANGULAR_MOMENTUM, 3 * i:3 * i + 3] = (dt * spec.mass_kg / spec.inertia_kg_m2
                                                * _skew(feet_m[i]))
    B[JOINT_POSITIONS, JOINT_VELOCITIES] = dt * np.eye(12)
    c = np.zeros(N_STATES)
    c[VERTICAL_MOMENTUM_ROW] = -spec.gravity_m_s2 * dt
    return A, B, c


def synthetic_mpc_qp(spec: SyntheticMpcSpec | None = None, seed: int = 0) -> QP:
    """An MPC QP with the centroidal layout (blocks initial_state, dynamics and, when enabled,
    friction_cone); the same spec and seed give the same QP."""
    spec = spec or SyntheticMpcSpec()
    rng = np.random.default_rng(seed)
    N, nx, nu = spec.horizon, N_STATES, N_INPUTS
    n = (N + 1) * nx + N * nu

    def x_col(k: int) -> int:
        return k * (nx + nu)

    def u_col(k: int) -> int:
        return k * (nx + nu) + nx

    w_state = np.concatenate([np.full(6, 1.0), np.full(6, 50.0), np.full(12, 5.0)])
    w_input = np.concatenate([np.full(12, 1e-2), np.full(12, 1e-2)])
    x_ref = np.zeros(nx)
    x_ref[BASE_POSE] = 0.05 * rng.standard_normal(6)
    x_ref[JOINT_POSITIONS] = 0.3 * rng.standard_normal(12)
    x_init = x_ref + np.concatenate([0.2 * rng.standard_normal(6), 0.02 * rng.standard_normal(6),
                                     0.05 * rng.standard_normal(12)])
    diag = np.zeros(n)
    q = np.zeros(n)
    for k in range(N + 1):
        diag[x_col(k):x_col(k) + nx] = w_state
        q[x_col(k):x_col(k) + nx] = -w_state * x_ref
        if k < N:
            diag[u_col(k):u_col(k) + nu] = w_input
    P = sp.diags(diag, format="csc")

    rows, cols, vals = [], [], []
    b = np.zeros((N + 1) * nx)
    for i in range(nx):  # x0 = x_init
        rows.append(i)
        cols.append(x_col(0) + i)
        vals.append(1.0)
    b[:nx] = x_init
    for k in range(N):
        A_k, B_k, c_k = stage_dynamics(spec, rng)
        r0 = (k + 1) * nx
        for blk, c0, sign in ((A_k, x_col(k), -1.0), (B_k, u_col(k), -1.0),
                              (np.eye(nx), x_col(k + 1), 1.0)):
            ii, jj = np.nonzero(blk)
            rows.extend(r0 + ii)
            cols.extend(c0 + jj)
            vals.extend(sign * blk[ii, jj])
        b[r0:r0 + nx] = c_k
    A = sp.csc_matrix((vals, (rows, cols)), shape=((N + 1) * nx, n))

    G = h = None
    ineq_blocks: tuple[tuple[str, int, int], ...] = ()
    if spec.friction:
        mu = spec.friction_coefficient
        g_rows, g_cols, g_vals = [], [], []
        r = 0
        for k in range(N):
            for f in range(N_FEET):
                fx, fy, fz = (u_col(k) + 3 * f + a for a in range(3))
                for tangential in (fx, fy):
                    for sign in (1.0, -1.0):
                        g_rows += [r, r]
                        g_cols += [tangential, fz]
                        g_vals += [sign, -mu]
                        r += 1
        G = sp.csc_matrix((g_vals, (g_rows, g_cols)), shape=(r, n))
        h = np.zeros(r)
        ineq_blocks = (("friction_cone", 0, r),)
    lb = ub = None
    if spec.bounds:
        lb = np.full(n, -np.inf)
        ub = np.full(n, np.inf)
        for k in range(N):
            for f in range(N_FEET):
                fz = u_col(k) + 3 * f + 2
                lb[fz], ub[fz] = 0.0, spec.fz_max_n / spec.mass_kg
            jv = slice(u_col(k) + nu // 2, u_col(k) + nu)
            lb[jv], ub[jv] = -spec.joint_velocity_max_rad_s, spec.joint_velocity_max_rad_s
    return make_qp(P, q, A, b, G, h, lb, ub, eq_blocks=(("initial_state", 0, nx),
                                                       ("dynamics", nx, (N + 1) * nx)),
                   ineq_blocks=ineq_blocks, name=f"synthetic_mpc_N{N}_seed{seed}",
                   metadata={HORIZON_KEY: N, STAGE_N_STATE_KEY: nx, "seed": seed, "n_states": nx,
                             "n_inputs": nu})
