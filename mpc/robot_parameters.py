"""Controller and loop parameters derived from the robot model, never tuned per robot: the values
that were tuned on our ANYmal-like robot, scaled to another robot by dynamic similarity (equal
Froude number v^2 / (g L)) with L its leg length and m its mass:

    lengths x lambda,  times x sqrt(lambda),  speeds x sqrt(lambda),  rates x 1/sqrt(lambda),
    forces x mu,  PD stiffness x (I / I_ref) / lambda,  PD damping x (I / I_ref) / sqrt(lambda)

(lambda = L / L_ref, mu = m / m_ref, I the mean joint-space inertia of the legs at the standing
pose, armature included; the PD law keeps its natural frequency x 1/sqrt(lambda) and its damping
ratio). What the model states itself is read, not scaled: mass and inertia (the centroidal model
reads them from Pinocchio), hip positions, leg lengths, the standing pose and height, the foot
radius, joint ranges and torque limits. The reference values are measured from our robot's file by
this same code, so its ratios are exactly 1 and its parameters are the current ones bit for bit
(tests/mpc/test_robot_parameters.py). A robot that needs a value the derivation does not give goes
in `OVERRIDES` with the reason beside it; docs/robots.md has the tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import mujoco
import numpy as np

from mpc.exceptions import MpcError
from mpc.gait import Gait, make_gait
from mpc.swing import SwingConfig
from robots.loader import Robot
from robots.standing import STANDING_KEYFRAME

# Our ANYmal-like robot (robots/anymal_like.xml), measured by `measure_leg_length_m`,
# `Robot.total_mass_kg` and `mean_joint_inertia_kgm2` (checked against the file by the tests).
REFERENCE_ROBOT = "anymal_like"
REFERENCE_LEG_LENGTH_M = 0.612500417404314
REFERENCE_MASS_KG = 44.96517999999999
REFERENCE_JOINT_INERTIA_KGM2 = 0.1972056284596361
REFERENCE_STANDING_HEIGHT_M = 0.5588
# What was tuned on it (the defaults of MpcConfig, SwingConfig, LoopConfig and the command line).
REFERENCE_SPEED_MPS = 0.5
REFERENCE_KP_NM_PER_RAD = 150.0
REFERENCE_KD_NMS_PER_RAD = 4.0
REFERENCE_MAX_NORMAL_FORCE_N = 600.0
REFERENCE_MAX_JOINT_VELOCITY_RADPS = 7.5
REFERENCE_FALL_HEIGHT_M = 0.3
REFERENCE_SWING = SwingConfig()

# robot name -> {parameter: (value, why the derivation does not give it)}; keep it small.
OVERRIDES: dict[str, dict[str, tuple[float, str]]] = {}


@dataclass(frozen=True)
class RobotParameters:
    """What the controller and the loop take from one robot (see the module docstring): the
    model's own figures, the scale ratios against the reference robot and the scaled values;
    `overrides` lists (parameter, value, reason) applied from `OVERRIDES`."""

    robot_name: str
    mass_kg: float
    base_inertia_kgm2: tuple[float, float, float]
    hip_positions_base_m: tuple[tuple[float, float, float], ...]
    leg_length_m: float
    standing_height_m: float
    foot_radius_m: float
    joint_inertia_kgm2: float
    torque_limit_nm: float
    length_ratio: float
    mass_ratio: float
    time_ratio: float
    speed_mps: float
    kp_nm_per_rad: float
    kd_nms_per_rad: float
    max_normal_force_n: float
    max_joint_velocity_radps: float
    fall_height_m: float
    swing: SwingConfig
    overrides: tuple[tuple[str, float, str], ...] = field(default=())

    @property
    def froude_number(self) -> float:
        """v^2 / (g L) at the scaled speed (the same for every robot by construction)."""
        return self.speed_mps ** 2 / (9.81 * self.leg_length_m)

    def gait(self, name: str, **params: float) -> Gait:
        """A built-in gait with its period (the given one, else the gait's default, both meant for
        the reference robot) scaled by the time ratio.

        Raises:
            MpcError: an unknown gait or parameter.
        """
        default = make_gait(name, **params)
        if self.time_ratio == 1.0 or default.duty_factor >= 1.0:
            return default
        return make_gait(name, **{**params, "period_s": default.period_s * self.time_ratio})

    def scaled_speed_mps(self, reference_speed_mps: float) -> float:
        """A speed meant for the reference robot, at the same Froude number on this one."""
        return reference_speed_mps * self.time_ratio

    def scaled_length_m(self, reference_length_m: float) -> float:
        return reference_length_m * self.length_ratio

    def scaled_force_n(self, reference_force_n: float) -> float:
        """A force meant for the reference robot, as the same fraction of this one's weight."""
        return reference_force_n * self.mass_ratio

    def as_dict(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("swing",)}
        out["swing"] = {k: getattr(self.swing, k) for k in self.swing.__dataclass_fields__}
        out["froude_number"] = self.froude_number
        return out


