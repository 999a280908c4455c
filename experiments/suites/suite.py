"""Suites as data: scenarios x solvers x seeds (a TOML file, format: docs/suites.md), each
combination a `Cell` whose configuration hash covers what determines its result, not labels or
the suite's name, so the same cell in two suites is the same cell.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from experiments.limits import MAX_HORIZON_STAGES
from experiments.suites.scenario import (
    DEFAULT_ROBOT,
    SAFE_NAME_RULE,
    Scenario,
    ScenarioError,
    _number,
    _short,
    _unknown,
    check_runnable,
    is_safe_name,
    load_scenario_file,
    parse_seeds,
    read_toml,
)

SUITE_KEYS = ("name", "description", "scenarios", "robots", "seeds", "duration_s", "reference",
              "reference_every_n_ticks", "cell_timeout_s", "solvers")
SOLVER_KEYS = ("label", "solver", "formulation", "horizon", "settings")
SOLVER_SETTINGS = {"osqp": ("eps", "max_iter"), "neuro": ("iterations", "precision"),
                   "pipg": ("iterations",), "clarabel": (), "riccati": (), "kkt": (),
                   "piqp": ("eps",)}
REFERENCES = ("piqp", "osqp", "clarabel", "none")
HASH_VERSION = "quadmpc-suite-cell-1"
BUILTIN_DIR = Path(__file__).with_name("builtin")


def builtin_scenario_names() -> list[str]:
    return sorted(p.stem for p in (BUILTIN_DIR / "scenarios").glob("*.toml"))


def builtin_suite_names() -> list[str]:
    return sorted(p.stem for p in (BUILTIN_DIR / "suites").glob("*.toml"))


def builtin_scenario(name: str) -> Scenario:
    """A built-in scenario by name (a name from the list, never a path)."""
    if name not in builtin_scenario_names():
        raise ScenarioError(f"no built-in scenario {_short(name)}; built-in: {builtin_scenario_names()}")
    return load_scenario_file(BUILTIN_DIR / "scenarios" / f"{name}.toml")


def builtin_suite_path(name: str) -> Path:
    """A built-in suite's file by name (a name from the list, never a path)."""
    if name not in builtin_suite_names():
        raise ScenarioError(f"no built-in suite {_short(name)}; built-in: {builtin_suite_names()}")
    return BUILTIN_DIR / "suites" / f"{name}.toml"


@dataclass(frozen=True)
class SolverSpec:
    """One solver column: registry name, formulation and settings as written in the suite."""

    label: str
    solver: str
    formulation: str
    settings: dict[str, Any]
    horizon: int | None = None  # MPC stages; None: the controller's default (25)

    def as_dict(self) -> dict[str, Any]:
        out = {"label": self.label, "solver": self.solver, "formulation": self.formulation,
               "settings": dict(self.settings)}
        if self.horizon is not None:  # absent by default, so earlier cells keep their hashes
            out["horizon"] = self.horizon
        return out

    def solver_settings(self) -> Any:
        """The settings dataclass the run uses (the closed-loop defaults, overridden)."""
        from experiments.runs.solver_settings import neuro_settings, osqp_settings, piqp_settings

        s = self.settings
        if self.solver == "osqp":
            return osqp_settings(s.get("eps"), s.get("max_iter"), self.formulation)
        if self.solver == "piqp":
            return piqp_settings(s.get("eps"))
        if self.solver in ("neuro", "pipg"):
            return neuro_settings(self.solver, precision=s.get("precision", "fixed"),
                                  iterations=s.get("iterations"), formulation=self.formulation)
        return None

    @property
    def iterations_budget(self) -> int | None:
        settings = self.solver_settings()
        return getattr(settings, "iterations", None) if self.solver in ("neuro", "pipg") else None


