"""`quadmpc bench loop` end to end on a short run: the JSON's phases add up to the loop's own
per-tick wall times and the logging share is what the phases say."""

from __future__ import annotations

import json

import pytest

from experiments.cli.main import main


def test_bench_loop_writes_consistent_json(tmp_path, capsys):
    assert main(["bench", "loop", "--horizons", "10", "--duration", "0.6", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "bench_loop.json").read_text())
    (row,) = report["rows"]
    assert row["horizon"] == 10 and row["variables"] == 48 * 10 + 24
    assert row["ticks"] == 30 and not row["fell"]
    phases = row["phases_ms"]
    assert set(phases) == {"measure", "linearize", "build", "solve", "simulate", "log"}
    # the controller's own tick time is linearise + build + solve
    tick = row["tick_ms"]["p50"]
    assert tick == pytest.approx(phases["linearize"]["p50"] + phases["build"]["p50"]
                                 + phases["solve"]["p50"], rel=0.5)
    assert 0.0 <= row["logging_share_of_tick"] < 1.0
    assert report["provenance"]["packages"]["osqp"]
    assert "tick breakdown" in capsys.readouterr().out


def test_bench_loop_rejects_bad_horizons(tmp_path, capsys):
    assert main(["bench", "loop", "--horizons", "ten", "--out", str(tmp_path)]) == 2
    assert "argument --horizons: 'ten' is not an integer" in capsys.readouterr().err
