"""`quadmpc bench qp`: the quick run end to end, its JSON against the figures' data, the trace
against independent solves, the time model on its calibration points, and bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments.benchmarks.qp import (
    BenchQpConfig,
    select_spread,
    trace_metrics,
    traced_emulator_solve,
)
from experiments.benchmarks.qp_figures import figure_data
from experiments.cli.main import main
from experiments.exceptions import BenchQpError
from neuro_solver.time_model import (
    LoihiTimeModel,
    TimeModelError,
    calibration_errors,
    fit_time_model,
    paper_calibration_points,
)

FIGURES = ("fig_a_cost.png", "fig_b_violation.png", "fig_c_iterations_to_8pct.png",
           "fig_d_time_to_solution.png", "fig_e_network.png")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("bench_qp")
    assert main(["bench", "qp", "--quick", "--out", str(out)]) == 0
    return out, json.loads((out / "results.json").read_text())


@pytest.mark.slow
def test_quick_run_writes_every_output(quick_run):
    out, results = quick_run
    for name in FIGURES + ("report.md", "results.json"):
        assert (out / name).stat().st_size > 0, name
    assert set(results["groups"]) == {"N=5", "N=25"}
    assert all(g["qps"] == 3 for g in results["groups"].values())
    assert len(results["cases"]) == 6
    report = (out / "report.md").read_text()
    for phrase in ("~55", "PROJECTION", "EXTENSIONS", "cost weights", "discretisation"):
        assert phrase in report, phrase


@pytest.mark.slow
def test_figure_c_plots_the_json_iterations(quick_run):
    _, results = quick_run
    c = figure_data(results)["c"]
    assert c["paper"] == 55
    for group, agg in results["groups"].items():
        for p in ("fixed", "float"):
            per_case = [r["emulator"][p]["iterations_to_8_percent"] for r in results["cases"]
                        if r["group"] == group]
            reached = [k for k in per_case if k is not None]
            assert c[group][p]["reached"] == len(reached) == agg["iterations_to_8_percent"][p][
                "count"]
            if reached:
                assert c[group][p]["mean"] == pytest.approx(np.mean(reached))
                assert c[group][p]["std"] == pytest.approx(np.std(reached))
            else:
                assert c[group][p]["mean"] is None


@pytest.mark.slow
def test_iterations_to_8_percent_recomputed_from_the_stored_trace(quick_run):
    _, results = quick_run
    for row in results["cases"]:
        for p in ("fixed", "float"):
            e = row["emulator"][p]
            gap = np.array(e["trace"]["gap"])
            viol = np.array(e["trace"]["relative_violation"])
            raw = np.array(e["trace"]["raw_objective_gap"])  # the paper's criterion
            ok = (np.abs(raw) <= 0.08) & (viol <= 1e-2)
            first = int(np.argmax(ok)) + 1 if ok.any() else None
            assert e["iterations_to_8_percent"] == first
            settled = next((k for k in range(1, len(ok) + 1) if ok[k - 1:].all()), None)
            assert e["iterations_to_8_percent_settled"] == settled
            tracked = (np.abs(gap) <= 0.08) & (viol <= 1e-2)  # the tracking-cost gap beside it
            first_tracked = int(np.argmax(tracked)) + 1 if tracked.any() else None
            assert e["iterations_to_8_percent_tracking"] == first_tracked
            assert len(gap) == results["config"]["iterations"]


@pytest.mark.slow
def test_figure_a_is_the_mean_of_the_stored_traces(quick_run):
    _, results = quick_run
    a = figure_data(results)["a"]
    rows = [r for r in results["cases"] if r["group"] == "N=25"]
    traces = np.array([r["emulator"]["float"]["trace"]["normalised_cost"] for r in rows])
    np.testing.assert_allclose(a["N=25"]["float"]["mean"], traces.mean(axis=0))
    np.testing.assert_allclose(a["N=25"]["float"]["std"], traces.std(axis=0))


@pytest.mark.slow
def test_figure_e_has_the_paper_formulas(quick_run):
    """By hand for N = 5 (24 states, 24 inputs): 6 x 24 + 5 x 24 variables + 6 x 24 rows = 408
    neurons; 24 (2 x 24 + 24) 5 + 48^2 5 + 24^2 = 8640 + 11520 + 576 = 20736 synapses."""
    _, results = quick_run
    e = figure_data(results)["e"]
    assert (e["N=5"]["paper_neurons"], e["N=5"]["paper_synapses"]) == (408, 20736)
    assert e["N=5"]["neurons"] == 264 + 204 + 80  # variables + eq rows + ineq rows (extension)


@pytest.mark.slow
def test_trace_matches_independent_solves_and_qp_metrics(quick_run):
    """The traced iterate k equals a separate solve with a budget of k iterations (same step
    sizes), and the vectorised metrics equal QP.objective / QP.relative_primal_residual."""
    from experiments.benchmarks.qp import cost_offset
    from experiments.capture.qp_capture import load_capture
    from neuro_solver.adapter import NeuroSolver
    from neuro_solver.settings import NeuroSettings, StepSize

    out, _ = quick_run
    qp = load_capture(out / "captures" / "N5").entries[4].qp
    settings = NeuroSettings().with_options(iterations=30, scale_exponent=12, initial_state="zero")
    result, X = traced_emulator_solve(qp, settings)
    assert X.shape == (30, qp.n_variables)
    steps = {k: StepSize(result.extras[k]["mantissa"], result.extras[k]["exponent"])
             for k in ("alpha", "beta")}
    for k in (1, 7, 30):
        short = NeuroSolver(NeuroSettings().with_options(iterations=k, scale_exponent=12,
                                                         initial_state="zero", **steps))
        short.setup(qp)
        np.testing.assert_array_equal(X[k - 1], short.solve().x)
    j_star = -250.0
    m = trace_metrics(qp, X, j_star, cost_offset(qp))
    for k in (0, 13, 29):
        assert m["objective"][k] == pytest.approx(qp.objective(X[k]), rel=1e-12)
        assert m["relative_violation"][k] == pytest.approx(qp.relative_primal_residual(X[k]),
                                                           rel=1e-12)


def test_cost_offset_recovers_the_dropped_constant():
    import scipy.sparse as sp

    from experiments.benchmarks.qp import cost_offset
    from qp.problem import make_qp

    P = sp.diags([2.0, 4.0])
    z_ref = np.array([1.0, -3.0])
    qp = make_qp(P, -(P @ z_ref))
    assert cost_offset(qp) == pytest.approx(0.5 * z_ref @ (P @ z_ref))
    assert cost_offset(make_qp(sp.diags([1.0, 0.0]), np.ones(2))) is None


@pytest.mark.slow
def test_cost_offset_prefers_the_builders_constant(quick_run):
    """On our hard-constrained QPs the builder's objective constant is 1/2 z_ref'P z_ref, the
    value the P, q-only route computes; the benchmark takes the builder's."""
    import scipy.sparse.linalg as spla

    from experiments.benchmarks.qp import cost_offset
    from experiments.capture.qp_capture import load_capture

    out, _ = quick_run
    qp = load_capture(out / "captures" / "N5").entries[3].qp
    z_ref = spla.splu(qp.P.tocsc()).solve(-qp.q)
    assert cost_offset(qp) == qp.objective_constant()
    assert cost_offset(qp) == pytest.approx(0.5 * z_ref @ (qp.P @ z_ref), rel=1e-9)


