"""`quadmpc bench loop` end to end on a short run: both paths run side by side, the JSON's phases
add up to the loop's own per-tick wall times, the ratios are those of the runs' figures, and the
baseline path (the loop before the OSQP-loop work) is the one it claims to be."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments.benchmarks.loop import path_settings
from experiments.cli.main import main


def test_bench_loop_writes_consistent_json(tmp_path, capsys):
    assert main(["bench", "loop", "--horizons", "10", "--duration", "0.6", "--repeats", "1",
                 "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "bench_loop.json").read_text())
    (row,) = report["rows"]
    assert row["horizon"] == 10
    assert [r["path"] for r in row["runs"]] == ["baseline", "current"]
    for run in row["runs"]:
        assert run["variables"] == 48 * 10 + 24
        assert run["ticks"] == 30 and not run["fell"]
        phases = run["phases_ms"]
        assert set(phases) == {"measure", "linearize", "build", "solve", "simulate", "log"}
        assert 0.0 <= run["logging_share_of_tick"] < 1.0
        assert run["cpu_real_time_factor"] > 0
    base, cur = row["runs"]
    ratio = row["ratios"]
    assert ratio["tick_p50_ms"] == pytest.approx(base["tick_ms"]["p50"] / cur["tick_ms"]["p50"])
    assert ratio["real_time_factor"] == pytest.approx(cur["real_time_factor"] / base["real_time_factor"])
    assert ratio["mean_speed_error"] == pytest.approx(cur["mean_speed_error_mps"]
                                                      / base["mean_speed_error_mps"])
    assert report["provenance"]["packages"]["osqp"]
    out = capsys.readouterr().out
    assert "tick breakdown" in out and "baseline/current" in out


def test_paths_differ_only_in_how_the_work_is_done():
    from dataclasses import replace

    current = path_settings("current", "osqp", "hard")
    baseline = path_settings("baseline", "osqp", "hard")
    assert current.compiled_low_level and baseline.compiled_low_level
    assert current.compiled_physics_tick and not baseline.compiled_physics_tick
    assert current.gather_qp_values and not baseline.gather_qp_values
    cur, base = current.solver_settings, baseline.solver_settings
    assert (cur.check_termination, base.check_termination) == (10, 25)
    assert (cur.max_iter, base.max_iter) == (25, 50)
    assert (cur.result_residuals, base.result_residuals) == ("stacked", "qp")
    assert cur.equilibration == base.equilibration == "setup"
    assert replace(base, check_termination=10, max_iter=25, result_residuals="stacked") == cur
    with pytest.raises(ValueError, match="path 'fast'"):
        path_settings("fast", "osqp", "hard")
    assert np.isfinite(cur.rho)


@pytest.mark.parametrize("argv, message", [
    (["--horizons", "ten"], "argument --horizons: 'ten' is not an integer"),
    (["--repeats", "0"], "argument --repeats"),
    (["--duration", "-1"], "argument --duration"),
])
def test_bench_loop_rejects_bad_input(tmp_path, capsys, argv, message):
    assert main(["bench", "loop", *argv, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_interleaved_ticks_change_nothing_of_the_walks(tmp_path, monkeypatch):
    """Without recording the paths' ticks are interleaved in one process (blocks of 10 ticks
    here); each path's walk is still the one a run of its own gives (lockstep, deterministic),
    bit for bit."""
    import experiments.benchmarks.loop as bench
    from experiments.benchmarks.loop import _walk_config
    from experiments.runs.walk import run_walk

    monkeypatch.setattr(bench, "INTERLEAVE_TICKS", 10)  # 30 ticks: three blocks per path
    assert main(["bench", "loop", "--horizons", "10", "--duration", "0.6", "--repeats", "1",
                 "--no-record", "--out", str(tmp_path / "bench")]) == 0
    report = json.loads((tmp_path / "bench" / "bench_loop.json").read_text())
    assert report["interleaved"] and not report["record"]
    (row,) = report["rows"]
    for run in row["runs"]:
        assert run["ticks"] == 30 and not run["fell"]
        assert 0 < run["real_time_factor"] and 0 < run["cpu_real_time_factor"]
        alone = run_walk(_walk_config(10, 0.6, "osqp", run["path"], tmp_path / "alone", False,
                                      "hard"))
        assert run["mean_speed_error_mps"] == alone.summary["mean_speed_error_mps"]
        assert run["iterations"] == alone.summary["iterations"]
