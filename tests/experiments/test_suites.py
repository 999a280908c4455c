"""Scenario suites: the smoke suite on a real Dask LocalCluster with 2 workers, a cell killed and
a cell failed on purpose, resuming by configuration hash, the scorecard against the cells' own
summaries, the Wilson interval against Newcombe (1998), and the scenario and suite files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments.suites.cell import execute_cell
from experiments.suites.engine import run_suite
from experiments.suites.scenario import ScenarioError, parse_scenario
from experiments.suites.suite import (
    builtin_scenario,
    builtin_scenario_names,
    load_suite,
    parse_suite,
    wilson_interval,
)

KILLED = "trot_flat/osqp/seed0"
FAILED = "trot_step/osqp/seed1"


def faulty_cell(cell: dict, cell_dir: str, record: bool) -> dict:
    """Runs on a worker: kills that worker for one cell, raises for another, else the real cell."""
    if cell["label"] == KILLED:
        os.kill(os.getpid(), signal.SIGKILL)
    if cell["label"] == FAILED:
        raise RuntimeError("injected cell failure")
    return execute_cell(cell, cell_dir, record)


def _statuses(run):
    return {r["label"]: r["status"] for r in run.results}


@pytest.mark.slow
def test_smoke_suite_with_a_killed_and_a_failed_cell_then_resumed(tmp_path):
    suite = load_suite("smoke")
    first = run_suite(suite, tmp_path, workers=2, progress=False, cell_fn=faulty_cell)
    assert first.workers == 2
    status = _statuses(first)
    assert status[KILLED] == "worker died" and status[FAILED] == "failed"
    others = [label for label in status if label not in (KILLED, FAILED)]
    assert len(others) == 2 and all(status[label] == "success" for label in others)
    failed_result = json.loads((tmp_path / "cells/trot_step/osqp/seed1/result.json").read_text())
    assert "injected cell failure" in failed_result["detail"]
    rows = {r["scenario"]: r for r in first.scorecard["rows"]}
    assert rows["trot_flat"]["failures"] == {"worker died": 1}
    assert rows["trot_step"]["failures"] == {"failed": 1}
    assert rows["trot_flat"]["successes"] == 1 and rows["trot_flat"]["n"] == 2

    # a re-run skips every cell that has a result, failed ones included ...
    again = run_suite(suite, tmp_path, workers=2, progress=False)
    assert again.ran == [] and len(again.skipped) == 4
    # ... and with retry_failed runs exactly the two that did not finish, the real way
    stamps = {label: (tmp_path / "cells" / label / "result.json").stat().st_mtime_ns
              for label in others}
    retried = run_suite(suite, tmp_path, workers=2, progress=False, retry_failed=True)
    assert sorted(retried.ran) == sorted([KILLED, FAILED])
    assert set(_statuses(retried).values()) == {"success"}
    assert {label: (tmp_path / "cells" / label / "result.json").stat().st_mtime_ns
            for label in others} == stamps

    # the scorecard's numbers are the cells' own summaries, aggregated
    card = json.loads((tmp_path / "scorecard.json").read_text())
    for row in card["rows"]:
        errors = [json.loads((tmp_path / f"cells/{row['scenario']}/osqp/seed{s}/summary.json")
                             .read_text())["mean_speed_error_mps"] for s in (0, 1)]
        assert row["speed_error_mps_median"] == pytest.approx(float(np.median(errors)))
        assert row["success_rate"] == 1.0
        # CPU cost columns: TTS is the walk's own solve time, ETS that time x one stated power
        assert row["tts_ms_p50_median"] == pytest.approx(row["solve_time_ms_p50_median"], rel=1e-9)
        assert row["ets_mj_p50_median"] > 0 and row["cost_basis"]
    for cell in card["cells"]:
        assert 0.5 < cell["cpu_power_w"] < 500
        assert cell["ets_mj_p50"] == pytest.approx(cell["tts_ms_p50"] * cell["cpu_power_w"], rel=1e-9)
        assert cell["edp_uJs_p50"] > 0
    for name in ("scorecard.csv", "scorecard.md", "success_heatmap.png", "tracking_boxplot.png",
                 "suite.json"):
        assert (tmp_path / name).is_file(), name
    # another suite with the same cells under another solver label reuses them by hash
    relabelled = parse_suite({"name": "other", "scenarios": ["trot_flat", "trot_step"],
                              "seeds": [0, 1], "duration_s": 1.0,
                              "solvers": [{"solver": "osqp", "label": "osqp-again"}]},
                             "other.toml", tmp_path)
    reused = run_suite(relabelled, tmp_path / "other", progress=False, reuse=(tmp_path,))
    assert reused.ran == [] and len(reused.skipped) == 4 and reused.workers == 0
    assert (tmp_path / "other/cells/trot_step/osqp-again/seed0/summary.json").is_file()
    summary = json.loads((tmp_path / "cells/trot_step/osqp/seed0/summary.json").read_text())
    assert summary["config"]["terrain"]["kind"] == "step"
    assert summary["provenance"]["git_commit"]


def test_a_cell_past_its_timeout_is_killed_and_reported(tmp_path):
    cell = load_suite("smoke").cells()[0].as_dict()
    result = execute_cell({**cell, "timeout_s": 0.3}, str(tmp_path), False)
    assert result["status"] == "timeout"
    assert json.loads((tmp_path / "result.json").read_text())["status"] == "timeout"


def test_a_child_killed_by_a_signal_is_a_crashed_cell(tmp_path):
    import threading

    cell = load_suite("smoke").cells()[0].as_dict()
    out: dict = {}
    worker = threading.Thread(target=lambda: out.update(execute_cell(cell, str(tmp_path), False)))
    worker.start()
    pid_file = tmp_path / "cell.pid"
    for _ in range(400):
        if pid_file.is_file() and pid_file.read_text():
            break
        worker.join(0.01)
    os.kill(int(pid_file.read_text()), signal.SIGKILL)
    worker.join(60)
    assert out["status"] == "crashed" and out["detail"] == "killed by signal SIGKILL"


def test_a_cell_whose_child_fails_names_the_cause_from_its_log(tmp_path):
    cell = load_suite("smoke").cells()[0].as_dict()
    cell["solver"] = {**cell["solver"], "formulation": "no_such_formulation"}
    result = execute_cell(cell, str(tmp_path), False)
    assert result["status"] in ("error", "crashed") and result["exit_code"] > 0
    assert "no_such_formulation" in result["detail"], result["detail"]


@pytest.mark.parametrize("k, n, low, high", [
    (81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605), (0, 20, 0.0, 0.1611),
    (1, 29, 0.0061, 0.1718)])
def test_wilson_interval_matches_newcombe_1998(k, n, low, high):
    """Newcombe, Statistics in Medicine 17:857 (1998), Table I, method 3 (score interval)."""
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=5e-5) and hi == pytest.approx(high, abs=5e-5)


def test_built_in_scenarios_round_trip_through_their_canonical_toml():
    import tomllib

    for name in builtin_scenario_names():
        scenario = builtin_scenario(name)
        again = parse_scenario(tomllib.loads(scenario.to_toml()), f"{name} (canonical)")
        assert again.as_dict() == scenario.as_dict()


def test_the_standard_and_budget_suites_cover_what_they_promise():
    standard = load_suite("standard")
    data = [s.as_dict() for s in standard.scenarios]
    assert len(data) >= 12
    assert {d["gait"]["name"] for d in data} >= {"stand", "trot", "pace", "bound", "static_walk"}
    assert {d["terrain"]["kind"] for d in data} >= {"flat", "slope", "step", "rough", "friction_patch"}
    slopes = {d["terrain"]["angle_deg"] for d in data if d["terrain"]["kind"] == "slope"}
    assert slopes == {10.0, -10.0}
    pushes = [p["force_n"] for d in data for p in d["pushes"]]
    assert any(f[0] < 0 and f[1] == 0 for f in pushes) and any(f[1] != 0 and f[0] == 0 for f in pushes)
    profiles = [d["command"]["profile"] for d in data]
    assert any(len(p) >= 4 and any(r[3] != 0 for r in p) and any(r[1:] == [0, 0, 0] for r in p[1:])
               for p in profiles)  # start, stop and turn
    assert max(d["initial"]["joint_noise_rad"] for d in data) >= 0.05
    assert standard.seeds == (0, 1, 2, 3, 4)
    assert [(s.solver, s.formulation) for s in standard.solvers] == [
        ("osqp", "hard"), ("piqp", "hard"), ("osqp", "chip_native"), ("riccati", "chip_native"),
        ("neuro", "chip_native")]
    assert standard.solvers[4].iterations_budget == 55  # the emulator's chip-native default
    budget = load_suite("budget")
    assert [s.iterations_budget for s in budget.solvers] == [None, 25, 40, 55, 75, 100]
    assert [s.name for s in budget.scenarios] == [s.name for s in standard.scenarios]
    assert {s.formulation for s in budget.solvers} == {"chip_native"}  # OSQP beside, same QPs
    # the standard suite's emulator cells are the budget suite's 55-iteration cells
    ours = {c.label.split("/")[0] + str(c.seed): c.config_hash for c in standard.cells()
            if c.solver.label == "neuro-chip"}
    theirs = {c.label.split("/")[0] + str(c.seed): c.config_hash for c in budget.cells()
              if c.solver.label == "neuro-chip-55"}
    assert ours == theirs
    hard = load_suite("budget_hard")
    assert {s.formulation for s in hard.solvers} == {"hard"}
    assert [s.iterations_budget for s in hard.solvers] == [55, 100, 200, 300, 1000]


@pytest.mark.parametrize("patch, word", [
    ({"gait": "gallop"}, "unknown gait 'gallop'"),
    ({"terrain": {"kind": "slope", "angle": 10}}, "unknown parameter"),
    ({"pushes": [{"start_s": 1.0, "duration_s": 0.1, "force_n": [1.0, 2.0]}]}, "force_n"),
    ({"command": {"profile": [[1.0, 0.5, 0.0, 0.0]]}}, "rise from 0.0"),
    ({"seeds": [0, 0]}, "seeds repeat"),
    ({"speed": 1.0}, "unknown key"),
    ({"duration_s": -1.0}, "duration_s must be > 0"),
])
def test_bad_scenarios_name_the_file_and_key(patch, word):
    data = {"name": "x", "gait": "trot", **patch}
    with pytest.raises(ScenarioError, match=word) as info:
        parse_scenario(data, "my.toml")
    assert str(info.value).startswith("my.toml")


@pytest.mark.parametrize("patch, word", [
    ({"solvers": [{"solver": "cplex"}]}, "solver must be one of"),
    ({"solvers": [{"solver": "osqp", "formulation": "soft"}]}, "formulation must be one of"),
    ({"solvers": [{"solver": "osqp", "settings": {"iterations": 5}}]}, "unknown key"),
    ({"solvers": [{"solver": "neuro", "settings": {"iterations": 0}}]}, "iterations must be an integer"),
    ({"scenarios": ["nowhere"]}, "no built-in scenario 'nowhere'"),
    ({"reference": "gurobi"}, "reference must be one of"),
])
def test_bad_suites_name_the_key(patch, word, tmp_path):
    data = {"name": "s", "scenarios": ["trot_flat"], "solvers": [{"solver": "osqp"}], **patch}
    with pytest.raises(ScenarioError, match=word):
        parse_suite(data, "suite.toml", tmp_path)


def test_a_suite_names_the_formulation_per_solver(tmp_path):
    (tmp_path / "mine.toml").write_text('name = "mine"\ngait = "trot"\nduration_s = 1.0\n')
    suite = parse_suite({"name": "s", "scenarios": ["mine.toml"], "solvers": [
        {"solver": "neuro", "label": "a", "formulation": "chip_native"},
        {"solver": "neuro", "label": "b"}]}, "suite.toml", tmp_path)
    a, b = suite.solvers
    assert (a.formulation, a.iterations_budget) == ("chip_native", 55)
    assert (b.formulation, b.iterations_budget) == ("hard", 1000)
    cells = suite.cells()
    assert cells[0].config_hash != cells[1].config_hash


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "experiments", *args], capture_output=True,
                          text=True, env={**os.environ, "MUJOCO_GL": "egl"})


def test_the_scenarios_command_lists_and_shows(capsys):
    from experiments.cli.main import main

    assert main(["scenarios", "list"]) == 0
    listed = capsys.readouterr().out
    for name in ("trot_step", "static_walk_flat", "smoke", "standard", "budget"):
        assert name in listed
    assert main(["scenarios", "show", "trot_slope_down"]) == 0
    assert "angle_deg = -10.0" in capsys.readouterr().out
    assert main(["scenarios", "show", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope" in err


def test_the_suite_command_rejects_bad_input_in_one_line(tmp_path):
    bad = _cli("suite", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o"))
    assert bad.returncode == 2 and "missing.toml" in bad.stderr and bad.stderr.count("\n") == 1
    bad = _cli("suite", "smoke", "--out", str(tmp_path / "o"), "--workers", "0")
    assert bad.returncode == 2 and "--workers" in bad.stderr
    assert not Path(tmp_path / "o").exists()


def test_a_scorecard_only_run_runs_nothing_and_lists_the_missing_cells(tmp_path):
    done = run_suite(load_suite("smoke"), tmp_path, progress=False, run=False)
    assert done.ran == [] and done.results == [] and done.workers == 0
    card = json.loads((tmp_path / "scorecard.json").read_text())
    assert len(card["missing_cells"]) == 4 and card["rows"] == []
    assert not (tmp_path / "cells").exists()


def test_the_tracking_column_counts_seeds_within_1_5x_of_osqp_on_the_same_seed():
    from experiments.suites.scorecard import TRACKING_FACTOR, score_rows
    from experiments.suites.suite import Cell, SolverSpec

    scenario = builtin_scenario("trot_flat")
    osqp = SolverSpec("osqp", "osqp", "chip_native", {})
    neuro = SolverSpec("neuro-55", "neuro", "chip_native", {"iterations": 55})
    cells, results = [], []
    # seed: (OSQP's speed error, the emulator's, the emulator's status)
    cases = {0: (0.02, 0.029, "success"), 1: (0.02, 0.031, "success"),
             2: (0.02, 0.01, "fell")}
    for seed, (e_osqp, e_neuro, status) in cases.items():
        for spec, err, st in ((osqp, e_osqp, "success"), (neuro, e_neuro, status)):
            cells.append(Cell(scenario, spec, seed, 1.0, "none", 25, None))
            results.append({"status": st, "mean_speed_error_mps": err, "fall_time_s": 0.5})
    rows = {r["solver"]: r for r in score_rows(cells, results)}
    assert TRACKING_FACTOR == 1.5
    # 0.029 <= 1.5 * 0.02 = 0.03 < 0.031; a fall never counts, however small its error
    assert rows["neuro-55"]["tracking_successes"] == 1
    assert rows["neuro-55"]["tracking_reference"] == "osqp"
    assert rows["osqp"]["tracking_successes"] == 3
