"""Where the feet go: each tick, the footholds (a heuristic, not an MPC decision: the Raibert step
of `mpc.footstep_loops`, moved off step edges by `mpc.terrain.place_footholds`) and the swing
feet's velocity references over the horizon. A long horizon holds several swings of a foot:
later ones land a commanded stride further on, at the ground's height there.
"""

from __future__ import annotations

import math

import numpy as np

from mpc import centroidal_indices as ix
from mpc.footstep_loops import swing_segments, swing_velocity_refs, touchdown_footholds
from mpc.gait import Gait
from mpc.reference import PoseAnchor, VelocityCommand
from mpc.swing import GRAVITY_MPS2, SwingConfig
from mpc.terrain import (
    HeightQuery,
    TerrainPerception,
    ground_under_base,
    place_footholds,
    swings_onto_ground,
)


class FootstepPlanner:
    """Holds the lift-off positions between ticks; `nominal_foot_offsets_base_m` (4, 2): each
    foot's horizontal offset from the base in the nominal stance, in the base's yaw frame."""

    def __init__(self, gait: Gait, swing: SwingConfig, terrain: TerrainPerception,
                 height_query: HeightQuery, nominal_foot_offsets_base_m: np.ndarray) -> None:
        self.gait, self.swing, self.terrain = gait, swing, terrain
        self.height_query = height_query
        self.nominal_offsets = np.array(nominal_foot_offsets_base_m, dtype=float)
        self._phase_offsets = np.array(gait.phase_offsets, dtype=float)
        self._liftoff_world_m = np.zeros((ix.N_FEET, 3))
        self._was_stance = np.ones(ix.N_FEET, dtype=bool)

    def plan(self, time_s: float, x_measured: np.ndarray, foot_pos_world_m: np.ndarray,
             command: VelocityCommand, anchor: PoseAnchor, stage_times_s: np.ndarray,
             contact: np.ndarray, foot_pos_lin_world_m: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
        """(footholds (4, 3), foot-velocity references (N, 4, 3), zero on stance stages) from the
        measured state and feet, the stages' times (N,) and stance (N, 4), and the feet at the
        linearisation point (N, 4, 3), which the references' position feedback acts on."""
        gait, swing = self.gait, self.swing
        stance_now = gait.in_contact(time_s)
        # a leg that just left the ground lifts from where it was
        just_lifted = self._was_stance & ~stance_now
        self._liftoff_world_m[just_lifted] = foot_pos_world_m[just_lifted]
        self._liftoff_world_m[stance_now] = foot_pos_world_m[stance_now]
        self._was_stance = stance_now.copy()

        touchdown_time_s = time_s + gait.time_to_touchdown_s(time_s)  # current or next swing
        ground_now, _ = ground_under_base(x_measured[ix.BASE_POS][None, :2],
                                          np.array([x_measured[ix.YAW]]), self.nominal_offsets,
                                          self.height_query, self.terrain)
        base_height_m = x_measured[ix.BASE_POS][2] - ground_now[0]
        capture_s = swing.capture_point_gain * math.sqrt(max(base_height_m, 0.0) / GRAVITY_MPS2)
        velocity = x_measured[ix.MOMENTUM_LIN]
        footholds = touchdown_footholds(
            float(anchor.position_xy_m[0]), float(anchor.position_xy_m[1]), anchor.yaw_rad,
            command.vx_mps, command.vy_mps, command.yaw_rate_radps, touchdown_time_s - time_s,
            self.nominal_offsets, float(velocity[0]), float(velocity[1]),
            0.5 * gait.stance_duration_s, capture_s, swing.max_step_m, swing.ground_height_m)
        footholds = place_footholds(footholds[:, :2], self.height_query, swing.ground_height_m,
                                    self.terrain)

        if gait.duty_factor >= 1.0:
            return footholds, np.zeros((len(stage_times_s), ix.N_FEET, 3))
        stride_world = np.array([*command.velocity_world_mps(anchor.yaw_rad), 0.0]) * gait.period_s
        progress, swinging, later, p_lo, p_td = swing_segments(
            stage_times_s, contact, time_s, gait.start_time_s, gait.period_s, gait.duty_factor,
            self._phase_offsets, footholds, self._liftoff_world_m, stride_world)
        # later swings land a stride (or more) further on: their height is the ground's there
        clearance = swings_onto_ground(swinging, later, p_lo, p_td, self.height_query,
                                       swing.ground_height_m, self.terrain)
        vel_ref = swing_velocity_refs(
            progress, swinging, p_lo, p_td, clearance,
            foot_pos_lin_world_m, gait.swing_duration_s, swing.swing_height_m,
            swing.liftoff_speed_mps, swing.touchdown_speed_mps, swing.position_gain_per_s,
            swing.max_feedback_speed_mps)
        return footholds, vel_ref
