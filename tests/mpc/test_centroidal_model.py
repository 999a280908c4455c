"""CentroidalModel against numeric Pinocchio, finite differences and MuJoCo."""

from __future__ import annotations

import warnings

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from mpc import centroidal_codegen
from mpc.centroidal_indices import (
    BASE_POS,
    EULER_ZYX,
    FORCES,
    JOINT_VEL,
    JOINTS,
    MOMENTUM,
    MOMENTUM_ANG,
    MOMENTUM_LIN,
    N_FEET,
    N_INPUT,
    N_STATE,
    PITCH,
    force_slice,
)
from mpc.centroidal_kinematics import CentroidalModelError, check_supported
from mpc.centroidal_model import (
    GRAVITY_WORLD_MPS2,
    CentroidalLinearization,
    CentroidalModel,
)
from mpc.centroidal_state import state_from_mujoco
from robots.conventions import qpos_mj_to_q_pin, qvel_mj_to_v_pin
from robots.loader import Robot
from tests.helpers.centroidal_state import qpos_from_state
from tests.helpers.free_flyer import qacc_mj_to_a_pin

N_CONFIGS = 24
DT_S = 0.02  # the stage duration of the discrete outputs (checked in test_discretization.py)
KIN_TOL = 1e-12  # relative to max(1, |reference|)
FD_STEP = 1e-6
FD_TOL = 1e-6  # relative to max(1, |Jacobian|)


def random_point(robot: Robot, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random (x, u) within a walking robot's range (any yaw, |pitch|, |roll| < 0.6)."""
    x = np.zeros(N_STATE)
    x[MOMENTUM] = rng.normal(0.0, 0.5, 6)
    x[BASE_POS] = rng.uniform(-5.0, 5.0, 3)
    x[EULER_ZYX] = [rng.uniform(-np.pi, np.pi), rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)]
    x[JOINTS] = rng.uniform(-2.0, 2.0, 12)
    u = np.zeros(N_INPUT)
    u[FORCES] = rng.normal(0.0, 100.0, 12)
    u[JOINT_VEL] = rng.normal(0.0, 2.0, 12)
    return x, u


def _rotation_zyx(euler: np.ndarray) -> np.ndarray:
    return pin.utils.rpyToMatrix(euler[2], euler[1], euler[0])  # Rz(yaw) Ry(pitch) Rx(roll)


def reference(robot: Robot, x: np.ndarray, u: np.ndarray) -> dict[str, np.ndarray]:
    """The model's outputs recomputed with numeric Pinocchio (no CasADi)."""
    model = robot.pin_model
    data = model.createData()
    q = qpos_mj_to_q_pin(qpos_from_state(robot, x))
    a_g = pin.computeCentroidalMap(model, data, q)
    com = pin.centerOfMass(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    pin.computeJointJacobians(model, data, q)
    mass = robot.total_mass_kg
    qd = u[JOINT_VEL]
    twist = np.linalg.solve(a_g[:, :6], mass * x[MOMENTUM] - a_g[:, robot.pin_v_index] @ qd)
    v = np.zeros(model.nv)
    v[:6] = twist
    v[robot.pin_v_index] = qd
    rot = data.oMi[1].rotation
    yaw, pitch = x[EULER_ZYX][0], x[EULER_ZYX][1]
    rz = pin.utils.rpyToMatrix(0.0, 0.0, yaw)
    ry = pin.utils.rpyToMatrix(0.0, pitch, 0.0)
    # omega_world = e_z yaw' + Rz e_y pitch' + Rz Ry e_x roll'
    rate_map = np.column_stack([[0.0, 0.0, 1.0], rz[:, 1], (rz @ ry)[:, 0]])
    feet = np.array([data.oMf[fid].translation for fid in robot.foot_frame_ids])
    feet_vel = np.array(
        [
            pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3] @ v
            for fid in robot.foot_frame_ids
        ]
    )
    forces = u[FORCES].reshape(N_FEET, 3)
    f = np.zeros(N_STATE)
    f[MOMENTUM_LIN] = forces.sum(axis=0) / mass + GRAVITY_WORLD_MPS2
    f[MOMENTUM_ANG] = np.cross(feet - com, forces).sum(axis=0) / mass
    f[BASE_POS] = rot @ twist[:3]
    f[EULER_ZYX] = np.linalg.solve(rate_map, rot @ twist[3:])
    f[JOINTS] = qd
    return {
        "f": f,
        "foot_pos_world_m": feet,
        "foot_vel_world_mps": feet_vel,
        "com_world_m": com,
        "centroidal_map": a_g,
        "v_world": rot @ twist[:3],
        "omega_world": rot @ twist[3:],
    }


