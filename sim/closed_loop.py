"""MuJoCo closes the loop: physics at a fixed step, the MPC at a fixed rate, joint control at every
physics step. Lockstep: the MPC sees the state at its tick and its plan applies from that instant,
so results do not depend on wall time.

Simulator health: MuJoCo resets the state to the model's reference pose when positions,
velocities or accelerations become NaN, infinite or huge ("unstable QACC"), and counts it in
`data.warning`. The loop reads those counters after every physics step; a reset ends the run with
status "simulation_unstable" at the time of the last good step, like a fall.

Each physics step uses MuJoCo's split step: `mj_step1` computes kinematics and bias forces of the
current state, the low-level controller (sim.low_level) computes the joint torques from them, the
physics hooks act (pushes), then `mj_step2` integrates. The plan's joint angles are interpolated
linearly between stages, its joint velocities and forces held per stage.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numba
import numpy as np

from mpc import centroidal_indices as ix
from mpc.centroidal_state import euler_zyx_from_quat_wxyz
from mpc.controller import MpcController, Plan
from mpc.numba_rules import clip
from mpc.reference import CommandProfile, VelocityCommand
from robots.conventions import rotation_from_quat_wxyz
from sim.contacts import foot_body_ids, foot_contact_forces, foot_slip_speeds
from sim.disturbances import Push, PushDisturbance
from sim.exceptions import RunTerminated, SimConfigError
from sim.held_signals import signals_deferred
from sim.hooks import PhysicsHook, TickHook
from sim.low_level import JointPdGains, LowLevelController
from sim.metrics import TickSeries
from sim.physics_tick import PhysicsTick, compiled_tick_available, load_compiled_tick, run_physics_tick
from sim.terrain import Scene


@numba.njit(cache=True, error_model="numpy")  # x / 0 is inf, as in NumPy
def _step_references(t0_s, dt_s, plan_time_s, stage_dt_s, xs, us, contact, joints_start,
                     joint_vel_start, forces_start, q_ref, qd_ref, forces, stance):
    """`ClosedLoop._tick_references_numpy`'s arithmetic per physics step, in its order."""
    n_stages = us.shape[0]
    n_joints, n_feet = q_ref.shape[1], stance.shape[1]
    for i in range(q_ref.shape[0]):
        rel = ((t0_s + i * dt_s) - plan_time_s) / stage_dt_s
        k = min(max(int(np.floor(rel)), 0), n_stages - 1)
        frac = clip(rel - k, 0.0, 1.0)
        for j in range(n_joints):
            q_ref[i, j] = ((1.0 - frac) * xs[k, joints_start + j]
                           + frac * xs[k + 1, joints_start + j])
            qd_ref[i, j] = us[k, joint_vel_start + j]
        for f in range(n_feet):
            stance[i, f] = contact[k, f]
            for a in range(3):
                forces[i, f, a] = us[k, forces_start + 3 * f + a]


@dataclass(frozen=True)
class _ScratchPlan:
    """What `ClosedLoop._tick_references` reads of a `Plan`, for loading its compiled loop."""

    xs: np.ndarray
    us: np.ndarray
    contact: np.ndarray
    time_s: float
    stage_dt_s: float


