"""Scenarios as data: what the robot is asked to do, on what ground, under what disturbances; a
TOML file (format: docs/suites.md) parsed into its canonical dict, `Scenario.as_dict()`, with
every default filled in (what `quadmpc scenarios show` prints and the configuration hash covers).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.exceptions import ExperimentError

SCENARIO_KEYS = ("name", "description", "robot", "gait", "terrain", "command", "pushes",
                 "duration_s", "initial", "friction", "seeds")
DEFAULT_ROBOT = "anymal_like"
COMMAND_KEYS = ("vx_mps", "vy_mps", "yaw_rate_radps", "profile", "ramp_s")
PUSH_KEYS = ("start_s", "duration_s", "force_n")
INITIAL_KEYS = ("joint_noise_rad",)


# Scenario names and solver labels name folders (cells/SCENARIO/LABEL/seedN): ASCII letters and
# digits first, then also '_', '-' and '.', at most 64 characters (no '/', no '..', no hidden
# folder, nothing a shell or a file system reads specially).
_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
SAFE_NAME_RULE = ("1-64 ASCII letters, digits, '_', '-' or '.', starting with a letter or digit, "
                  "without '..'")


def is_safe_name(name: Any) -> bool:
    """Whether `name` may name a folder of a suite's output (see SAFE_NAME_RULE)."""
    return isinstance(name, str) and _SAFE_NAME.fullmatch(name) is not None and ".." not in name


class ScenarioError(ExperimentError):
    """A scenario or suite file that cannot be used as written (the message names the file and
    the key)."""


def _unknown(where: str, data: dict, allowed: tuple[str, ...]) -> None:
    extra = sorted(set(data) - set(allowed))
    if extra:
        raise ScenarioError(f"{where}: unknown key(s) {extra}; allowed: {sorted(allowed)}")


def _finite(value: int | float) -> bool:
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an integer beyond float64
        return False


