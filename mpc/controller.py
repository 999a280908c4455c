"""The MPC controller: each tick, linearise the centroidal model along the previous plan shifted by
one stage, build the fixed-pattern QP, solve it with any registered solver, and return a plan.

Linearisation point: stage k of the previous solution shifted by one stage (the plan's stage dt
equals the MPC period by default; otherwise the shift interpolates in time), with x_lin[0] replaced
by the measured state. First tick: the nominal stance (measured state held, weight shared by the
stance feet, zero joint velocities). A failed solve keeps the previous plan (shifted) and reports
the failure; the loop never sees an exception from the solver.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from mpc import centroidal_indices as ix
from mpc.centroidal_qp import (
    CentroidalQpBuilder,
    CostWeights,
    StageLinearization,
    StagePatterns,
)
from mpc.discretization import discretize
from mpc.exceptions import MpcError
from mpc.gait import Gait, trot
from mpc.reference import PoseAnchor, VelocityCommand, base_pose_reference
from mpc.stage_layout import StageLayout
from mpc.swing import SwingConfig, raibert_footholds, swing_reference
from mpc.warm_start import shifted_dual_warm_start
from qp.problem import QP
from qp.protocol import QPSolver
from qp.result import SolverResult

GRAVITY_MPS2 = 9.81
PATTERN_SAMPLES = 6
MAX_TILT_LIN_RAD = 1.2  # linearisation points stay this far from the ZYX singularity at 90 deg
# Largest deviation of a linearisation state from the measured state, per state entry:
# momentum/m [m/s, m^2/s], base position [m], Euler [rad], joints [rad].
LINEARIZATION_STATE_RANGE = np.array([3.0] * 3 + [1.0] * 3 + [1.0] * 3 + [1.5] * 3 + [1.5] * 12)


UNLIMITED_JOINT_RANGE_RAD = 2.0 * np.pi


def _effective_limit(limit_rad: np.ndarray) -> np.ndarray:
    """Joint limits beyond a full turn (ANYmal's HFE/KFE: +-3 pi) constrain nothing a stride can
    reach: leave them out of the QP (inf), which saves a bound row per stage and joint."""
    limit = np.asarray(limit_rad, dtype=float).copy()
    beyond = np.abs(limit) >= UNLIMITED_JOINT_RANGE_RAD
    limit[beyond] = np.copysign(np.inf, limit[beyond])
    return limit


@dataclass(frozen=True)
class MpcConfig:
    """Attributes:
        horizon: number of stages N.
        stage_dt_s: stage duration.
        friction_coefficient: mu of the friction pyramid.
        max_normal_force_n: f_z upper bound on stance feet.
        max_joint_velocity_radps: |qd| bound (ANYmal C: 7.5 rad/s).
        weights: tracking weights.
        swing: swing trajectory and foothold settings.
        gait: contact schedule.
        nominal_height_m: base height reference.
        nominal_keyframe: keyframe whose joint angles are the joint reference.
    """

    horizon: int = 25
    stage_dt_s: float = 0.02
    friction_coefficient: float = 0.5
    max_normal_force_n: float = 600.0
    max_joint_velocity_radps: float = 7.5
    weights: CostWeights = field(default_factory=CostWeights)
    swing: SwingConfig = field(default_factory=SwingConfig)
    gait: Gait = field(default_factory=trot)
    nominal_height_m: float = 0.5588
    nominal_keyframe: str = "standing"

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise MpcError(f"MpcConfig.horizon must be >= 1, got {self.horizon}")
        for name in ("stage_dt_s", "friction_coefficient", "max_normal_force_n",
                     "max_joint_velocity_radps", "nominal_height_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise MpcError(f"MpcConfig.{name} must be finite and > 0, got {value}")


@dataclass(frozen=True)
class WarmStart:
    """What the controller handed the solver before solving: the stacked plan z (which is also
    the linearisation point of the tick) and, for solvers that ask, the duals."""

    z: np.ndarray
    y_eq: np.ndarray | None = None
    y_ineq: np.ndarray | None = None


@dataclass(frozen=True)
class Plan:
    """One tick's output: the solved trajectory and what it was built from."""

    time_s: float
    stage_dt_s: float
    xs: np.ndarray  # (N+1, 24)
    us: np.ndarray  # (N, 24)
    contact: np.ndarray  # (N, 4) planned stance
    footholds_world_m: np.ndarray  # (4, 3)
    foot_pos_world_m: np.ndarray  # (N, 4, 3) at the linearisation point
    foot_vel_ref_world_mps: np.ndarray  # (N, 4, 3) the foot-velocity equality targets
    result: SolverResult
    qp: QP
    warm_start: WarmStart
    applied_new_solution: bool
    timings_s: dict[str, float]


class MpcController:
    """Holds the solver workspace and the warm-start chain between ticks."""

    def __init__(self, robot, model, config: MpcConfig, solver: QPSolver) -> None:
        self.robot = robot
        self.model = model
        self.config = config
        self.solver = solver
        self.layout = StageLayout(config.horizon)
        self.mass_kg = float(robot.total_mass_kg)
        qpos_nominal = robot.keyframe_qpos(config.nominal_keyframe)
        self.joint_nominal_rad = qpos_nominal[robot.mj_qpos_index].copy()
        self._nominal_foot_offsets_base = self._nominal_foot_offsets(qpos_nominal)
        self.builder = CentroidalQpBuilder(
            layout=self.layout,
            patterns=self._sample_patterns(),
            weights=config.weights,
            stage_dt_s=config.stage_dt_s,
            friction_coefficient=config.friction_coefficient,
            max_normal_force_n=config.max_normal_force_n,
            max_joint_velocity_radps=config.max_joint_velocity_radps,
            joint_lower_rad=_effective_limit(robot.joint_lower_rad),
            joint_upper_rad=_effective_limit(robot.joint_upper_rad),
            joint_velocity_weight=self._joint_velocity_weight(),
        )
        self._set_up = False
        self._prev: Plan | None = None
        self._anchor: PoseAnchor | None = None
        self._liftoff_world_m = np.zeros((ix.N_FEET, 3))
        self._was_stance = np.ones(ix.N_FEET, dtype=bool)
        self.failures = 0
        self.sanitized_stages = 0

    # ---- construction helpers ----------------------------------------------------------------
    def _nominal_state(self, qpos_nominal: np.ndarray) -> np.ndarray:
        x = np.zeros(ix.N_STATE)
        x[ix.BASE_POS] = qpos_nominal[0:3]
        x[ix.JOINTS] = qpos_nominal[self.robot.mj_qpos_index]
        return x

    def _nominal_inputs(self, contact: np.ndarray) -> np.ndarray:
        """(N, 24) inputs of the nominal stance per stage: the weight shared by the stance feet
        (vertical forces), zero joint velocities."""
        contact = np.atleast_2d(contact)
        n_stance = np.maximum(contact.sum(axis=1, keepdims=True), 1)
        u = np.zeros((contact.shape[0], ix.N_INPUT))
        fz = np.where(contact, self.mass_kg * GRAVITY_MPS2 / n_stance, 0.0)  # (N, 4)
        u[:, ix.FORCES.start + 2:ix.FORCES.stop:3] = fz
        return u

    def _nominal_foot_offsets(self, qpos_nominal: np.ndarray) -> np.ndarray:
        x = self._nominal_state(qpos_nominal)
        lin = self.model.evaluate(x, np.zeros(ix.N_INPUT))
        return lin.foot_pos_world_m[:, :2] - x[ix.BASE_POS][:2]

    def _joint_velocity_weight(self) -> np.ndarray:
        """OCS2 weighs foot velocities; map through the nominal leg Jacobians: R_qd = J' W J."""
        x = self._nominal_state(self.robot.keyframe_qpos(self.config.nominal_keyframe))
        lin = self.model.evaluate(x, np.zeros(ix.N_INPUT))
        w = self.config.weights.foot_velocity
        r = np.zeros((ix.N_JOINTS, ix.N_JOINTS))
        for foot in range(ix.N_FEET):
            cols = slice(3 * foot, 3 * foot + 3)
            jac = lin.foot_vel_u[foot][:, ix.JOINT_VEL][:, cols]
            r[cols, cols] = w * jac.T @ jac
        return r

    def _sample_patterns(self) -> StagePatterns:
        """Structural non-zeros: union over random states of the evaluated blocks (and the identity)."""
        rng = np.random.default_rng(12345)
        x0 = self._nominal_state(self.robot.keyframe_qpos(self.config.nominal_keyframe))
        masks = [np.eye(ix.N_STATE, dtype=bool), np.zeros((ix.N_STATE, ix.N_INPUT), bool),
                 np.zeros((12, ix.N_STATE), bool), np.zeros((12, ix.N_INPUT), bool)]
        for _ in range(PATTERN_SAMPLES):
            x = x0 + rng.normal(scale=0.3, size=ix.N_STATE)
            u = rng.normal(scale=50.0, size=ix.N_INPUT)
            lin = self.model.evaluate(x, u)
            disc = discretize(lin, x, u, self.config.stage_dt_s)
            a, b = disc.a_d, disc.b_d
            for mask, val in zip(masks, (a, b, lin.foot_vel_x.reshape(12, -1),
                                         lin.foot_vel_u.reshape(12, -1))):
                mask |= val != 0.0
        return StagePatterns(*masks)

    # ---- per tick -------------------------------------------------------------------------------
    def _linearization_point(self, time_s: float, x_measured: np.ndarray, contact: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
        """The previous plan re-sampled at this tick's stage times (a one-stage shift when the MPC
        period equals the stage dt), states linearly interpolated, inputs held; x_lin[0] measured."""
        n, dt = self.config.horizon, self.config.stage_dt_s
        if self._prev is None:
            xs = np.tile(x_measured, (n + 1, 1))
            us = self._nominal_inputs(contact)
            return xs, us
        prev = self._prev
        rel = (time_s - prev.time_s) / prev.stage_dt_s + np.arange(n + 1) * dt / prev.stage_dt_s
        rel = np.clip(rel, 0.0, len(prev.us))
        k = np.minimum(np.floor(rel).astype(int), len(prev.us) - 1)
        frac = (rel - k)[:, None]
        xs = (1.0 - frac) * prev.xs[k] + frac * prev.xs[k + 1]
        us = prev.us[np.minimum(np.round(rel[:-1]).astype(int), len(prev.us) - 1)]
        xs[0] = x_measured
        return self._sanitize(xs, us, x_measured, contact)

    def _sanitize(self, xs: np.ndarray, us: np.ndarray, x_measured: np.ndarray,
                  contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """An approximate solver may return a wild plan; linearise only inside the model's domain:
        non-finite stages fall back to the nominal stance, pitch and roll are kept off the ZYX
        singularity, states within a bounded distance of the measurement."""
        bad = ~(np.all(np.isfinite(xs[:-1]), axis=1) & np.all(np.isfinite(us), axis=1))
        bad = np.append(bad, not np.all(np.isfinite(xs[-1])))
        if np.any(bad):
            self.sanitized_stages += int(np.sum(bad))
            xs[bad] = x_measured
            nominal_u = self._nominal_inputs(contact)
            us[bad[:-1]] = nominal_u[bad[:-1]]
        lo = x_measured - LINEARIZATION_STATE_RANGE
        hi = x_measured + LINEARIZATION_STATE_RANGE
        xs[:] = np.clip(xs, lo, hi)
        xs[:, [ix.PITCH, ix.ROLL]] = np.clip(xs[:, [ix.PITCH, ix.ROLL]], -MAX_TILT_LIN_RAD,
                                             MAX_TILT_LIN_RAD)
        us[:, ix.FORCES] = np.clip(us[:, ix.FORCES], -self.config.max_normal_force_n,
                                   self.config.max_normal_force_n)
        return xs, us

    def _footholds_and_swing_refs(self, time_s, x_measured, foot_pos_meas, command, stage_times,
                                  contact, foot_pos_lin, anchor) -> tuple[np.ndarray, np.ndarray]:
        cfg, gait = self.config, self.config.gait
        n_stages = len(stage_times)
        stance_now = gait.in_contact(time_s)
        # Lift-off positions: a leg that just left the ground lifts from where it was.
        just_lifted = self._was_stance & ~stance_now
        self._liftoff_world_m[just_lifted] = foot_pos_meas[just_lifted]
        self._liftoff_world_m[stance_now] = foot_pos_meas[stance_now]
        self._was_stance = stance_now.copy()

        t_td = time_s + gait.time_to_touchdown_s(time_s)  # (4,) of the current or next swing
        base_xy, yaw, _ = base_pose_reference(anchor.position_xy_m, anchor.yaw_rad, command,
                                              t_td - time_s)
        c, s = np.cos(yaw), np.sin(yaw)
        off = self._nominal_foot_offsets_base
        hips = base_xy + np.stack([c * off[:, 0] - s * off[:, 1], s * off[:, 0] + c * off[:, 1]], 1)
        v_meas = x_measured[ix.MOMENTUM_LIN][:2]
        footholds = np.array([
            raibert_footholds(hips[i:i + 1], command.velocity_world_mps(yaw[i]), v_meas,
                              gait.stance_duration_s, x_measured[ix.BASE_POS][2], cfg.swing)[0]
            for i in range(ix.N_FEET)])

        vel_ref = np.zeros((n_stages, ix.N_FEET, 3))
        if gait.duty_factor >= 1.0:
            return footholds, vel_ref
        offsets = np.asarray(gait.phase_offsets)
        t0 = max(time_s, gait.start_time_s)
        cycle_now = np.floor((t0 - gait.start_time_s) / gait.period_s + offsets)
        step_world = np.array([*command.velocity_world_mps(anchor.yaw_rad), 0.0]) * gait.period_s
        total = (np.asarray(stage_times)[:, None] - gait.start_time_s) / gait.period_s + offsets
        cycle = np.floor(total)
        progress = (total - cycle - gait.duty_factor) / (1.0 - gait.duty_factor)
        swinging = ~contact & (np.asarray(stage_times) >= gait.start_time_s)[:, None]
        # Swing c cycles after the current one (long horizons hold several) lifts off from the
        # foothold of swing c - 1; footholds advance by one commanded stride per cycle.
        later = np.maximum(cycle - cycle_now[None, :], 0.0)[..., None]
        p_lo = np.where(later > 0, footholds[None] + (later - 1.0) * step_world,
                        self._liftoff_world_m[None])
        p_td = footholds[None] + later * step_world
        pos, vel = swing_reference(progress, gait.swing_duration_s, p_lo, p_td, cfg.swing)
        # Position feedback corrects drift of the plan's feet, bounded so that a stale
        # linearisation point cannot demand a velocity the legs cannot reach.
        feedback = cfg.swing.position_gain_per_s * (pos - foot_pos_lin)
        norm = np.linalg.norm(feedback, axis=-1, keepdims=True)
        feedback *= np.minimum(1.0, cfg.swing.max_feedback_speed_mps / np.maximum(norm, 1e-12))
        vel_ref[swinging] = (vel + feedback)[swinging]
        return footholds, vel_ref

    def _reference(self, command: VelocityCommand, anchor: PoseAnchor, rel_times: np.ndarray,
                   contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.config.horizon
        xy, yaw, vel = base_pose_reference(anchor.position_xy_m, anchor.yaw_rad, command, rel_times)
        x_ref = np.zeros((n + 1, ix.N_STATE))
        x_ref[:, 0:2] = vel
        x_ref[:, ix.BASE_POS.start:ix.BASE_POS.start + 2] = xy
        x_ref[:, ix.BASE_POS.start + 2] = self.config.nominal_height_m
        x_ref[:, ix.YAW] = yaw
        x_ref[:, ix.JOINTS] = self.joint_nominal_rad
        u_ref = self._nominal_inputs(contact)
        return x_ref, u_ref

    def step(self, time_s: float, x_measured: np.ndarray, foot_pos_world_m: np.ndarray,
             command: VelocityCommand, tick_dt_s: float) -> Plan:
        """Plan from the measured state at `time_s`.

        Args:
            time_s: simulated time.
            x_measured: (24,) centroidal state from the simulator.
            foot_pos_world_m: (4, 3) measured foot-sphere centres.
            command: the velocity command now (held over the horizon).
            tick_dt_s: time since the previous tick (advances the pose anchor).
        """
        cfg, n = self.config, self.config.horizon
        t_start = time.perf_counter()
        if self._anchor is None:
            self._anchor = PoseAnchor(x_measured[ix.BASE_POS][:2].copy(), float(x_measured[ix.YAW]))
        else:
            self._anchor.advance(command, tick_dt_s, x_measured[ix.BASE_POS][:2],
                                 float(x_measured[ix.YAW]))
        rel_times = np.arange(n + 1) * cfg.stage_dt_s
        stage_times = time_s + rel_times[:-1]
        contact = cfg.gait.in_contact(stage_times)
        xs_lin, us_lin = self._linearization_point(time_s, x_measured, contact)

        lins = self.model.evaluate_horizon(xs_lin[:-1], us_lin)
        disc = discretize(lins, xs_lin[:-1], us_lin, cfg.stage_dt_s)
        foot_pos_lin = lins.foot_pos_world_m
        stage_lin = StageLinearization(
            A=disc.a_d, B=disc.b_d, c=disc.c_d, foot_vel=lins.foot_vel_world_mps, foot_vel_x=lins.foot_vel_x,
            foot_vel_u=lins.foot_vel_u, x_lin=xs_lin[:-1], u_lin=us_lin,
        )
        t_lin = time.perf_counter()

        footholds, vel_ref = self._footholds_and_swing_refs(
            time_s, x_measured, foot_pos_world_m, command, stage_times, contact, foot_pos_lin,
            self._anchor)
        x_ref, u_ref = self._reference(command, self._anchor, rel_times, contact)
        qp = self.builder.build(x_measured, stage_lin, contact, vel_ref, x_ref, u_ref,
                                name=f"tick@{time_s:.3f}s")
        t_build = time.perf_counter()

        if not self._set_up:
            self.solver.setup(qp)
            self._set_up = True
        else:
            self.solver.update(qp)
        prev_stages = (0 if self._prev is None else
                       max(int(round((time_s - self._prev.time_s) / cfg.stage_dt_s)), 0))
        duals = shifted_dual_warm_start(self.solver, None if self._prev is None
                                        else self._prev.result, self.layout, prev_stages)
        warm = WarmStart(self.layout.stack(xs_lin, us_lin), **duals)
        self.solver.warm_start(warm.z, **duals)
        result = self.solver.solve()
        t_solve = time.perf_counter()

        applied = result.status.usable and bool(np.all(np.isfinite(result.x)))
        if applied:
            xs, us = self.layout.split(result.x)
        else:
            self.failures += 1
            xs, us = xs_lin, us_lin
        plan = Plan(
            time_s=time_s, stage_dt_s=cfg.stage_dt_s, xs=xs, us=us, contact=contact,
            footholds_world_m=footholds, foot_pos_world_m=foot_pos_lin,
            foot_vel_ref_world_mps=vel_ref, result=result, qp=qp, warm_start=warm,
            applied_new_solution=applied,
            timings_s={"linearize": t_lin - t_start, "build": t_build - t_lin,
                       "solve": t_solve - t_build, "tick": t_solve - t_start},
        )
        self._prev = plan
        return plan
