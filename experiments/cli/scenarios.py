"""Built-in scenarios and suites: `list` them, or `show` one in its canonical TOML form (every
default filled in; a suite is shown with its cells). NAME may also be a scenario or suite file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=["list", "show"], help="list the built-ins, or show one")
    parser.add_argument("name", nargs="?", default=None,
                        help="show: a built-in scenario or suite name, or a .toml file")


def _show(name: str) -> str:
    from experiments.suites.scenario import read_toml
    from experiments.suites.suite import (
        builtin_scenario,
        builtin_scenario_names,
        builtin_suite_names,
        load_suite,
    )

    path = Path(name)
    if path.suffix == ".toml":
        from experiments.suites.scenario import load_scenario_file

        data = read_toml(path, "scenario or suite") if path.exists() else {}
        if "solvers" not in data:
            return load_scenario_file(path).to_toml()
        name = str(path)
    elif name in builtin_scenario_names():
        return builtin_scenario(name).to_toml()
    elif name not in builtin_suite_names():
        raise ValueError(f"{name!r} is neither a built-in scenario {builtin_scenario_names()} nor a "
                         f"built-in suite {builtin_suite_names()}")
    suite = load_suite(name)
    cells = suite.cells()
    lines = [f"suite {suite.name}: {suite.description}", f"source: {suite.source}",
             f"scenarios ({len(suite.scenarios)}): {', '.join(s.name for s in suite.scenarios)}",
             "solvers: " + "; ".join(f"{s.label} = {s.solver} ({s.formulation}"
                                     f"{'' if s.horizon is None else f', N = {s.horizon}'}, "
                                     f"{s.settings or 'defaults'})"
                                     for s in suite.solvers),
             f"seeds: {list(suite.seeds) if suite.seeds else 'each scenario its own'}",
             f"reference: {suite.reference} (every {suite.reference_every_n_ticks} ticks)",
             f"cells: {len(cells)}"]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    from experiments.exceptions import ExperimentError
    from experiments.suites.suite import (
        builtin_scenario,
        builtin_scenario_names,
        builtin_suite_names,
        load_suite,
    )

    try:
        if args.action == "list":
            print("scenarios:")
            for name in builtin_scenario_names():
                print(f"  {name:<24}{builtin_scenario(name).description}")
            print("suites:")
            for name in builtin_suite_names():
                suite = load_suite(name)
                print(f"  {name:<24}{len(suite.cells())} cells: {suite.description}")
            return 0
        if not args.name:
            raise ValueError("show needs a NAME (see `quadmpc scenarios list`)")
        sys.stdout.write(_show(args.name))
    except (ExperimentError, ValueError, OSError) as exc:
        print(f"quadmpc scenarios: {exc}", file=sys.stderr)
        return 2
    return 0
