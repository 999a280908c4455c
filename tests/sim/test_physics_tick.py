"""The compiled physics tick (`sim.physics_tick`) against the loop it replaces, stepped through
the bindings with the NumPy reference law (`LowLevelController.apply`): the same states to
rounding, the same step at which MuJoCo finds the state unstable, MuJoCo's own time."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from robots import load_robot
from sim.closed_loop import STATE_RESET_WARNINGS
from sim.exceptions import SimConfigError, SimInputError
from sim.low_level import JointPdGains, LowLevelController
from sim.physics_tick import compiled_tick_available, run_physics_tick

pytestmark = pytest.mark.skipif(not compiled_tick_available(),
                                reason="MuJoCo's C functions are not callable here")

RESET = np.asarray([int(w) for w in STATE_RESET_WARNINGS], dtype=np.int64)
GAINS = JointPdGains(80.0, 2.0)
STEPS = 20


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _state(robot, rng, model):
    data = mujoco.MjData(model)
    data.qpos[:] = robot.keyframe_qpos("standing")
    data.qpos[robot.mj_qpos_index] += rng.normal(scale=0.1, size=12)
    data.qvel[:] = rng.normal(scale=0.5, size=model.nv)
    mujoco.mj_forward(model, data)
    return data


def _references(robot, rng, data):
    q_ref = data.qpos[robot.mj_qpos_index] + rng.normal(scale=0.2, size=(STEPS, 12))
    qd_ref = rng.normal(scale=2.0, size=(STEPS, 12))
    forces = rng.normal(scale=100.0, size=(STEPS, 4, 3))
    forces[..., 2] = np.abs(forces[..., 2]) + 50.0
    stance = rng.random((STEPS, 4)) < 0.6
    return q_ref, qd_ref, forces, stance


def _reference_tick(model, data, ctl, refs, base_body):
    """The loop's earlier per-step path: bindings and the NumPy law, healthy check per step."""
    q_ref, qd_ref, forces, stance = refs
    vel_sum, yaw_sum, last_good = np.zeros(3), 0.0, float(data.time)
    for step in range(STEPS):
        mujoco.mj_step1(model, data)
        ctl.apply(data, q_ref[step], qd_ref[step], forces[step], stance[step])
        mujoco.mj_step2(model, data)
        if any(data.warning.number[w] for w in RESET):
            return step, vel_sum, yaw_sum, last_good
        last_good = float(data.time)
        vel_sum += data.qvel[0:3]
        yaw_sum += float(data.xmat[base_body, 6:9] @ data.qvel[3:6])
    return STEPS, vel_sum, yaw_sum, last_good


def _both_ticks(robot, rng, model, data):
    """The compiled tick on `data` and the reference loop on a copy of it, same references."""
    base_body = int(model.jnt_bodyid[0])
    ctl = LowLevelController(robot, model, GAINS, 80.0)
    twin = mujoco.MjData(model)
    mujoco.mj_copyData(twin, model, data)
    refs = _references(robot, rng, data)
    ctl.prepare_tick(*refs)
    got = run_physics_tick(model, data, ctl, STEPS, base_body, RESET)
    return got, twin, _reference_tick(model, twin, ctl, refs, base_body)


