"""Quadruped models shared by MuJoCo and Pinocchio: ours (ANYmal-like) and any MJCF with a floating
base and four 3-joint legs (`robots.legs`), the built-ins by name (`robots.registry`)."""

from robots.exceptions import RobotFileError, RobotModelError, RobotModelMismatchError
from robots.loader import FOOT_SITE_NAMES, LEG_NAMES, Robot, load_robot, robot_spec
from robots.registry import BUILTIN_ROBOTS, DEFAULT_MJCF_PATH, DEFAULT_ROBOT, resolve_robot

__all__ = [
    "BUILTIN_ROBOTS",
    "DEFAULT_MJCF_PATH",
    "DEFAULT_ROBOT",
    "FOOT_SITE_NAMES",
    "LEG_NAMES",
    "Robot",
    "RobotFileError",
    "RobotModelError",
    "RobotModelMismatchError",
    "load_robot",
    "resolve_robot",
    "robot_spec",
]
