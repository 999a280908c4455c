"""OCS2's projection of the foot constraints, specialised to this MPC: the foot-velocity equalities
eliminate the joint velocities, qd = qd_bar + E dx per stage with qd_bar = qd_lin + D^-1 (v_ref -
v_bar) and E = -D^-1 V_x, D the 12 x 12 leg-Jacobian block of V_u; a stage whose D is too
ill-conditioned (a straight leg) is solved by damped least squares and reported. Derivation:
docs/centroidal-model.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpc import centroidal_indices as ix
from mpc.foot_projection_loops import projected_stages

# Above this condition number of D the stage is solved by damped least squares.
MAX_CONDITION = 1e8
DAMPING = 1e-6  # relative to the largest singular value of D
# kappa_F = ||D||_F ||D^-1||_F >= kappa_2 below this proves kappa_2 < MAX_CONDITION; the margin
# covers the rounding of the computed inverse (relative ~ n kappa eps, < 1e-6 up to 1e8).
CERTIFIED_CONDITION = MAX_CONDITION * (1.0 - 1e-6)


@dataclass(frozen=True)
class JointVelocityProjection:
    """qd = qd_bar + E dx per stage: qd_bar (N, 12) meets the foot-velocity references at x_bar,
    E (N, 12, 24); `damped` (N,) marks the stages solved by damped least squares."""

    qd_bar: np.ndarray
    E: np.ndarray
    damped: np.ndarray


def _c(values: np.ndarray) -> np.ndarray:
    """`values` as the compiled loops' declared type, C-ordered float64 (a copy only if not)."""
    return np.ascontiguousarray(values, dtype=np.float64)


def project_joint_velocities(foot_vel: np.ndarray, foot_vel_x: np.ndarray,
                             foot_vel_u: np.ndarray, u_lin: np.ndarray,
                             v_ref: np.ndarray) -> JointVelocityProjection:
    """The projection over N stages: foot velocities (N, 4, 3) at the linearisation point, their
    Jacobians (N, 4, 3, 24), the inputs u_lin (N, 24) they were taken at and the references
    v_ref (N, 4, 3). A stage whose Frobenius bound proves the condition number below
    MAX_CONDITION is solved in the compiled loop (`mpc.foot_projection_loops`); the others (none
    on a walk so far) are decided by the exact condition number here, and solved by the same
    compiled elimination or, if it is not below, by damped least squares."""
    n = foot_vel.shape[0]
    rows = ix.N_FEET * 3
    arrays = (_c(foot_vel.reshape(n, rows)), _c(foot_vel_x.reshape(n, rows, ix.N_STATE)),
              _c(foot_vel_u.reshape(n, rows, ix.N_INPUT)), _c(u_lin), _c(v_ref.reshape(n, rows)))
    qd_bar, E, kappa_f = projected_stages(*arrays, ix.JOINT_VEL.start, CERTIFIED_CONDITION)
    damped = np.zeros(n, dtype=bool)
    uncertain = np.flatnonzero(~(kappa_f <= CERTIFIED_CONDITION))
    if uncertain.size:
        D = arrays[2][uncertain][:, :, ix.JOINT_VEL]
        cond = np.linalg.cond(D)
        good = np.isfinite(cond) & (cond < MAX_CONDITION)
        if np.any(good):
            qd_bar[uncertain[good]], E[uncertain[good]], _ = projected_stages(
                *(a[uncertain[good]] for a in arrays), ix.JOINT_VEL.start, np.inf)
        damped[uncertain[~good]] = True
    for k in np.flatnonzero(damped):
        rhs = np.concatenate([(v_ref[k] - foot_vel[k]).reshape(rows, 1),
                              -foot_vel_x[k].reshape(rows, ix.N_STATE)], axis=1)
        U, s, Vt = np.linalg.svd(arrays[2][k][:, ix.JOINT_VEL])
        lam = DAMPING * max(float(s[0]), 1e-12)
        sol = Vt.T @ ((s / (s * s + lam * lam))[:, None] * (U.T @ rhs))
        qd_bar[k] = u_lin[k, ix.JOINT_VEL] + sol[:, 0]
        E[k] = sol[:, 1:]
    return JointVelocityProjection(qd_bar=qd_bar, E=E, damped=damped)
