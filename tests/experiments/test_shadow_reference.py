"""The default shadow reference (PIQP, set up once and updated along the run's QPs, as the shadow hook
runs it) against an independent interior-point solve, Clarabel at tolerances of 1e-12, on QPs
captured from a closed-loop trot at the default horizon N = 25: objective within 1e-7 of Clarabel's
relative to the tracking cost J* + c, solution within 1e-5 in the solver units of the QP's metadata
(contact forces in units of 100 N, everything else in its own unit)."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.capture.qp_capture import QpCaptureHook, load_capture
from experiments.runs.shadow import REFERENCES, ShadowReferenceHook, make_reference_solver
from qp.clarabel_adapter import ClarabelSettings
from qp.registry import solve_once
from qp.result import SolveStatus

TIGHT_CLARABEL = ClarabelSettings(1e-12, 1e-12, 1e-12, max_iter=400)


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """Every tick of a 1 s trot at N = 25, captured to disk and loaded back."""
    from experiments.runs.walk import WalkConfig, run_walk
    from sim.closed_loop import LoopConfig

    root = tmp_path_factory.mktemp("reference")
    run_walk(WalkConfig(loop=LoopConfig(duration_s=1.0), record=False, progress=False,
                        output_dir=root / "walk"),
             extra_hooks=(QpCaptureHook(root / "qps"),))
    return load_capture(root / "qps")


@pytest.mark.slow  # a captured walk and a tight Clarabel per QP: ~7 s on a cold clone
def test_piqp_reference_matches_tight_clarabel_on_captured_qps(capture):
    reference = make_reference_solver("piqp")
    checked = 0
    for i, entry in enumerate(capture.entries):
        qp = entry.qp
        if i == 0:
            reference.setup(qp)
        else:
            reference.update(qp)
        got = reference.solve()
        assert got.status is SolveStatus.SOLVED, (entry.tick, got.status)
        if i % 2:
            continue
        ip = solve_once(qp, "clarabel", settings=TIGHT_CLARABEL)
        assert ip.status is SolveStatus.SOLVED, (entry.tick, ip.status)
        tracking_cost = ip.objective + qp.objective_constant()
        assert abs(got.objective - ip.objective) <= 1e-7 * abs(tracking_cost), entry.tick
        unit = qp.variable_scale()
        np.testing.assert_allclose(got.x / unit, ip.x / unit, rtol=0, atol=1e-5,
                                   err_msg=f"tick {entry.tick}")
        assert got.primal_residual < 1e-9
        checked += 1
    assert checked >= 20


@pytest.mark.slow  # a captured walk and a tight Clarabel per QP: ~7 s on a cold clone
def test_reference_duals_satisfy_stationarity(capture):
    """The duals the adapter returns are in the QP's convention (P x + q + A'y + G'z + y_b = 0)."""
    entry = capture.entries[len(capture.entries) // 2]
    result = solve_once(entry.qp, "piqp")
    assert result.status is SolveStatus.SOLVED
    assert result.dual_residual < 1e-7


def test_every_reference_name_is_accepted_and_others_are_not():
    for name in REFERENCES:
        ShadowReferenceHook(name, horizon=5)
    with pytest.raises(ValueError, match="--reference 'gurobi'"):
        ShadowReferenceHook("gurobi", horizon=5)
