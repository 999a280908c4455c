"""MuJoCo closes the loop (dm_control's reset/step/run shape; one tick's path: docs/architecture.md):
physics at a fixed step, the MPC at a fixed rate in lockstep (its plan applies from the instant
it saw), joint control at every physics step through a `sim.physics.PhysicsStepper`. The plan's
joint angles are interpolated between stages, its joint velocities and forces held per stage. A
MuJoCo state reset (NaN, infinite or huge state, counted in `data.warning`) ends the run as
"simulation_unstable" at the last good step, like a fall.
"""

from __future__ import annotations

import contextlib
import math
import numbers
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from mpc import centroidal_indices as ix
from mpc.centroidal_state import euler_zyx_from_quat_wxyz
from mpc.controller import MpcController, Plan
from mpc.reference import CommandProfile
from robots.conventions import rotation_from_quat_wxyz
from sim import closed_loop_loops
from sim.contacts import foot_body_ids, foot_contact_forces, foot_slip_speeds
from sim.disturbances import Push, PushDisturbance
from sim.exceptions import RunTerminated, SimConfigError
from sim.hooks import LoopView, PhysicsHook, TickHook
from sim.low_level import JointPdGains, LowLevelController, TickReferences
from sim.physics import (
    CompiledTickStepper,
    PerStepStepper,
    PhysicsStepper,
    arena_allows_compiled_tick,
    make_stepper,
    simulator_warnings,
)
from sim.records import SLIP_SETTLE_TICKS, LoopOutcome, TickRecord
from sim.terrain import Scene

# The largest initial joint perturbation (its std): beyond about a radian the joints start past
# their limits and the first physics step is not a walk; the built-in scenarios use 0.05.
MAX_INITIAL_JOINT_NOISE_RAD = 1.0
# The longest run: simulated time, and MPC ticks (the run keeps about 0.2 kB of scalars a tick,
# docs: README "bench soak"), and physics steps per tick (each a MuJoCo step).
MAX_DURATION_S = 3600.0
MAX_TICKS = 1_000_000
MAX_STEPS_PER_TICK = 10_000


