"""The MPC controller: each tick, linearise the centroidal model along the previous plan shifted by
one stage, build the fixed-pattern QP, solve it with any registered solver, and return a plan.

Two formulations of the QP (`MpcConfig.formulation`):
  * "hard": mpc.centroidal_qp, every constraint as a row or bound (friction pyramid, force and
    joint bounds, foot-velocity equalities); the variables are the plan itself;
  * "chip_native": mpc.chip_native_qp, equality rows only (the class Loihi 2's published solver
    accepts): deviation coordinates around the linearisation point, foot velocities and swing
    forces projected out, soft friction cone and unilateral constraint. The linearisation point
    is the shifted plan ("shooting": the dynamics rows carry its defects) or a rollout of its
    forces through the discrete model from the measured state ("rollout": every defect is zero,
    the right-hand side k = 0 as in the paper's QPs).

Linearisation point: stage k of the previous solution shifted by one stage (the plan's stage dt
equals the MPC period by default; otherwise the shift interpolates in time), with x_lin[0] replaced
by the measured state. First tick: the nominal stance (measured state held, weight shared by the
stance feet, zero joint velocities). A failed solve keeps the previous plan (shifted) and reports
the failure; the loop never sees an exception from the solver.
"""

from __future__ import annotations

import functools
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
from mpc.chip_native_qp import ChipNativeLinearization, ChipNativeQpBuilder, SoftContactSettings
from mpc.discretization import discretize
from mpc.exceptions import MpcError
from mpc.foot_projection import project_joint_velocities
from mpc.gait import Gait, trot
from mpc.linearization_point import clip_to_domain, resampled_plan
from mpc.qp_pattern import check_pattern
from mpc.reference import PoseAnchor, VelocityCommand, base_pose_reference
from mpc.stage_layout import StageLayout
from mpc.swing import SwingConfig
from mpc.swing_horizon import swing_segments, swing_velocity_refs
from mpc.terrain import (
    FlatGround,
    HeightQuery,
    TerrainPerception,
    distinct_rows,
    ground_under_base,
    path_clearance_m,
    place_footholds,
)
from mpc.touchdown_footholds import touchdown_footholds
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
FORMULATIONS = ("hard", "chip_native")
UNLOADED_FRACTION = 0.2  # chip-native: a stance foot below this share of its nominal load
LINEARIZATIONS = ("shooting", "rollout")


def _effective_limit(limit_rad: np.ndarray) -> np.ndarray:
    """Joint limits beyond a full turn (ANYmal's HFE/KFE: +-3 pi) constrain nothing a stride can
    reach: leave them out of the QP (inf), which saves a bound row per stage and joint."""
    limit = np.asarray(limit_rad, dtype=float).copy()
    beyond = np.abs(limit) >= UNLIMITED_JOINT_RANGE_RAD
    limit[beyond] = np.copysign(np.inf, limit[beyond])
    return limit