def mean_joint_inertia_kgm2(robot: Robot, qpos: np.ndarray) -> float:
    """Mean diagonal of MuJoCo's joint-space inertia over the leg joints at qpos (the subtree's
    inertia about each joint axis plus the rotor's armature)."""
    m = robot.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    mujoco.mj_forward(m, data)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, data, full)
    return float(np.mean(np.diag(full)[robot.mj_qvel_index]))


def measure_leg_length_m(robot: Robot) -> float:
    """Mean of the four legs' lengths (`robots.legs.leg_length_m`)."""
    return float(np.mean(robot.leg_lengths_m))


def _hip_positions(robot: Robot) -> tuple[tuple[float, float, float], ...]:
    m = robot.mj_model
    data = mujoco.MjData(m)
    mujoco.mj_kinematics(m, data)
    base = int(m.jnt_bodyid[0])
    rot = data.xmat[base].reshape(3, 3)
    return tuple(tuple(float(v) for v in rot.T @ (data.xanchor[leg.joint_ids[0]] - data.xpos[base]))
                 for leg in robot.legs)


def derive_parameters(robot: Robot) -> RobotParameters:
    """The parameters of `robot` (see the module docstring).

    Raises:
        MpcError: the robot's standing keyframe is missing or the model gives a non-positive
            length, mass or inertia.
    """
    qpos = robot.keyframe_qpos(STANDING_KEYFRAME)
    leg_length = measure_leg_length_m(robot)
    mass = float(robot.total_mass_kg)
    inertia = mean_joint_inertia_kgm2(robot, qpos)
    for what, value in (("leg length", leg_length), ("mass", mass), ("joint inertia", inertia)):
        if not (math.isfinite(value) and value > 0):
            raise MpcError(f"robot {robot.name}: {what} {value} is not positive")
    lam, mu = leg_length / REFERENCE_LEG_LENGTH_M, mass / REFERENCE_MASS_KG
    tau = math.sqrt(lam)
    inertia_ratio = inertia / REFERENCE_JOINT_INERTIA_KGM2
    ref = REFERENCE_SWING
    swing = replace(
        ref, swing_height_m=ref.swing_height_m * lam, liftoff_speed_mps=ref.liftoff_speed_mps * tau,
        touchdown_speed_mps=ref.touchdown_speed_mps * tau,
        position_gain_per_s=ref.position_gain_per_s / tau,
        max_feedback_speed_mps=ref.max_feedback_speed_mps * tau, max_step_m=ref.max_step_m * lam,
        ground_height_m=float(robot.foot_radius_m))
    finite = robot.torque_limits_nm[np.isfinite(robot.torque_limits_nm)]
    base_inertia = robot.pin_model.inertias[1].inertia
    params = RobotParameters(
        robot_name=robot.name, mass_kg=mass,
        base_inertia_kgm2=tuple(float(v) for v in np.diag(base_inertia)),
        hip_positions_base_m=_hip_positions(robot), leg_length_m=leg_length,
        standing_height_m=float(qpos[2]), foot_radius_m=float(robot.foot_radius_m),
        joint_inertia_kgm2=inertia,
        torque_limit_nm=float(np.max(finite)) if finite.size else math.inf,
        length_ratio=lam, mass_ratio=mu, time_ratio=tau,
        speed_mps=REFERENCE_SPEED_MPS * tau,
        kp_nm_per_rad=REFERENCE_KP_NM_PER_RAD * inertia_ratio / lam,
        kd_nms_per_rad=REFERENCE_KD_NMS_PER_RAD * inertia_ratio / tau,
        max_normal_force_n=REFERENCE_MAX_NORMAL_FORCE_N * mu,
        max_joint_velocity_radps=REFERENCE_MAX_JOINT_VELOCITY_RADPS / tau,
        fall_height_m=REFERENCE_FALL_HEIGHT_M * (float(qpos[2]) / REFERENCE_STANDING_HEIGHT_M),
        swing=swing)
    return _with_overrides(params)


def _with_overrides(params: RobotParameters) -> RobotParameters:
    table = OVERRIDES.get(params.robot_name, {})
    changes: dict[str, Any] = {}
    swing_changes: dict[str, float] = {}
    for key, (value, _) in table.items():
        if key.startswith("swing."):
            swing_changes[key.removeprefix("swing.")] = value
        elif key in params.__dataclass_fields__:
            changes[key] = value
        else:
            raise MpcError(f"OVERRIDES[{params.robot_name!r}]: unknown parameter {key!r}")
    if swing_changes:
        changes["swing"] = replace(params.swing, **swing_changes)
    applied = tuple((key, value, reason) for key, (value, reason) in table.items())
    return replace(params, **changes, overrides=applied) if table else params
