"""Swing-foot trajectories and Raibert-style footholds.

Footholds are a heuristic, not an MPC decision: the foot lands under its hip's predicted position at
touchdown, shifted by half a stance of commanded motion plus a capture-point correction
sqrt(z/g) (v_measured - v_commanded). The MPC then tracks the swing foot's full 3D velocity
profile (an equality), so the joint-velocity inputs of swing legs follow the heuristic.
Height: two cubic Hermite segments (lift-off to apex, apex to touchdown) with OCS2's lift-off and
touchdown vertical speeds; horizontal: a smooth step 3s^2 - 2s^3 from lift-off to foothold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpc.exceptions import MpcError

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class SwingConfig:
    """Attributes:
        swing_height_m: apex height of the foot above the higher of lift-off and touchdown.
        liftoff_speed_mps: upward foot speed at lift-off (OCS2: 0.2).
        touchdown_speed_mps: downward foot speed at touchdown (OCS2: 0.4).
        position_gain_per_s: foot-position feedback added to the velocity reference.
        max_feedback_speed_mps: bound on the magnitude of that feedback.
        capture_point_gain: multiplies sqrt(z/g) in the foothold correction (0 disables).
        max_step_m: footholds are clipped to this distance from the hip's nominal foothold.
        ground_height_m: height of the foot-sphere centre when touching flat ground.
    """

    swing_height_m: float = 0.08
    liftoff_speed_mps: float = 0.2
    touchdown_speed_mps: float = 0.2
    position_gain_per_s: float = 5.0
    max_feedback_speed_mps: float = 0.3
    capture_point_gain: float = 1.0
    max_step_m: float = 0.25
    ground_height_m: float = 0.03

    def __post_init__(self) -> None:
        for name in ("swing_height_m", "liftoff_speed_mps", "touchdown_speed_mps",
                     "position_gain_per_s", "max_feedback_speed_mps", "capture_point_gain",
                     "max_step_m"):
            if getattr(self, name) < 0:
                raise MpcError(f"SwingConfig.{name} must be >= 0, got {getattr(self, name)}")


def _hermite(tau: np.ndarray, p0, v0, p1, v1, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite position and velocity at tau in [0, 1] over a segment of duration_s."""
    t2, t3 = tau * tau, tau * tau * tau
    pos = ((2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + tau) * duration_s * v0
           + (-2 * t3 + 3 * t2) * p1 + (t3 - t2) * duration_s * v1)
    vel = ((6 * t2 - 6 * tau) * p0 + (3 * t2 - 4 * tau + 1) * duration_s * v0
           + (-6 * t2 + 6 * tau) * p1 + (3 * t2 - 2 * tau) * duration_s * v1) / duration_s
    return pos, vel


def swing_reference(
    progress: np.ndarray,
    swing_duration_s: float,
    liftoff_world_m: np.ndarray,
    touchdown_world_m: np.ndarray,
    config: SwingConfig,
    clearance_m: np.ndarray | float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Foot position and velocity in world along a swing.

    Args:
        progress: swing progress in [0, 1], any shape S.
        swing_duration_s: total swing time.
        liftoff_world_m / touchdown_world_m: (3,) or broadcastable to S + (3,).
        clearance_m: foot-centre height the apex must also clear (terrain between the ends),
            broadcastable to S; the apex is swing_height_m above the highest of the two ends
            and this.
    Returns:
        (position S + (3,), velocity S + (3,)).
    """
    s = np.clip(np.asarray(progress, dtype=float), 0.0, 1.0)
    p0 = np.asarray(liftoff_world_m, dtype=float)
    p1 = np.asarray(touchdown_world_m, dtype=float)
    step = p1[..., :2] - p0[..., :2]
    smooth = 3 * s**2 - 2 * s**3
    dsmooth = (6 * s - 6 * s**2) / swing_duration_s
    xy = p0[..., :2] + step * smooth[..., None]
    vxy = step * dsmooth[..., None]
    apex = np.maximum(p0[..., 2], p1[..., 2])
    if clearance_m is not None:
        apex = np.maximum(apex, clearance_m)
    apex = apex + config.swing_height_m
    half = 0.5 * swing_duration_s
    up_z, up_v = _hermite(s / 0.5, p0[..., 2], config.liftoff_speed_mps, apex, 0.0, half)
    dn_z, dn_v = _hermite((s - 0.5) / 0.5, apex, 0.0, p1[..., 2], -config.touchdown_speed_mps, half)
    rising = s < 0.5
    z = np.where(rising, up_z, dn_z)
    vz = np.where(rising, up_v, dn_v)
    return np.concatenate([xy, z[..., None]], axis=-1), np.concatenate([vxy, vz[..., None]], axis=-1)


def raibert_footholds(
    hip_at_touchdown_world_m: np.ndarray,
    velocity_command_world_mps: np.ndarray,
    velocity_measured_world_mps: np.ndarray,
    stance_duration_s: float,
    base_height_m: float,
    config: SwingConfig,
) -> np.ndarray:
    """Footholds (4, 3) on flat ground from the hips' predicted positions at touchdown (4, 2 or 3).

    The commanded velocity is (2,) for every foot or (4, 2), one per foot (the command at each
    foot's own touchdown heading)."""
    v_cmd = np.asarray(velocity_command_world_mps, dtype=float)[..., :2]
    v_meas = np.asarray(velocity_measured_world_mps, dtype=float)[:2]
    nominal = np.asarray(hip_at_touchdown_world_m, dtype=float)[:, :2]
    shift = 0.5 * stance_duration_s * v_cmd + config.capture_point_gain * np.sqrt(
        max(base_height_m, 0.0) / GRAVITY_MPS2) * (v_meas - v_cmd)
    offset = np.broadcast_to(shift, nominal.shape)
    norm = np.linalg.norm(offset, axis=-1, keepdims=True)
    scale = np.minimum(1.0, config.max_step_m / np.maximum(norm, 1e-12))
    xy = nominal + offset * scale
    z = np.full((xy.shape[0], 1), config.ground_height_m)
    return np.concatenate([xy, z], axis=1)