def _foot_rows(foot_vel: np.ndarray, foot_vel_x: np.ndarray, foot_vel_u: np.ndarray,
               u_bar: np.ndarray, u_lin: np.ndarray, v_ref: np.ndarray) -> dict[str, np.ndarray]:
    """The foot-velocity rows V_x dx + D dqd = v_ref - v_bar - D (qd_bar - qd_lin) in deviation
    coordinates around (x_bar, u_bar), for the chip-native variant that keeps them."""
    n = foot_vel.shape[0]
    D = foot_vel_u.reshape(n, 12, ix.N_INPUT)[:, :, ix.JOINT_VEL]
    dqd = u_bar[:, ix.JOINT_VEL] - u_lin[:, ix.JOINT_VEL]
    rhs = (v_ref - foot_vel).reshape(n, 12) - np.einsum("kij,kj->ki", D, dqd)
    return {"foot_vel_x": foot_vel_x.reshape(n, 12, ix.N_STATE), "foot_vel_qd": D,
            "foot_vel_rhs": rhs}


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
        terrain: how footholds, swings and the base reference read the height query.
        gait: contact schedule.
        nominal_height_m: base height reference.
        nominal_keyframe: keyframe whose joint angles are the joint reference.
        formulation: "hard" or "chip_native" (see the module docstring).
        linearization: chip-native only: "shooting" or "rollout".
        soft_contact: chip-native only: the relaxed-barrier penalties on stance forces.
        project_foot_velocities: chip-native only: eliminate the joint velocities through the
            foot-velocity equalities (True, OCS2's projection) or keep both, the rows as
            equality rows (False; the variant measured in docs/chip-native-formulation.md).
        gather_qp_values: hard formulation: write each tick's equality values into the fixed
            pattern with one gather (True), or the earlier fill that copies the pattern every
            tick (False; the same QP bit for bit, kept for `quadmpc bench loop`'s baseline).
    """

    horizon: int = 25
    stage_dt_s: float = 0.02
    friction_coefficient: float = 0.5
    max_normal_force_n: float = 600.0
    max_joint_velocity_radps: float = 7.5
    weights: CostWeights = field(default_factory=CostWeights)
    swing: SwingConfig = field(default_factory=SwingConfig)
    terrain: TerrainPerception = field(default_factory=TerrainPerception)
    gait: Gait = field(default_factory=trot)
    nominal_height_m: float = 0.5588
    nominal_keyframe: str = "standing"
    formulation: str = "hard"
    linearization: str = "shooting"
    soft_contact: SoftContactSettings = field(default_factory=SoftContactSettings)
    project_foot_velocities: bool = True
    gather_qp_values: bool = True

    def __post_init__(self) -> None:
        if self.formulation not in FORMULATIONS:
            raise MpcError(f"MpcConfig.formulation must be one of {FORMULATIONS}, got "
                           f"{self.formulation!r}")
        if self.linearization not in LINEARIZATIONS:
            raise MpcError(f"MpcConfig.linearization must be one of {LINEARIZATIONS}, got "
                           f"{self.linearization!r}")
        if self.horizon < 1:
            raise MpcError(f"MpcConfig.horizon must be >= 1, got {self.horizon}")
        for name in ("stage_dt_s", "friction_coefficient", "max_normal_force_n",
                     "max_joint_velocity_radps", "nominal_height_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise MpcError(f"MpcConfig.{name} must be finite and > 0, got {value}")


@dataclass(frozen=True)
class WarmStart:
    """What the controller handed the solver before solving: the QP's starting point z (hard
    formulation: the stacked linearisation point; chip-native: zero, the linearisation point in
    deviation coordinates) and, for solvers that ask, the duals."""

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
    x_ref: np.ndarray  # (N+1, 24) the tracking reference of the states
    u_ref: np.ndarray  # (N, 24) and of the inputs
    result: SolverResult
    qp: QP
    warm_start: WarmStart
    applied_new_solution: bool
    linearization: ChipNativeLinearization | None  # the chip-native QP's linearisation point
    timings_s: dict[str, float]


@functools.lru_cache(maxsize=8)
def _reference_samples(n_poses: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """(every pose index, the sampled ones: every `stride`-th and the last), fixed per horizon
    (read only)."""
    k = np.arange(n_poses)
    samples = np.unique(np.append(k[::stride], k[-1]))
    k.flags.writeable = False
    samples.flags.writeable = False
    return k, samples


class MpcController:
    """Holds the solver workspace and the warm-start chain between ticks.

    `height_query` is all the controller knows of the ground (`mpc.terrain`; default: flat z = 0).
    """

    def __init__(self, robot, model, config: MpcConfig, solver: QPSolver,
                 height_query: HeightQuery | None = None) -> None:
        self.robot = robot
        self.height_query: HeightQuery = FlatGround() if height_query is None else height_query
        self.model = model
        self.config = config
        self.solver = solver
        self.layout = StageLayout(config.horizon)  # of the plan (24 inputs per stage)
        chip_native = config.formulation == "chip_native"
        self.qp_layout = self.layout
        if chip_native:
            self.qp_layout = (StageLayout.chip_native(config.horizon)
                              if config.project_foot_velocities
                              else StageLayout.chip_native_with_foot_rows(config.horizon))
        self.mass_kg = float(robot.total_mass_kg)
        qpos_nominal = robot.keyframe_qpos(config.nominal_keyframe)
        self.joint_nominal_rad = qpos_nominal[robot.mj_qpos_index].copy()
        self._nominal_foot_offsets_base = self._nominal_foot_offsets(qpos_nominal)
        patterns = self._sample_patterns()
        self.builder: CentroidalQpBuilder | ChipNativeQpBuilder
        if chip_native:
            self.builder = ChipNativeQpBuilder(
                layout=self.qp_layout, patterns=patterns, weights=config.weights,
                stage_dt_s=config.stage_dt_s, friction_coefficient=config.friction_coefficient,
                max_normal_force_n=config.max_normal_force_n,
                joint_velocity_weight=self._joint_velocity_weight(), soft=config.soft_contact)
        else:
            self.builder = CentroidalQpBuilder(
                layout=self.layout,
                patterns=patterns,
                weights=config.weights,
                stage_dt_s=config.stage_dt_s,
                friction_coefficient=config.friction_coefficient,
                max_normal_force_n=config.max_normal_force_n,
                max_joint_velocity_radps=config.max_joint_velocity_radps,
                joint_lower_rad=_effective_limit(robot.joint_lower_rad),
                joint_upper_rad=_effective_limit(robot.joint_upper_rad),
                joint_velocity_weight=self._joint_velocity_weight(),
                gather_values=config.gather_qp_values,
            )
        self._set_up = False
        self._prev: Plan | None = None
        self._anchor: PoseAnchor | None = None
        self._liftoff_world_m = np.zeros((ix.N_FEET, 3))
        self._was_stance = np.ones(ix.N_FEET, dtype=bool)
        self.failures = 0
        self.sanitized_stages = 0
        self.damped_projection_stages = 0
        self._load_compiled()

    def _load_compiled(self) -> None:
        """Load (or compile) the per-tick compiled helpers now, on scratch arrays of the types a
        tick passes: numba does it at the first call, which would otherwise fall into the loop's
        first ticks (~30 ms in a fresh process)."""
        n, feet = 2, ix.N_FEET
        contact = np.ones((n, feet), dtype=bool)
        points = np.zeros((n, feet, 3))
        swing_segments(np.zeros(n), contact, 0.0, 0.0, 1.0, 0.5, np.zeros(feet),
                       np.zeros((feet, 3)), np.zeros((feet, 3)), np.zeros(3))
        swing_velocity_refs(np.zeros((n, feet)), contact, points, points,
                            np.zeros((n, feet)), points, 1.0, self.config.swing)
        touchdown_footholds(np.zeros(2), 0.0, VelocityCommand(0.0, 0.0, 0.0), np.zeros(feet),
                            np.zeros((feet, 2)), np.zeros(2), 1.0, 0.5, self.config.swing)
        xs, us = resampled_plan(0.0, 1.0, np.zeros((n + 1, ix.N_STATE)),
                                np.zeros((n, ix.N_INPUT)), 0.0, n, 1.0)
        clip_to_domain(xs, us, np.zeros(ix.N_STATE), LINEARIZATION_STATE_RANGE,
                       [ix.PITCH, ix.ROLL], MAX_TILT_LIN_RAD, ix.FORCES, 1.0)
        check_pattern("scratch", np.zeros((n, 2, 2)), np.eye(2, dtype=bool))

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
        xs, us = resampled_plan(prev.time_s, prev.stage_dt_s, prev.xs, prev.us, time_s, n, dt)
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
        clip_to_domain(xs, us, x_measured, LINEARIZATION_STATE_RANGE, [ix.PITCH, ix.ROLL],
                       MAX_TILT_LIN_RAD, ix.FORCES, self.config.max_normal_force_n)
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
        off = self._nominal_foot_offsets_base
        ground_now, _ = ground_under_base(x_measured[ix.BASE_POS][None, :2],
                                          np.array([x_measured[ix.YAW]]), off, self.height_query,
                                          cfg.terrain)
        base_height_m = x_measured[ix.BASE_POS][2] - ground_now[0]
        # Raibert steps from the hips under the reference pose at each foot's touchdown
        footholds = touchdown_footholds(anchor.position_xy_m, anchor.yaw_rad, command,
                                        t_td - time_s, off, x_measured[ix.MOMENTUM_LIN][:2],
                                        gait.stance_duration_s, base_height_m, cfg.swing)
        footholds = place_footholds(footholds[:, :2], self.height_query, cfg.swing.ground_height_m,
                                    cfg.terrain)

        vel_ref = np.zeros((n_stages, ix.N_FEET, 3))
        if gait.duty_factor >= 1.0:
            return footholds, vel_ref
        stride_world = np.array([*command.velocity_world_mps(anchor.yaw_rad), 0.0]) * gait.period_s
        progress, swinging, later, p_lo, p_td = swing_segments(
            stage_times, contact, time_s, gait.start_time_s, gait.period_s, gait.duty_factor,
            gait.phase_offsets, footholds, self._liftoff_world_m, stride_world)
        # later swings land a stride (or more) further on: their height is the ground's there
        self._onto_ground(p_td, (later > 0) & swinging)
        self._onto_ground(p_lo, (later > 1) & swinging)
        vel_ref = swing_velocity_refs(progress, swinging, p_lo, p_td,
                                      self._swing_clearance(p_lo, p_td, swinging), foot_pos_lin,
                                      gait.swing_duration_s, cfg.swing)
        return footholds, vel_ref

    def _onto_ground(self, points: np.ndarray, mask: np.ndarray) -> None:
        """Set the height of the masked (..., 3) points to the foot-sphere centre on the ground
        (one query per distinct point)."""
        if not np.any(mask):
            return
        unique, inverse = distinct_rows(points[mask][:, :2])
        h, normal = self.height_query.heights(unique)
        z = h + self.config.swing.ground_height_m / np.maximum(normal[:, 2], 1e-3)
        points[mask, 2] = z[inverse]

    def _swing_clearance(self, p_lo: np.ndarray, p_td: np.ndarray, swinging: np.ndarray
                         ) -> np.ndarray:
        """(N, 4) foot-centre height each swing's apex must clear: the highest ground along its
        path plus the foot radius (queried once per distinct swing)."""
        clearance = np.full(swinging.shape, -np.inf)
        if not np.any(swinging):
            return clearance
        ends = np.concatenate([p_lo[..., :2], p_td[..., :2]], axis=-1)[swinging]  # (S, 4)
        unique, inverse = distinct_rows(ends)
        top = path_clearance_m(unique[:, :2], unique[:, 2:], self.height_query,
                               self.config.terrain.path_samples)
        clearance[swinging] = top[inverse] + self.config.swing.ground_height_m
        return clearance

    def _terrain_reference(self, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground height and pitch under the reference poses, sampled every
        `terrain.reference_stride` stages and interpolated linearly in between."""
        k, samples = _reference_samples(len(yaw), self.config.terrain.reference_stride)
        ground, pitch = ground_under_base(xy[samples], yaw[samples], self._nominal_foot_offsets_base,
                                          self.height_query, self.config.terrain)
        return np.interp(k, samples, ground), np.interp(k, samples, pitch)

    def _reference(self, command: VelocityCommand, anchor: PoseAnchor, rel_times: np.ndarray,
                   contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.config.horizon
        xy, yaw, vel = base_pose_reference(anchor.position_xy_m, anchor.yaw_rad, command, rel_times)
        ground, pitch = self._terrain_reference(xy, yaw)
        x_ref = np.zeros((n + 1, ix.N_STATE))
        x_ref[:, 0:2] = vel
        x_ref[:, ix.BASE_POS.start:ix.BASE_POS.start + 2] = xy
        x_ref[:, ix.BASE_POS.start + 2] = ground + self.config.nominal_height_m
        x_ref[:, ix.YAW] = yaw
        x_ref[:, ix.PITCH] = pitch
        x_ref[:, ix.JOINTS] = self.joint_nominal_rad
        u_ref = self._nominal_inputs(contact)
        return x_ref, u_ref

    def _chip_native_linearization(self, x_measured: np.ndarray, xs_lin: np.ndarray,
                                   us_lin: np.ndarray, lins, disc, vel_ref: np.ndarray,
                                   contact: np.ndarray) -> ChipNativeLinearization:
        """The chip-native QP's linearisation point: swing forces zero, joint velocities that meet
        the foot-velocity references (the projection), and the states either the shifted plan
        ("shooting") or a rollout of the discrete model from the measured state ("rollout")."""
        cfg = self.config
        us = us_lin.copy()
        us[:, ix.FORCES] *= np.repeat(contact, ix.FORCE_DIM, axis=1)
        # A foot the shifted plan never loaded (the repeated last stage after a touchdown)
        # starts from its nominal share of the weight, not from zero.
        nominal = self._nominal_inputs(contact)[:, ix.FORCES].reshape(-1, ix.N_FEET, 3)
        forces = us[:, ix.FORCES].reshape(-1, ix.N_FEET, 3)
        unloaded = contact & (forces[..., 2] < UNLOADED_FRACTION * nominal[..., 2])
        forces[unloaded] = nominal[unloaded]
        us[:, ix.FORCES] = forces.reshape(-1, ix.FORCE_DIM * ix.N_FEET)
        if cfg.linearization == "shooting":
            proj = project_joint_velocities(lins.foot_vel_world_mps, lins.foot_vel_x,
                                            lins.foot_vel_u, us_lin, vel_ref)
            us[:, ix.JOINT_VEL] = proj.qd_bar
            self.damped_projection_stages += int(np.sum(proj.damped))
            return ChipNativeLinearization(x_bar=xs_lin, u_bar=us, u_lin=us_lin, A=disc.a_d,
                                           B=disc.b_d, c=disc.c_d, E=proj.E,
                                           **_foot_rows(lins.foot_vel_world_mps, lins.foot_vel_x,
                                                        lins.foot_vel_u, us, us_lin, vel_ref))
        n = cfg.horizon
        xs = np.empty((n + 1, ix.N_STATE))
        xs[0] = x_measured
        A = np.empty((n, ix.N_STATE, ix.N_STATE))
        B = np.empty((n, ix.N_STATE, ix.N_INPUT))
        c = np.empty((n, ix.N_STATE))
        E = np.empty((n, ix.N_FEET * 3, ix.N_STATE))
        u_lin = us.copy()
        rows = {"foot_vel_x": np.empty((n, 12, ix.N_STATE)), "foot_vel_qd": np.empty((n, 12, 12)),
                "foot_vel_rhs": np.empty((n, 12))}
        for k in range(n):
            lin = self.model.evaluate(xs[k], us[k])
            d = discretize(lin, xs[k], us[k], cfg.stage_dt_s)
            u_lin[k] = us[k]
            proj = project_joint_velocities(lin.foot_vel_world_mps[None], lin.foot_vel_x[None],
                                            lin.foot_vel_u[None], us[k][None], vel_ref[k][None])
            self.damped_projection_stages += int(proj.damped[0])
            us[k, ix.JOINT_VEL] = proj.qd_bar[0]
            A[k], B[k], c[k], E[k] = d.a_d, d.b_d, d.c_d, proj.E[0]
            for key, value in _foot_rows(lin.foot_vel_world_mps[None], lin.foot_vel_x[None],
                                         lin.foot_vel_u[None], us[k][None], u_lin[k][None],
                                         vel_ref[k][None]).items():
                rows[key][k] = value[0]
            xs[k + 1] = A[k] @ xs[k] + B[k] @ us[k] + c[k]
            # keep the next linearisation inside the model's domain (breaks k = 0 there only)
            xs[k + 1, [ix.PITCH, ix.ROLL]] = np.clip(xs[k + 1, [ix.PITCH, ix.ROLL]],
                                                     -MAX_TILT_LIN_RAD, MAX_TILT_LIN_RAD)
        return ChipNativeLinearization(x_bar=xs, u_bar=us, u_lin=u_lin, A=A, B=B, c=c, E=E,
                                       **rows)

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
        t_lin = time.perf_counter()

        footholds, vel_ref = self._footholds_and_swing_refs(
            time_s, x_measured, foot_pos_world_m, command, stage_times, contact, foot_pos_lin,
            self._anchor)
        x_ref, u_ref = self._reference(command, self._anchor, rel_times, contact)
        chip_lin = None
        if isinstance(self.builder, ChipNativeQpBuilder):
            chip_lin = self._chip_native_linearization(x_measured, xs_lin, us_lin, lins, disc,
                                                       vel_ref, contact)
            qp = self.builder.build(x_measured, chip_lin, contact, x_ref, u_ref,
                                    name=f"tick@{time_s:.3f}s")
        else:
            stage_lin = StageLinearization(
                A=disc.a_d, B=disc.b_d, c=disc.c_d, foot_vel=lins.foot_vel_world_mps,
                foot_vel_x=lins.foot_vel_x, foot_vel_u=lins.foot_vel_u, x_lin=xs_lin[:-1],
                u_lin=us_lin)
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
                                        else self._prev.result, self.qp_layout, prev_stages)
        start = (np.zeros(self.qp_layout.n_variables) if chip_lin is not None
                 else self.layout.stack(xs_lin, us_lin))
        warm = WarmStart(start, **duals)
        self.solver.warm_start(warm.z, **duals)
        result = self.solver.solve()
        t_solve = time.perf_counter()

        applied = result.status.usable and bool(np.all(np.isfinite(result.x)))
        if applied and chip_lin is not None:
            xs, us = self.builder.plan(result.x, chip_lin, contact)
        elif applied:
            xs, us = self.layout.split(result.x)
        else:
            self.failures += 1
            xs, us = xs_lin, us_lin
        plan = Plan(
            time_s=time_s, stage_dt_s=cfg.stage_dt_s, xs=xs, us=us, contact=contact,
            footholds_world_m=footholds, foot_pos_world_m=foot_pos_lin,
            foot_vel_ref_world_mps=vel_ref, x_ref=x_ref, u_ref=u_ref, result=result, qp=qp,
            warm_start=warm,
            applied_new_solution=applied, linearization=chip_lin,
            timings_s={"linearize": t_lin - t_start, "build": t_build - t_lin,
                       "solve": t_solve - t_build, "tick": t_solve - t_start},
        )
        self._prev = plan
        return plan
