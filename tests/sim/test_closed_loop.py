"""Closed-loop behaviour: the robot walks, stands, turns, side-steps and survives a push under
MPC + OSQP in MuJoCo; runs are deterministic; falls and crashes still leave finished outputs.

The default suite runs a short trot smoke test; the full scenarios are marked slow.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments.runs.walk import WalkConfig, run_walk
from mpc.controller import MpcConfig
from mpc.gait import stand
from mpc.reference import CommandProfile, VelocityCommand
from sim.closed_loop import LoopConfig
from sim.disturbances import Push, parse_push
from sim.exceptions import SimConfigError

RERUN = Path(sys.executable).with_name("rerun")


class KeepRecords:
    """Tick hook keeping every record (the loop itself keeps only the per-tick scalars)."""

    def __init__(self):
        self.records = []

    def on_tick(self, loop, record):
        self.records.append(record)

    def on_end(self, loop, outcome):
        pass


def walk(tmp_path: Path, *, duration_s: float, command=VelocityCommand(0.5), gait=None,
         pushes=(), record=False, hooks=(), **loop_kwargs):
    mpc = MpcConfig() if gait is None else MpcConfig(gait=gait)
    config = WalkConfig(mpc=mpc, loop=LoopConfig(duration_s=duration_s, pushes=pushes, **loop_kwargs),
                        command=CommandProfile.constant(command), output_dir=tmp_path,
                        record=record, progress=False)
    return run_walk(config, extra_hooks=hooks)


def walk_records(tmp_path: Path, hooks=(), **kwargs) -> list:
    keep = KeepRecords()
    walk(tmp_path, hooks=(keep, *hooks), **kwargs)
    return keep.records


class PhysicsPath:
    """Tick hook noting whether each tick ran the compiled physics tick."""

    def __init__(self):
        self.compiled_tick = []

    def on_tick(self, loop, record):
        self.compiled_tick.append(loop._compiled_tick)

    def on_end(self, loop, outcome):
        pass


class KickBase:
    """Tick hook applying a generalised force on the base after tick `tick`: the physics blows
    up and MuJoCo resets the state, during the next tick's steps."""

    def __init__(self, tick: int, force: float):
        self.tick, self.force = tick, force
        self.outcome = None

    def on_tick(self, loop, record):
        if record.tick == self.tick:
            loop.data.qfrc_applied[0] = self.force

    def on_end(self, loop, outcome):
        self.outcome = outcome


@pytest.mark.parametrize("force", [1e12, 1e9])  # a reset at the tick's first step, mid-tick
def test_an_unstable_simulation_ends_the_same_way_with_the_compiled_tick(tmp_path, force):
    ends = []
    for compiled_tick in (True, False):
        kick, path = KickBase(5, force), PhysicsPath()
        records = walk_records(tmp_path / str(compiled_tick), duration_s=0.4, hooks=(kick, path),
                               compiled_physics_tick=compiled_tick)
        assert path.compiled_tick[-1] is compiled_tick
        o = kick.outcome
        assert o.simulation_unstable and o.status == "simulation_unstable"
        ends.append((o.unstable_time_s, o.sim_time_s, len(records), o.simulator_warnings))
    assert ends[0] == ends[1]


@pytest.mark.parametrize("cause", ["arena", "no C functions"])
def test_the_loop_steps_from_python_when_the_compiled_tick_cannot_run(tmp_path, monkeypatch,
                                                                      cause):
    """Above the arena share (where MuJoCo's out-of-memory error is an exception the run survives
    only through the bindings), or where MuJoCo's C functions cannot be called, the loop steps
    through the bindings: then the per-step law's walk, bit for bit."""
    import sim.closed_loop as closed_loop

    if cause == "arena":
        monkeypatch.setattr(closed_loop, "COMPILED_TICK_ARENA_SHARE", 0.0)
    else:
        monkeypatch.setattr(closed_loop, "compiled_tick_available", lambda: False)
    path = PhysicsPath()
    a = walk_records(tmp_path / "a", duration_s=0.2, hooks=(path,))
    b = walk_records(tmp_path / "b", duration_s=0.2, compiled_physics_tick=False)
    assert path.compiled_tick == [False] * 10
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra.base_pos_world_m, rb.base_pos_world_m)


