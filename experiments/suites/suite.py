"""Suites as data: scenarios x solvers x seeds (a TOML file, format: docs/suites.md), each
combination a `Cell` whose configuration hash covers what determines its result, not labels or
the suite's name, so the same cell in two suites is the same cell.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.suites.scenario import (
    DEFAULT_ROBOT,
    Scenario,
    ScenarioError,
    _number,
    _unknown,
    load_scenario_file,
    parse_seeds,
)

SUITE_KEYS = ("name", "description", "scenarios", "robots", "seeds", "duration_s", "reference",
              "reference_every_n_ticks", "cell_timeout_s", "solvers")
SOLVER_KEYS = ("label", "solver", "formulation", "settings")
SOLVER_SETTINGS = {"osqp": ("eps", "max_iter"), "neuro": ("iterations", "precision"),
                   "pipg": ("iterations",), "clarabel": ()}
REFERENCES = ("piqp", "osqp", "clarabel", "none")
HASH_VERSION = "quadmpc-suite-cell-1"
BUILTIN_DIR = Path(__file__).with_name("builtin")


def builtin_scenario_names() -> list[str]:
    return sorted(p.stem for p in (BUILTIN_DIR / "scenarios").glob("*.toml"))


def builtin_suite_names() -> list[str]:
    return sorted(p.stem for p in (BUILTIN_DIR / "suites").glob("*.toml"))


def builtin_scenario(name: str) -> Scenario:
    path = BUILTIN_DIR / "scenarios" / f"{name}.toml"
    if not path.is_file():
        raise ScenarioError(f"no built-in scenario {name!r}; built-in: {builtin_scenario_names()}")
    return load_scenario_file(path)


def builtin_suite_path(name: str) -> Path:
    path = BUILTIN_DIR / "suites" / f"{name}.toml"
    if not path.is_file():
        raise ScenarioError(f"no built-in suite {name!r}; built-in: {builtin_suite_names()}")
    return path


@dataclass(frozen=True)
class SolverSpec:
    """One solver column: registry name, formulation and settings as written in the suite."""

    label: str
    solver: str
    formulation: str
    settings: dict[str, Any]

    def as_dict(self) -> dict[str, Any]:
        return {"label": self.label, "solver": self.solver, "formulation": self.formulation,
                "settings": dict(self.settings)}

    def solver_settings(self) -> Any:
        """The settings dataclass the run uses (the closed-loop defaults, overridden)."""
        from experiments.runs.solver_settings import neuro_settings, osqp_settings

        s = self.settings
        if self.solver == "osqp":
            return osqp_settings(s.get("eps"), s.get("max_iter"), self.formulation)
        if self.solver in ("neuro", "pipg"):
            return neuro_settings(self.solver, precision=s.get("precision", "fixed"),
                                  iterations=s.get("iterations"), formulation=self.formulation)
        return None

    @property
    def iterations_budget(self) -> int | None:
        settings = self.solver_settings()
        return getattr(settings, "iterations", None) if self.solver in ("neuro", "pipg") else None


def parse_solver(data: Any, where: str) -> SolverSpec:
    from mpc.formulation import FORMULATIONS

    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: must be a table")
    _unknown(where, data, SOLVER_KEYS)
    solver = data.get("solver")
    if solver not in SOLVER_SETTINGS:
        raise ScenarioError(f"{where}: solver must be one of {sorted(SOLVER_SETTINGS)}, got {solver!r}")
    formulation = data.get("formulation", "hard")
    if formulation not in FORMULATIONS:
        raise ScenarioError(f"{where}: formulation must be one of {list(FORMULATIONS)}, got "
                            f"{formulation!r}")
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise ScenarioError(f"{where}: settings must be a table")
    _unknown(f"{where} settings", settings, SOLVER_SETTINGS[solver])
    for key, value in settings.items():
        if key == "precision":
            if value not in ("fixed", "float"):
                raise ScenarioError(f"{where}: settings.precision must be 'fixed' or 'float', got {value!r}")
        elif key in ("iterations", "max_iter"):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ScenarioError(f"{where}: settings.{key} must be an integer >= 1, got {value!r}")
        else:
            _number(where, f"settings.{key}", value, positive=True)
    label = data.get("label", solver)
    if not isinstance(label, str) or not label or "/" in label:
        raise ScenarioError(f"{where}: label must be a non-empty name without '/', got {label!r}")
    return SolverSpec(label=label, solver=solver, formulation=formulation, settings=dict(settings))


@dataclass(frozen=True)
class Cell:
    """One run: a scenario, a solver and a seed, with the suite's run settings."""

    scenario: Scenario
    solver: SolverSpec
    seed: int
    duration_s: float
    reference: str
    reference_every_n_ticks: int
    timeout_s: float | None

    @property
    def key(self) -> dict[str, Any]:
        """What the configuration hash covers."""
        scenario = self.scenario.as_dict()
        for k in ("name", "description", "seeds"):
            scenario.pop(k)
        if scenario.get("robot") == DEFAULT_ROBOT:  # cells run before robots were a key keep
            scenario.pop("robot")                   # their hashes
        scenario["duration_s"] = self.duration_s
        from experiments.runs.provenance import to_jsonable

        solver = {"solver": self.solver.solver, "formulation": self.solver.formulation,
                  "settings": to_jsonable(self.solver.solver_settings())}
        return {"version": HASH_VERSION, "scenario": scenario, "solver": solver, "seed": self.seed,
                "reference": self.reference,
                "reference_every_n_ticks": self.reference_every_n_ticks}

    @property
    def config_hash(self) -> str:
        text = json.dumps(self.key, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def relative_dir(self) -> Path:
        return Path("cells") / self.scenario.name / self.solver.label / f"seed{self.seed}"

    @property
    def label(self) -> str:
        return f"{self.scenario.name}/{self.solver.label}/seed{self.seed}"

    def as_dict(self) -> dict[str, Any]:
        """Everything a worker needs to run the cell (plain JSON)."""
        return {"scenario": self.scenario.as_dict(), "solver": self.solver.as_dict(),
                "seed": self.seed, "duration_s": self.duration_s, "reference": self.reference,
                "reference_every_n_ticks": self.reference_every_n_ticks,
                "timeout_s": self.timeout_s, "config_hash": self.config_hash, "label": self.label}

    @property
    def cost_estimate(self) -> float:
        """Relative CPU cost (simulated seconds x the solver's per-tick weight): the engine
        submits expensive cells first so that the last cell to finish is a short one."""
        weight = 1.0
        if self.solver.solver in ("neuro", "pipg"):
            weight = 1.0 + (self.solver.iterations_budget or 1000) / 100.0
        return self.duration_s * weight


@dataclass(frozen=True)
class Suite:
    """A parsed suite: its scenarios, solvers, seeds and run settings."""

    name: str
    description: str
    scenarios: tuple[Scenario, ...]
    solvers: tuple[SolverSpec, ...]
    seeds: tuple[int, ...] | None
    duration_s: float | None
    reference: str
    reference_every_n_ticks: int
    cell_timeout_s: float | None
    source: str

    def cells(self) -> list[Cell]:
        out = []
        for scenario in self.scenarios:
            for solver in self.solvers:
                for seed in (self.seeds or scenario.seeds):
                    out.append(Cell(scenario, solver, seed,
                                    self.duration_s or scenario.data["duration_s"],
                                    self.reference, self.reference_every_n_ticks,
                                    self.cell_timeout_s))
        return out

    def subset(self, solvers: list[str] | None = None, scenarios: list[str] | None = None,
               seeds: list[int] | None = None) -> Suite:
        """The suite restricted to some solver labels, scenarios or seeds (same cell hashes).

        Raises:
            ScenarioError: a name or seed the suite does not have.
        """
        from dataclasses import replace

        picked = self
        if solvers is not None:
            unknown = sorted(set(solvers) - {s.label for s in self.solvers})
            if unknown:
                raise ScenarioError(f"suite {self.name}: no solver labelled {unknown}; has "
                                    f"{[s.label for s in self.solvers]}")
            picked = replace(picked, solvers=tuple(s for s in self.solvers if s.label in solvers))
        if scenarios is not None:
            unknown = sorted(set(scenarios) - {s.name for s in self.scenarios})
            if unknown:
                raise ScenarioError(f"suite {self.name}: no scenario {unknown}")
            picked = replace(picked, scenarios=tuple(s for s in self.scenarios if s.name in scenarios))
        if seeds is not None:
            picked = replace(picked, seeds=parse_seeds(f"suite {self.name}", list(seeds)))
        return picked

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "source": self.source,
                "scenarios": [s.name for s in self.scenarios],
                "solvers": [s.as_dict() for s in self.solvers],
                "seeds": None if self.seeds is None else list(self.seeds),
                "duration_s": self.duration_s, "reference": self.reference,
                "reference_every_n_ticks": self.reference_every_n_ticks,
                "cell_timeout_s": self.cell_timeout_s}


