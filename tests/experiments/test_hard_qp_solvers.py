"""The hard QPs' CPU solvers: `quadmpc bench solver --hard-solvers` on a small hard capture it
makes itself (every solver runs every tick, PIQP lands near the tight Clarabel solve, the capture
is reused), and PIQP at control tolerances selectable wherever a solver is (walk, compare, the
suites, bench loop, solve), bad values refused in one line."""

from __future__ import annotations

import json

import pytest

from experiments.benchmarks.hard_solvers import (
    LOOP_SOLVERS,
    SOLVERS,
    bench_solver_settings,
    closed_loop_side_by_side,
    make_hard_bench_solver,
)
from experiments.cli.main import build_parser, main
from experiments.cli.options import solver_settings_from_args
from experiments.runs.compare import parse_solver_spec
from experiments.runs.solver_settings import PIQP_LOOP_EPS, piqp_settings
from experiments.suites.scenario import ScenarioError
from experiments.suites.suite import parse_suite
from qp.piqp_adapter import PiqpSettings


@pytest.mark.slow
def test_hard_solver_bench_end_to_end(tmp_path, capsys):
    out, root = tmp_path / "hard.json", tmp_path / "captures"
    args = ["bench", "solver", "--hard-solvers", "--hard-horizons", "5", "--capture-seconds",
            "0.2", "--capture-root", str(root), "--accuracy-every", "2", "--hard-loop-seconds",
            "0.2", "--out", str(out)]
    assert main(args) == 0
    report = json.loads(out.read_text())
    chain = report["horizons"]["5"]
    assert chain["ticks"] == 10 and chain["horizon"] == 5
    assert set(chain["rows"]) == set(SOLVERS)
    for name, row in chain["rows"].items():
        assert row["failures"] == 0 and row["accuracy_ticks"] == 5, name
        assert sum(row["statuses"].values()) == 10, name
    rows = chain["rows"]
    for name in ("piqp-1e-3", "piqp-1e-4", "piqp-1e-5", "piqp-1e-4-fresh"):
        assert rows[name]["relative_violation"]["max"] < 1e-6, name  # an interior point: feasible
    assert rows["piqp-1e-5"]["cost_gap"]["max"] < 1e-4
    assert rows["piqp-1e-5"]["x_error_max"] <= rows["piqp-1e-3"]["x_error_max"]
    assert chain["rows"]["osqp"]["over_osqp_median_per_tick"] == 1.0
    loop = report["closed_loop"]["5"]["rows"]
    assert set(loop) == set(LOOP_SOLVERS)
    for name, row in loop.items():
        assert row["status"] == "finished" and row["ticks"] == 10, name
        assert row["real_time_factor"] > 0 and row["solve_phase_ms"]["p50"] > 0, name
    assert "provenance" in report and "load_average_1min" in report
    assert "hard chains" in capsys.readouterr().out
    stamp = (root / "N5" / "qps" / "index.json").stat().st_mtime_ns
    assert main(args) == 0  # the capture is reused, not made again
    assert (root / "N5" / "qps" / "index.json").stat().st_mtime_ns == stamp


@pytest.mark.slow
def test_side_by_side_walks_are_the_walks_run_alone(tmp_path):
    """Stepping loops in turn in one process changes their times, not their trajectories: each
    side-by-side walk's figures equal `run_walk`'s for the same solver, to the last bit."""
    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig

    together = closed_loop_side_by_side(5, 0.4, ("osqp", "piqp-1e-4"))["rows"]
    for name in ("osqp", "piqp-1e-4"):
        solver, settings = bench_solver_settings(name)
        alone = run_walk(WalkConfig(mpc=MpcConfig(horizon=5), loop=LoopConfig(duration_s=0.4),
                                    solver=solver, solver_settings=settings, record=False,
                                    progress=False, output_dir=tmp_path / name)).summary
        for key in ("mean_speed_error_mps", "rms_speed_error_mps", "ticks", "solver_failures",
                    "iterations"):
            assert together[name][key] == alone[key], (name, key)


def test_bench_solvers_and_bad_options(tmp_path, capsys):
    fresh, reused = make_hard_bench_solver("piqp-1e-4-fresh"), make_hard_bench_solver("piqp-1e-3")
    assert fresh.settings.eps_abs == 1e-4 and not fresh.settings.preconditioner_reuse_on_update
    assert reused.settings.eps_rel == 1e-3 and reused.settings.preconditioner_reuse_on_update
    assert make_hard_bench_solver("osqp").settings.max_iter == 25
    with pytest.raises(ValueError, match="benchmarked solver 'gurobi'"):
        make_hard_bench_solver("gurobi")
    assert main(["bench", "solver", "--hard-solvers", "--exact-solvers",
                 "--out", str(tmp_path / "y.json")]) == 2
    assert "give one" in capsys.readouterr().err


def test_piqp_is_selectable_with_the_loop_settings(tmp_path):
    loop = piqp_settings()
    assert loop == PiqpSettings(PIQP_LOOP_EPS, PIQP_LOOP_EPS, PIQP_LOOP_EPS, PIQP_LOOP_EPS,
                                preconditioner_reuse_on_update=True)
    assert loop != PiqpSettings()  # the shadow reference keeps its own 1e-11, scaling per update
    args = build_parser().parse_args(["walk", "--solver", "piqp", "--piqp-eps", "1e-5"])
    assert solver_settings_from_args("piqp", args) == piqp_settings(1e-5)
    run = parse_solver_spec("piqp")
    assert (run.solver, run.label, run.settings) == ("piqp", "piqp", loop)
    for command in (["bench", "loop"], ["solve", "x.npz"]):
        assert build_parser().parse_args([*command, "--solver", "piqp"]).solver == "piqp"
    suite = parse_suite({"name": "s", "scenarios": ["trot_flat"], "solvers": [
        {"solver": "piqp", "label": "a", "settings": {"eps": 1e-3}}, {"solver": "piqp"}]},
        "suite.toml", tmp_path)
    a, b = suite.solvers
    assert a.solver_settings() == piqp_settings(1e-3) and b.solver_settings() == loop
    assert suite.cells()[0].config_hash != suite.cells()[1].config_hash
    with pytest.raises(ScenarioError, match="settings.eps must be"):
        parse_suite({"name": "s", "scenarios": ["trot_flat"], "solvers": [
            {"solver": "piqp", "settings": {"eps": -1.0}}]}, "suite.toml", tmp_path)


@pytest.mark.parametrize("value", ["0", "-1e-4", "nan"])
def test_bad_piqp_tolerance_is_one_line(value, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["walk", "--solver", "piqp", "--piqp-eps", value, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--piqp-eps" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