def test_trot_smoke(tmp_path):
    result = walk(tmp_path, duration_s=3.0, record=True)
    s = result.summary
    assert not s["fell"], s["status"]
    assert s["status"] == "finished"
    assert s["duration_s"] == pytest.approx(3.0, abs=0.021)
    assert s["mean_forward_speed_mps"] > 0.3  # it walks forward, not in place
    on_disk = json.loads(result.summary_path.read_text())
    for key in ("fell", "fall_time_s", "duration_s", "mean_speed_error_mps", "rms_speed_error_mps",
                "mean_yaw_rate_error_radps", "mean_base_height_m", "solver", "horizon", "mpc_hz",
                "solve_time_ms", "tick_time_ms", "real_time_factor", "solver_failures",
                "provenance"):
        assert key in on_disk, key
    assert on_disk["provenance"]["packages"]["mujoco"]
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(result.recording_path)],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    from rerun.chunk import RrdReader

    entities = {c.entity_path for c in RrdReader(result.recording_path).store().stream().to_chunks()}
    for entity in ("/world/plan/base_trajectory", "/world/plan/com_trajectory",
                   "/world/plan/footholds", "/world/forces/planned", "/world/robot/base"):
        assert entity in entities, entity


def test_same_seed_same_run(tmp_path):
    kwargs = {"duration_s": 1.0, "initial_joint_noise_rad": 0.02, "seed": 7}
    a = walk_records(tmp_path / "a", **kwargs)
    b = walk_records(tmp_path / "b", **kwargs)
    c = walk_records(tmp_path / "c", **{**kwargs, "seed": 8})
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra.base_pos_world_m, rb.base_pos_world_m)
        np.testing.assert_array_equal(ra.plan.us, rb.plan.us)
    assert not np.array_equal(a[-1].base_pos_world_m, c[-1].base_pos_world_m)


def test_compiled_and_reference_low_level_paths_run_the_same_walk(tmp_path):
    """The loop's compiled physics tick and the NumPy reference path (kept for the side-by-side
    benchmark) run the same walk: the compiled J'f products are plain sums where NumPy calls BLAS,
    so the two differ by rounding, which 30 ticks of the closed loop must not grow. The compiled
    per-step law gives the reference's walk bit for bit."""
    kwargs = {"duration_s": 0.6, "initial_joint_noise_rad": 0.02, "seed": 3}
    tick_used = PhysicsPath()
    a = walk_records(tmp_path / "a", compiled_low_level=True, hooks=(tick_used,), **kwargs)
    assert tick_used.compiled_tick == [True] * 30  # (not the reference compared with itself)
    b = walk_records(tmp_path / "b", compiled_low_level=False, **kwargs)
    c = walk_records(tmp_path / "c", compiled_low_level=True, compiled_physics_tick=False,
                     **kwargs)
    assert len(a) == len(b) == len(c) == 30
    for rb, rc in zip(b, c):  # the compiled per-step law (pushes run it) is the reference's
        np.testing.assert_array_equal(rc.base_pos_world_m, rb.base_pos_world_m)
        np.testing.assert_array_equal(rc.plan.us, rb.plan.us)
    for ra, rb in zip(a, b):
        # measured: ~1e-15 m, ~1e-14 m/s, ~1e-11 in the planned inputs (N, rad/s)
        np.testing.assert_allclose(ra.base_pos_world_m, rb.base_pos_world_m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ra.base_vel_world_mps, rb.base_vel_world_mps, rtol=0,
                                   atol=1e-11)
        assert ra.yaw_rate_radps == pytest.approx(rb.yaw_rate_radps, abs=1e-11)
        np.testing.assert_allclose(ra.plan.us, rb.plan.us, rtol=0, atol=1e-8)


def test_a_fall_ends_the_run_with_a_summary_not_an_exception(tmp_path):
    result = walk(tmp_path, duration_s=3.0, pushes=(Push(0.5, 0.3, (0.0, 3000.0, 0.0)),),
                  record=True)
    s = result.summary
    assert s["fell"] and s["status"] == "fell"
    assert 0.5 < s["fall_time_s"] < 3.0
    assert s["duration_s"] == pytest.approx(s["fall_time_s"])
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(result.recording_path)],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr


def test_an_exception_still_leaves_summary_and_recording(tmp_path):
    class Boom:
        def on_tick(self, loop, record):
            if record.tick == 5:
                raise RuntimeError("injected failure")

        def on_end(self, loop, outcome):
            pass

    config = WalkConfig(loop=LoopConfig(duration_s=2.0), output_dir=tmp_path, progress=False)
    with pytest.raises(RuntimeError, match="injected failure"):
        run_walk(config, extra_hooks=(Boom(),))
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"].startswith("exception: RuntimeError")
    assert summary["ticks"] == 6
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(tmp_path / "recording.rrd")],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr


