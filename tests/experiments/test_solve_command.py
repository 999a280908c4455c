"""`quadmpc solve`: defaults that answer (emulator at a resolving host scale, OSQP at tight
tolerances), the chip-exact settings one flag away, and clear errors for QPs a solver cannot take."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.sparse as sp

from experiments.cli.main import main
from qp.io import save_qp
from qp.problem import make_qp
from qp.registry import solve_once


def _solve_json(capsys, *args: str) -> tuple[int, dict]:
    code = main(["solve", *args, "--json"])
    return code, json.loads(capsys.readouterr().out)


@pytest.fixture()
def two_variable_qp(tmp_path):
    """min x'Px/2 + q'x, x1 + x2 = 1, 0 <= x <= 0.7: the upper bound binds, x = (0.3, 0.7)."""
    qp = make_qp(sp.csc_matrix([[2.0, 0.5], [0.5, 1.0]]), np.array([1.0, 1.0]),
                 sp.csc_matrix([[1.0, 1.0]]), np.array([1.0]), lb=np.zeros(2),
                 ub=np.full(2, 0.7), name="two-variable")
    path = tmp_path / "two.npz"
    save_qp(qp, path)
    return qp, path


def test_the_default_emulator_solve_resolves_a_two_variable_qp(two_variable_qp, capsys):
    qp, path = two_variable_qp
    reference = solve_once(qp, "clarabel")  # an interior-point library as the reference
    np.testing.assert_allclose(reference.x, [0.3, 0.7], atol=1e-7)  # and the closed form
    code, summary = _solve_json(capsys, str(path))
    assert code == 0 and summary["solver"] == "neuro" and summary["usable"]
    assert summary["relative_primal_residual"] < 1e-3
    assert abs(summary["objective"] - reference.objective) < 1e-3 * abs(reference.objective)
    assert summary["scale_exponent_auto"] and summary["scale_exponent"] > 0


def test_chip_exact_settings_are_one_flag_away(two_variable_qp, capsys):
    """lava's host code at s = 0 rounds the states to integers: the answer the defaults fix."""
    _, path = two_variable_qp
    code, summary = _solve_json(capsys, str(path), "--chip-exact")
    assert summary["scale_exponent"] == 0 and "refinement_passes" not in summary
    assert summary["relative_primal_residual"] > 0.1


def test_osqp_defaults_are_tight(stage_qps, tmp_path, capsys):
    """The control loop's 50 iterations at eps 1e-3 are not an answer to a file; the default
    OSQP solve matches Clarabel's optimum."""
    qp, _ = stage_qps(3).qp()
    path = tmp_path / "stage.npz"
    save_qp(qp, path)
    reference = solve_once(qp, "clarabel")
    code, summary = _solve_json(capsys, str(path), "--solver", "osqp")
    assert code == 0 and summary["status"] == "solved"
    assert abs(summary["objective"] - reference.objective) < 1e-6 * (1 + abs(reference.objective))
    _, loop = _solve_json(capsys, str(path), "--solver", "osqp", "--osqp-closed-loop")
    assert loop["iterations"] <= 50


def test_zero_rows_and_lps_are_taken_by_the_default_preconditioner(tmp_path, capsys):
    """A zero equality row (0 = 0) and a zero cost matrix (an LP): OSQP and the emulator's KKT
    preconditioner take them; lava's Ruiz cannot, and the message says which flag does."""
    zero_row = make_qp(sp.identity(2, format="csc"), np.array([1.0, -1.0]),
                       sp.csc_matrix([[1.0, 1.0], [0.0, 0.0]]), np.array([1.0, 0.0]), name="zr")
    lp = make_qp(sp.csc_matrix((2, 2)), np.array([1.0, 2.0]), sp.csc_matrix([[1.0, 1.0]]),
                 np.array([1.0]), lb=np.zeros(2), ub=np.ones(2), name="lp")
    for qp in (zero_row, lp):
        path = tmp_path / f"{qp.name}.npz"
        save_qp(qp, path)
        reference = solve_once(qp, "clarabel")
        for solver in ("osqp", "neuro"):
            code, summary = _solve_json(capsys, str(path), "--solver", solver)
            assert code == 0, (qp.name, solver, summary["status"])
            assert abs(summary["objective"] - reference.objective) < 1e-3 * (1 + abs(reference.objective))
        assert main(["solve", str(path), "--preconditioner", "lava"]) == 2
        err = capsys.readouterr().err
        assert "is zero" in err and "--preconditioner kkt" in err


def test_an_empty_qp_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "empty.npz"
    save_qp(make_qp(sp.csc_matrix((0, 0)), np.zeros(0), name="empty"), path)
    assert main(["solve", str(path), "--solver", "osqp"]) == 2
    assert "the QP has no variables" in capsys.readouterr().err


def test_huge_data_exits_1_with_out_of_range(tmp_path, capsys):
    path = tmp_path / "huge.npz"
    save_qp(make_qp(sp.identity(2, format="csc"), np.array([1e30, -1e30]),
                    sp.csc_matrix([[1.0, 1.0]]), np.array([1e30]), name="huge"), path)
    code, summary = _solve_json(capsys, str(path))
    assert code == 1 and summary["status"] == "out_of_range" and not summary["faithful_to_loihi"]


def test_out_in_a_new_folder_is_written_exactly_there(two_variable_qp, tmp_path, capsys):
    _, path = two_variable_qp
    out = tmp_path / "nodir" / "solution.out"
    assert main(["solve", str(path), "--out", str(out)]) == 0
    assert set(np.load(out, allow_pickle=False).files) >= {"x", "status", "summary_json"}
    assert [p.name for p in out.parent.iterdir()] == ["solution.out"]
