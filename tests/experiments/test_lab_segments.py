"""The lab's closed-loop segment score (`experiments.benchmarks.lab_segments`): a segment with the
prefix's own solver kept is the uninterrupted run's, bit for bit; handing the loop to a fresh
solver of the same configuration loses nothing the solver carries; a fall ranks last."""

from __future__ import annotations

import math
from dataclasses import asdict, replace

import numpy as np
import pytest

from experiments.benchmarks.convergence_lab import Candidate, SequenceSpec
from experiments.benchmarks.lab_metrics import geometric_mean, speed_error_ratio
from experiments.benchmarks.lab_segments import (
    SegmentOutcome,
    WindowLoop,
    segment_ticks,
)
from experiments.exceptions import ConfigError

# a 0.1 s OSQP prefix and a 0.2 s segment of the chip-native trot at N = 5 (a few seconds)
SPEC = SequenceSpec("trot_flat", horizon=5, start_s=0.1, duration_s=0.2)
SEGMENT_S = 0.2
EMULATOR = Candidate("c2-30", (("iterations", 30), ("condensing_stages", 2)))


def uninterrupted(solver: str, settings, tmp_path) -> tuple[float, tuple[float, ...]]:
    """The scored ticks' mean speed error and the end position of one run_walk to the segment's
    end (the walk's own loop, hooks and summary)."""
    from experiments.runs.walk import run_walk
    from sim.metrics import tracking_series

    k, n = segment_ticks(SPEC.start_s, SEGMENT_S, 50.0)
    walk = SPEC.walk_config(solver, settings, tmp_path, duration_s=(k + n + 1) / 50.0)
    result = run_walk(walk)
    window = int(round(walk.mpc.gait.period_s * 50.0))
    speed = tracking_series(result.outcome.series, window)["speed_error_avg_mps"][k + 1:k + 1 + n]
    end = result.outcome.series.column("base_pos_world_m", (3,))[-1]
    return float(np.mean(speed)), tuple(float(v) for v in end)


def test_osqp_kept_reproduces_osqps_uninterrupted_walk_bit_for_bit(tmp_path):
    from experiments.runs.solver_settings import osqp_settings

    window = WindowLoop(SPEC, SEGMENT_S)
    kept = window.segment(None)
    again = window.segment(None)  # the parent's state is untouched by a child
    assert replace(again, wall_time_s=kept.wall_time_s) == kept
    assert not kept.fell and kept.ticks == 11 and kept.solver_failures == 0
    speed, end = uninterrupted("osqp", osqp_settings(formulation="chip_native"), tmp_path)
    assert kept.mean_speed_error_mps == speed
    assert kept.base_pos_end_world_m == end


def test_a_fresh_emulator_takes_over_its_own_loop_bit_for_bit():
    """The swap (a fresh solver set up on the run's first QP, warm-started by the controller)
    continues an emulator's loop exactly as the emulator it replaces would have."""
    settings = EMULATOR.settings()
    window = WindowLoop(SPEC, SEGMENT_S, reference=("neuro", settings))
    kept, swapped = window.segment(None), window.segment("neuro", settings)
    assert swapped.mean_speed_error_mps == kept.mean_speed_error_mps
    assert swapped.base_pos_end_world_m == kept.base_pos_end_world_m
    assert swapped.faithful_to_loihi_ticks == kept.faithful_to_loihi_ticks == 11
    other = window.segment("neuro", Candidate("c2-5", (("iterations", 5),)).settings())
    assert other.base_pos_end_world_m != kept.base_pos_end_world_m  # the swap takes effect


def test_a_fall_ranks_last():
    def run(error: float, fell: bool = False) -> SegmentOutcome:
        return SegmentOutcome(fell, 1.0 if fell else None, error, 0, None, 11, (0.0, 0.0, 0.3),
                              0.1)

    def ratio(a: SegmentOutcome, b: SegmentOutcome) -> float:
        return speed_error_ratio(asdict(a), asdict(b))

    reference = run(0.02)
    assert ratio(run(0.01), reference) == pytest.approx(0.5)
    fallen = ratio(run(0.001, fell=True), reference)  # a low error before it fell
    assert math.isinf(fallen)
    assert geometric_mean([0.5, fallen]) > geometric_mean([50.0, 50.0])


def test_segment_ticks():
    assert segment_ticks(2.0, 2.0, 50.0) == (100, 100)
    assert segment_ticks(5.5, 1.5, 50.0) == (275, 75)
    for bad in (0.01, 0.03):
        with pytest.raises(ConfigError, match="whole number"):
            segment_ticks(2.0, bad, 50.0)


def test_a_candidate_that_fell_in_a_segment_ranks_last_in_the_correlation():
    from experiments.benchmarks.lab_validation import rank_correlations

    keys = ("force_error_n", "u0_error_n", "x1_error", "cost_gap_p50", "eq_residual",
            "velocity_pull")
    segment = {"a": 0.6, "b": 0.9, "c": math.inf}  # c fell in its segment
    offline = {"a": 3.0, "b": 1.0, "c": 2.0}
    lab_out = {"candidates": {k: {"sequences": {"w": dict.fromkeys(keys, offline[k])}}
                              for k in segment},
               "segments": {"candidates": {k: {"score": v, "ratios": {"w": v}}
                                           for k, v in segment.items()}}}
    closed = {"a": 0.7, "b": 1.1, "c": 3.0}
    out = rank_correlations(lab_out, closed, {k: {"w": v} for k, v in closed.items()})
    assert out["by_score"]["segment"] == pytest.approx(1.0)
    assert out["by_sequence_segment"]["w"] == pytest.approx(1.0)