def test_mpc_period_must_be_a_whole_number_of_physics_steps():
    with pytest.raises(SimConfigError, match=r"1/300.0 Hz .* physics steps of 0.001 s"):
        LoopConfig(mpc_rate_hz=300.0, physics_dt_s=0.001)


@pytest.mark.parametrize("text", ["5,0.1,0,150", "a,b,c,d,e", "5,-1,0,0,0"])
def test_bad_push_specifications(text):
    with pytest.raises(SimConfigError, match="push"):
        parse_push(text)


@pytest.mark.slow
def test_trot_20s_forward(tmp_path):
    s = walk(tmp_path, duration_s=20.0).summary
    assert not s["fell"]
    assert s["mean_speed_error_mps"] < 0.1


@pytest.mark.slow
def test_stand_10s_drift(tmp_path):
    s = walk(tmp_path, duration_s=10.0, command=VelocityCommand(0.0), gait=stand()).summary
    assert not s["fell"]
    assert np.linalg.norm(s["base_displacement_m"]) < 0.02


@pytest.mark.slow
def test_turning(tmp_path):
    s = walk(tmp_path, duration_s=10.0, command=VelocityCommand(0.0, 0.0, 0.5)).summary
    assert not s["fell"]
    assert s["mean_yaw_rate_error_radps"] < 0.1


@pytest.mark.slow
def test_lateral(tmp_path):
    s = walk(tmp_path, duration_s=10.0, command=VelocityCommand(0.0, 0.3, 0.0)).summary
    assert not s["fell"]
    assert s["mean_speed_error_mps"] < 0.1


@pytest.mark.slow
def test_lateral_push_during_trot(tmp_path):
    s = walk(tmp_path, duration_s=10.0, pushes=(Push(5.0, 0.1, (0.0, 150.0, 0.0)),)).summary
    assert not s["fell"]


def test_stepping_by_hand_equals_run_and_hooks_see_every_tick():
    """`reset`/`step` one tick at a time give the same trajectory as `run`; tick hooks see every
    tick and the end once; a physics hook sees every physics step (after the push hook)."""
    from experiments.runs.walk import build_components
    from mpc.centroidal_state import state_from_mujoco
    from sim.closed_loop import ClosedLoop

    config = WalkConfig(mpc=MpcConfig(horizon=8), loop=LoopConfig(
        duration_s=0.2, pushes=(Push(0.05, 0.05, (0.0, 80.0, 0.0)),)), record=False, progress=False)

    class Ticks:
        def __init__(self):
            self.ticks, self.ends = [], 0

        def on_tick(self, loop, record):
            self.ticks.append(record.tick)

        def on_end(self, loop, outcome):
            self.ends += 1

    class Steps:
        def __init__(self):
            self.forces = []

        def before_physics_step(self, model, data):
            self.forces.append(float(data.xfrc_applied[1, 1]))

    def make(hooks=(), physics_hooks=()):
        robot, _, _, controller = build_components(config)
        return ClosedLoop(robot, controller, state_from_mujoco, config.loop, config.command,
                          hooks, physics_hooks)

    ticks, steps, keep = Ticks(), Steps(), KeepRecords()
    by_run = make((ticks, keep), (steps,))
    by_run.reset(seed=3)
    outcome = by_run.run()
    assert outcome.status == "finished" and ticks.ticks == list(range(10)) and ticks.ends == 1
    assert len(steps.forces) == 200
    assert steps.forces[49] == 0.0 and steps.forces[50] == 80.0 and steps.forces[100] == 0.0

    by_hand = make()
    by_hand.reset(seed=3)
    records = []
    while (record := by_hand.step()) is not None:
        records.append(record)
    assert by_hand.done and len(records) == 10
    by_hand.finish()
    assert outcome.ticks == len(keep.records) == 10
    for a, b in zip(keep.records, records):
        np.testing.assert_array_equal(a.base_pos_world_m, b.base_pos_world_m)
        np.testing.assert_array_equal(a.plan.xs, b.plan.xs)


