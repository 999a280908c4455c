"""Discrete-time linearisation (the compiled model's a_d, b_d, c_d): formulas against a NumPy
evaluation of them, batching, and one-step error against RK4 and against explicit Euler (the
alternative docs/discretization.md measures; written here as the reference)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from mpc.centroidal_indices import (
    BASE_POS,
    EULER_ZYX,
    JOINT_VEL,
    MOMENTUM_ANG,
    N_INPUT,
    N_STATE,
    force_slice,
)
from mpc.centroidal_kinematics import CentroidalModelError
from mpc.centroidal_model import CentroidalModel
from mpc.centroidal_state import state_from_mujoco
from robots.loader import Robot

DT_S = 0.02
STANCES = {"stand": (0, 1, 2, 3), "trot": (0, 3), "flight": ()}
BLOCKS = {"h_ang/m": MOMENTUM_ANG, "base_pos": BASE_POS, "euler": EULER_ZYX}
SCHEMES = ("euler", "second_order")


class Discrete(NamedTuple):
    """x_{k+1} ~= a_d x_k + b_d u_k + c_d (the fields the model's linearisations also carry)."""

    a_d: np.ndarray
    b_d: np.ndarray
    c_d: np.ndarray


def step(disc, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """A_d x + B_d u + c_d (one stage, or stage-wise over N stages) of a `Discrete` or a model
    linearisation."""
    return (disc.a_d @ x[..., None] + disc.b_d @ u[..., None])[..., 0] + disc.c_d


def euler(lin, x: np.ndarray, u: np.ndarray, dt_s: float) -> Discrete:
    """Explicit Euler: A_d = I + dt A, B_d = dt B, c_d = dt c (one-step error O(dt^2))."""
    c = lin.f - lin.f_x @ x - lin.f_u @ u
    return Discrete(np.eye(N_STATE) + dt_s * lin.f_x, dt_s * lin.f_u, dt_s * c)


def integrate_rk4(
    model, x0: np.ndarray, u: np.ndarray, dt_s: float, n_substeps: int = 100
) -> np.ndarray:
    """x(dt) of the nonlinear flow with u held constant, by classic RK4 on n_substeps: the
    independent reference the discretisation is checked against."""
    h = dt_s / n_substeps
    x = np.asarray(x0, dtype=float).copy()
    for _ in range(n_substeps):
        k1 = model.evaluate(x, u, dt_s).f
        k2 = model.evaluate(x + 0.5 * h * k1, u, dt_s).f
        k3 = model.evaluate(x + 0.5 * h * k2, u, dt_s).f
        k4 = model.evaluate(x + h * k3, u, dt_s).f
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def _walking_point(
    robot: Robot, rng: np.random.Generator, stance: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """A trotting-like state: forward velocity, joint rates ~1.5 rad/s, weight on `stance`."""
    qpos = robot.keyframe_qpos("standing")
    qpos[robot.mj_qpos_index] += rng.normal(0.0, 0.1, robot.n_joints)
    qvel = np.zeros(robot.mj_model.nv)
    qvel[0:3] = [0.5, 0.1, 0.0] + rng.normal(0.0, 0.1, 3)
    qvel[3:6] = rng.normal(0.0, 0.3, 3)
    qvel[robot.mj_qvel_index] = rng.normal(0.0, 1.5, robot.n_joints)
    x = state_from_mujoco(robot, qpos, qvel)
    u = np.zeros(N_INPUT)
    u[JOINT_VEL] = qvel[robot.mj_qvel_index]
    weight = robot.total_mass_kg * 9.81
    for foot in stance:
        u[force_slice(foot)] = [
            *rng.normal(0.0, 20.0, 2),
            weight / len(stance) * rng.uniform(0.8, 1.2),
        ]
    return x, u


def _one_step_errors(
    model: CentroidalModel, x: np.ndarray, u: np.ndarray, dt_s: float
) -> dict[str, np.ndarray]:
    """|x_next(scheme) - x_next(RK4)| per state entry, linearised at (x, u) itself."""
    reference = integrate_rk4(model, x, u, dt_s, n_substeps=40)
    lin = model.evaluate(x, u, dt_s)
    return {"euler": np.abs(step(euler(lin, x, u, dt_s), x, u) - reference),
            "second_order": np.abs(step(lin, x, u) - reference)}


def test_euler_reference_is_one_euler_step(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    x, u = _walking_point(centroidal_robot, rng, STANCES["trot"])
    lin = centroidal_model.evaluate(x, u, DT_S)
    np.testing.assert_allclose(step(euler(lin, x, u, DT_S), x, u), x + DT_S * lin.f, atol=1e-13)


def test_second_order_step_is_second_order_taylor_at_the_point(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    x, u = _walking_point(centroidal_robot, rng, STANCES["stand"])
    lin = centroidal_model.evaluate(x, u, DT_S)
    taylor = x + DT_S * lin.f + 0.5 * DT_S**2 * lin.f_x @ lin.f
    np.testing.assert_allclose(step(lin, x, u), taylor, atol=1e-13)
    # The affine model is exact in u for a linear flow: its u-derivative is B_d.
    du = rng.normal(size=N_INPUT)
    np.testing.assert_allclose(step(lin, x, u + du) - step(lin, x, u), lin.b_d @ du, atol=1e-12)


@pytest.mark.parametrize("stance", list(STANCES))
def test_second_order_beats_euler_against_rk4(
    centroidal_model: CentroidalModel,
    centroidal_robot: Robot,
    rng: np.random.Generator,
    stance: str,
) -> None:
    """Measured at dt = 0.02 s (max over 5 states): the numbers in docs/discretization.md."""
    worst = {s: np.zeros(N_STATE) for s in SCHEMES}
    for _ in range(5):
        x, u = _walking_point(centroidal_robot, rng, STANCES[stance])
        for scheme, err in _one_step_errors(centroidal_model, x, u, DT_S).items():
            worst[scheme] = np.maximum(worst[scheme], err)
    first, second = worst["euler"], worst["second_order"]
    for name, block in BLOCKS.items():
        assert second[block].max() <= 0.2 * first[block].max() + 1e-12, name
    assert second[BASE_POS].max() < 5e-5  # m
    assert second[EULER_ZYX].max() < 2e-3  # rad
    assert second[MOMENTUM_ANG].max() < 1e-3  # m^2/s


def test_error_orders(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    """Halving dt cuts the one-step error ~4x (Euler, O(dt^2)) and ~8x (second order, O(dt^3))."""
    x, u = _walking_point(centroidal_robot, rng, STANCES["trot"])
    coarse = _one_step_errors(centroidal_model, x, u, DT_S)
    fine = _one_step_errors(centroidal_model, x, u, DT_S / 2)
    ratio = {s: coarse[s].max() / fine[s].max() for s in SCHEMES}
    assert 3.5 < ratio["euler"] < 4.5
    assert 6.5 < ratio["second_order"] < 9.5


def test_horizon_batch_equals_stagewise(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    points = [_walking_point(centroidal_robot, rng, STANCES["trot"]) for _ in range(4)]
    xs, us = np.array([p[0] for p in points]), np.array([p[1] for p in points])
    batch = centroidal_model.evaluate_horizon(xs, us, DT_S)
    for k in range(len(points)):
        single = centroidal_model.evaluate(xs[k], us[k], DT_S)
        np.testing.assert_allclose(batch.a_d[k], single.a_d, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(batch.b_d[k], single.b_d, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(batch.c_d[k], single.c_d, rtol=1e-14, atol=1e-13)
        np.testing.assert_allclose(
            step(batch, xs, us)[k], step(single, xs[k], us[k]), rtol=1e-14, atol=1e-13
        )


@pytest.mark.parametrize("dt", [0.0, -0.01, np.nan, np.array([0.02, 0.02])])
def test_bad_dt_raises(centroidal_model: CentroidalModel, centroidal_robot: Robot, dt) -> None:
    x, u = _walking_point(centroidal_robot, np.random.default_rng(0), ())
    with pytest.raises(CentroidalModelError, match="dt_s"):
        centroidal_model.evaluate(x, u, dt)
    with pytest.raises(CentroidalModelError, match="dt_s"):
        centroidal_model.evaluate_horizon(x[None], u[None], dt)


@pytest.mark.parametrize("dt", [0.02, 0.005])
def test_the_formulas_against_numpy(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator, dt
) -> None:
    """Phi = dt I + dt^2/2 A, A_d = I + A Phi, B_d = Phi B, c_d = Phi (f - A x - B u), evaluated
    densely in NumPy from the model's own flow and Jacobians."""
    x, u = _walking_point(centroidal_robot, rng, STANCES["trot"])
    lin = centroidal_model.evaluate(x, u, dt)
    phi = dt * np.eye(N_STATE) + 0.5 * dt * dt * lin.f_x
    c = lin.f - lin.f_x @ x - lin.f_u @ u
    np.testing.assert_allclose(lin.a_d, np.eye(N_STATE) + lin.f_x @ phi, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(lin.b_d, phi @ lin.f_u, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(lin.c_d, phi @ c, rtol=1e-13, atol=1e-13)
