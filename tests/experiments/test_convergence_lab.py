"""The convergence lab (`experiments.benchmarks.convergence_lab`): the chained replay of the
configuration that drove a capture reproduces that run's solutions bit for bit, the exact optima
are Clarabel's, the scores of an exact plan are zero, and candidates parse into settings."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.benchmarks.convergence_lab import (
    Candidate,
    SequenceSpec,
    exact_solution,
    lab_score,
    load_sequence,
    replayed_plans,
    score_plan,
    velocity_pull,
)
from experiments.exceptions import ConfigError

SPEC = SequenceSpec("trot_flat", horizon=5, start_s=0.1, duration_s=0.2)
CAPTURING = Candidate("capturing", (("iterations", 30), ("condensing_stages", 2)))


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """A 0.3 s chip-native trot at N = 5 driven by the emulator, captured as a lab sequence."""
    from experiments.capture.qp_capture import QpCaptureHook
    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig

    root = tmp_path_factory.mktemp("lab")
    hook = QpCaptureHook(root / SPEC.folder, metadata={"seed": 0})
    run_walk(WalkConfig(mpc=MpcConfig(horizon=5, formulation="chip_native"),
                        loop=LoopConfig(duration_s=0.3), solver="neuro",
                        solver_settings=CAPTURING.settings(), record=False, progress=False,
                        output_dir=root / "walk"), extra_hooks=(hook,))
    return load_sequence(SPEC, root)


def test_chained_replay_of_the_capturing_configuration_is_bit_exact(sequence):
    plans = list(replayed_plans(sequence, CAPTURING.settings(), "chained"))
    assert len(plans) == len(sequence.entries) == 10
    for (i, z, _, usable), entry in zip(plans[1:], sequence.entries[1:]):
        assert usable
        assert np.array_equal(z, entry.solution), i


def test_exact_optima_are_clarabels(sequence):
    from qp.clarabel_adapter import ClarabelSettings
    from qp.registry import solve_once

    qp = sequence.entries[3].qp
    z, _ = exact_solution(qp)
    ref = solve_once(qp, "clarabel", settings=ClarabelSettings(1e-10, 1e-10, 1e-10)).x
    assert np.max(np.abs(z - ref)) <= 1e-9 * (1.0 + np.max(np.abs(ref)))
    assert np.array_equal(sequence.exact_z[4], exact_solution(sequence.entries[3].qp)[0])


def test_an_exact_plan_scores_zero(sequence):
    scores = score_plan(sequence, 4, sequence.exact_z[5])
    assert scores["force_error_n"] == 0.0 and scores["u0_error_n"] == 0.0
    assert abs(scores["cost_gap"]) < 1e-8 and scores["eq_residual"] < 1e-10
    worse = score_plan(sequence, 4, sequence.exact_z[5] + 0.01)
    assert worse["force_error_n"] == pytest.approx(0.01) and worse["cost_gap"] > 0


def test_velocity_offset_against_a_dense_solve_and_the_pull_by_hand(sequence):
    from mpc import centroidal_indices as ix
    from mpc.stage_layout import StageLayout

    qp, z_star = sequence.entries[4].qp, sequence.exact_z[5]
    z_ref = np.linalg.solve(qp.P.toarray(), -qp.q)  # the tracking reference, densely
    v = StageLayout.of_qp(qp).x_indices()[1, ix.MOMENTUM_LIN]
    scores = score_plan(sequence, 4, z_star)
    # the exact plan is its own rollout: both offsets are its stage-1 velocity minus z_ref's
    np.testing.assert_allclose(scores["exact_velocity_offset_mps"], z_star[v] - z_ref[v],
                               atol=1e-9)
    np.testing.assert_allclose(scores["velocity_offset_mps"], z_star[v] - z_ref[v], atol=1e-6)
    exact = np.array([[2.0, 0.0, 0.0], [2.0, 2.0, 0.0], [2.0, -2.0, 0.0]])  # mean (2, 0, 0)
    assert velocity_pull(exact, exact) == pytest.approx(1.0)
    assert velocity_pull(exact / 2, exact) == pytest.approx(2.0)  # twice as close, on average
    assert velocity_pull(np.array([[0.0, 3.0, 4.0]]), exact) == pytest.approx(2.0 / 5.0)


def test_candidates_parse_into_settings():
    c = Candidate.parse("x:iterations=40,condensing_stages=3,mu_floor_fraction=0.5,"
                        "beta_doubling=7:2,precision=float")
    s = c.settings()
    assert s.iterations == 40 and s.host.condensing_stages == 3
    assert s.host.step_choice.mu_floor_fraction == 0.5
    assert (s.algorithm.beta_schedule.g_idx, s.algorithm.beta_schedule.g_fac) == (7, 2)
    assert s.algorithm.precision == "float"
    with pytest.raises(ConfigError, match="x"):
        Candidate.parse("x:no_such_option=1").settings()
    with pytest.raises(ConfigError):
        Candidate.parse(":iterations=3")
    assert lab_score({"a": {"force_error_n": 2.0}, "b": {"force_error_n": 8.0}}) == (
        pytest.approx(4.0))


def test_every_candidate_runs_the_condensing_and_budget_its_label_names():
    import re

    from experiments.benchmarks.convergence_lab import CANDIDATE_SETS

    for candidate in {c for group in CANDIDATE_SETS.values() for c in group}:
        stages, iterations = map(int, re.match(r"c(\d+)-(\d+)", candidate.label).groups())
        settings = candidate.settings()
        assert (settings.host.condensing_stages, settings.iterations) == (stages, iterations), (
            candidate.label)