def parse_solver(data: Any, where: str) -> SolverSpec:
    from experiments.exceptions import ExperimentError
    from mpc.formulation import FORMULATIONS
    from neuro_solver.exceptions import NeuroSolverError
    from qp.exceptions import QpError

    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: must be a table")
    _unknown(where, data, SOLVER_KEYS)
    solver = data.get("solver")
    if not isinstance(solver, str) or solver not in SOLVER_SETTINGS:
        raise ScenarioError(f"{where}: solver must be one of {sorted(SOLVER_SETTINGS)}, got {_short(solver)}")
    formulation = data.get("formulation", "hard")
    if not isinstance(formulation, str) or formulation not in FORMULATIONS:
        raise ScenarioError(f"{where}: formulation must be one of {list(FORMULATIONS)}, got "
                            f"{formulation!r}")
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise ScenarioError(f"{where}: settings must be a table")
    _unknown(f"{where} settings", settings, SOLVER_SETTINGS[solver])
    for key, value in settings.items():
        if key == "precision":
            if value not in ("fixed", "float"):
                raise ScenarioError(f"{where}: settings.precision must be 'fixed' or 'float', "
                                    f"got {_short(value)}")
        elif key in ("iterations", "max_iter"):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ScenarioError(f"{where}: settings.{key} must be an integer >= 1, got {_short(value)}")
        else:
            _number(where, f"settings.{key}", value, positive=True)
    label = data.get("label", solver)
    if not is_safe_name(label):
        raise ScenarioError(f"{where}: label must be {SAFE_NAME_RULE}, got {_short(label)}")
    horizon = data.get("horizon")
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int)
                                or not 1 <= horizon <= MAX_HORIZON_STAGES):
        raise ScenarioError(f"{where}: horizon must be an integer in [1, {MAX_HORIZON_STAGES}], "
                            f"got {_short(horizon)}")
    from experiments.runs.solver_settings import formulation_conflict

    conflict = formulation_conflict(solver, formulation)
    if conflict is not None:
        raise ScenarioError(f"{where}: {conflict}")
    spec = SolverSpec(label=label, solver=solver, formulation=formulation, settings=dict(settings),
                      horizon=horizon)
    try:  # the settings the run builds, with their own checks (e.g. the iteration bound)
        spec.solver_settings()
    except (ValueError, ExperimentError, QpError, NeuroSolverError) as exc:
        raise ScenarioError(f"{where}: settings: {' '.join(str(exc).split())}") from exc
    return spec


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
    seed_filter: tuple[int, ...] | None = None  # a subset's seeds (`subset`)
    fingerprint: str = ""  # the whole suite's (`suite_fingerprint`), kept by a subset

    def cells(self) -> list[Cell]:
        out = []
        for scenario in self.scenarios:
            for solver in self.solvers:
                for seed in (self.seeds or scenario.seeds):
                    if self.seed_filter is not None and seed not in self.seed_filter:
                        continue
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
            wanted = parse_seeds(f"suite {self.name}: --seeds", list(seeds))
            has = sorted({s for sc in picked.scenarios for s in (self.seeds or sc.seeds)})
            unknown = sorted(set(wanted) - set(has))
            if unknown:
                raise ScenarioError(f"suite {self.name}: no seed {unknown}; its scenarios have "
                                    f"seeds {has}")
            picked = replace(picked, seed_filter=wanted)
        return picked

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "source": self.source,
                "fingerprint": self.fingerprint,
                "scenarios": [s.name for s in self.scenarios],
                "solvers": [s.as_dict() for s in self.solvers],
                "seeds": None if self.seeds is None else list(self.seeds),
                "seed_filter": None if self.seed_filter is None else list(self.seed_filter),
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
            path = builtin_suite_path(name)  # built-in suites only, by name
            data = read_toml(path, "suite")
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
        raise ScenarioError(f"{source}: name must be a non-empty string, got {_short(name)}")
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
        raise ScenarioError(f"{source}: reference must be one of {REFERENCES}, got {_short(reference)}")
    every = data.get("reference_every_n_ticks", 1)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ScenarioError(f"{source}: reference_every_n_ticks must be an integer >= 1, got {_short(every)}")
    timeout = data.get("cell_timeout_s")
    duration = data.get("duration_s")
    if duration is not None:
        duration = _number(source, "duration_s", duration, positive=True)
        for scenario in scenarios:  # what the run rejects after the override
            check_runnable(scenario, source, duration_s=duration)
    suite = Suite(
        name=name, description=str(data.get("description", "")), scenarios=tuple(scenarios),
        solvers=solvers,
        seeds=None if "seeds" not in data else parse_seeds(source, data["seeds"]),
        duration_s=duration, reference=reference, reference_every_n_ticks=every,
        cell_timeout_s=None if timeout is None else _number(source, "cell_timeout_s", timeout,
                                                            positive=True),
        source=source)
    return replace(suite, fingerprint=suite_fingerprint(suite))


def suite_fingerprint(suite: Suite) -> str:
    """A hash of what a suite's output folder holds: every cell's folder with its configuration
    hash. Two suites with one fingerprint write the same cells to the same folders; a subset keeps
    its suite's (docs/suites.md)."""
    cells = sorted((str(c.relative_dir), c.config_hash) for c in suite.cells())
    text = json.dumps({"version": HASH_VERSION, "cells": cells}, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def load_suite(name_or_path: str | Path) -> Suite:
    """A suite file, or a built-in suite by name."""
    path = Path(name_or_path)
    if not path.suffix and not path.is_file():  # a name (a folder of that name is no suite)
        path = builtin_suite_path(str(name_or_path))
    return parse_suite(read_toml(path, "suite"), str(path), path.parent)


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default); (nan, nan) for n = 0."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)
