"""Each foot's heuristic foothold at its next touchdown, in one compiled call (numba).

The reference base pose at each foot's touchdown time (`mpc.reference.base_pose_reference`), the
hip there (the nominal foot offset turned by the pose's yaw), and the Raibert step from it
(`mpc.swing.raibert_footholds`): some twenty NumPy operations on four feet, which the compiled loop
does in the same order with the same libm cos and sin, so its footholds equal the NumPy
composition (`touchdown_footholds_numpy`, the tested reference) bit for bit.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mpc.numba_rules import maximum, minimum
from mpc.reference import VelocityCommand, base_pose_reference
from mpc.swing import GRAVITY_MPS2, SwingConfig, raibert_footholds

YAW_RATE_STRAIGHT_RADPS = 1e-9  # below this |yaw rate| the reference pose moves straight


def touchdown_footholds_numpy(anchor_xy_m: np.ndarray, anchor_yaw_rad: float,
                              command: VelocityCommand, to_touchdown_s: np.ndarray,
                              nominal_offsets_base_m: np.ndarray, velocity_measured_mps: np.ndarray,
                              stance_duration_s: float, base_height_m: float,
                              config: SwingConfig) -> np.ndarray:
    """(4, 3) footholds on flat ground at `config.ground_height_m`, from the pose anchor, the
    time to each foot's touchdown (4,), the nominal foot offsets (4, 2) and the measured
    horizontal velocity (2,)."""
    base_xy, yaw, _ = base_pose_reference(anchor_xy_m, anchor_yaw_rad, command, to_touchdown_s)
    c, s = np.cos(yaw), np.sin(yaw)
    off = nominal_offsets_base_m
    hips = base_xy + np.stack([c * off[:, 0] - s * off[:, 1], s * off[:, 0] + c * off[:, 1]], 1)
    return raibert_footholds(hips, command.velocity_world_mps(yaw).T, velocity_measured_mps,
                             stance_duration_s, base_height_m, config)


@numba.njit(cache=True, error_model="numpy")  # x / 0 is inf, as in NumPy
def _touchdown_footholds(anchor_x, anchor_y, anchor_yaw, vx, vy, w, to_touchdown_s, off, v_meas,
                         half_stance_s, capture, max_step_m, ground_height_m, out):
    straight = abs(w) < YAW_RATE_STRAIGHT_RADPS
    c0, s0 = math.cos(anchor_yaw), math.sin(anchor_yaw)
    for f in range(out.shape[0]):
        t = to_touchdown_s[f]
        yaw = anchor_yaw + w * t
        c1, s1 = math.cos(yaw), math.sin(yaw)
        if straight:  # np.outer(t, [c v0 - s v1, s v0 + c v1]) at the anchor's heading
            dx = t * (c0 * vx - s0 * vy)
            dy = t * (s0 * vx + c0 * vy)
        else:
            dx = (vx * (s1 - s0) + vy * (c1 - c0)) / w
            dy = (-vx * (c1 - c0) + vy * (s1 - s0)) / w
        hip_x = (anchor_x + dx) + (c1 * off[f, 0] - s1 * off[f, 1])
        hip_y = (anchor_y + dy) + (s1 * off[f, 0] + c1 * off[f, 1])
        cmd_x, cmd_y = c1 * vx - s1 * vy, s1 * vx + c1 * vy
        shift_x = half_stance_s * cmd_x + capture * (v_meas[0] - cmd_x)
        shift_y = half_stance_s * cmd_y + capture * (v_meas[1] - cmd_y)
        norm = math.sqrt(shift_x * shift_x + shift_y * shift_y)
        scale = minimum(1.0, max_step_m / maximum(norm, 1e-12))
        out[f, 0] = hip_x + shift_x * scale
        out[f, 1] = hip_y + shift_y * scale
        out[f, 2] = ground_height_m


def touchdown_footholds(anchor_xy_m: np.ndarray, anchor_yaw_rad: float, command: VelocityCommand,
                        to_touchdown_s: np.ndarray, nominal_offsets_base_m: np.ndarray,
                        velocity_measured_mps: np.ndarray, stance_duration_s: float,
                        base_height_m: float, config: SwingConfig) -> np.ndarray:
    """`touchdown_footholds_numpy`, compiled."""
    anchor = np.asarray(anchor_xy_m, dtype=float)
    off = np.ascontiguousarray(nominal_offsets_base_m, dtype=float)
    out = np.empty((off.shape[0], 3))
    capture = config.capture_point_gain * math.sqrt(max(base_height_m, 0.0) / GRAVITY_MPS2)
    _touchdown_footholds(float(anchor[0]), float(anchor[1]), float(anchor_yaw_rad),
                         float(command.vx_mps), float(command.vy_mps),
                         float(command.yaw_rate_radps),
                         np.ascontiguousarray(to_touchdown_s, dtype=float), off,
                         np.ascontiguousarray(velocity_measured_mps, dtype=float)[:2],
                         0.5 * stance_duration_s, capture, float(config.max_step_m),
                         float(config.ground_height_m), out)
    return out
