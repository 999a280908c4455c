"""The foot-velocity projection's compiled solves against numpy.linalg: the solution is LAPACK's
per-stage np.linalg.solve to rounding, the Frobenius condition number bounds the 2-norm one from
above by at most sqrt(m) twice, and the stages it cannot certify are decided by the exact
condition number (solved, or damped by the SVD formula)."""

from __future__ import annotations

import numpy as np
import pytest

from mpc import centroidal_indices as ix
from mpc.foot_projection import DAMPING, MAX_CONDITION, project_joint_velocities
from mpc.foot_projection_loops import eliminate, projected_stages

M, NX, NU = 12, ix.N_STATE, ix.N_INPUT
QD = ix.JOINT_VEL.start


def _with_singular_values(rng: np.random.Generator, s: np.ndarray) -> np.ndarray:
    U, _ = np.linalg.qr(rng.standard_normal((M, M)))
    V, _ = np.linalg.qr(rng.standard_normal((M, M)))
    return U @ np.diag(s) @ V.T


def _stages(rng: np.random.Generator, Ds: list[np.ndarray]):
    """Random foot velocities, Jacobians (D in the joint-velocity columns), inputs, references."""
    n = len(Ds)
    foot_vel = rng.standard_normal((n, M))
    foot_vel_x = rng.standard_normal((n, M, NX))
    foot_vel_u = rng.standard_normal((n, M, NU))
    foot_vel_u[:, :, QD:QD + M] = np.array(Ds)
    return foot_vel, foot_vel_x, foot_vel_u, rng.standard_normal((n, NU)), rng.standard_normal((n, M))


def frobenius_condition(D: np.ndarray) -> float:
    """kappa_F of D by the compiled elimination (of copies), its right-hand side empty."""
    return eliminate(D.copy(), np.eye(len(D)))


@pytest.mark.parametrize("shift", [4.0, 0.0])
def test_solution_is_numpys_per_stage_solve(rng, shift):
    """Diagonally dominant D, and plain Gaussian ones (pivoting needed)."""
    Ds = [rng.standard_normal((M, M)) + shift * np.eye(M) for _ in range(7)]
    foot_vel, vx, vu, u_lin, v_ref = _stages(rng, Ds)
    qd_bar, E, kappa = projected_stages(foot_vel, vx, vu, u_lin, v_ref, QD, np.inf)
    for k, D in enumerate(Ds):
        sol = np.linalg.solve(D, np.concatenate([(v_ref[k] - foot_vel[k])[:, None], -vx[k]], 1))
        tol = 1e-13 * np.linalg.cond(D) * np.abs(sol).max()
        np.testing.assert_allclose(qd_bar[k], u_lin[k, QD:QD + M] + sol[:, 0], rtol=0, atol=tol)
        np.testing.assert_allclose(E[k], sol[:, 1:], rtol=0, atol=tol)
        np.testing.assert_allclose(D @ E[k], -vx[k], atol=1e-12 * np.abs(vx[k]).max())
        assert kappa[k] == pytest.approx(np.linalg.norm(D) * np.linalg.norm(np.linalg.inv(D)),
                                         rel=1e-10)


@pytest.mark.parametrize("log_cond", [0.5, 3.0, 7.0, 10.0])
def test_frobenius_condition_bounds_the_two_norm_one(rng, log_cond):
    D = _with_singular_values(rng, np.logspace(0.0, -log_cond, M))
    kappa_2 = np.linalg.cond(D)
    kappa_f = frobenius_condition(D)
    assert kappa_2 * (1 - 1e-9) <= kappa_f <= M * kappa_2 * (1 + 1e-9)
    assert kappa_f == pytest.approx(np.linalg.norm(D) * np.linalg.norm(np.linalg.inv(D)),
                                    rel=1e-6)


def test_a_singular_d_has_no_frobenius_condition():
    D = np.eye(M)
    D[:, 4] = 0.0
    assert frobenius_condition(D) == np.inf
    assert frobenius_condition(np.zeros((M, M))) == np.inf


def test_stages_past_the_threshold_are_left_to_the_caller(rng):
    Ds = [np.eye(M), _with_singular_values(rng, np.logspace(0.0, -9.0, M))]
    foot_vel, vx, vu, u_lin, v_ref = _stages(rng, Ds)
    qd_bar, E, kappa = projected_stages(foot_vel, vx, vu, u_lin, v_ref, QD, MAX_CONDITION)
    assert kappa[0] == pytest.approx(M) and kappa[1] > MAX_CONDITION
    assert np.all(E[1] == 0.0) and np.all(qd_bar[1] == 0.0) and np.any(E[0] != 0.0)


def _projection_inputs(rng, Ds):
    foot_vel, vx, vu, u_lin, v_ref = _stages(rng, Ds)
    n = len(Ds)
    return (foot_vel.reshape(n, 4, 3), vx.reshape(n, 4, 3, NX), vu.reshape(n, 4, 3, NU), u_lin,
            v_ref.reshape(n, 4, 3))


def test_projection_decides_uncertified_stages_by_the_exact_condition_number(rng):
    """Stage 1: kappa_2 = 5e7 below the threshold but kappa_F above it (solved, not damped);
    stage 2: kappa_2 = 1e9 (damped least squares, the SVD formula)."""
    s_solved = np.ones(M)
    s_solved[-1] = 2e-8
    s_damped = np.ones(M)
    s_damped[-1] = 1e-9
    Ds = [rng.standard_normal((M, M)) + 4.0 * np.eye(M), _with_singular_values(rng, s_solved),
          _with_singular_values(rng, s_damped)]
    assert frobenius_condition(Ds[1]) > MAX_CONDITION > np.linalg.cond(Ds[1])
    args = _projection_inputs(rng, Ds)
    proj = project_joint_velocities(*args)
    np.testing.assert_array_equal(proj.damped, [False, False, True])
    foot_vel, vx, _, u_lin, v_ref = args
    for k, D in enumerate(Ds):
        rhs = np.concatenate([(v_ref[k] - foot_vel[k]).reshape(M, 1), -vx[k].reshape(M, NX)], 1)
        if k < 2:
            sol = np.linalg.solve(D, rhs)
        else:
            U, s, Vt = np.linalg.svd(D)
            lam = DAMPING * s[0]
            sol = Vt.T @ ((s / (s * s + lam * lam))[:, None] * (U.T @ rhs))
        # two backward-stable solves agree to about cond(D) * eps of the solution's size
        tol = (1e-14 * np.linalg.cond(D) if k < 2 else 1e-12) * np.abs(sol).max()
        np.testing.assert_allclose(proj.E[k], sol[:, 1:], rtol=0, atol=tol)
        np.testing.assert_allclose(proj.qd_bar[k], u_lin[k, QD:QD + M] + sol[:, 0], rtol=0,
                                   atol=tol)
