"""The command line: every command has help, bad input exits 2 with a message naming the input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from experiments.cli.main import BENCH_COMMANDS, COMMANDS, main

QUADMPC = [sys.executable, "-m", "experiments"]


@pytest.mark.parametrize("command", [[c] for c in COMMANDS] + [["bench", c] for c in BENCH_COMMANDS])
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*command, "--help"])
    assert exc.value.code == 0
    assert "usage: quadmpc" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--push", "1,2"], "push '1,2' needs 5 numbers"),
    (["--horizon", "0"], "argument --horizon: must be an integer in [1, 1000]"),
    (["--mpc-hz", "300"], "whole number of physics steps"),
    (["--command-profile", "0:0.5"], "command profile segment"),
    (["--stage-dt", "-0.1"], "argument --stage-dt: must be > 0"),
])
def test_walk_rejects_bad_input(args, message, tmp_path, capsys):
    assert main(["walk", *args, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "summary.json").exists()


def test_compare_rejects_unknown_solver(tmp_path, capsys):
    assert main(["compare", "--solvers", "osqp,gurobi", "--out", str(tmp_path)]) == 2
    assert "solver 'gurobi' is not one of" in capsys.readouterr().err


@pytest.mark.parametrize("command, message", [
    (["walk", "--solver", "riccati"], "--solver riccati: riccati solves equality-only QPs: it "
                                      "needs --formulation chip_native"),
    (["walk", "--solver", "riccati", "--formulation", "chip_native", "--foot-velocity-rows"],
     "without --foot-velocity-rows"),
    (["compare", "--solvers", "osqp,kkt", "--formulation", "chip_native,hard"],
     "--solvers kkt: kkt solves equality-only QPs"),
    (["bench", "loop", "--solver", "riccati"], "--solver riccati: riccati solves equality-only"),
])
def test_exact_solvers_need_the_chip_native_formulation(command, message, tmp_path, capsys):
    out = tmp_path / "out"
    assert main([*command, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # refused before any output folder (or model) was made


def test_module_entry_point_runs():
    out = subprocess.run([*QUADMPC, "--help"], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0 and "walk" in out.stdout


def test_the_deadband_flags_reach_the_emulator_settings():
    import argparse

    from experiments.cli.options import add_solver_arguments, solver_settings_from_args

    parser = argparse.ArgumentParser()
    parser.add_argument("--formulation", default="chip_native")
    add_solver_arguments(parser)
    args = parser.parse_args(["--weight-deadband", "2", "--cost-deadband", "16",
                              "--deadband-exact-stages", "4"])
    host = solver_settings_from_args("neuro", args).host
    assert (host.weight_deadband_lsb, host.cost_deadband_lsb, host.deadband_exact_stages) == (
        2, 16, 4)
    assert solver_settings_from_args("neuro", parser.parse_args([])).host.has_deadband is False
    with pytest.raises(SystemExit):
        parser.parse_args(["--weight-deadband", "253"])
