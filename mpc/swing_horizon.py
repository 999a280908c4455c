"""The horizon's swing segments and their velocity references, one compiled call each (numba).

Every tick the controller works out, for each stage and foot, which swing the stage is in (a long
horizon holds several swings of a foot: footholds repeat one commanded stride per later cycle),
where that swing lifts off and lands, its progress, and then the swing profile's velocity plus a
bounded position feedback. In NumPy that is some forty operations on (N, 4) arrays, each costing
more in call overhead than in arithmetic. The compiled loops do the same operations in the same
order, so they give the NumPy versions' values bit for bit; the NumPy versions (`*_numpy`) stay as
the reference the tests compare against. The one operation numba would round differently, NumPy's
own `s ** 3`, is computed by NumPy and passed in.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mpc import swing as swing_module
from mpc.numba_rules import maximum, minimum
from mpc.swing import SwingConfig, swing_reference


def swing_segments_numpy(stage_times_s: np.ndarray, contact: np.ndarray, time_s: float,
                         start_time_s: float, period_s: float, duty_factor: float,
                         phase_offsets: np.ndarray, footholds_world_m: np.ndarray,
                         liftoff_world_m: np.ndarray, stride_world_m: np.ndarray
                         ) -> tuple[np.ndarray, ...]:
    """(progress (N, 4), swinging (N, 4), later (N, 4), lift-off (N, 4, 3), touchdown (N, 4, 3)).

    `later` counts the cycles between a stage's swing and the current or next one (0 for it);
    swing c cycles on lifts off from the foothold of swing c - 1, and lands a stride further on
    than the one before. Heights are the footholds' and lift-offs' (the caller puts later swings'
    points onto the ground)."""
    offsets = np.asarray(phase_offsets, dtype=float)
    t0 = max(time_s, start_time_s)
    cycle_now = np.floor((t0 - start_time_s) / period_s + offsets)
    total = (np.asarray(stage_times_s)[:, None] - start_time_s) / period_s + offsets
    cycle = np.floor(total)
    progress = (total - cycle - duty_factor) / (1.0 - duty_factor)
    swinging = ~contact & (np.asarray(stage_times_s) >= start_time_s)[:, None]
    later = np.maximum(cycle - cycle_now[None, :], 0.0)[..., None]
    p_lo = np.where(later > 0, footholds_world_m[None] + (later - 1.0) * stride_world_m,
                    liftoff_world_m[None])
    p_td = footholds_world_m[None] + later * stride_world_m
    return progress, swinging, later[..., 0], p_lo, p_td


@numba.njit(cache=True, error_model="numpy")  # x / 0 is inf, as in NumPy
def _swing_segments(stage_times_s, contact, time_s, start_time_s, period_s, duty_factor,
                    offsets, footholds, liftoff, stride, progress, swinging, later, p_lo, p_td):
    n_stages, n_feet = contact.shape
    t0 = max(time_s, start_time_s)
    for f in range(n_feet):
        cycle_now = np.floor((t0 - start_time_s) / period_s + offsets[f])
        for k in range(n_stages):
            total = (stage_times_s[k] - start_time_s) / period_s + offsets[f]
            cycle = np.floor(total)
            progress[k, f] = (total - cycle - duty_factor) / (1.0 - duty_factor)
            swinging[k, f] = (not contact[k, f]) and stage_times_s[k] >= start_time_s
            n_later = maximum(cycle - cycle_now, 0.0)
            later[k, f] = n_later
            for a in range(3):
                if n_later > 0:
                    p_lo[k, f, a] = footholds[f, a] + (n_later - 1.0) * stride[a]
                else:
                    p_lo[k, f, a] = liftoff[f, a]
                p_td[k, f, a] = footholds[f, a] + n_later * stride[a]


def swing_segments(stage_times_s: np.ndarray, contact: np.ndarray, time_s: float,
                   start_time_s: float, period_s: float, duty_factor: float,
                   phase_offsets: np.ndarray, footholds_world_m: np.ndarray,
                   liftoff_world_m: np.ndarray, stride_world_m: np.ndarray
                   ) -> tuple[np.ndarray, ...]:
    """`swing_segments_numpy`, compiled."""
    contact = np.ascontiguousarray(contact, dtype=np.bool_)
    n_stages, n_feet = contact.shape
    progress, later = np.empty((n_stages, n_feet)), np.empty((n_stages, n_feet))
    swinging = np.empty((n_stages, n_feet), dtype=np.bool_)
    p_lo, p_td = np.empty((n_stages, n_feet, 3)), np.empty((n_stages, n_feet, 3))
    _swing_segments(np.ascontiguousarray(stage_times_s, dtype=float), contact, float(time_s),
                    float(start_time_s), float(period_s), float(duty_factor),
                    np.ascontiguousarray(phase_offsets, dtype=float),
                    np.ascontiguousarray(footholds_world_m, dtype=float),
                    np.ascontiguousarray(liftoff_world_m, dtype=float),
                    np.ascontiguousarray(stride_world_m, dtype=float),
                    progress, swinging, later, p_lo, p_td)
    return progress, swinging, later, p_lo, p_td


def swing_velocity_refs_numpy(progress: np.ndarray, swinging: np.ndarray, p_lo: np.ndarray,
                              p_td: np.ndarray, clearance_m: np.ndarray,
                              foot_pos_lin_world_m: np.ndarray, swing_duration_s: float,
                              config: SwingConfig) -> np.ndarray:
    """(N, 4, 3) foot-velocity references: the swing profile's velocity plus the position
    feedback towards it, bounded in size, on swinging stages; zero elsewhere."""
    pos, vel = swing_reference(progress, swing_duration_s, p_lo, p_td, config, clearance_m)
    # Position feedback corrects drift of the plan's feet, bounded so that a stale
    # linearisation point cannot demand a velocity the legs cannot reach.
    feedback = config.position_gain_per_s * (pos - foot_pos_lin_world_m)
    norm = np.linalg.norm(feedback, axis=-1, keepdims=True)
    feedback *= np.minimum(1.0, config.max_feedback_speed_mps / np.maximum(norm, 1e-12))
    vel_ref = np.zeros(p_lo.shape)
    vel_ref[swinging] = (vel + feedback)[swinging]
    return vel_ref


# the swing profile's own cubic, compiled for one point at a time: the same expressions
_hermite = numba.njit(cache=True, error_model="numpy")(swing_module._hermite)


@numba.njit(cache=True, error_model="numpy")  # x / 0 is inf, as in NumPy
def _swing_velocity_refs(s, s_cubed, swinging, p_lo, p_td, clearance, foot_pos_lin, duration_s,
                         swing_height_m, liftoff_speed_mps, touchdown_speed_mps, gain_per_s,
                         max_feedback_mps, vel_ref):
    n_stages, n_feet = s.shape
    half = 0.5 * duration_s
    pos = np.empty(3)
    vel = np.empty(3)
    for k in range(n_stages):
        for f in range(n_feet):
            if not swinging[k, f]:
                for a in range(3):
                    vel_ref[k, f, a] = 0.0
                continue
            sk, s2, s3 = s[k, f], s[k, f] * s[k, f], s_cubed[k, f]
            smooth = 3 * s2 - 2 * s3
            dsmooth = (6 * sk - 6 * s2) / duration_s
            for a in range(2):
                step = p_td[k, f, a] - p_lo[k, f, a]
                pos[a] = p_lo[k, f, a] + step * smooth
                vel[a] = step * dsmooth
            z0, z1 = p_lo[k, f, 2], p_td[k, f, 2]
            apex = maximum(maximum(z0, z1), clearance[k, f]) + swing_height_m
            if sk < 0.5:
                pos[2], vel[2] = _hermite(sk / 0.5, z0, liftoff_speed_mps, apex, 0.0, half)
            else:
                pos[2], vel[2] = _hermite((sk - 0.5) / 0.5, apex, 0.0, z1,
                                          -touchdown_speed_mps, half)
            fb0 = gain_per_s * (pos[0] - foot_pos_lin[k, f, 0])
            fb1 = gain_per_s * (pos[1] - foot_pos_lin[k, f, 1])
            fb2 = gain_per_s * (pos[2] - foot_pos_lin[k, f, 2])
            norm = math.sqrt(fb0 * fb0 + fb1 * fb1 + fb2 * fb2)
            scale = minimum(1.0, max_feedback_mps / maximum(norm, 1e-12))
            vel_ref[k, f, 0] = vel[0] + fb0 * scale
            vel_ref[k, f, 1] = vel[1] + fb1 * scale
            vel_ref[k, f, 2] = vel[2] + fb2 * scale


def swing_velocity_refs(progress: np.ndarray, swinging: np.ndarray, p_lo: np.ndarray,
                        p_td: np.ndarray, clearance_m: np.ndarray,
                        foot_pos_lin_world_m: np.ndarray, swing_duration_s: float,
                        config: SwingConfig) -> np.ndarray:
    """`swing_velocity_refs_numpy`, compiled."""
    s = np.clip(np.asarray(progress, dtype=float), 0.0, 1.0)
    vel_ref = np.empty(np.shape(p_lo))
    _swing_velocity_refs(s, s**3, np.ascontiguousarray(swinging, dtype=np.bool_),
                         np.ascontiguousarray(p_lo, dtype=float),
                         np.ascontiguousarray(p_td, dtype=float),
                         np.ascontiguousarray(np.broadcast_to(clearance_m, s.shape), dtype=float),
                         np.ascontiguousarray(foot_pos_lin_world_m, dtype=float),
                         float(swing_duration_s), config.swing_height_m, config.liftoff_speed_mps,
                         config.touchdown_speed_mps, config.position_gain_per_s,
                         config.max_feedback_speed_mps, vel_ref)
    return vel_ref