def _resolve_scenarios(entries: Any, base_dir: Path, where: str, seen_suites: tuple[str, ...]
                       ) -> list[Scenario]:
    if not isinstance(entries, list) or not entries:
        raise ScenarioError(f"{where}: scenarios must be a non-empty list of names or files")
    out: list[Scenario] = []
    for entry in entries:
        if not isinstance(entry, str):
            raise ScenarioError(f"{where}: scenario entry {entry!r} is not a string")
        if entry.startswith("suite:"):
            name = entry.removeprefix("suite:")
            if name in seen_suites:
                raise ScenarioError(f"{where}: suites include each other: {' -> '.join(seen_suites + (name,))}")
            path = builtin_suite_path(name)
            data = tomllib.loads(path.read_text())
            out += _resolve_scenarios(data.get("scenarios"), path.parent, str(path),
                                      seen_suites + (name,))
        elif entry.endswith(".toml"):
            path = Path(entry) if Path(entry).is_absolute() else base_dir / entry
            out.append(load_scenario_file(path))
        else:
            out.append(builtin_scenario(entry))
    names = [s.name for s in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ScenarioError(f"{where}: scenario names repeat: {dupes}")
    return out


def _per_robot(scenarios: list[Scenario], robots: Any, where: str) -> list[Scenario]:
    """Each scenario once per robot, named ROBOT-SCENARIO, with its `robot` key set (the robot
    scales the scenario's numbers when it runs: `scenario.walk_config`)."""
    if (not isinstance(robots, list) or not robots
            or not all(isinstance(r, str) and r for r in robots) or len(set(robots)) != len(robots)):
        raise ScenarioError(f"{where}: robots must be a non-empty list of distinct robot names or "
                            f"files, got {robots!r}")
    out = []
    for robot in robots:
        tag = Path(robot).stem if robot.endswith(".xml") else robot
        for scenario in scenarios:
            data = {**scenario.as_dict(), "robot": robot, "name": f"{tag}-{scenario.name}"}
            out.append(Scenario(name=data["name"], data=data))
    return out


def parse_suite(data: dict[str, Any], source: str, base_dir: Path) -> Suite:
    """A Suite from a parsed TOML table (scenario files resolved against base_dir); ScenarioError
    names the source and the key."""
    _unknown(source, data, SUITE_KEYS)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: name must be a non-empty string, got {name!r}")
    scenarios = _resolve_scenarios(data.get("scenarios"), base_dir, source, (name,))
    if "robots" in data:
        scenarios = _per_robot(scenarios, data["robots"], source)
    solvers_data = data.get("solvers")
    if not isinstance(solvers_data, list) or not solvers_data:
        raise ScenarioError(f"{source}: needs at least one [[solvers]] table")
    solvers = tuple(parse_solver(s, f"{source} solvers[{i}]") for i, s in enumerate(solvers_data))
    labels = [s.label for s in solvers]
    if len(set(labels)) != len(labels):
        raise ScenarioError(f"{source}: solver labels repeat: {labels}")
    reference = data.get("reference", "none")
    if reference not in REFERENCES:
        raise ScenarioError(f"{source}: reference must be one of {REFERENCES}, got {reference!r}")
    every = data.get("reference_every_n_ticks", 1)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ScenarioError(f"{source}: reference_every_n_ticks must be an integer >= 1, got {every!r}")
    timeout = data.get("cell_timeout_s")
    duration = data.get("duration_s")
    return Suite(
        name=name, description=str(data.get("description", "")), scenarios=tuple(scenarios),
        solvers=solvers,
        seeds=None if "seeds" not in data else parse_seeds(source, data["seeds"]),
        duration_s=None if duration is None else _number(source, "duration_s", duration, positive=True),
        reference=reference, reference_every_n_ticks=every,
        cell_timeout_s=None if timeout is None else _number(source, "cell_timeout_s", timeout,
                                                            positive=True),
        source=source)


def load_suite(name_or_path: str | Path) -> Suite:
    """A suite file, or a built-in suite by name."""
    path = Path(name_or_path)
    if not path.suffix and not path.is_file():  # a name (a folder of that name is no suite)
        path = builtin_suite_path(str(name_or_path))
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read the suite file: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from exc
    return parse_suite(data, str(path), path.parent)


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default); (nan, nan) for n = 0."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)
