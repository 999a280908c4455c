"""The robot a run uses (a built-in name or an MJCF file) and the configuration fields derived from
it (`mpc.robot_parameters`), for the command line, the scenario files and the suites alike."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.exceptions import ConfigError


@dataclass(frozen=True)
class RobotChoice:
    """A loaded and checked robot's name, its MJCF path and its derived parameters."""

    name: str
    path: Path
    parameters: Any  # mpc.robot_parameters.RobotParameters


def robot_choice(name_or_path: str | Path, option: str = "robot") -> RobotChoice:
    """Load the robot (both libraries, the leg finder, the standing pose) and derive its
    parameters.

    Raises:
        ConfigError: one line naming `option`, the robot and what is wrong with it.
    """
    from mpc.exceptions import MpcError
    from mpc.robot_parameters import derive_parameters
    from robots.exceptions import RobotModelError
    from robots.loader import load_robot

    try:
        robot = load_robot(name_or_path)
        parameters = derive_parameters(robot)
    except (RobotModelError, MpcError) as exc:
        text = " ".join(str(exc).split())
        raise ConfigError(f"{option} {name_or_path}: {text}") from exc
    return RobotChoice(name=robot.name, path=robot.path, parameters=parameters)


def robot_mpc_fields(params: Any) -> dict[str, Any]:
    """The `MpcConfig` fields the robot decides (the gait too, through `params.gait`)."""
    return {"nominal_height_m": params.standing_height_m,
            "max_normal_force_n": params.max_normal_force_n,
            "max_joint_velocity_radps": params.max_joint_velocity_radps,
            "swing": params.swing}


def robot_loop_fields(params: Any) -> dict[str, Any]:
    """The `LoopConfig` fields the robot decides (the PD gains are set with the options)."""
    return {"torque_limit_nm": params.torque_limit_nm, "fall_height_m": params.fall_height_m}


def robot_walk_config(choice: RobotChoice, mpc: dict[str, Any] | None = None,
                      loop: dict[str, Any] | None = None, **walk: Any) -> Any:
    """A `WalkConfig` of the robot's derived defaults (its gait: the trot; its command: its
    scaled speed forward), `mpc` / `loop` fields and `walk` fields on top."""
    from experiments.runs.walk import WalkConfig
    from mpc.config import MpcConfig
    from mpc.reference import CommandProfile, VelocityCommand
    from sim.closed_loop import LoopConfig
    from sim.low_level import JointPdGains

    params = choice.parameters
    mpc_config = MpcConfig(**{"gait": params.gait("trot"), **robot_mpc_fields(params),
                              **(mpc or {})})
    loop_config = LoopConfig(**{"gains": JointPdGains(params.kp_nm_per_rad, params.kd_nms_per_rad),
                                **robot_loop_fields(params), **(loop or {})})
    command = CommandProfile.constant(VelocityCommand(params.speed_mps, 0.0, 0.0))
    return WalkConfig(**{"mpc": mpc_config, "loop": loop_config, "command": command,
                         "robot_path": choice.path, **walk})