def _short(value: Any, limit: int = 60) -> str:
    """repr of a value for an error line, cut to `limit` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _number(where: str, key: str, value: Any, *, positive: bool = False, minimum: float | None = None
            ) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite(value):
        raise ScenarioError(f"{where}: {key} must be a finite number, got {_short(value)}")
    if positive and value <= 0:
        raise ScenarioError(f"{where}: {key} must be > 0, got {_short(value)}")
    if minimum is not None and value < minimum:
        raise ScenarioError(f"{where}: {key} must be >= {minimum}, got {_short(value)}")
    return float(value)


def parse_seeds(where: str, value: Any) -> tuple[int, ...]:
    if (not isinstance(value, list) or not value
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value)):
        raise ScenarioError(f"{where}: seeds must be a non-empty list of integers >= 0, got {_short(value)}")
    if len(set(value)) != len(value):
        raise ScenarioError(f"{where}: seeds repeat: {value!r}")
    return tuple(value)


@dataclass(frozen=True)
class Scenario:
    """One parsed scenario; `data` is its canonical dict (see the module docstring)."""

    name: str
    data: dict[str, Any]

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(self.data["seeds"])

    @property
    def description(self) -> str:
        return self.data["description"]

    def as_dict(self) -> dict[str, Any]:
        import copy

        return copy.deepcopy(self.data)

    def to_toml(self) -> str:
        """The canonical form as TOML (what `quadmpc scenarios show` prints)."""
        d = self.data
        lines = [f"name = {_toml(d['name'])}", f"description = {_toml(d['description'])}",
                 f"robot = {_toml(d['robot'])}", f"duration_s = {_toml(d['duration_s'])}",
                 f"friction = {_toml(d['friction'])}",
                 f"seeds = {_toml(d['seeds'])}", "", "[gait]"]
        lines += [f"{k} = {_toml(v)}" for k, v in d["gait"].items()]
        lines += ["", "[terrain]"] + [f"{k} = {_toml(v)}" for k, v in d["terrain"].items()]
        lines += ["", "[command]"] + [f"{k} = {_toml(v)}" for k, v in d["command"].items()]
        for push in d["pushes"]:
            lines += ["", "[[pushes]]"] + [f"{k} = {_toml(v)}" for k, v in push.items()]
        lines += ["", "[initial]"] + [f"{k} = {_toml(v)}" for k, v in d["initial"].items()]
        return "\n".join(lines) + "\n"


def _toml(value: Any) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _parse_gait(where: str, value: Any) -> dict[str, Any]:
    from mpc.exceptions import MpcError
    from mpc.gait import make_gait

    if isinstance(value, str):
        value = {"name": value}
    if not isinstance(value, dict) or not isinstance(value.get("name"), str):
        raise ScenarioError(f"{where}: gait must be a name or a table with a name, got {_short(value)}")
    overrides = {k: v for k, v in value.items() if k != "name"}
    for k, v in overrides.items():
        _number(where, f"gait.{k}", v)
    try:
        gait = make_gait(value["name"], **overrides)
    except MpcError as exc:
        raise ScenarioError(f"{where}: {exc}") from exc
    if gait.name == "stand":
        return {"name": "stand"}
    return {"name": value["name"], "period_s": gait.period_s, "duty_factor": gait.duty_factor,
            "start_time_s": gait.start_time_s}


def _parse_terrain(where: str, value: Any) -> dict[str, Any]:
    from sim.exceptions import SimError
    from sim.terrain import make_terrain, terrain_params

    value = {"kind": "flat"} if value is None else value
    if not isinstance(value, dict) or not isinstance(value.get("kind"), str):
        raise ScenarioError(f"{where}: terrain must be a table with a kind, got {_short(value)}")
    try:
        terrain = make_terrain(value["kind"], **{k: v for k, v in value.items() if k != "kind"})
    except SimError as exc:
        raise ScenarioError(f"{where}: {exc}") from exc
    return {"kind": terrain.kind, **terrain_params(terrain)}


def _parse_command(where: str, value: Any) -> dict[str, Any]:
    value = {} if value is None else value
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: command must be a table, got {_short(value)}")
    _unknown(f"{where} [command]", value, COMMAND_KEYS)
    ramp = _number(where, "command.ramp_s", value.get("ramp_s", 0.5), minimum=0.0)
    if "profile" in value:
        if any(k in value for k in ("vx_mps", "vy_mps", "yaw_rate_radps")):
            raise ScenarioError(f"{where}: command has both a profile and constant velocities")
        rows = value["profile"]
        if not isinstance(rows, list) or not rows or not all(
                isinstance(r, list) and len(r) == 4 for r in rows):
            raise ScenarioError(f"{where}: command.profile must be rows [start_s, vx_mps, vy_mps, "
                                f"yaw_rate_radps], got {_short(rows)}")
        profile = [[_number(where, "command.profile", v) for v in r] for r in rows]
        starts = [r[0] for r in profile]
        if starts[0] != 0.0 or starts != sorted(starts):
            raise ScenarioError(f"{where}: command.profile start times must rise from 0.0, got {starts}")
    else:
        profile = [[0.0] + [_number(where, f"command.{k}", value.get(k, 0.0))
                            for k in ("vx_mps", "vy_mps", "yaw_rate_radps")]]
    return {"profile": profile, "ramp_s": ramp}


def _parse_pushes(where: str, value: Any) -> list[dict[str, Any]]:
    value = [] if value is None else value
    if not isinstance(value, list):
        raise ScenarioError(f"{where}: pushes must be an array of tables ([[pushes]])")
    out = []
    for i, push in enumerate(value):
        w = f"{where} pushes[{i}]"
        if not isinstance(push, dict):
            raise ScenarioError(f"{w}: must be a table")
        _unknown(w, push, PUSH_KEYS)
        force = push.get("force_n")
        if not isinstance(force, list) or len(force) != 3:
            raise ScenarioError(f"{w}: force_n must be [fx, fy, fz] in N, got {_short(force)}")
        out.append({"start_s": _number(w, "start_s", push.get("start_s"), minimum=0.0),
                    "duration_s": _number(w, "duration_s", push.get("duration_s"), positive=True),
                    "force_n": [_number(w, "force_n", f) for f in force]})
    return out


def parse_scenario(data: dict[str, Any], source: str) -> Scenario:
    """A Scenario from a parsed TOML table; `source` names it in errors.

    Raises:
        ScenarioError: naming the source and the key.
    """
    _unknown(source, data, SCENARIO_KEYS)
    name = data.get("name")
    if not is_safe_name(name):
        raise ScenarioError(f"{source}: name must be {SAFE_NAME_RULE}, got {_short(name)}")
    initial = data.get("initial", {})
    if not isinstance(initial, dict):
        raise ScenarioError(f"{source}: initial must be a table")
    _unknown(f"{source} [initial]", initial, INITIAL_KEYS)
    robot = data.get("robot", DEFAULT_ROBOT)
    if not isinstance(robot, str) or not robot:
        raise ScenarioError(f"{source}: robot must be a built-in robot's name or an MJCF file, "
                            f"got {robot!r}")
    canonical = {
        "name": name,
        "description": str(data.get("description", "")),
        "robot": robot,
        "duration_s": _number(source, "duration_s", data.get("duration_s", 10.0), positive=True),
        "friction": _number(source, "friction", data.get("friction", 0.5), positive=True),
        "seeds": list(parse_seeds(source, data.get("seeds", [0]))),
        "gait": _parse_gait(source, data.get("gait", "trot")),
        "terrain": _parse_terrain(source, data.get("terrain")),
        "command": _parse_command(source, data.get("command")),
        "pushes": _parse_pushes(source, data.get("pushes")),
        "initial": {"joint_noise_rad": _number(source, "initial.joint_noise_rad",
                                               initial.get("joint_noise_rad", 0.0), minimum=0.0)},
    }
    scenario = Scenario(name=name, data=canonical)
    check_runnable(scenario, source)
    return scenario


MAX_TOML_BYTES = 1 << 20  # a scenario or suite file is a few hundred bytes


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """A TOML file's table; ScenarioError naming the file when it cannot be read, is too large,
    is not UTF-8 text or not TOML."""
    path = Path(path)
    try:
        if path.is_dir():
            raise ScenarioError(f"{path}: is a folder, not a {what} file")
        with path.open("rb") as f:
            raw = f.read(MAX_TOML_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read the {what} file: {exc.strerror or exc}") from exc
    if len(raw) > MAX_TOML_BYTES:
        raise ScenarioError(f"{path}: the {what} file is larger than {MAX_TOML_BYTES // 1024} KiB")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not a TOML {what} file (not UTF-8 text: byte "
                            f"{raw[exc.start]:#04x} at offset {exc.start})") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {' '.join(str(exc).split())}") from exc
    except RecursionError as exc:  # deeply nested arrays
        raise ScenarioError(f"{path}: not valid TOML: nested too deeply") from exc


def load_scenario_file(path: Path) -> Scenario:
    return parse_scenario(read_toml(path, "scenario"), str(path))


def check_runnable(scenario: Scenario, where: str, duration_s: float | None = None) -> None:
    """Build what a run of the scenario builds from it (gait, terrain, command, pushes, the
    loop's and the MPC's configurations) without running anything, so that a value the run
    would reject is refused while parsing, with the same check (docs/suites.md), at the
    scenario's written scale (a robot's scaling, and the robot itself, are checked when the
    run loads it). `duration_s`: a suite's override of the scenario's duration.

    Raises:
        ScenarioError: naming `where`, and the override when it is what the run rejects.
    """
    from experiments.exceptions import ExperimentError
    from experiments.limits import check_terrain_memory
    from mpc.exceptions import MpcError
    from sim.exceptions import SimError

    try:
        parts = _run_parts(scenario, seed=0, formulation="hard", duration_s=duration_s)
        check_terrain_memory(parts["terrain"], "terrain")
    except (MpcError, SimError, ExperimentError, ValueError, OverflowError) as exc:
        override = "" if duration_s is None else f" (with the suite's duration_s = {duration_s})"
        raise ScenarioError(f"{where}: scenario {scenario.name!r}{override}: "
                            f"{' '.join(str(exc).split())}") from exc


def _run_parts(scenario: Scenario, *, seed: int, formulation: str, duration_s: float | None,
               horizon: int | None = None, params: Any = None) -> dict[str, Any]:
    """The run's configuration pieces from a scenario; the one place they are built (the run
    and `check_runnable`). Its numbers are written for our robot: with another robot's
    `params` (`mpc.robot_parameters`) the gait period and the commanded speeds keep the Froude
    number, the push forces the fraction of the weight and the step heights and roughness the
    fraction of the leg length (docs/robots.md); without, they are taken as written."""
    from experiments.runs.robot_choice import robot_loop_fields, robot_mpc_fields
    from mpc.controller import MpcConfig
    from mpc.gait import make_gait
    from mpc.reference import CommandProfile, VelocityCommand
    from sim.closed_loop import LoopConfig
    from sim.disturbances import Push
    from sim.low_level import JointPdGains
    from sim.terrain import make_terrain

    d = scenario.data
    gait_params = {k: v for k, v in d["gait"].items() if k != "name"}
    terrain_params = {k: v for k, v in d["terrain"].items() if k != "kind"}
    if params is None:
        gait = make_gait(d["gait"]["name"], **gait_params)
        commands = tuple(VelocityCommand(*r[1:]) for r in d["command"]["profile"])
        forces = [tuple(p["force_n"]) for p in d["pushes"]]
        loop_fields, mpc_fields = {}, {}
    else:
        gait = params.gait(d["gait"]["name"], **gait_params)
        terrain_params = scaled_terrain_params(params, terrain_params)
        commands = tuple(scaled_command(params, *r[1:]) for r in d["command"]["profile"])
        forces = [tuple(params.scaled_force_n(f) for f in p["force_n"]) for p in d["pushes"]]
        loop_fields = {"gains": JointPdGains(params.kp_nm_per_rad, params.kd_nms_per_rad),
                       **robot_loop_fields(params)}
        mpc_fields = robot_mpc_fields(params)
    terrain = None if d["terrain"]["kind"] == "flat" else make_terrain(d["terrain"]["kind"],
                                                                       **terrain_params)
    command = CommandProfile(tuple(r[0] for r in d["command"]["profile"]), commands,
                             d["command"]["ramp_s"])
    pushes = tuple(Push(p["start_s"], p["duration_s"], f) for p, f in zip(d["pushes"], forces))
    loop = LoopConfig(duration_s=d["duration_s"] if duration_s is None else duration_s,
                      pushes=pushes, seed=seed,
                      initial_joint_noise_rad=d["initial"]["joint_noise_rad"], **loop_fields)
    mpc = MpcConfig(gait=gait, friction_coefficient=d["friction"], formulation=formulation,
                    **mpc_fields, **({} if horizon is None else {"horizon": horizon}))
    return {"mpc": mpc, "loop": loop, "command": command, "terrain": terrain}


def walk_config(scenario: Scenario, *, seed: int, solver: str, solver_settings: Any,
                formulation: str, output_dir: Path, record: bool, reference: str,
                duration_s: float | None = None, name: str | None = None,
                horizon: int | None = None):
    """The `WalkConfig` of one run of the scenario, on its robot (`_run_parts`)."""
    from experiments.runs.robot_choice import robot_choice
    from experiments.runs.walk import WalkConfig

    choice = robot_choice(scenario.data.get("robot", DEFAULT_ROBOT),
                          option=f"scenario {scenario.name}: robot")
    parts = _run_parts(scenario, seed=seed, formulation=formulation, duration_s=duration_s,
                       horizon=horizon, params=choice.parameters)
    return WalkConfig(mpc=parts["mpc"], loop=parts["loop"], command=parts["command"], solver=solver,
                      solver_settings=solver_settings, output_dir=Path(output_dir), record=record,
                      progress=False, name=name or scenario.name, reference=reference,
                      terrain=parts["terrain"], robot_path=choice.path)


SCALED_TERRAIN_HEIGHTS = ("step_height_m", "amplitude_m")


def scaled_terrain_params(params: Any, terrain_params: dict[str, Any]) -> dict[str, Any]:
    """Terrain heights (a step, the roughness) as the same fraction of the robot's leg length;
    lengths along the ground and slopes stay as written."""
    return {k: params.scaled_length_m(v) if k in SCALED_TERRAIN_HEIGHTS else v
            for k, v in terrain_params.items()}


def scaled_command(params: Any, vx_mps: float, vy_mps: float, yaw_rate_radps: float):
    """A command written for our robot at the same Froude number on this one (speeds x sqrt
    lambda, the yaw rate / sqrt lambda; exactly the written command on our robot)."""
    from mpc.reference import VelocityCommand

    if params.time_ratio == 1.0:
        return VelocityCommand(vx_mps, vy_mps, yaw_rate_radps)
    return VelocityCommand(params.scaled_speed_mps(vx_mps), params.scaled_speed_mps(vy_mps),
                           yaw_rate_radps / params.time_ratio)