def test_select_spread_spans_min_to_max():
    proxies = np.array([5.0, 1.0, 9.0, 3.0, 7.0, 2.0])
    chosen = select_spread(proxies, 3)
    assert len(chosen) == 3
    assert {int(np.argmin(proxies)), int(np.argmax(proxies))} <= set(chosen.tolist())
    assert select_spread(proxies, 10).tolist() == list(range(6))


def test_time_model_error_on_the_calibration_points():
    model = fit_time_model()
    rows = calibration_errors(model)
    assert len(rows) == 3
    for row in rows:
        assert abs(row["relative_error"]) < 0.15, row
    first = paper_calibration_points()[0]
    assert model.time_per_timestep_s(first.neurons, first.synapses, 2) == pytest.approx(
        8.14e-6, rel=0.15)
    # the 17.5 ms and 2.6 ms time-to-solution figures at 55 iterations
    slow, fast = paper_calibration_points()[1:]
    assert model.time_to_solution_s(slow.neurons, slow.synapses, slow.cores, 55) == (
        pytest.approx(17.5e-3, rel=0.15))
    assert model.time_to_solution_s(fast.neurons, fast.synapses, fast.cores, 55) == (
        pytest.approx(2.6e-3, rel=0.15))


def test_time_model_rejects_bad_sizes():
    model = LoihiTimeModel(t_sync_s=1e-6, s_per_unit=1e-9)
    with pytest.raises(TimeModelError, match="cores=0"):
        model.time_per_timestep_s(100, 100, 0)


@pytest.mark.slow
def test_external_dir_runs_the_same_report(quick_run, tmp_path):
    from experiments.capture.qp_capture import load_capture
    from tests.helpers.capture import export_capture

    out, _ = quick_run
    ext = tmp_path / "ext"
    paths = export_capture(out / "captures" / "N5", ext)
    for extra in paths[2:]:
        extra.unlink()  # two QPs are enough
    (ext / "broken.npz").write_bytes(b"garbage")  # reported and skipped, not fatal
    report_dir = tmp_path / "report"
    assert main(["bench", "qp", "--external-dir", str(ext), "--iterations", "40",
                 "--out", str(report_dir)]) == 0
    results = json.loads((report_dir / "results.json").read_text())
    assert results["source"] == "external"
    assert [b["file"] for b in results["data"]["bad_files"]] == ["broken.npz"]
    assert list(results["groups"]) == ["n=264"]
    assert results["groups"]["n=264"]["qps"] == 2
    assert results["cases"][0]["osqp"]["warm"] is None  # no warm start in a qpsolvers file
    for name in FIGURES:
        assert (report_dir / name).is_file()
    assert load_capture(out / "captures" / "N5")  # the source capture is untouched


@pytest.mark.parametrize("setup", ["missing", "empty", "corrupt"])
def test_bad_external_dir_is_a_clear_error(tmp_path, capsys, setup):
    ext = tmp_path / "ext"
    if setup != "missing":
        ext.mkdir()
    if setup == "corrupt":
        (ext / "broken.npz").write_bytes(b"garbage")
    code = main(["bench", "qp", "--external-dir", str(ext), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    expected = {"missing": "does not exist", "empty": "no .npz", "corrupt": "broken.npz"}[setup]
    assert expected in err


def test_bad_capture_dir_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "caps" / "N5").mkdir(parents=True)
    (tmp_path / "caps" / "N5" / "index.json").write_text("{not json")
    code = main(["bench", "qp", "--quick", "--horizons", "5", "--qp-dir", str(tmp_path / "caps"),
                 "--out", str(tmp_path / "o")])
    assert code == 2
    assert "index.json" in capsys.readouterr().err


def test_config_rejects_bad_values(capsys):
    with pytest.raises(BenchQpError, match="qps_per_horizon"):
        BenchQpConfig(qps_per_horizon=0)
    with pytest.raises(BenchQpError, match="horizons"):
        BenchQpConfig(horizons=(0,))
    assert main(["bench", "qp", "--horizons", "5,x"]) == 2
    assert "--horizons '5,x'" in capsys.readouterr().err
