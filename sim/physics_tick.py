"""One MPC tick of physics steps in one compiled call: per step MuJoCo's `mj_step1`, the joint
controller's torque law (`sim.low_level`), `mj_step2`, the state-reset check and the base-velocity
sums the tick record averages, with MuJoCo's C functions called from numba (`sim.mujoco_c`).

The per-step loop in Python costs about as much as MuJoCo's own steps; here it is paid once per
tick. The law is the same arithmetic as `LowLevelController.apply_step` except the stance feet's
J_cj' f products and the yaw-rate dot product, summed in a plain loop where NumPy calls BLAS (which
may fuse multiply-adds): the torques agree to rounding, not bit for bit, so a run is the same walk
to rounding, and the same bit for bit from one run to the next.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numba
import numpy as np

from sim import mujoco_c
from sim.exceptions import SimConfigError, SimInputError
from sim.low_level import LowLevelController, _torque_to_ctrl


@dataclass(frozen=True)
class PhysicsTick:
    """What a tick's physics steps report to the loop.

    Attributes:
        healthy_steps: steps completed without a MuJoCo state reset (all of them unless
            `unstable`).
        unstable: a step ended with a state-reset warning (MuJoCo reset the state).
        base_vel_sum_world_mps: sum over the healthy steps of the base's linear velocity.
        yaw_rate_sum_radps: sum over the healthy steps of the world yaw rate.
        last_good_time_s: simulated time after the last healthy step.
    """

    healthy_steps: int
    unstable: bool
    base_vel_sum_world_mps: np.ndarray
    yaw_rate_sum_radps: float
    last_good_time_s: float


def compiled_tick_available() -> bool:
    """Whether this installation's MuJoCo can be called from compiled code (`sim.mujoco_c`)."""
    return mujoco_c.c_step_available()


def load_compiled_tick(model: mujoco.MjModel, low_level: LowLevelController, base_body: int,
                       reset_warnings: np.ndarray) -> None:
    """Load (or compile) the compiled tick now, with no step on a scratch state: numba does it at
    the first call, which would otherwise fall into the loop's first tick."""
    n_joints, n_feet = low_level.robot.n_joints, low_level.robot.n_feet
    low_level.prepare_tick(np.zeros((1, n_joints)), np.zeros((1, n_joints)),
                           np.zeros((1, n_feet, 3)), np.zeros((1, n_feet), dtype=bool))
    run_physics_tick(model, mujoco.MjData(model), low_level, 0, base_body, reset_warnings)
    low_level.release_tick()


def run_physics_tick(model: mujoco.MjModel, data: mujoco.MjData, low_level: LowLevelController,
                     n_steps: int, base_body: int, reset_warnings: np.ndarray) -> PhysicsTick:
    """`n_steps` physics steps of the tick `low_level.prepare_tick` holds; stops after a step that
    raised one of `reset_warnings` (mjtWarning indices, whose counters must be zero at the start).

    The compiled code reads and writes MjData's arrays without the bindings' checks, so the
    sizes are checked here.

    Raises:
        SimConfigError: MuJoCo's C functions cannot be called here (`compiled_tick_available`),
            or `model`, `data` and the controller's model differ in size.
        SimInputError: no tick prepared, or fewer steps prepared than asked for.
    """
    if not compiled_tick_available():  # the C symbols would be unresolved: a crash, not an error
        raise SimConfigError("the compiled physics tick needs MuJoCo's C functions, which this "
                             "installation does not declare as sim.mujoco_c expects")
    (q_ref, qd_ref, forces, stance, site_ids, qpos_index, qvel_index, actuators, gear, kp, kd,
     limit, jac, jtf, tau) = low_level.prepared_tick()
    sizes = {"model (nq, nv, nu)": (model.nq, model.nv, model.nu),
             "data (nq, nv, nu)": (data.qpos.shape[0], data.qvel.shape[0], data.ctrl.shape[0]),
             "the controller's model (nq, nv, nu)": (low_level.model.nq, low_level.model.nv,
                                                     low_level.model.nu)}
    if len(set(sizes.values())) != 1 or jac.shape[1] != model.nv:
        raise SimConfigError("run_physics_tick: the sizes differ: " + ", ".join(
            f"{name} {value}" for name, value in sizes.items()))
    if q_ref.shape[0] < n_steps:
        raise SimInputError(f"the prepared tick has {q_ref.shape[0]} steps, {n_steps} asked for")
    sums = np.zeros(5)  # base velocity (3), yaw rate, time after the last healthy step
    done = _physics_steps(model._address, data._address, n_steps, float(data.time),
                          float(model.opt.timestep), q_ref, qd_ref, forces, stance, site_ids,
                          qpos_index, qvel_index, actuators, gear, kp, kd, limit, jac, jtf, tau,
                          data.qfrc_bias, data.qpos, data.qvel, data.ctrl, data.warning.number,
                          reset_warnings, data.xmat[base_body, 6:9], sums)
    unstable = done < 0
    return PhysicsTick(healthy_steps=-done - 1 if unstable else done, unstable=unstable,
                       base_vel_sum_world_mps=sums[:3].copy(), yaw_rate_sum_radps=float(sums[3]),
                       last_good_time_s=float(sums[4]))


@numba.njit(cache=True)
def _physics_steps(model_address, data_address, n_steps, time_s, timestep_s, q_ref, qd_ref,
                   forces, stance, site_ids, qpos_index, qvel_index, actuators, gear, kp, kd,
                   limit, jac, jtf, tau, bias, qpos, qvel, ctrl, warning_numbers, reset_warnings,
                   base_rot_z, sums):
    """The steps of `run_physics_tick`; returns the number of steps done, or -(healthy steps) - 1
    when a step raised a reset warning. sums: (5,) accumulated in place (see `run_physics_tick`);
    the time is advanced as mj_step2 advances it (time += timestep)."""
    n_joints = qvel_index.shape[0]
    sums[4] = time_s
    for step in range(n_steps):
        mujoco_c.mj_step1(model_address, data_address)
        for foot in range(stance.shape[1]):
            if stance[step, foot]:
                mujoco_c.mj_jacSite(model_address, data_address, jac.ctypes, 0, site_ids[foot])
                f = forces[step, foot]
                for j in range(n_joints):
                    c = qvel_index[j]
                    jtf[foot, j] = jac[0, c] * f[0] + jac[1, c] * f[1] + jac[2, c] * f[2]
        _torque_to_ctrl(bias, qpos, qvel, jtf, stance[step], q_ref[step], qd_ref[step], kp, kd,
                        limit, qpos_index, qvel_index, actuators, gear, ctrl, tau)
        mujoco_c.mj_step2(model_address, data_address)
        for w in reset_warnings:
            if warning_numbers[w] != 0:
                return -step - 1
        time_s += timestep_s
        sums[4] = time_s
        for k in range(3):
            sums[k] += qvel[k]
        sums[3] += base_rot_z[0] * qvel[3] + base_rot_z[1] * qvel[4] + base_rot_z[2] * qvel[5]
    return n_steps