@dataclass(frozen=True)
class LoopConfig:
    """The loop's settings. `physics_dt_s` overrides the model file's timestep and the MPC period
    must be a whole number of steps; a base below `fall_height_m` above the ground under it, or
    roll or pitch beyond `fall_tilt_rad`, is a fall; `seed` seeds every random choice of the run
    (the initial joint noise, std `initial_joint_noise_rad`)."""

    duration_s: float = 10.0
    physics_dt_s: float = 0.001
    mpc_rate_hz: float = 50.0
    gains: JointPdGains = field(default_factory=lambda: JointPdGains(150.0, 4.0))
    torque_limit_nm: float = 80.0
    fall_height_m: float = 0.3
    fall_tilt_rad: float = math.radians(45.0)
    pushes: tuple[Push, ...] = ()
    initial_keyframe: str = "standing"
    initial_joint_noise_rad: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("duration_s", "physics_dt_s", "mpc_rate_hz", "torque_limit_nm",
                     "fall_height_m", "fall_tilt_rad"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise SimConfigError(f"{name} must be a finite number > 0, got {value!r}",
                                     fields=(name,))
        product = self.mpc_rate_hz * self.physics_dt_s  # may underflow to 0 or overflow to inf
        ratio = 1.0 / product if 0.0 < product < math.inf else math.inf
        if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise SimConfigError(
                f"the MPC period 1/{self.mpc_rate_hz} Hz = {1 / self.mpc_rate_hz:.6g} s must be a whole "
                f"number of physics steps of {self.physics_dt_s} s (ratio {ratio:.6g})",
                fields=("mpc_rate_hz", "physics_dt_s"))
        if round(ratio) > MAX_STEPS_PER_TICK:
            raise SimConfigError(f"{round(ratio)} physics steps of {self.physics_dt_s} s per MPC tick, more "
                                 f"than {MAX_STEPS_PER_TICK}", fields=("mpc_rate_hz", "physics_dt_s"))
        if self.duration_s > MAX_DURATION_S or self.duration_s * self.mpc_rate_hz > MAX_TICKS:
            raise SimConfigError(
                f"duration_s = {self.duration_s:g} s at {self.mpc_rate_hz:g} Hz is more than the "
                f"{MAX_DURATION_S:g} s and {MAX_TICKS:,} MPC ticks a run may last",
                fields=("duration_s", "mpc_rate_hz"))
        if self.duration_s * self.mpc_rate_hz < 1.0 - 1e-9:
            raise SimConfigError(
                f"duration_s = {self.duration_s} s is shorter than one MPC tick "
                f"(1/{self.mpc_rate_hz} Hz = {1 / self.mpc_rate_hz:.6g} s)",
                fields=("duration_s", "mpc_rate_hz"))
        noise = self.initial_joint_noise_rad
        if not (isinstance(noise, numbers.Real) and math.isfinite(noise)
                and 0 <= noise <= MAX_INITIAL_JOINT_NOISE_RAD):
            raise SimConfigError(f"initial_joint_noise_rad must be a finite number in [0, "
                                 f"{MAX_INITIAL_JOINT_NOISE_RAD}], got {noise!r}",
                                 fields=("initial_joint_noise_rad",))
        if not isinstance(self.seed, numbers.Integral) or isinstance(self.seed, bool) or self.seed < 0:
            raise SimConfigError(f"seed must be an int >= 0 (numpy seeds are non-negative), "
                                 f"got {self.seed!r}", fields=("seed",))
        for i, push in enumerate(self.pushes):
            if push.start_s >= self.duration_s:
                raise SimConfigError(
                    f"push {i} starts at {push.start_s} s, at or after the end of the run "
                    f"(duration_s = {self.duration_s} s): it would never act",
                    fields=("pushes", "duration_s"))

    @property
    def steps_per_tick(self) -> int:
        return int(round(1.0 / (self.mpc_rate_hz * self.physics_dt_s)))

    @property
    def n_ticks(self) -> int:
        return int(math.ceil(self.duration_s * self.mpc_rate_hz - 1e-9))


def tick_references(plan: Plan, t0_s: float, physics_dt_s: float, n_steps: int) -> TickReferences:
    """Per physics step of a tick from t0_s: joint angle and velocity references, planned forces
    and stance flags (angles interpolated between stages, velocities and forces held per stage;
    `sim.closed_loop_loops.step_references`)."""
    refs = TickReferences(np.empty((n_steps, ix.N_JOINTS)), np.empty((n_steps, ix.N_JOINTS)),
                          np.empty((n_steps, ix.N_FEET, 3)),
                          np.empty((n_steps, ix.N_FEET), dtype=bool))
    closed_loop_loops.step_references(
        t0_s, physics_dt_s, plan.time_s, plan.stage_dt_s, plan.xs, plan.us, plan.contact,
        ix.JOINTS.start, ix.JOINT_VEL.start, ix.FORCES.start, refs.q_ref_rad, refs.qd_ref_radps,
        refs.forces_world_n, refs.stance)
    return refs


class ClosedLoop:
    """`reset(seed)`, then `step()` one MPC tick at a time, or `run()` to the end; tick hooks
    observe every tick and the end (through a read-only `LoopView`), physics hooks act on every
    step (after the config's pushes). `state_from_mujoco(robot, qpos, qvel, yaw_hint, euler_zyx)`
    gives the controller's state (`mpc.centroidal_state`); `scene` (None: the robot file's own
    floor) is what a fall is judged on. The stepper is `sim.physics.make_stepper`'s choice; the
    loop leaves the compiled tick for good once MuJoCo's arena passes `COMPILED_TICK_ARENA_SHARE`.
    """

    def __init__(self, robot, controller: MpcController, state_from_mujoco, config: LoopConfig,
                 command_profile: CommandProfile, hooks: Sequence[TickHook] = (),
                 physics_hooks: Sequence[PhysicsHook] = (), scene: Scene | None = None) -> None:
        self.robot = robot
        self.controller = controller
        self.state_from_mujoco = state_from_mujoco
        self.config = config
        self.command_profile = command_profile
        self.hooks: list[TickHook] = list(hooks)
        self.scene = scene
        self.model = robot.mj_model if scene is None else scene.mj_model
        self.model.opt.timestep = config.physics_dt_s
        self.data = mujoco.MjData(self.model)
        self.view = LoopView(self.data, controller.model, controller.formulation)
        self._base_body = int(self.model.jnt_bodyid[0])
        pushes = [PushDisturbance(config.pushes, self._base_body)] if config.pushes else []
        self.physics_hooks: tuple[PhysicsHook, ...] = (*pushes, *physics_hooks)
        self.low_level = LowLevelController(robot, self.model, config.gains, config.torque_limit_nm)
        self.stepper: PhysicsStepper = make_stepper(self.model, self.data, self.low_level,
                                                    config.steps_per_tick, self._base_body,
                                                    self.physics_hooks)
        self._foot_body_ids = foot_body_ids(self.model, robot.foot_site_ids)
        self._yaw_unwrapped = 0.0
        self._tick = 0
        self._vel_sum, self._yaw_rate_sum, self._n_sum = np.zeros(3), 0.0, 0
        self._t_wall0 = 0.0
        self._ended = False
        self._last_good_time_s = 0.0
        self.last_outcome: LoopOutcome | None = None

    def reset(self, seed: int | None = None) -> None:
        """Start a new run from the configured keyframe (joint noise drawn from `seed`)."""
        seed = self.config.seed if seed is None else seed
        rng = np.random.default_rng(seed)
        key = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, self.config.initial_keyframe)
        if key < 0:
            raise SimConfigError(f"no keyframe named {self.config.initial_keyframe!r} in {self.robot.path}")
        mujoco.mj_resetDataKeyframe(self.model, self.data, key)
        if self.config.initial_joint_noise_rad > 0:
            self.data.qpos[self.robot.mj_qpos_index] += rng.normal(
                scale=self.config.initial_joint_noise_rad, size=self.robot.n_joints)
        mujoco.mj_forward(self.model, self.data)
        self._yaw_unwrapped = float(euler_zyx_from_quat_wxyz(self.data.qpos[3:7])[0])
        self._tick = 0
        self._vel_sum, self._yaw_rate_sum, self._n_sum = np.zeros(3), 0.0, 0
        self._contact_streak = np.zeros(self.robot.n_feet, dtype=np.int64)
        self._t_wall0 = time.perf_counter()
        self._ended = False
        self._last_good_time_s = float(self.data.time)
        self.last_outcome = LoopOutcome()

    @property
    def outcome(self) -> LoopOutcome:
        if self.last_outcome is None:
            raise SimConfigError("the loop has not been reset")
        return self.last_outcome

    @property
    def done(self) -> bool:
        """True once the configured duration is reached, the robot fell, the simulation became
        unstable or the run ended."""
        outcome = self.outcome
        return (self._ended or outcome.fell or outcome.simulation_unstable
                or self._tick >= self.config.n_ticks)

    # ---- measurements ------------------------------------------------------------------------
    def _fallen(self, pitch_rad: float, roll_rad: float) -> bool:
        tilt = self.config.fall_tilt_rad
        ground = 0.0 if self.scene is None else float(
            self.scene.ground_height_m(self.data.qpos[0], self.data.qpos[1]))
        return (self.data.qpos[2] - ground < self.config.fall_height_m
                or abs(roll_rad) > tilt or abs(pitch_rad) > tilt)

    # ---- low-level control -------------------------------------------------------------------
    def _tick_references(self, plan: Plan, t0_s: float, n_steps: int) -> TickReferences:
        return tick_references(plan, t0_s, self.config.physics_dt_s, n_steps)

    def _stepper_for_this_tick(self) -> PhysicsStepper:
        """The stepper, left for the per-step one for good once the arena is past its share:
        MuJoCo's out-of-memory error cannot become a Python exception inside compiled code (its
        default handler ends the process)."""
        if (isinstance(self.stepper, CompiledTickStepper)
                and not arena_allows_compiled_tick(self.model, self.data)):
            self.stepper = PerStepStepper(self.model, self.data, self.low_level,
                                          self.config.steps_per_tick, self._base_body,
                                          self.physics_hooks)
        return self.stepper

    # ---- the loop ----------------------------------------------------------------------------
    def step(self) -> TickRecord | None:
        """One MPC tick: measure, plan, simulate the tick's physics steps, then the tick hooks.

        Returns the tick's record, or None when the run is over (the duration was reached or the
        robot is found fallen at the start of the tick; the outcome says which).
        """
        cfg, d, outcome = self.config, self.data, self.outcome
        if self.done:
            return None
        euler = euler_zyx_from_quat_wxyz(d.qpos[3:7])
        yaw, pitch, roll = (float(a) for a in euler)
        if self._fallen(pitch, roll):
            outcome.fell, outcome.fall_time_s, outcome.status = True, float(d.time), "fell"
            return None
        self._yaw_unwrapped += (yaw - self._yaw_unwrapped + math.pi) % (2 * math.pi) - math.pi
        t_meas = time.perf_counter()
        x = self.state_from_mujoco(self.robot, d.qpos.copy(), d.qvel.copy(),
                                   yaw_hint=self._yaw_unwrapped, euler_zyx=euler)
        foot_pos = d.site_xpos[list(self.robot.foot_site_ids)].copy()
        forces, in_contact = foot_contact_forces(self.model, d, self._foot_body_ids)
        slip = foot_slip_speeds(self.model, d, self._foot_body_ids, self.robot.foot_site_ids)
        self._contact_streak = np.where(in_contact, self._contact_streak + 1, 0)
        slip[self._contact_streak <= SLIP_SETTLE_TICKS] = np.nan  # a landing foot is not slipping
        command = self.command_profile.at(float(d.time))
        t_ctrl = time.perf_counter()
        plan = self.controller.step(float(d.time), x, foot_pos, command, 1.0 / cfg.mpc_rate_hz)
        t_phys = time.perf_counter()
        if self._n_sum:
            vel_mean, yaw_rate_mean = self._vel_sum / self._n_sum, self._yaw_rate_sum / self._n_sum
        else:
            vel_mean = d.qvel[0:3].copy()
            yaw_rate_mean = float((rotation_from_quat_wxyz(d.qpos[3:7]) @ d.qvel[3:6])[2])
        stepper = self._stepper_for_this_tick()
        record = TickRecord(
            tick=self._tick, time_s=float(d.time), command=command,
            base_pos_world_m=d.qpos[0:3].copy(), base_vel_world_mps=vel_mean,
            yaw_rate_radps=yaw_rate_mean, roll_rad=roll, pitch_rad=pitch,
            yaw_rad=self._yaw_unwrapped, foot_pos_world_m=foot_pos,
            contact_measured=in_contact, contact_forces_world_n=forces, foot_slip_speed_mps=slip,
            plan=plan, wall_times_s={"measure": t_ctrl - t_meas, **plan.timings_s},
            physics_stepper=stepper.name,
        )
        refs = self._tick_references(plan, float(d.time), cfg.steps_per_tick)
        self.low_level.check(refs)
        physics = stepper.run_tick(refs)
        if physics.healthy_steps:
            self._last_good_time_s = physics.last_good_time_s
        if physics.unstable:
            outcome.simulation_unstable, outcome.status = True, "simulation_unstable"
            outcome.unstable_time_s = self._last_good_time_s
        self._vel_sum, self._yaw_rate_sum, self._n_sum = (
            physics.base_vel_sum_world_mps, physics.yaw_rate_sum_radps, physics.healthy_steps)
        t_hooks = time.perf_counter()
        record.wall_times_s["simulate"] = t_hooks - t_phys
        try:
            for hook in self.hooks:
                hook.on_tick(self.view, record)
        finally:  # the tick happened even if a hook failed: it counts in the summary
            record.wall_times_s["log"] = time.perf_counter() - t_hooks
            outcome.series.append(record)
            self._tick += 1
        return record

    def finish(self, status: str | None = None) -> LoopOutcome:
        """End the run: set its status (default: "finished", "fell" or "simulation_unstable"),
        fill the times and let every tick hook close its outputs, all of them even when one
        raises (the first error is raised after them). Idempotent.
        """
        outcome = self.outcome
        if self._ended:
            return outcome
        self._ended = True
        if status is not None:
            outcome.status = status
        elif outcome.status == "running":
            outcome.status = "fell" if outcome.fell else "finished"
        outcome.sim_time_s = (self._last_good_time_s if outcome.simulation_unstable
                              else float(self.data.time))
        outcome.simulator_warnings = simulator_warnings(self.data)
        outcome.wall_time_s = time.perf_counter() - self._t_wall0
        first_error: BaseException | None = None
        for hook in self.hooks:
            try:
                hook.on_end(self.view, outcome)
            except BaseException as exc:  # noqa: BLE001 - re-raised below, after every hook
                first_error = first_error or exc
        if first_error is not None:
            raise first_error
        return outcome

    def run(self, step_context: Callable[[], AbstractContextManager[Any]] = contextlib.nullcontext
            ) -> LoopOutcome:
        """`step()` to the configured duration, a fall or an unstable simulation, then `finish()`.
        Each `step()` runs inside a fresh `step_context()` (e.g. one that holds stop signals for
        the length of a tick). An exception ends the run with status "exception: ...",
        KeyboardInterrupt with "interrupted", `RunTerminated` with "terminated", after the hooks
        have closed their outputs; then it propagates.
        """
        if self.last_outcome is None or self._ended:
            self.reset()
        status = None
        try:
            while True:
                with step_context():
                    if self.step() is None:
                        break
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        except RunTerminated:
            status = "terminated"
            raise
        except Exception as exc:
            status = f"exception: {type(exc).__name__}: {exc}"
            raise
        finally:
            self.finish(status)
        return self.outcome