@pytest.mark.parametrize("kwargs, fields", [
    ({"duration_s": float("nan")}, ("duration_s",)),
    ({"duration_s": float("inf")}, ("duration_s",)),
    ({"duration_s": 0.001}, ("duration_s", "mpc_rate_hz")),  # below one 20 ms tick
    ({"physics_dt_s": float("nan")}, ("physics_dt_s",)),
    ({"seed": -1}, ("seed",)),
    ({"initial_joint_noise_rad": -0.1}, ("initial_joint_noise_rad",)),
    ({"initial_joint_noise_rad": float("nan")}, ("initial_joint_noise_rad",)),
    ({"duration_s": 1.0, "pushes": (Push(5.0, 0.1, (0.0, 150.0, 0.0)),)}, ("pushes", "duration_s")),
])
def test_loop_config_rejects_what_the_loop_cannot_run(kwargs, fields):
    with pytest.raises(SimConfigError) as exc:
        LoopConfig(**kwargs)
    assert exc.value.fields == fields


@pytest.mark.parametrize("build", [
    lambda: Push(float("nan"), 0.1, (0.0, 0.0, 0.0)),
    lambda: Push(0.0, float("inf"), (0.0, 0.0, 0.0)),
    lambda: Push(0.0, 0.1, (float("nan"), 0.0, 0.0)),
])
def test_pushes_must_be_finite(build):
    with pytest.raises(SimConfigError, match="push"):
        build()


@pytest.mark.parametrize("build", [
    lambda: VelocityCommand(float("nan")),
    lambda: VelocityCommand(0.0, float("inf")),
    lambda: VelocityCommand(1e300),
    lambda: VelocityCommand(0.0, 0.0, -6.0),
    lambda: CommandProfile((0.0, float("nan")), (VelocityCommand(), VelocityCommand())),
    lambda: MpcConfig(friction_coefficient=float("nan")),
    lambda: MpcConfig(stage_dt_s=float("nan")),
])
def test_commands_and_controller_settings_must_be_finite_and_in_range(build):
    from mpc.exceptions import MpcError

    with pytest.raises(MpcError):
        build()


def test_a_stop_signal_during_the_hooks_lands_after_the_tick_is_counted():
    """A SIGTERM sent while a tick's hooks run waits for the rest of them and for the count:
    the run ends "terminated" with every hook having seen exactly the counted ticks."""
    import os
    import signal

    from experiments.runs.walk import build_components
    from experiments.signals import terminate_on_signals
    from mpc.centroidal_state import state_from_mujoco
    from sim.closed_loop import ClosedLoop
    from sim.exceptions import RunTerminated

    config = WalkConfig(mpc=MpcConfig(horizon=8), loop=LoopConfig(duration_s=0.4),
                        record=False, progress=False)

    class SignalAtTick:
        def __init__(self, tick):
            self.tick, self.seen = tick, []

        def on_tick(self, loop, record):
            self.seen.append(record.tick)
            if record.tick == self.tick:
                os.kill(os.getpid(), signal.SIGTERM)  # handled at once unless held

        def on_end(self, loop, outcome):
            pass

    first, after = SignalAtTick(3), KeepRecords()  # `after` runs behind the signalling hook
    robot, _, _, controller = build_components(config)
    loop = ClosedLoop(robot, controller, state_from_mujoco, config.loop, config.command,
                      (first, after))
    loop.reset(seed=0)
    with terminate_on_signals(), pytest.raises(RunTerminated):
        loop.run()
    assert loop.outcome.status == "terminated"
    assert first.seen == [0, 1, 2, 3] and [r.tick for r in after.records] == [0, 1, 2, 3]
    assert loop.outcome.ticks == 4


@pytest.mark.parametrize("t0_s, plan_time_s", [(1.0, 1.0), (1.013, 1.0), (1.0, 1.4), (2.0, 1.0)])
def test_tick_references_equal_the_numpy_version_bit_for_bit(t0_s, plan_time_s):
    """The compiled per-step references (interpolated angles, held velocities, forces and stance)
    equal the vectorised NumPy ones, inside the plan, before it and past its end."""
    from types import SimpleNamespace

    from sim.closed_loop import ClosedLoop

    rng = np.random.default_rng(5)
    plan = SimpleNamespace(xs=rng.normal(size=(26, 24)), us=rng.normal(size=(25, 24)),
                           contact=rng.random((25, 4)) < 0.5, time_s=plan_time_s,
                           stage_dt_s=0.02)
    loop = SimpleNamespace(config=SimpleNamespace(physics_dt_s=0.001))
    got = ClosedLoop._tick_references(loop, plan, t0_s, 20)
    want = ClosedLoop._tick_references_numpy(loop, plan, t0_s, 20)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and g.shape == w.shape
        np.testing.assert_array_equal(g, w)