@dataclass(frozen=True)
class LoopConfig:
    """Attributes:
        duration_s: simulated time to run.
        physics_dt_s: MuJoCo step (the model file's timestep is overridden by this).
        mpc_rate_hz: MPC ticks per simulated second; its period must be a whole number of steps.
        gains: joint PD gains of the low-level controller.
        torque_limit_nm: actuator saturation.
        fall_height_m: a base below this height above the ground under it is a fall.
        fall_tilt_rad: roll or pitch beyond this is a fall.
        pushes: external pushes on the base.
        initial_keyframe: MuJoCo keyframe the run starts from.
        initial_joint_noise_rad: std of a seeded perturbation of the initial joint angles.
        seed: seeds every random choice of the run.
        compiled_low_level: run the joint controller's compiled path: the whole tick in one
            compiled call (see `compiled_physics_tick`) or the law's compiled per-step path
            (`LowLevelController.prepare_tick`/`apply_step`, bit for bit `apply`); False runs the
            NumPy reference (`apply`) at every step, kept for side-by-side benchmarks
            (`quadmpc bench loop`).
        compiled_physics_tick: with `compiled_low_level`, run a tick's physics steps and the law
            in one compiled call to MuJoCo's C functions (`sim.physics_tick`), unless a physics
            hook (a push) needs Python between the steps or the C functions cannot be called
            here; its torques equal the reference's to rounding (its J'f products are plain
            sums, not BLAS). False: the per-step path. Chosen when the loop is built (a physics
            hook added to `physics_hooks` later is not seen), and left for the per-step path
            if MuJoCo's arena use passes `COMPILED_TICK_ARENA_SHARE`.
    """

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
    compiled_low_level: bool = True
    compiled_physics_tick: bool = True

    def __post_init__(self) -> None:
        for name in ("duration_s", "physics_dt_s", "mpc_rate_hz", "torque_limit_nm",
                     "fall_height_m", "fall_tilt_rad"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise SimConfigError(f"{name} must be a finite number > 0, got {value!r}",
                                     fields=(name,))
        ratio = 1.0 / (self.mpc_rate_hz * self.physics_dt_s)
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise SimConfigError(
                f"the MPC period 1/{self.mpc_rate_hz} Hz = {1 / self.mpc_rate_hz:.6g} s must be a whole "
                f"number of physics steps of {self.physics_dt_s} s (ratio {ratio:.6g})",
                fields=("mpc_rate_hz", "physics_dt_s"))
        if self.duration_s * self.mpc_rate_hz < 1.0 - 1e-9:
            raise SimConfigError(
                f"duration_s = {self.duration_s} s is shorter than one MPC tick "
                f"(1/{self.mpc_rate_hz} Hz = {1 / self.mpc_rate_hz:.6g} s)",
                fields=("duration_s", "mpc_rate_hz"))
        noise = self.initial_joint_noise_rad
        if not (isinstance(noise, numbers.Real) and math.isfinite(noise) and noise >= 0):
            raise SimConfigError(f"initial_joint_noise_rad must be a finite number >= 0, got {noise!r}",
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


# A foot counts as slipping only after this many ticks in contact: touchdown transients (the
# foot settling, ~40-60 ms, with or without a friction cone in the QP) are not slip.
SLIP_SETTLE_TICKS = 3


@dataclass(frozen=True)
class TickRecord:
    """What the loop measured at one MPC tick (velocities averaged over the previous tick).

    The loop hands it to the tick hooks and `step()` returns it; the run keeps only its scalars
    (`LoopOutcome.series`), so a caller who wants the records keeps them itself.
    """

    tick: int
    time_s: float
    command: VelocityCommand
    base_pos_world_m: np.ndarray
    base_vel_world_mps: np.ndarray  # mean over the previous tick's physics steps
    yaw_rate_radps: float  # same averaging, world z
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    foot_pos_world_m: np.ndarray
    contact_measured: np.ndarray
    contact_forces_world_n: np.ndarray
    foot_slip_speed_mps: np.ndarray  # (4,) at the contact point; NaN unless the foot has been in
    # contact for more than SLIP_SETTLE_TICKS ticks (a foot settling after touchdown is not slip)
    plan: Plan
    wall_times_s: dict[str, float]
    extras: dict[str, float] = field(default_factory=dict)  # hooks add per-tick metrics here


# MuJoCo's warnings whose check resets the state (mj_checkPos, mj_checkVel, mj_checkAcc).
# The compiled physics tick runs while MuJoCo's arena high-water mark stays below this share of
# the arena: an mju_error (the arena full) inside compiled code ends the process, where through
# the bindings it is an exception the run survives with its outputs closed.
COMPILED_TICK_ARENA_SHARE = 0.5
STATE_RESET_WARNINGS: tuple[mujoco.mjtWarning, ...] = (
    mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC)


def simulator_warnings(data: mujoco.MjData) -> dict[str, int]:
    """MuJoCo's non-zero warning counters ("mjWARN_BADQACC" -> count) since the last reset."""
    numbers = data.warning.number
    return {name: int(numbers[int(w)]) for name, w in mujoco.mjtWarning.__members__.items()
            if name.startswith("mjWARN_") and numbers[int(w)]}


@dataclass
class LoopOutcome:
    """How a run ended, and its per-tick scalars (`series`, see `sim.metrics.TickSeries`)."""

    series: TickSeries = field(default_factory=TickSeries)
    fell: bool = False
    fall_time_s: float | None = None
    status: str = "running"  # finished | fell | simulation_unstable | interrupted | terminated | exception: ...
    simulation_unstable: bool = False
    unstable_time_s: float | None = None  # the last good step before MuJoCo reset the state
    simulator_warnings: dict[str, int] = field(default_factory=dict)
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    physics_wall_time_s: float = 0.0
    hook_wall_time_s: float = 0.0

    @property
    def ticks(self) -> int:
        """MPC ticks run."""
        return len(self.series)


class ClosedLoop:
    """dm_control-shaped loop: `reset(seed)`, then `step()` one MPC tick at a time, or `run()`
    to the end; tick hooks observe every tick and the end, physics hooks act on every step.

    Args:
        robot: the loaded robot.
        controller: the MPC controller.
        state_from_mujoco: (robot, qpos, qvel, yaw_hint, euler_zyx) -> the controller's state x
            (`mpc.centroidal_state.state_from_mujoco`; euler_zyx: the quaternion's angles, which
            the loop has already computed).
        config: loop settings; its pushes become a `PushDisturbance` physics hook.
        command_profile: the velocity command over time.
        hooks: tick hooks (recording, progress, shadow solves, capture).
        physics_hooks: hooks acting before every physics step, after the pushes.
        scene: the robot in its terrain (`sim.terrain.build_scene`); None: the robot file's own
            model and floor. A fall is judged on the base height above its true ground.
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
        self._base_body = self.model.jnt_bodyid[0]
        self.physics_hooks: list[PhysicsHook] = (
            [PushDisturbance(config.pushes, self._base_body)] if config.pushes else [])
        self.physics_hooks += list(physics_hooks)
        self.low_level = LowLevelController(robot, self.model, config.gains, config.torque_limit_nm)
        self._reset_warnings = np.asarray([int(w) for w in STATE_RESET_WARNINGS], dtype=np.int64)
        # the whole tick's physics in one compiled call where MuJoCo's C functions can be
        # called and no physics hook needs Python between the steps (sim.physics_tick)
        self._compiled_tick = (config.compiled_low_level and config.compiled_physics_tick
                               and not self.physics_hooks and compiled_tick_available())
        if self._compiled_tick:  # before the run, not in its first tick
            load_compiled_tick(self.model, self.low_level, self._base_body, self._reset_warnings)
        elif config.compiled_low_level:
            self.low_level.load_compiled()
        self._foot_body_ids = foot_body_ids(self.model, robot.foot_site_ids)
        self._load_compiled_helpers()
        self._yaw_unwrapped = 0.0
        self._tick = 0
        self._vel_sum, self._yaw_rate_sum, self._n_sum = np.zeros(3), 0.0, 0
        self._t_wall0 = 0.0
        self._ended = False
        self._warning_numbers = self.data.warning.number  # a view: MuJoCo updates it in place
        self._last_good_time_s = 0.0
        self.last_outcome: LoopOutcome | None = None

    def _load_compiled_helpers(self) -> None:
        """Load (or compile) the per-tick references' compiled loop now, on scratch data: numba
        does it at the first call, which would otherwise fall into the loop's first tick."""
        n = 2
        plan = _ScratchPlan(np.zeros((n + 1, ix.N_STATE)), np.zeros((n, ix.N_INPUT)),
                            np.ones((n, ix.N_FEET), dtype=bool), 0.0, 1.0)
        self._tick_references(plan, 0.0, 1)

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
    def _tick_references(self, plan: Plan, t0_s: float, n_steps: int) -> tuple[np.ndarray, ...]:
        """Per physics step of this tick: joint angle and velocity references, planned forces
        and stance flags (angles interpolated between stages, velocities and forces held per
        stage), in one compiled call; `_tick_references_numpy` is the tested reference."""
        xs, us = np.ascontiguousarray(plan.xs, float), np.ascontiguousarray(plan.us, float)
        q_ref = np.empty((n_steps, ix.N_JOINTS))
        qd_ref = np.empty((n_steps, ix.N_JOINTS))
        forces = np.empty((n_steps, ix.N_FEET, 3))
        stance = np.empty((n_steps, ix.N_FEET), dtype=bool)
        _step_references(float(t0_s), float(self.config.physics_dt_s), float(plan.time_s),
                         float(plan.stage_dt_s), xs, us, np.ascontiguousarray(plan.contact, bool),
                         ix.JOINTS.start, ix.JOINT_VEL.start, ix.FORCES.start, q_ref, qd_ref,
                         forces, stance)
        return q_ref, qd_ref, forces, stance

    def _tick_references_numpy(self, plan: Plan, t0_s: float, n_steps: int
                               ) -> tuple[np.ndarray, ...]:
        """`_tick_references` in NumPy, vectorised over the tick's steps."""
        times = t0_s + np.arange(n_steps) * self.config.physics_dt_s
        rel = (times - plan.time_s) / plan.stage_dt_s
        k = np.clip(np.floor(rel).astype(int), 0, len(plan.us) - 1)
        frac = np.clip(rel - k, 0.0, 1.0)[:, None]
        q_ref = (1.0 - frac) * plan.xs[k][:, ix.JOINTS] + frac * plan.xs[k + 1][:, ix.JOINTS]
        qd_ref = plan.us[k][:, ix.JOINT_VEL]
        forces = plan.us[k][:, ix.FORCES].reshape(n_steps, ix.N_FEET, 3)
        return q_ref, qd_ref, forces, plan.contact[k]

    def _physics_steps(self, refs: tuple[np.ndarray, ...], compiled_law: bool) -> PhysicsTick:
        """The tick's physics stepped from Python (physics hooks run between the law and
        `mj_step2`), with the law's compiled per-step path or, without `compiled_law`, the NumPy
        reference; what `run_physics_tick` reports, the same way."""
        d, m = self.data, self.model
        q_ref, qd_ref, forces, stance = refs
        # views into MjData, updated in place by every step
        qvel, base_rot_z, numbers = d.qvel, d.xmat[self._base_body, 6:9], self._warning_numbers
        vel_sum, yaw_rate_sum, last_good_time_s = np.zeros(3), 0.0, float(d.time)
        for step in range(self.config.steps_per_tick):
            mujoco.mj_step1(m, d)
            if compiled_law:
                self.low_level.apply_step(d, step)
            else:
                self.low_level.apply(d, q_ref[step], qd_ref[step], forces[step], stance[step])
            for hook in self.physics_hooks:
                hook.before_physics_step(m, d)
            mujoco.mj_step2(m, d)
            if numbers[self._reset_warnings].any():  # MuJoCo found the state unstable, reset it
                return PhysicsTick(step, True, vel_sum, yaw_rate_sum, last_good_time_s)
            last_good_time_s = float(d.time)
            vel_sum += qvel[0:3]
            # world yaw rate = third row of R times omega_body (R from the step's kinematics,
            # computed by mj_step1 at the start of the step)
            yaw_rate_sum += float(base_rot_z @ qvel[3:6])
        return PhysicsTick(self.config.steps_per_tick, False, vel_sum, yaw_rate_sum,
                           last_good_time_s)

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
        record = TickRecord(
            tick=self._tick, time_s=float(d.time), command=command,
            base_pos_world_m=d.qpos[0:3].copy(), base_vel_world_mps=vel_mean,
            yaw_rate_radps=yaw_rate_mean, roll_rad=roll, pitch_rad=pitch,
            yaw_rad=self._yaw_unwrapped, foot_pos_world_m=foot_pos,
            contact_measured=in_contact, contact_forces_world_n=forces, foot_slip_speed_mps=slip,
            plan=plan,
            wall_times_s={"measure": t_ctrl - t_meas, **plan.timings_s},
        )
        if self._compiled_tick and d.maxuse_arena > COMPILED_TICK_ARENA_SHARE * self.model.narena:
            # MuJoCo's out-of-memory error cannot become a Python exception inside compiled code
            # (its default handler ends the process): step through the bindings from here on
            self._compiled_tick = False
        refs = self._tick_references(plan, float(d.time), cfg.steps_per_tick)
        compiled = cfg.compiled_low_level
        if compiled:
            self.low_level.prepare_tick(*refs)
        else:
            self.low_level.check_references(*refs)
        physics = (run_physics_tick(self.model, d, self.low_level, cfg.steps_per_tick,
                                    self._base_body, self._reset_warnings)
                   if self._compiled_tick else self._physics_steps(refs, compiled))
        if physics.healthy_steps:
            self._last_good_time_s = physics.last_good_time_s
        if physics.unstable:
            outcome.simulation_unstable, outcome.status = True, "simulation_unstable"
            outcome.unstable_time_s = self._last_good_time_s
        self._vel_sum, self._yaw_rate_sum, self._n_sum = (
            physics.base_vel_sum_world_mps, physics.yaw_rate_sum_radps, physics.healthy_steps)
        t_hooks = time.perf_counter()
        record.wall_times_s["simulate"] = t_hooks - t_phys
        outcome.physics_wall_time_s += t_hooks - t_phys
        # a stop signal (Ctrl-C, SIGTERM, SIGHUP) lands between ticks, not inside this one: the
        # summary then counts exactly the ticks the hooks (the recording among them) saw
        with signals_deferred():
            try:
                for hook in self.hooks:
                    hook.on_tick(self, record)
            finally:  # the tick happened even if a hook failed: it counts in the summary
                record.wall_times_s["log"] = time.perf_counter() - t_hooks
                outcome.hook_wall_time_s += record.wall_times_s["log"]
                outcome.series.append(record)
                self._tick += 1
        return record

    def finish(self, status: str | None = None) -> LoopOutcome:
        """End the run: set its status (default: "finished", "fell" or "simulation_unstable"),
        fill the times and let every tick hook close its outputs. Idempotent.

        Every hook's `on_end` runs even when an earlier one raises; the first error is raised
        after all of them.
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
                hook.on_end(self, outcome)
            except BaseException as exc:  # noqa: BLE001 - re-raised below, after every hook
                first_error = first_error or exc
        if first_error is not None:
            raise first_error
        return outcome

    def run(self) -> LoopOutcome:
        """`step()` to the configured duration, a fall or an unstable simulation, then `finish()`.

        A controller exception ends the run with status "exception: ..." after the hooks have
        closed their outputs, then propagates; Ctrl-C ends it with status "interrupted", SIGTERM
        or SIGHUP (as `RunTerminated`, see `experiments.signals`) with "terminated".
        """
        if self.last_outcome is None or self._ended:
            self.reset()
        status = None
        try:
            while self.step() is not None:
                pass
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
