"""Velocity commands, command profiles over time, and the tracking reference they give the MPC.

The base pose reference starts from an anchor that integrates the command every tick, so drift
(standing) and lag (walking) are corrected; the anchor is pulled back towards the measured pose
when it runs ahead by more than a bound, so a push does not wind up a large correction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpc.exceptions import MpcError

# Largest command accepted: far beyond what the robot can track (about 1 m/s), small enough that
# the reference a horizon ahead stays an ordinary number.
MAX_COMMAND_SPEED_MPS = 5.0
MAX_COMMAND_YAW_RATE_RADPS = 5.0


@dataclass(frozen=True)
class VelocityCommand:
    """Base velocity in the heading (yaw-only) frame: forward vx, left vy, yaw rate.

    Raises:
        MpcError: a component is not finite or beyond MAX_COMMAND_SPEED_MPS /
            MAX_COMMAND_YAW_RATE_RADPS.
    """

    vx_mps: float = 0.0
    vy_mps: float = 0.0
    yaw_rate_radps: float = 0.0

    def __post_init__(self) -> None:
        for name, limit in (("vx_mps", MAX_COMMAND_SPEED_MPS), ("vy_mps", MAX_COMMAND_SPEED_MPS),
                            ("yaw_rate_radps", MAX_COMMAND_YAW_RATE_RADPS)):
            value = getattr(self, name)
            if not (math.isfinite(value) and abs(value) <= limit):
                raise MpcError(f"velocity command {name} must be finite and within +-{limit}, "
                               f"got {value!r}")

    def as_array(self) -> np.ndarray:
        return np.array([self.vx_mps, self.vy_mps, self.yaw_rate_radps])

    def velocity_world_mps(self, yaw_rad: float) -> np.ndarray:
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        return np.array([c * self.vx_mps - s * self.vy_mps, s * self.vx_mps + c * self.vy_mps])


@dataclass(frozen=True)
class CommandProfile:
    """Piecewise-constant command: segment i holds from start_times_s[i] until the next start.

    A linear ramp of `ramp_s` smooths each change (a step in velocity asks for infinite force).
    """

    start_times_s: tuple[float, ...]
    commands: tuple[VelocityCommand, ...]
    ramp_s: float = 0.5

    def __post_init__(self) -> None:
        if len(self.start_times_s) != len(self.commands) or not self.commands:
            raise MpcError(
                f"CommandProfile needs one start time per command "
                f"({len(self.start_times_s)} times, {len(self.commands)} commands)"
            )
        if not all(math.isfinite(t) for t in self.start_times_s):
            raise MpcError(f"CommandProfile start times must be finite, got {self.start_times_s}")
        if list(self.start_times_s) != sorted(self.start_times_s) or self.start_times_s[0] != 0.0:
            raise MpcError(f"CommandProfile start times must rise from 0.0, got {self.start_times_s}")
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0):
            raise MpcError(f"CommandProfile ramp_s must be finite and >= 0, got {self.ramp_s}")

    @classmethod
    def constant(cls, command: VelocityCommand, ramp_s: float = 0.5) -> CommandProfile:
        return cls((0.0,), (command,), ramp_s)

    def at(self, time_s: float) -> VelocityCommand:
        values = np.zeros(3)
        previous = np.zeros(3)
        for start, cmd in zip(self.start_times_s, self.commands):
            if time_s < start:
                break
            target = cmd.as_array()
            weight = 1.0 if self.ramp_s == 0 else min(1.0, (time_s - start) / self.ramp_s)
            values = previous + weight * (target - previous)
            previous = target if weight >= 1.0 else values
        return VelocityCommand(*values)


def parse_command_profile(text: str, ramp_s: float = 0.5) -> CommandProfile:
    """Parse "t:vx,vy,wz;t:vx,vy,wz" (e.g. "0:0.5,0,0;5:0,0,0.5") into a profile."""
    starts, cmds = [], []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        try:
            t_text, v_text = part.split(":")
            vx, vy, wz = (float(v) for v in v_text.split(","))
            starts.append(float(t_text))
        except ValueError as exc:
            raise MpcError(
                f"command profile segment {part!r} is not 't:vx,vy,yaw_rate' (e.g. '5:0.5,0,0')"
            ) from exc
        try:
            cmds.append(VelocityCommand(vx, vy, wz))
        except MpcError as exc:
            raise MpcError(f"command profile segment {part!r}: {exc}") from exc
    return CommandProfile(tuple(starts), tuple(cmds), ramp_s)


@dataclass
class PoseAnchor:
    """The integrated reference pose (x, y, yaw) the MPC's position reference starts from."""

    position_xy_m: np.ndarray
    yaw_rad: float
    max_position_lead_m: float = 0.15
    max_yaw_lead_rad: float = 0.3

    def advance(self, command: VelocityCommand, dt_s: float, measured_xy_m: np.ndarray,
                measured_yaw_rad: float) -> None:
        mid_yaw = self.yaw_rad + 0.5 * command.yaw_rate_radps * dt_s
        self.position_xy_m = self.position_xy_m + command.velocity_world_mps(mid_yaw) * dt_s
        self.yaw_rad += command.yaw_rate_radps * dt_s
        lead = self.position_xy_m - measured_xy_m
        dist = float(np.linalg.norm(lead))
        if dist > self.max_position_lead_m:
            self.position_xy_m = measured_xy_m + lead * (self.max_position_lead_m / dist)
        yaw_lead = self.yaw_rad - measured_yaw_rad
        if abs(yaw_lead) > self.max_yaw_lead_rad:
            self.yaw_rad = measured_yaw_rad + np.sign(yaw_lead) * self.max_yaw_lead_rad


def base_pose_reference(anchor_xy_m: np.ndarray, anchor_yaw_rad: float,
                        command: VelocityCommand, times_s: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference (x, y) (K, 2), yaw (K,) and world velocity (K, 2) at times from the anchor.

    Exact integration of a constant body-frame velocity with constant yaw rate.
    """
    t = np.asarray(times_s, dtype=float)
    w = command.yaw_rate_radps
    yaw = anchor_yaw_rad + w * t
    v = np.array([command.vx_mps, command.vy_mps])
    if abs(w) < 1e-9:
        c, s = np.cos(anchor_yaw_rad), np.sin(anchor_yaw_rad)
        disp = np.outer(t, [c * v[0] - s * v[1], s * v[0] + c * v[1]])
    else:
        s0, c0, s1, c1 = np.sin(anchor_yaw_rad), np.cos(anchor_yaw_rad), np.sin(yaw), np.cos(yaw)
        dx = (v[0] * (s1 - s0) + v[1] * (c1 - c0)) / w
        dy = (-v[0] * (c1 - c0) + v[1] * (s1 - s0)) / w
        disp = np.stack([dx, dy], axis=1)
    vel = np.stack([np.cos(yaw) * v[0] - np.sin(yaw) * v[1],
                    np.sin(yaw) * v[0] + np.cos(yaw) * v[1]], axis=1)
    return np.asarray(anchor_xy_m)[None, :] + disp, yaw, vel
