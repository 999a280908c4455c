"""The per-robot scorecard of a `robots` suite run (and of an emulator budget sweep beside it):
`python tools/robots_scorecard.py SUITE_DIR [BUDGET_DIR] [--seed 0]` prints markdown tables.

Table 1: per robot and solver, each scenario's outcome (the mean speed error of a run that
finished, or how it ended). Table 2: per robot, the emulator's speed error at each budget tried on
the flat trot, the smallest budget within 1.2x OSQP on the same chip-native QPs, and that budget's
projected Loihi 2 time per tick (`neuro_solver.time_model`, carried in each cell's result).
Reads the cells' result.json files only; nothing is run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROBOTS = ("anymal_like", "go1", "go2", "aliengo", "b2", "a2", "hyqreal1", "mini_cheetah", "spot")
SCENARIOS = ("stand_flat", "trot_flat", "trot_rough", "trot_push_side", "pace_flat")
SOLVERS = ("osqp", "osqp-chip", "neuro-chip")
DEFAULT_BUDGET = 100
WITHIN = 1.2


def _results(base: Path, seed: int) -> dict[tuple[str, str, str], dict]:
    out = {}
    for path in base.glob(f"cells/*/*/seed{seed}/result.json"):
        result = json.loads(path.read_text())
        scenario, solver, _ = result["label"].split("/")
        robot, name = scenario.split("-", 1)
        out[(robot, name, solver)] = result
    return out


def _outcome(result: dict | None, command_mps: float | None = None) -> str:
    """The mean speed error of a run that finished (with its share of `command_mps` when
    given), or how the run ended."""
    if result is None:
        return "-"
    if result["status"] != "success":
        fall = result.get("fall_time_s")
        return f"**{result['status']}**" + (f" at {fall:.1f} s" if fall else "")
    error = result["mean_speed_error_mps"]
    if command_mps:
        return f"{error:.3f} ({100.0 * error / command_mps:.1f} %)"
    return f"{error:.3f}"


def outcome_table(results: dict) -> list[str]:
    """Per robot and solver, each scenario's outcome; a moving scenario's error also as a share
    of the robot's scaled command (every scenario but the stand commands 0.5 m/s on ours)."""
    lines = ["| robot | command m/s | solver | " + " | ".join(SCENARIOS) + " |",
             "|---|---|---|" + "---|" * len(SCENARIOS)]
    for robot in ROBOTS:
        command = _speed_mps(robot)
        for solver in SOLVERS:
            row = [_outcome(results.get((robot, s, solver)), None if s == "stand_flat" else command)
                   for s in SCENARIOS]
            if any(c != "-" for c in row):
                lines.append(f"| {robot} | {'' if command is None else f'{command:.3f}'} | "
                             f"{solver} | " + " | ".join(row) + " |")
    return lines


def _speed_mps(robot: str) -> float | None:
    """The robot's scaled forward command (0.5 m/s on ours at the same Froude number)."""
    try:
        from mpc.robot_parameters import derive_parameters
        from robots import load_robot

        return derive_parameters(load_robot(robot)).scaled_speed_mps(0.5)
    except Exception:  # noqa: BLE001 - a table without the share is still a table
        return None


def _mass_kg(robot: str) -> float | None:
    try:
        from robots import load_robot

        return load_robot(robot).total_mass_kg
    except Exception:  # noqa: BLE001 - a table without the mass is still a table
        return None


def budget_table(results: dict, budgets: dict) -> list[str]:
    lines = ["| robot | mass kg | OSQP chip-native speed err | emulator speed err by budget | "
             "smallest budget within 1.2x OSQP | its projected Loihi 2 tick |", "|---|---|---|---|---|---|"]
    for robot in ROBOTS:
        ref = results.get((robot, "trot_flat", "osqp-chip"))
        if ref is None or ref["status"] != "success":
            continue
        tried = dict(budgets.get(robot, {}))
        default = results.get((robot, "trot_flat", "neuro-chip"))
        if default is not None:
            tried[DEFAULT_BUDGET] = default
        cells, best = [], None
        for budget in sorted(tried):
            r = tried[budget]
            cells.append(f"{budget}: {_outcome(r)}")
            if (best is None and r["status"] == "success"
                    and r["mean_speed_error_mps"] <= WITHIN * ref["mean_speed_error_mps"]):
                best = (budget, r.get("projected_loihi_tick_ms"))
        mass = _mass_kg(robot)
        lines.append(f"| {robot} | {'' if mass is None else f'{mass:.1f}'} | "
                     f"{ref['mean_speed_error_mps']:.3f} | {', '.join(cells)} | "
                     + (f"{best[0]} | {best[1]:.2f} ms |" if best else f"none of {sorted(tried)} | - |"))
    return lines


def _budgets(base: Path | None, seed: int) -> dict[str, dict[int, dict]]:
    out: dict[str, dict[int, dict]] = {}
    if base is None:
        return out
    for (robot, name, solver), result in _results(base, seed).items():
        if name == "trot_flat" and solver.startswith("neuro-chip-"):
            out.setdefault(robot, {})[int(solver.rsplit("-", 1)[1])] = result
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("suite_dir", type=Path)
    parser.add_argument("budget_dir", type=Path, nargs="?")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    results = _results(args.suite_dir, args.seed)
    print("\n".join(outcome_table(results)))
    print()
    print("\n".join(budget_table(results, _budgets(args.budget_dir, args.seed))))


if __name__ == "__main__":
    main()