def test_compiled_tick_steps_like_the_reference_loop(robot):
    rng = np.random.default_rng(5)
    model = robot.mj_model
    for _ in range(10):
        data = _state(robot, rng, model)
        got, twin, (steps, vel_sum, yaw_sum, last_good) = _both_ticks(robot, rng, model, data)
        assert not got.unstable and got.healthy_steps == steps == STEPS
        assert got.last_good_time_s == last_good == data.time  # MuJoCo's own time, exactly
        np.testing.assert_allclose(data.qpos, twin.qpos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(data.qvel, twin.qvel, rtol=0, atol=1e-9)
        np.testing.assert_allclose(data.ctrl, twin.ctrl, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.base_vel_sum_world_mps, vel_sum, rtol=0, atol=1e-9)
        assert got.yaw_rate_sum_radps == pytest.approx(yaw_sum, abs=1e-9)


def test_compiled_tick_stops_where_mujoco_resets_the_state(robot):
    """A timestep far too long for the model: the state blows up a few steps into the tick and
    MuJoCo resets it; both loops stop at that step with the same last good time."""
    rng = np.random.default_rng(6)
    model = mujoco.MjModel.from_xml_path(str(robot.path))
    model.opt.timestep = 0.08
    data = _state(robot, rng, model)
    data.qvel[:] *= 40.0
    got, _, (steps, vel_sum, _, last_good) = _both_ticks(robot, rng, model, data)
    assert 0 < steps < STEPS  # the reference loop found it unstable mid-tick
    assert got.unstable and got.healthy_steps == steps
    assert got.last_good_time_s == last_good
    np.testing.assert_allclose(got.base_vel_sum_world_mps, vel_sum, rtol=1e-9)


def test_compiled_tick_needs_a_prepared_tick_long_enough(robot):
    model = robot.mj_model
    ctl = LowLevelController(robot, model, GAINS, 80.0)
    data = mujoco.MjData(model)
    with pytest.raises(SimInputError, match="before prepare_tick"):
        run_physics_tick(model, data, ctl, 1, 1, RESET)
    ctl.prepare_tick(np.zeros((2, 12)), np.zeros((2, 12)), np.zeros((2, 4, 3)),
                     np.zeros((2, 4), dtype=bool))
    with pytest.raises(SimInputError, match="2 steps, 3 asked for"):
        run_physics_tick(model, data, ctl, 3, 1, RESET)


def test_compiled_tick_stops_at_a_reset_on_the_first_step(robot):
    rng = np.random.default_rng(7)
    model = robot.mj_model
    data = _state(robot, rng, model)
    data.qvel[0] = np.nan  # MuJoCo resets the state in the first step's mj_step1
    t0 = float(data.time)
    got, _, (steps, _, _, last_good) = _both_ticks(robot, rng, model, data)
    assert steps == 0 and got.unstable and got.healthy_steps == 0
    assert got.last_good_time_s == last_good == t0
    assert np.all(got.base_vel_sum_world_mps == 0.0)


def test_compiled_tick_refuses_mismatched_sizes_and_references(robot):
    ctl = LowLevelController(robot, robot.mj_model, GAINS, 80.0)
    ctl.prepare_tick(np.zeros((2, 12)), np.zeros((2, 12)), np.zeros((2, 4, 3)),
                     np.zeros((2, 4), dtype=bool))
    other = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><freejoint/>"
                                           "<geom size='0.1'/></body></worldbody></mujoco>")
    with pytest.raises(SimConfigError, match="the sizes differ"):
        run_physics_tick(other, mujoco.MjData(other), ctl, 1, 1, RESET)
    with pytest.raises(SimInputError, match="one row per physics step"):
        ctl.prepare_tick(np.zeros((20, 12)), np.zeros((1, 12)), np.zeros((1, 4, 3)),
                         np.ones((1, 4), dtype=bool))


def test_compiled_tick_refuses_to_run_without_mujocos_c_functions(robot, monkeypatch):
    """Unresolved C symbols would crash the process: the call is refused with an error."""
    import sim.physics_tick as physics_tick

    monkeypatch.setattr(physics_tick, "compiled_tick_available", lambda: False)
    ctl = LowLevelController(robot, robot.mj_model, GAINS, 80.0)
    ctl.prepare_tick(np.zeros((1, 12)), np.zeros((1, 12)), np.zeros((1, 4, 3)),
                     np.zeros((1, 4), dtype=bool))
    with pytest.raises(SimConfigError, match="needs MuJoCo's C functions"):
        run_physics_tick(robot.mj_model, mujoco.MjData(robot.mj_model), ctl, 1, 1, RESET)
