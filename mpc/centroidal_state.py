"""Maps between MuJoCo's state (qpos, qvel) and the centroidal model's state x (24).

x = [h_lin/m, h_ang/m, p_base, (yaw, pitch, roll), q_j] (`mpc.centroidal_indices`). The
momentum comes from numeric Pinocchio (`computeCentroidalMomentum`, about the CoM, world axes)
after mapping MuJoCo's free-flyer velocity [v_world, omega_body] to Pinocchio's [v_body,
omega_body] (`robots.conventions`). The Euler angles are ZYX: R = Rz(yaw) Ry(pitch) Rx(roll),
scipy's `Rotation.from_euler("ZYX", [yaw, pitch, roll])`.

All functions are pure: they read the robot model but keep no state. They use numeric
Pinocchio, independent of the CasADi expressions in `mpc.centroidal_model`, so tests can check
one against the other.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from mpc.centroidal_indices import (
    BASE_POS,
    EULER_ZYX,
    JOINT_VEL,
    JOINTS,
    MOMENTUM,
    MOMENTUM_ANG,
    MOMENTUM_LIN,
    N_INPUT,
    N_STATE,
)
from mpc.centroidal_kinematics import CentroidalModelError
from robots.conventions import (
    qpos_mj_to_q_pin,
    qvel_mj_to_v_pin,
    rotation_from_quat_wxyz,
)
from robots.loader import Robot

_TWO_PI = 2.0 * np.pi


def euler_zyx_from_quat_wxyz(quat_wxyz: np.ndarray) -> np.ndarray:
    """(yaw, pitch, roll) in [rad] of a quaternion (w, x, y, z), with R = Rz Ry Rx.

    yaw, roll in (-pi, pi], pitch in [-pi/2, pi/2]. The quaternion need not be normalised.

    Raises:
        CentroidalModelError: the quaternion is not 4 finite numbers with non-zero norm.
    """
    quat = np.asarray(quat_wxyz, dtype=float)
    if (quat.shape != (4,) or not np.isfinite(quat).all()
            or (norm := np.linalg.norm(quat)) == 0.0):
        raise CentroidalModelError(f"quaternion {quat} is not a finite, non-zero 4-vector")
    # the five entries of `rotation_from_quat_wxyz`'s matrix the angles need, with its
    # expressions, on floats (NumPy's per-scalar overhead was most of this function's time)
    w, x, y, z = (quat / norm).tolist()
    r00, r10, r20 = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)
    r21, r22 = 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    yaw = np.arctan2(r10, r00)
    pitch = np.arcsin(min(max(-r20, -1.0), 1.0))
    roll = np.arctan2(r21, r22)
    return np.array([yaw, pitch, roll])


def quat_wxyz_from_euler_zyx(euler_zyx: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    yaw, pitch, roll = 0.5 * np.asarray(euler_zyx, dtype=float)
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    quat = np.array(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ]
    )
    return quat if quat[0] >= 0.0 else -quat


def unwrap_yaw(yaw_rad: float, yaw_hint_rad: float) -> float:
    """yaw + 2 pi k closest to yaw_hint (keeps the MPC's yaw continuous across +-pi)."""
    return float(yaw_rad + _TWO_PI * np.round((yaw_hint_rad - yaw_rad) / _TWO_PI))


def _check(name: str, arr: np.ndarray, size: int) -> np.ndarray:
    arr = np.asarray(arr, dtype=float)
    if arr.shape != (size,):
        raise CentroidalModelError(f"{name} has shape {arr.shape}, expected ({size},)")
    return arr


def state_from_mujoco(
    robot: Robot, qpos: np.ndarray, qvel: np.ndarray, yaw_hint: float | None = None,
    pin_data: pin.Data | None = None, euler_zyx: np.ndarray | None = None,
) -> np.ndarray:
    """The centroidal state x (24,) of a MuJoCo state.

    Args:
        robot: from `robots.loader.load_robot`.
        qpos: (nq,) MuJoCo [p_world, quat wxyz, q_j].
        qvel: (nv,) MuJoCo [v_world, omega_body, qd_j].
        yaw_hint: previous yaw [rad]; the returned yaw is unwrapped to within pi of it.
        pin_data: a scratch `robot.pin_model.createData()` to reuse (a fresh one costs more than
            the rest of the call); overwritten, and the state does not depend on what it held.
        euler_zyx: `euler_zyx_from_quat_wxyz(qpos[3:7])` when the caller has it already (the loop
            computes it for its fall check); not checked against qpos.

    Raises:
        CentroidalModelError: wrong shapes or a degenerate quaternion.
    """
    model = robot.pin_model
    qpos = _check("qpos", qpos, model.nq)
    qvel = _check("qvel", qvel, model.nv)
    data = model.createData() if pin_data is None else pin_data
    pin.computeCentroidalMomentum(model, data, qpos_mj_to_q_pin(qpos), qvel_mj_to_v_pin(qpos, qvel))
    x = np.empty(N_STATE)
    x[MOMENTUM_LIN] = data.hg.linear / robot.total_mass_kg
    x[MOMENTUM_ANG] = data.hg.angular / robot.total_mass_kg
    x[BASE_POS] = qpos[0:3]
    euler = (euler_zyx_from_quat_wxyz(qpos[3:7]) if euler_zyx is None
             else np.array(euler_zyx, dtype=float))
    if euler.shape != (3,):
        raise CentroidalModelError(f"euler_zyx has shape {euler.shape}, expected (3,)")
    if yaw_hint is not None:
        euler[0] = unwrap_yaw(euler[0], yaw_hint)
    x[EULER_ZYX] = euler
    x[JOINTS] = qpos[robot.mj_qpos_index]
    return x


def state_reader(robot: Robot) -> Callable[..., np.ndarray]:
    """`state_from_mujoco` bound to one Pinocchio workspace of `robot`, for a loop that reads
    the state every tick: the same states bit for bit, without a fresh workspace per call."""
    return functools.partial(state_from_mujoco, pin_data=robot.pin_model.createData())


def qpos_from_state(robot: Robot, x: np.ndarray) -> np.ndarray:
    """MuJoCo qpos (nq,) of the configuration part of x (momentum is not a configuration)."""
    x = _check("x", x, N_STATE)
    qpos = np.zeros(robot.pin_model.nq)
    qpos[0:3] = x[BASE_POS]
    qpos[3:7] = quat_wxyz_from_euler_zyx(x[EULER_ZYX])
    qpos[robot.mj_qpos_index] = x[JOINTS]
    return qpos


def base_velocity_from_state(
    model_or_robot: Robot | object, x: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World-frame base velocity (v of the base origin, omega) implied by x and u's joint rates.

    Numeric Pinocchio: [v_b; w_b] = A_b^-1 (m x[0:6] - A_j u_joint) with A_G from
    `computeCentroidalMap`; returns (R v_b, R w_b).

    Args:
        model_or_robot: a `Robot`, or anything with a `.robot` (e.g. `CentroidalModel`).
        x: (24,) centroidal state; u: (24,) input (only the joint velocities are used).
    """
    robot = model_or_robot if isinstance(model_or_robot, Robot) else model_or_robot.robot
    x = _check("x", x, N_STATE)
    u = _check("u", u, N_INPUT)
    model = robot.pin_model
    qpos = qpos_from_state(robot, x)
    data = model.createData()
    a_g = pin.computeCentroidalMap(model, data, qpos_mj_to_q_pin(qpos))
    a_joints = a_g[:, robot.pin_v_index]
    twist_body = np.linalg.solve(
        a_g[:, 0:6], robot.total_mass_kg * x[MOMENTUM] - a_joints @ u[JOINT_VEL]
    )
    rot = rotation_from_quat_wxyz(qpos[3:7])
    return rot @ twist_body[0:3], rot @ twist_body[3:6]


def qvel_from_state(robot: Robot, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """MuJoCo qvel (nv,) = [v_world, omega_body, qd_j] implied by x and u's joint rates."""
    v_world, omega_world = base_velocity_from_state(robot, x, u)
    rot = rotation_from_quat_wxyz(quat_wxyz_from_euler_zyx(x[EULER_ZYX]))
    qvel = np.zeros(robot.pin_model.nv)
    qvel[0:3] = v_world
    qvel[3:6] = rot.T @ omega_world
    qvel[robot.mj_qvel_index] = np.asarray(u, dtype=float)[JOINT_VEL]
    return qvel


__all__ = [
    "base_velocity_from_state",
    "euler_zyx_from_quat_wxyz",
    "qpos_from_state",
    "quat_wxyz_from_euler_zyx",
    "qvel_from_state",
    "state_from_mujoco",
    "state_reader",
    "unwrap_yaw",
]
