"""The MPC controller: each tick, linearise along the previous plan re-sampled one stage on (the
nominal stance on the first tick), plan the feet and the tracking reference, have the formulation
build the fixed-pattern QP, solve it and return a plan; a failed solve keeps the previous plan,
shifted. One tick's path: docs/architecture.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mpc import centroidal_indices as ix
from mpc.centroidal_qp import StagePatterns
from mpc.config import MpcConfig
from mpc.footstep_planner import FootstepPlanner
from mpc.formulation import (
    MAX_TILT_LIN_RAD,
    FormulatedQP,
    FormulationContext,
    TickProblem,
    make_formulation,
    nominal_stance_inputs,
)
from mpc.linearization_loops import clip_to_domain, resampled_plan
from mpc.reference import PoseAnchor, VelocityCommand
from mpc.stage_layout import StageLayout
from mpc.terrain import FlatGround, HeightQuery
from mpc.tracking_reference import TrackingReference
from mpc.warm_start import shifted_dual_warm_start
from qp.problem import QP
from qp.protocol import QPSolver
from qp.result import SolverResult

__all__ = ["MpcConfig", "MpcController", "Plan", "WarmStart"]

PATTERN_SAMPLES = 6
# Largest deviation of a linearisation state from the measured state, per state entry:
# momentum/m [m/s, m^2/s], base position [m], Euler [rad], joints [rad].
LINEARIZATION_STATE_RANGE = np.array([3.0] * 3 + [1.0] * 3 + [1.0] * 3 + [1.5] * 3 + [1.5] * 12)
_TILT_COLUMNS = np.array([ix.PITCH, ix.ROLL], dtype=np.int64)
UNLIMITED_JOINT_RANGE_RAD = 2.0 * np.pi


def _effective_limit(limit_rad: np.ndarray) -> np.ndarray:
    """Joint limits beyond a full turn (ANYmal's HFE/KFE: +-3 pi) constrain nothing a stride can
    reach: leave them out of the QP (inf), which saves a bound row per stage and joint."""
    limit = np.asarray(limit_rad, dtype=float).copy()
    beyond = np.abs(limit) >= UNLIMITED_JOINT_RANGE_RAD
    limit[beyond] = np.copysign(np.inf, limit[beyond])
    return limit


@dataclass(frozen=True)
class WarmStart:
    """What the controller handed the solver before solving: the QP's starting point z (the
    formulation's: the stacked linearisation point, or zero in deviation coordinates) and, for
    solvers that ask, the duals."""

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
    foot_vel_ref_world_mps: np.ndarray  # (N, 4, 3) the foot-velocity targets
    x_ref: np.ndarray  # (N+1, 24) the tracking reference of the states
    u_ref: np.ndarray  # (N, 24) and of the inputs
    result: SolverResult
    qp: QP
    warm_start: WarmStart
    applied_new_solution: bool
    linearization: object | None  # the formulation's record of its QP's linearisation, if any
    timings_s: dict[str, float]

    @property
    def formulated(self) -> FormulatedQP:
        """The tick's QP as the formulation built it (for `Formulation.plan`, `feasible_point`)."""
        return FormulatedQP(qp=self.qp, start=self.warm_start.z, contact=self.contact,
                            linearization=self.linearization)


class MpcController:
    """Holds the solver workspace, the formulation and the warm-start chain between ticks.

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
        self.mass_kg = float(robot.total_mass_kg)
        qpos_nominal = robot.keyframe_qpos(config.nominal_keyframe)
        joint_nominal_rad = qpos_nominal[robot.mj_qpos_index].copy()
        nominal_offsets = self._nominal_foot_offsets(qpos_nominal)
        self.formulation = make_formulation(config.formulation, FormulationContext(
            config=config, model=model, patterns=self._sample_patterns(),
            joint_velocity_weight=self._joint_velocity_weight(),
            joint_lower_rad=_effective_limit(robot.joint_lower_rad),
            joint_upper_rad=_effective_limit(robot.joint_upper_rad), mass_kg=self.mass_kg))
        self.footsteps = FootstepPlanner(config.gait, config.swing, config.terrain,
                                         self.height_query, nominal_offsets)
        self.tracking = TrackingReference(config.horizon, config.stage_dt_s,
                                          config.nominal_height_m, joint_nominal_rad,
                                          nominal_offsets, self.height_query, config.terrain,
                                          self.mass_kg)
        self._set_up = False
        self._prev: Plan | None = None
        self._anchor: PoseAnchor | None = None
        self.sanitized_stages = 0

    @property
    def qp_layout(self) -> StageLayout:
        """The QP's stage layout (the formulation's)."""
        return self.formulation.layout

    # ---- construction helpers ----------------------------------------------------------------
    def _nominal_state(self, qpos_nominal: np.ndarray) -> np.ndarray:
        x = np.zeros(ix.N_STATE)
        x[ix.BASE_POS] = qpos_nominal[0:3]
        x[ix.JOINTS] = qpos_nominal[self.robot.mj_qpos_index]
        return x

    def _nominal_foot_offsets(self, qpos_nominal: np.ndarray) -> np.ndarray:
        x = self._nominal_state(qpos_nominal)
        lin = self.model.evaluate(x, np.zeros(ix.N_INPUT), self.config.stage_dt_s)
        return lin.foot_pos_world_m[:, :2] - x[ix.BASE_POS][:2]

    def _joint_velocity_weight(self) -> np.ndarray:
        """OCS2 weighs foot velocities; map through the nominal leg Jacobians: R_qd = J' W J."""
        x = self._nominal_state(self.robot.keyframe_qpos(self.config.nominal_keyframe))
        lin = self.model.evaluate(x, np.zeros(ix.N_INPUT), self.config.stage_dt_s)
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
            lin = self.model.evaluate(x, u, self.config.stage_dt_s)
            a, b = lin.a_d, lin.b_d
            for mask, val in zip(masks, (a, b, lin.foot_vel_x.reshape(12, -1),
                                         lin.foot_vel_u.reshape(12, -1))):
                mask |= val != 0.0
        return StagePatterns(*masks)

    # ---- per tick -------------------------------------------------------------------------------
    def _linearization_point(self, time_s: float, x_measured: np.ndarray, contact: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
        """The previous plan re-sampled at this tick's stage times (a one-stage shift when the MPC
        period equals the stage dt), x_lin[0] measured, kept inside the model's domain."""
        n, dt = self.config.horizon, self.config.stage_dt_s
        if self._prev is None:
            return np.tile(x_measured, (n + 1, 1)), nominal_stance_inputs(contact, self.mass_kg)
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
            nominal_u = nominal_stance_inputs(contact, self.mass_kg)
            us[bad[:-1]] = nominal_u[bad[:-1]]
        clip_to_domain(xs, us, x_measured, LINEARIZATION_STATE_RANGE, _TILT_COLUMNS,
                       MAX_TILT_LIN_RAD, ix.FORCES.start, ix.FORCES.stop,
                       self.config.max_normal_force_n)
        return xs, us

    def step(self, time_s: float, x_measured: np.ndarray, foot_pos_world_m: np.ndarray,
             command: VelocityCommand, tick_dt_s: float) -> Plan:
        """Plan from the measured state x_measured (24,) and foot-sphere centres (4, 3) at `time_s`;
        the command is held over the horizon, `tick_dt_s` (since the previous tick) advances the
        pose anchor."""
        cfg, n = self.config, self.config.horizon
        t_start = time.perf_counter()
        if self._anchor is None:
            self._anchor = PoseAnchor(x_measured[ix.BASE_POS][:2].copy(), float(x_measured[ix.YAW]))
        else:
            self._anchor.advance(command, tick_dt_s, x_measured[ix.BASE_POS][:2],
                                 float(x_measured[ix.YAW]))
        stage_times = time_s + np.arange(n) * cfg.stage_dt_s
        contact = cfg.gait.in_contact(stage_times)
        xs_lin, us_lin = self._linearization_point(time_s, x_measured, contact)

        lins = self.model.evaluate_horizon(xs_lin[:-1], us_lin, cfg.stage_dt_s)
        t_lin = time.perf_counter()

        footholds, vel_ref = self.footsteps.plan(time_s, x_measured, foot_pos_world_m, command,
                                                 self._anchor, stage_times, contact,
                                                 lins.foot_pos_world_m)
        x_ref, u_ref = self.tracking.reference(command, self._anchor, contact)
        formulated = self.formulation.build(TickProblem(
            time_s=time_s, name=f"tick@{time_s:.3f}s", x_measured=x_measured, xs_lin=xs_lin,
            us_lin=us_lin, model=lins, contact=contact,
            foot_vel_ref_world_mps=vel_ref, x_ref=x_ref, u_ref=u_ref))
        t_build = time.perf_counter()

        if not self._set_up:
            self.solver.setup(formulated.qp)
            self._set_up = True
        else:
            self.solver.update(formulated.qp)
        prev_stages = (0 if self._prev is None else
                       max(int(round((time_s - self._prev.time_s) / cfg.stage_dt_s)), 0))
        duals = shifted_dual_warm_start(self.solver, None if self._prev is None
                                        else self._prev.result, self.qp_layout, prev_stages)
        warm = WarmStart(formulated.start, **duals)
        self.solver.warm_start(warm.z, **duals)
        result = self.solver.solve()
        t_solve = time.perf_counter()

        applied = result.status.usable and bool(np.all(np.isfinite(result.x)))
        if applied:
            xs, us = self.formulation.plan(formulated, result.x)
        else:
            xs, us = xs_lin, us_lin
        plan = Plan(
            time_s=time_s, stage_dt_s=cfg.stage_dt_s, xs=xs, us=us, contact=contact,
            footholds_world_m=footholds, foot_pos_world_m=lins.foot_pos_world_m,
            foot_vel_ref_world_mps=vel_ref, x_ref=x_ref, u_ref=u_ref, result=result,
            qp=formulated.qp, warm_start=warm, applied_new_solution=applied,
            linearization=formulated.linearization,
            timings_s={"linearize": t_lin - t_start, "build": t_build - t_lin,
                       "solve": t_solve - t_build, "tick": t_solve - t_start},
        )
        self._prev = plan
        return plan
