"""Tick hooks the runs attach to the closed loop: a progress bar and the recorder feed. Like every
tick hook they see the loop through its read-only `sim.hooks.LoopView`."""

from __future__ import annotations

import math

import numpy as np

from mpc import centroidal_indices as ix
from sim.metrics import force_constraint_violations, heading_frame_velocity


class ProgressHook:
    """tqdm bar over ticks, shown on runs longer than a few seconds of wall time."""

    def __init__(self, total_ticks: int, label: str, enabled: bool) -> None:
        self._bar = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=total_ticks, desc=label, unit="tick", delay=2.0, leave=False)

    def on_tick(self, loop, record) -> None:
        if self._bar is not None:
            self._bar.update(1)
            if record.tick % 25 == 0:
                self._bar.set_postfix(t=f"{record.time_s:.1f}s", z=f"{record.base_pos_world_m[2]:.3f}")

    def on_end(self, loop, outcome) -> None:
        if self._bar is not None:
            self._bar.close()


def tick_scalars(record, friction_coefficient: float) -> dict[str, float]:
    """Per-tick time series of the recording (the summary's statistics come from the same
    records through sim.metrics)."""
    r = record.plan.result
    cone, unilateral = force_constraint_violations(record.plan.us[0, ix.FORCES].reshape(ix.N_FEET, 3),
                                                   record.plan.contact[0], friction_coefficient)
    slip = np.where(record.plan.contact[0], record.foot_slip_speed_mps, np.nan)
    vx, vy = heading_frame_velocity(record.base_vel_world_mps[None, :2],
                                    np.array([record.yaw_rad]))[0]
    cmd = record.command
    scalars = {
        "tracking/vx_mps": float(vx),
        "tracking/vy_mps": float(vy),
        "tracking/cmd_vx_mps": record.command.vx_mps,
        "tracking/cmd_vy_mps": record.command.vy_mps,
        "tracking/yaw_rate_radps": record.yaw_rate_radps,
        "tracking/cmd_yaw_rate_radps": record.command.yaw_rate_radps,
        "tracking/speed_error_mps": math.hypot(vx - cmd.vx_mps, vy - cmd.vy_mps),
        "base/height_m": float(record.base_pos_world_m[2]),
        "base/roll_rad": record.roll_rad,
        "base/pitch_rad": record.pitch_rad,
        "solver/solve_time_ms": 1e3 * r.solve_time_s,
        "solver/tick_time_ms": 1e3 * record.plan.timings_s["tick"],
        "solver/iterations": float(r.iterations),
        "solver/primal_residual": float(r.primal_residual),
        "solver/failed": 0.0 if record.plan.applied_new_solution else 1.0,
        "plan/cone_violation_n": cone,
        "plan/unilateral_violation_n": unilateral,
        "contact/slip_speed_max_mps": float(np.nanmax(slip)) if np.any(np.isfinite(slip)) else 0.0,
    }
    if "faithful_to_loihi" in r.extras:  # the emulator labels every solve
        scalars["solver/faithful_to_loihi"] = 1.0 if r.extras["faithful_to_loihi"] else 0.0
        scalars["solver/extensions_used"] = float(len(r.extras.get("extensions_used", ())))
    counters = r.counters  # the emulator's event counts per solve (empty for other solvers)
    for key, name in (("total_messages", "messages"), ("total_synops", "synops")):
        if key in counters:
            scalars[f"solver/{name}"] = float(counters[key])
    scalars.update(record.extras)
    return scalars


class RecorderHook:
    """Feeds a RunRecorder from the loop: robot pose and per-tick metrics and plan.

    A recording that cannot be finished (disk full) does not end the run's bookkeeping: the
    error is kept in `error` for the run to report.
    """

    def __init__(self, recorder, friction_coefficient: float, extra_scalars=None) -> None:
        self.recorder = recorder
        self.friction_coefficient = friction_coefficient
        self.extra_scalars = extra_scalars
        self.error: Exception | None = None

    def on_tick(self, loop, record) -> None:
        plan = record.plan
        scalars = tick_scalars(record, self.friction_coefficient)
        if self.extra_scalars is not None:
            scalars.update(self.extra_scalars(record))
        k0 = 0
        self.recorder.log_tick(
            record.time_s, record.tick, scalars,
            planned_forces_world_n=plan.us[k0, ix.FORCES].reshape(ix.N_FEET, 3),
            measured_forces_world_n=record.contact_forces_world_n,
            foot_pos_world_m=record.foot_pos_world_m,
            contact_planned=plan.contact[k0],
            contact_measured=record.contact_measured,
            planned_base_traj_world_m=plan.xs[:, ix.BASE_POS],
            planned_com_traj_world_m=self._planned_com(loop, plan),
            footholds_world_m=plan.footholds_world_m,
        )
        self.recorder.log_robot(record.time_s, record.tick, loop.body_pos_world_m,
                                loop.body_quat_wxyz)
        if not plan.applied_new_solution:
            self.recorder.log_event(record.time_s, record.tick,
                                    f"solver {plan.result.status.value}: kept the previous plan",
                                    level="warning")

    @staticmethod
    def _planned_com(loop, plan):
        """CoM along the plan's stages (one compiled horizon call, only when recording); None
        when the plan leaves the model's domain (an approximate solver's wild plan)."""
        from mpc.exceptions import MpcError

        try:
            return loop.centroidal_model.evaluate_horizon(plan.xs[:-1], plan.us,
                                                         plan.stage_dt_s).com_world_m
        except MpcError:
            return None

    def on_end(self, loop, outcome) -> None:
        from experiments.exceptions import OutputError

        if outcome.fell:
            self.recorder.log_event(outcome.sim_time_s, outcome.ticks,
                                    f"fell at t = {outcome.fall_time_s:.3f} s", level="error")
        if outcome.simulation_unstable:
            warnings = ", ".join(f"{k} x{v}" for k, v in outcome.simulator_warnings.items())
            self.recorder.log_event(
                outcome.sim_time_s, outcome.ticks,
                f"simulation unstable after t = {outcome.unstable_time_s:.3f} s: MuJoCo reset the "
                f"state ({warnings})", level="error")
        try:
            self.recorder.close(outcome.status)
        except OutputError as exc:
            self.error = exc


