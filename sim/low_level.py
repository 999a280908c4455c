"""The low-level joint controller the simulator runs at every physics step: PD on the plan's joint
references plus the feedforward that makes each stance foot receive the planned contact force.

Sign convention (MuJoCo coordinates, qvel = [v_world, omega_body, qd_j]):

    M(q) qacc + c(q, qvel) = S' tau + J_c(q)' f

with f (3 per stance foot, world frame) the contact force exerted ON the robot BY the ground, J_c the
world-frame translational Jacobian of the foot sites w.r.t. qvel and S = [0 | I] selecting the
joints. For the ground to push a stance foot with f, the joints must push the foot into the
ground with -f, which takes tau = -J_cj' f; c_j (gravity and Coriolis of the legs) is cancelled
by feeding it forward. Hence, per physics step,

    tau = c_j(q, qd) - sum_{stance feet} J_cj' f + kp (q_ref - q) + kd (qd_ref - qd),

clipped at the effort limit (the actuators' ctrlrange would clip it silently). Joint arrays are in
the robot's joint order (``robot.joint_names``); they reach MuJoCo's ``ctrl`` only through
``robot.actuator_for_joint`` and read the state only through ``robot.mj_qpos_index`` /
``robot.mj_qvel_index``, never literal slices.

Two implementations of the same arithmetic: `torque_nm`/`apply` (NumPy, one call per physics
step: the reference the tests check against Pinocchio and MuJoCo) and `prepare_tick`/`apply_step`:
the references are validated and laid out once per tick, the per-foot J_cj' f products stay the
same NumPy expression, and the rest of the law (bias, PD, clip, the write to ``ctrl``) is one
compiled call per step (numba), with the same operations in the same order, so both give the same
torques bit for bit. The loop runs the prepared tick's law inside its compiled physics tick
(`sim.physics_tick`, equal to rounding), and `apply_step` where a physics hook needs Python
between the steps.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import mujoco
import numba
import numpy as np

from robots.loader import Robot
from sim.exceptions import SimConfigError, SimInputError

FORCE_DIM = 3  # translational contact force per foot


@dataclass(frozen=True)
class JointPdGains:
    """Joint-space PD gains, the same for every joint.

    Attributes:
        kp_nm_per_rad: stiffness in N·m/rad (>= 0).
        kd_nms_per_rad: damping in N·m·s/rad (>= 0), on top of the joints' own passive damping.
    """

    kp_nm_per_rad: float
    kd_nms_per_rad: float

    def __post_init__(self) -> None:
        for name in ("kp_nm_per_rad", "kd_nms_per_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise SimConfigError(f"JointPdGains.{name} must be a number, got {value!r}")
            if not np.isfinite(value) or value < 0:
                raise SimConfigError(
                    f"JointPdGains.{name} must be a finite number >= 0, got {value!r}"
                )


@numba.njit(cache=True)
def _torque_to_ctrl(bias: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, jtf: np.ndarray,
                    stance: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray, kp: float,
                    kd: float, limit: float, qpos_index: np.ndarray, qvel_index: np.ndarray,
                    actuators: np.ndarray, gear: np.ndarray, ctrl: np.ndarray,
                    tau: np.ndarray) -> None:
    """The torque law given the per-foot J_cj' f rows `jtf` (n_feet, n_joints), in the order of
    `LowLevelController.torque_nm` (bias, minus each stance foot's row in foot order, plus the P
    term, plus the D term, clipped), written to `ctrl` through the actuator map and gear."""
    n = qvel_index.shape[0]
    for j in range(n):
        tau[j] = bias[qvel_index[j]]
    for foot in range(stance.shape[0]):
        if stance[foot]:
            for j in range(n):
                tau[j] = tau[j] - jtf[foot, j]
    for j in range(n):
        tau[j] = tau[j] + kp * (q_ref[j] - qpos[qpos_index[j]])
    for j in range(n):
        t = tau[j] + kd * (qd_ref[j] - qvel[qvel_index[j]])
        t = min(max(t, -limit), limit)
        tau[j] = t
        ctrl[actuators[j]] = t / gear[j]


class LowLevelController:
    """The torque law of the module docstring, for one robot and one MuJoCo model.

    Args:
        robot: the loaded robot (index maps, foot sites).
        mj_model: the simulated model (it may differ from robot.mj_model, e.g. a terrain scene,
            but must have the same joints).
        gains: PD gains.
        torque_limit_nm: saturation, > 0.

    Raises:
        SimConfigError: a non-positive torque limit, or a model whose sizes differ from the robot's.
    """

    def __init__(self, robot: Robot, mj_model: mujoco.MjModel, gains: JointPdGains,
                 torque_limit_nm: float) -> None:
        if not (np.isfinite(torque_limit_nm) and torque_limit_nm > 0):
            raise SimConfigError(f"torque_limit_nm must be finite and > 0, got {torque_limit_nm}")
        if mj_model.nv != robot.mj_model.nv or mj_model.nu != robot.mj_model.nu:
            raise SimConfigError(f"the simulated model (nv={mj_model.nv}, nu={mj_model.nu}) does "
                                 f"not match robot {robot.path} (nv={robot.mj_model.nv}, "
                                 f"nu={robot.mj_model.nu})")
        self.robot = robot
        self.model = mj_model
        self.gains = gains
        self.torque_limit_nm = float(torque_limit_nm)
        self._qpos_index = np.asarray(robot.mj_qpos_index)
        self._qvel_index = np.asarray(robot.mj_qvel_index)
        self._site_ids = tuple(int(s) for s in robot.foot_site_ids)
        self._site_ids_i32 = np.asarray(self._site_ids, dtype=np.int32)  # the C calls' type
        self._jac = np.zeros((FORCE_DIM, mj_model.nv))
        self._actuators = np.asarray(robot.actuator_for_joint)
        self._gear = mj_model.actuator_gear[self._actuators, 0].copy()
        self._tau = np.zeros(robot.n_joints)
        self._jtf = np.zeros((robot.n_feet, robot.n_joints))
        self._tick: tuple | None = None

    def torque_nm(self, data: mujoco.MjData, q_ref_rad: np.ndarray, qd_ref_radps: np.ndarray,
                  forces_world_n: np.ndarray, stance: np.ndarray) -> np.ndarray:
        """(n_joints,) clipped joint torques for the current state.

        Args:
            data: state after `mj_step1` or `mj_forward` (reads qfrc_bias and the kinematics).
            q_ref_rad, qd_ref_radps: (n_joints,) joint references.
            forces_world_n: (n_feet, 3) planned contact forces on the robot, world frame.
            stance: (n_feet,) bool, the feet whose force is fed forward.
        """
        tau = data.qfrc_bias[self._qvel_index].copy()
        for foot in np.flatnonzero(stance):
            mujoco.mj_jacSite(self.model, data, self._jac, None, self._site_ids[foot])
            tau -= self._jac[:, self._qvel_index].T @ forces_world_n[foot]
        g = self.gains
        tau += g.kp_nm_per_rad * (q_ref_rad - data.qpos[self._qpos_index])
        tau += g.kd_nms_per_rad * (qd_ref_radps - data.qvel[self._qvel_index])
        limit = self.torque_limit_nm
        return np.minimum(np.maximum(tau, -limit), limit)

    def apply(self, data: mujoco.MjData, q_ref_rad: np.ndarray, qd_ref_radps: np.ndarray,
              forces_world_n: np.ndarray, stance: np.ndarray) -> np.ndarray:
        """Compute the torques and write them to `data.ctrl` (through the actuator map and its
        gear); returns the torques."""
        tau = self.torque_nm(data, q_ref_rad, qd_ref_radps, forces_world_n, stance)
        data.ctrl[self._actuators] = tau / self._gear
        return tau

    def prepare_tick(self, q_ref_rad: np.ndarray, qd_ref_radps: np.ndarray,
                     forces_world_n: np.ndarray, stance: np.ndarray) -> None:
        """Validate and hold one tick's references for `apply_step`.

        Args:
            q_ref_rad, qd_ref_radps: (n_steps, n_joints) per physics step.
            forces_world_n: (n_steps, n_feet, 3); stance: (n_steps, n_feet) bool.

        Raises:
            SimInputError: naming the array (see `check_references`).
        """
        self.check_references(q_ref_rad, qd_ref_radps, forces_world_n, stance)
        steps = {name: np.shape(value)[0] if np.ndim(value) > 1 else None for name, value in
                 (("q_ref_rad", q_ref_rad), ("qd_ref_radps", qd_ref_radps),
                  ("forces_world_n", forces_world_n), ("stance", stance))}
        if None in steps.values() or len(set(steps.values())) != 1:
            raise SimInputError("prepare_tick needs one row per physics step in every array, got "
                                + ", ".join(f"{k} {v}" for k, v in steps.items()))
        stance = np.ascontiguousarray(stance)
        self._tick = (np.ascontiguousarray(q_ref_rad, dtype=float),
                      np.ascontiguousarray(qd_ref_radps, dtype=float),
                      np.ascontiguousarray(forces_world_n, dtype=float), stance, None)

    def prepared_tick(self) -> tuple:
        """The prepared tick's references and the law's constants, for the compiled physics tick
        (`sim.physics_tick`): (q_ref, qd_ref, forces, stance, site_ids, qpos_index, qvel_index,
        actuators, gear, kp, kd, torque limit, the Jacobian, J'f and torque buffers).

        Raises:
            SimInputError: no tick prepared.
        """
        if self._tick is None:
            raise SimInputError("prepared_tick called before prepare_tick")
        q_ref, qd_ref, forces, stance, _ = self._tick
        g = self.gains
        return (q_ref, qd_ref, forces, stance, self._site_ids_i32,
                self._qpos_index, self._qvel_index, self._actuators, self._gear,
                float(g.kp_nm_per_rad), float(g.kd_nms_per_rad), self.torque_limit_nm, self._jac,
                self._jtf, self._tau)

    def load_compiled(self) -> None:
        """Load (or compile) the per-step torque law now, on a scratch state: numba does it at
        the first call, ~0.3 s, which would otherwise fall into the loop's first tick."""
        scratch = mujoco.MjData(self.model)
        n_joints, n_feet = self.robot.n_joints, self.robot.n_feet
        self.prepare_tick(np.zeros((1, n_joints)), np.zeros((1, n_joints)),
                          np.zeros((1, n_feet, FORCE_DIM)), np.zeros((1, n_feet), dtype=bool))
        self.apply_step(scratch, 0)
        self.release_tick()

    def release_tick(self) -> None:
        """Forget the prepared tick: `apply_step` and `prepared_tick` then raise until the next
        `prepare_tick`."""
        self._tick = None

    def apply_step(self, data: mujoco.MjData, step: int) -> np.ndarray:
        """`apply` for physics step `step` of the prepared tick (same torques bit for bit); returns
        the torques (a buffer overwritten by the next call)."""
        if self._tick is None:
            raise SimInputError("apply_step called before prepare_tick")
        q_ref, qd_ref, forces, stance, feet = self._tick
        if feet is None:  # the stance feet per step, listed at the tick's first step (the
            # compiled physics tick, which does not need them, never pays for them)
            feet = [[foot for foot, on in enumerate(row) if on] for row in stance.tolist()]
            self._tick = (q_ref, qd_ref, forces, stance, feet)
        jac, qvel_index, jtf = self._jac, self._qvel_index, self._jtf
        for foot in feet[step]:
            mujoco.mj_jacSite(self.model, data, jac, None, self._site_ids[foot])
            jtf[foot] = jac[:, qvel_index].T @ forces[step, foot]
        g = self.gains
        _torque_to_ctrl(data.qfrc_bias, data.qpos, data.qvel, jtf, stance[step], q_ref[step],
                        qd_ref[step], float(g.kp_nm_per_rad), float(g.kd_nms_per_rad),
                        self.torque_limit_nm, self._qpos_index, qvel_index, self._actuators,
                        self._gear, data.ctrl, self._tau)
        return self._tau

    def check_references(self, q_ref_rad: np.ndarray, qd_ref_radps: np.ndarray,
                         forces_world_n: np.ndarray, stance: np.ndarray) -> None:
        """Validate one step's references (shapes, finiteness); the loop checks once per tick.

        Raises:
            SimInputError: naming the array.
        """
        n_joints, n_feet = self.robot.n_joints, self.robot.n_feet
        for name, value, shape in (("q_ref_rad", q_ref_rad, (n_joints,)),
                                   ("qd_ref_radps", qd_ref_radps, (n_joints,)),
                                   ("forces_world_n", forces_world_n, (n_feet, FORCE_DIM))):
            value = np.asarray(value)
            if value.shape[-len(shape):] != shape:
                raise SimInputError(f"{name} has shape {value.shape}, expected (..., "
                                    f"{', '.join(map(str, shape))})")
            if not np.all(np.isfinite(value)):
                raise SimInputError(f"{name} contains non-finite values")
        stance = np.asarray(stance)
        if stance.dtype != bool or stance.shape[-1:] != (n_feet,):
            raise SimInputError(f"stance must be bool with last axis {n_feet}, got dtype "
                                f"{stance.dtype} shape {stance.shape}")