def _scale_err(got: np.ndarray, want: np.ndarray) -> float:
    return float(np.max(np.abs(got - want)) / max(1.0, float(np.max(np.abs(want)))))


def test_compiled_evaluate_matches_pinocchio(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    assert centroidal_model.library_path is not None
    for _ in range(N_CONFIGS):
        x, u = random_point(centroidal_robot, rng)
        ref = reference(centroidal_robot, x, u)
        lin = centroidal_model.evaluate(x, u, DT_S)
        for name in ("f", "foot_pos_world_m", "foot_vel_world_mps", "com_world_m"):
            assert _scale_err(getattr(lin, name), ref[name]) < KIN_TOL, name


def _central_difference(fn, z: np.ndarray) -> np.ndarray:
    """d fn / dz by central differences; fn returns an array of any shape."""
    cols = []
    for i in range(z.size):
        dz = np.zeros_like(z)
        dz[i] = FD_STEP
        cols.append((fn(z + dz) - fn(z - dz)) / (2.0 * FD_STEP))
    return np.stack(cols, axis=-1)


def test_jacobians_match_finite_differences_of_pinocchio_reference(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    robot = centroidal_robot
    for _ in range(4):
        x, u = random_point(robot, rng)
        lin = centroidal_model.evaluate(x, u, DT_S)
        for key, wrt, got in (
            ("f", "x", lin.f_x),
            ("f", "u", lin.f_u),
            ("foot_pos_world_m", "x", lin.foot_pos_x),
            ("foot_vel_world_mps", "x", lin.foot_vel_x),
            ("foot_vel_world_mps", "u", lin.foot_vel_u),
        ):
            if wrt == "x":
                fd = _central_difference(lambda z, key=key, u=u: reference(robot, z, u)[key], x)
            else:
                fd = _central_difference(lambda z, key=key, x=x: reference(robot, x, z)[key], u)
            assert _scale_err(got, fd) < FD_TOL, (key, wrt, _scale_err(got, fd))


def test_foot_position_does_not_depend_on_momentum_or_input(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    x, u = random_point(centroidal_robot, rng)
    lin = centroidal_model.evaluate(x, u, DT_S)
    assert np.all(lin.foot_pos_x[:, :, MOMENTUM] == 0.0)
    np.testing.assert_allclose(lin.foot_pos_x[:, :, BASE_POS], np.tile(np.eye(3), (N_FEET, 1, 1)))


def test_momentum_rate_is_net_force_and_moment(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    mass = centroidal_model.mass_kg
    for _ in range(5):
        x, u = random_point(centroidal_robot, rng)
        lin = centroidal_model.evaluate(x, u, DT_S)
        forces = u[FORCES].reshape(N_FEET, 3)
        np.testing.assert_allclose(
            lin.f[MOMENTUM_LIN] * mass, forces.sum(0) + mass * GRAVITY_WORLD_MPS2, atol=1e-10
        )
        moment = np.cross(lin.foot_pos_world_m - lin.com_world_m, forces).sum(0)
        np.testing.assert_allclose(lin.f[MOMENTUM_ANG] * mass, moment, atol=1e-10)
        u_zero = u.copy()
        u_zero[FORCES] = 0.0
        np.testing.assert_allclose(
            centroidal_model.evaluate(x, u_zero, DT_S).f[MOMENTUM_LIN], GRAVITY_WORLD_MPS2
        )


def _random_mujoco_state(robot: Robot, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    qpos = robot.keyframe_qpos("standing")
    quat = rng.normal(size=4)
    qpos[3:7] = quat / np.linalg.norm(quat)
    if abs(np.arcsin(np.clip(2 * (qpos[3] * qpos[5] - qpos[4] * qpos[6]), -1, 1))) > 1.2:
        qpos[3:7] = [1.0, 0.0, 0.0, 0.0]  # stay clear of the Euler singularity
    qpos[2] = 3.0  # far above the floor: no contacts
    qpos[robot.mj_qpos_index] += rng.normal(0.0, 0.2, robot.n_joints)
    qvel = rng.normal(0.0, 1.0, robot.mj_model.nv)
    return qpos, qvel


def test_base_and_foot_velocity_match_mujoco(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    robot = centroidal_robot
    data = mujoco.MjData(robot.mj_model)
    for _ in range(10):
        qpos, qvel = _random_mujoco_state(robot, rng)
        x = state_from_mujoco(robot, qpos, qvel)
        u = np.zeros(N_INPUT)
        u[JOINT_VEL] = qvel[robot.mj_qvel_index]
        lin = centroidal_model.evaluate(x, u, DT_S)
        np.testing.assert_allclose(lin.f[BASE_POS], qvel[0:3], atol=1e-10)
        # Euler rates mapped back to the world angular velocity equal MuJoCo's R omega_body.
        rot = _rotation_zyx(x[EULER_ZYX])
        rz = _rotation_zyx(np.array([x[EULER_ZYX][0], 0.0, 0.0]))
        ry = _rotation_zyx(np.array([0.0, x[PITCH], 0.0]))
        rate_map = np.column_stack([[0.0, 0.0, 1.0], rz[:, 1], (rz @ ry)[:, 0]])
        np.testing.assert_allclose(rate_map @ lin.f[EULER_ZYX], rot @ qvel[3:6], atol=1e-10)
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(robot.mj_model, data)
        jacp = np.zeros((3, robot.mj_model.nv))
        for foot, site in enumerate(robot.foot_site_ids):
            mujoco.mj_jacSite(robot.mj_model, data, jacp, None, site)
            np.testing.assert_allclose(lin.foot_vel_world_mps[foot], jacp @ qvel, atol=1e-10)
            np.testing.assert_allclose(lin.foot_pos_world_m[foot], data.site_xpos[site], atol=1e-10)


def test_momentum_rate_matches_mujoco_with_applied_foot_forces(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    """Known forces at the feet (xfrc_applied, robot in the air): MuJoCo's qacc gives dh/dt."""
    robot = centroidal_robot
    mj_model, pin_model = robot.mj_model, robot.pin_model
    data = mujoco.MjData(mj_model)
    pin_data = pin_model.createData()
    for _ in range(5):
        qpos, qvel = _random_mujoco_state(robot, rng)
        data.qpos[:], data.qvel[:] = qpos, qvel
        data.ctrl[:] = rng.normal(0.0, 20.0, mj_model.nu)  # internal: must not change dh/dt
        mujoco.mj_kinematics(mj_model, data)
        forces = rng.normal(0.0, 150.0, (N_FEET, 3))
        data.xfrc_applied[:] = 0.0
        for foot, site in enumerate(robot.foot_site_ids):
            body = mj_model.site_bodyid[site]
            mujoco.mj_comPos(mj_model, data)
            arm = data.site_xpos[site] - data.xipos[body]
            data.xfrc_applied[body, 0:3] += forces[foot]
            data.xfrc_applied[body, 3:6] += np.cross(arm, forces[foot])
        mujoco.mj_forward(mj_model, data)
        assert data.ncon == 0
        a_pin = qacc_mj_to_a_pin(qpos, qvel, data.qacc)
        pin.computeCentroidalMomentumTimeVariation(
            pin_model, pin_data, qpos_mj_to_q_pin(qpos), qvel_mj_to_v_pin(qpos, qvel), a_pin
        )
        dh_mujoco = np.concatenate([pin_data.dhg.linear, pin_data.dhg.angular])
        x = state_from_mujoco(robot, qpos, qvel)
        u = np.zeros(N_INPUT)
        u[FORCES] = forces.ravel()
        u[JOINT_VEL] = qvel[robot.mj_qvel_index]
        dh_model = centroidal_model.evaluate(x, u, DT_S).f[MOMENTUM] * centroidal_model.mass_kg
        np.testing.assert_allclose(dh_model, dh_mujoco, atol=1e-8 * np.abs(dh_mujoco).max())


def test_horizon_equals_stagewise(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    for n in (1, 3, 25):
        points = [random_point(centroidal_robot, rng) for _ in range(n)]
        xs = np.array([p[0] for p in points])
        us = np.array([p[1] for p in points])
        horizon = centroidal_model.evaluate_horizon(xs, us, DT_S)
        assert horizon.f.shape == (n, N_STATE)
        for k in range(n):
            single = centroidal_model.evaluate(xs[k], us[k], DT_S)
            for name in CentroidalLinearization.__dataclass_fields__:
                np.testing.assert_array_equal(getattr(horizon, name)[k], getattr(single, name), name)


def test_results_are_not_overwritten_by_later_calls(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, rng: np.random.Generator
) -> None:
    x1, u1 = random_point(centroidal_robot, rng)
    x2, u2 = random_point(centroidal_robot, rng)
    first = centroidal_model.evaluate(x1, u1, DT_S)
    kept = first.f_x.copy()
    first_horizon = centroidal_model.evaluate_horizon(np.array([x1, x2]), np.array([u1, u2]), DT_S)
    kept_horizon = first_horizon.foot_vel_u.copy()
    centroidal_model.evaluate(x2, u2, DT_S)
    centroidal_model.evaluate_horizon(np.array([x2]), np.array([u2]), DT_S)
    centroidal_model.evaluate_horizon(np.array([x2, x1]), np.array([u2, u1]), DT_S)
    np.testing.assert_array_equal(first.f_x, kept)
    np.testing.assert_array_equal(first_horizon.foot_vel_u, kept_horizon)


def test_uncompiled_fallback_matches_and_warns_without_gcc(
    centroidal_model: CentroidalModel,
    centroidal_robot: Robot,
    rng: np.random.Generator,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(centroidal_codegen, "compiler_available", lambda: False)
    with pytest.warns(RuntimeWarning, match="uncompiled"):
        slow = CentroidalModel(centroidal_robot)
    assert slow.library_path is None
    for _ in range(3):
        x, u = random_point(centroidal_robot, rng)
        a, b = centroidal_model.evaluate(x, u, DT_S), slow.evaluate(x, u, DT_S)
        for name in CentroidalLinearization.__dataclass_fields__:
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12)


def test_cache_hit_reuses_the_library(
    centroidal_model: CentroidalModel, centroidal_robot: Robot
) -> None:
    assert centroidal_model.library_path is not None
    built_ns = centroidal_model.library_path.stat().st_mtime_ns
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = CentroidalModel(centroidal_robot, cache_dir=centroidal_model.library_path.parent)
    assert again.library_path == centroidal_model.library_path
    assert again.library_path.stat().st_mtime_ns == built_ns  # not compiled again


@pytest.mark.parametrize(
    "x_shape, u_shape", [((23,), (24,)), ((24,), (12,)), ((1, 24), (24,)), ((), (24,))]
)
def test_wrong_shapes_raise(
    centroidal_model: CentroidalModel, x_shape: tuple[int, ...], u_shape: tuple[int, ...]
) -> None:
    with pytest.raises(CentroidalModelError, match="shape"):
        centroidal_model.evaluate(np.zeros(x_shape), np.zeros(u_shape), DT_S)


def test_horizon_wrong_shapes_raise(centroidal_model: CentroidalModel) -> None:
    with pytest.raises(CentroidalModelError, match="shape"):
        centroidal_model.evaluate_horizon(np.zeros((3, 24)), np.zeros((2, 24)), DT_S)
    with pytest.raises(CentroidalModelError, match="shape"):
        centroidal_model.evaluate_horizon(np.zeros((0, 24)), np.zeros((0, 24)), DT_S)


@pytest.mark.parametrize("where", ["x", "u"])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_inputs_raise(
    centroidal_model: CentroidalModel, centroidal_robot: Robot, where: str, value: float
) -> None:
    x, u = random_point(centroidal_robot, np.random.default_rng(0))
    (x if where == "x" else u)[5] = value
    with pytest.raises(CentroidalModelError, match="NaN or inf"):
        centroidal_model.evaluate(x, u, DT_S)
    with pytest.raises(CentroidalModelError, match="NaN or inf"):
        centroidal_model.evaluate_horizon(x[None], u[None], DT_S)


def test_pitch_at_singularity_raises(
    centroidal_model: CentroidalModel, centroidal_robot: Robot
) -> None:
    x, u = random_point(centroidal_robot, np.random.default_rng(1))
    x[PITCH] = 0.5 * np.pi
    with pytest.raises(CentroidalModelError, match="singularity"):
        centroidal_model.evaluate(x, u, DT_S)


def test_unsupported_model_raises() -> None:
    with pytest.raises(CentroidalModelError, match="FreeFlyer"):
        check_supported(pin.buildSampleModelManipulator())


def test_force_slice_covers_forces() -> None:
    covered = np.concatenate([np.arange(N_INPUT)[force_slice(i)] for i in range(N_FEET)])
    np.testing.assert_array_equal(covered, np.arange(N_INPUT)[FORCES])
