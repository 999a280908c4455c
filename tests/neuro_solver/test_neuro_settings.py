"""Every invalid setting raises SettingsError naming the value."""

import re

import pytest

from neuro_solver.exceptions import SettingsError
from neuro_solver.settings import (
    OPTION_GROUPS,
    AlphaSchedule,
    BetaSchedule,
    ChipAlgorithm,
    HostPreprocessing,
    NeuroSettings,
    StepSize,
    StepSizeChoice,
    TextbookPipgSettings,
)


@pytest.mark.parametrize("kwargs, text", [
    ({"precision": "double"}, "precision must be one of ('fixed', 'float'), got 'double'"),
    ({"iterations": 0}, "iterations must be an int in [1, 10000000], got 0"),
    ({"alpha": 0.5}, "0.5"),
    ({"precision": "float", "beta": -1.0}, "-1.0"),
    ({"ruiz_iterations": -1}, "ruiz_iterations must be an int in [0, 100], got -1"),
    ({"scale_exponent": 99}, "scale_exponent must be an int in [-40, 40], got 99"),
    ({"initial_state": "hot"}, "initial_state must be one of ('zero', 'warm', 'previous'), got 'hot'"),
    ({"weight_rounding": "ceil"}, "weight_rounding must be one of ('floor', 'nearest'), got 'ceil'"),
    ({"preconditioner": "osqp"}, "preconditioner must be one of ('lava', 'kkt'), got 'osqp'"),
    ({"weight_exponents": "column"}, "weight_exponents must be one of"),
    ({"weight_synapses": 4}, "weight_synapses must be an int in [1, 3], got 4"),
    ({"alpha_schedule": (100, 100, 0)}, "alpha_schedule must be AlphaSchedule"),
    ({"beta_schedule": (3, 2)}, "beta_schedule must be BetaSchedule"),
    ({"step_choice": None}, "step_choice must be StepSizeChoice"),
    ({"sigma_delta": 4}, "sigma_delta must be SigmaDelta, got 4"),
    ({"iterations": 2.5}, "2.5"),
    ({"weight_synapses": 2}, "needs weight_rounding='nearest'"),
    ({"backend": "scipy"}, "unknown emulator option(s) ['backend']"),
    ({"weight_deadband_lsb": -1}, "weight_deadband_lsb must be an int in [0, 252], got -1"),
    ({"weight_deadband_lsb": 2, "precision": "float"}, "got precision='float'"),
    ({"weight_deadband_lsb": 2, "weight_exponents": "row"}, "weight_exponents='row'"),
    ({"deadband_exact_stages": 2}, "cost_deadband_lsb > 0, got 0 and None"),
    ({"cost_deadband_lsb": 300}, "cost_deadband_lsb must be an int in [0, 252], got 300"),
    ({"cost_deadband_lsb": 8, "precision": "float"}, "cost_deadband_lsb=8) holds"),
])
def test_invalid_neuro_settings(kwargs, text):
    with pytest.raises(SettingsError, match=re.escape(text)):
        NeuroSettings().with_options(**kwargs)


def test_options_are_grouped_by_concern_and_named_once():
    """Every option lives in one group; `with_options` changes only the named ones, and the
    presets the closed loop and the golden test use are built from it."""
    assert set(OPTION_GROUPS.values()) == {"algorithm", "host", "chip_options", "implementation"}
    assert OPTION_GROUPS["iterations"] == "algorithm"
    assert OPTION_GROUPS["scale_exponent"] == "host" and OPTION_GROUPS["step_choice"] == "host"
    assert OPTION_GROUPS["sigma_delta"] == "chip_options"
    assert OPTION_GROUPS["count_events"] == "implementation"
    changed = NeuroSettings().with_options(iterations=7, dual_warm_start=True)
    assert changed.algorithm == ChipAlgorithm(iterations=7) and changed.iterations == 7
    assert changed.host == HostPreprocessing(dual_warm_start=True)
    assert changed.chip_options == NeuroSettings().chip_options
    tutorial = NeuroSettings.loihi_tutorial()
    assert (tutorial.algorithm.alpha, tutorial.algorithm.beta) == (StepSize(160, -8),
                                                                    StepSize(7, -10))
    assert tutorial.algorithm.initial_state == "zero" and tutorial.host.scale_exponent == 0
    preset = NeuroSettings.closed_loop(iterations=5)
    assert preset.iterations == 5 and preset.host.preconditioner == "kkt"
    with pytest.raises(SettingsError, match="host must be HostPreprocessing"):
        NeuroSettings(host={"scale_exponent": 12})


@pytest.mark.parametrize("factory, text", [
    (lambda: StepSize(0, -8), "0"), (lambda: StepSize(160, 3), "3"),
    (lambda: AlphaSchedule(-1, 100, 0), "-1"), (lambda: BetaSchedule(3, -2), "-2"),
    (lambda: StepSizeChoice(curvature_margin=-0.1), "-0.1"),
    (lambda: StepSizeChoice(mu_floor_fraction=0.0), "0.0"),
    (lambda: StepSizeChoice(schedule_product_cap=0.0), "0.0"),
    (lambda: TextbookPipgSettings(schedule="fast"), "schedule must be one of"),
    (lambda: TextbookPipgSettings(omega=-2.0), "-2.0"),
    (lambda: StepSize.from_value(float("nan")), "nan"),
    (lambda: StepSize(160.0, -8), "160.0"),
    (lambda: StepSizeChoice(mantissa_bits=30), "30"),
    (lambda: StepSizeChoice(lanczos_tol=2.0), "2.0"),
    (lambda: TextbookPipgSettings(iterations=0), "0"),
])
def test_invalid_parts(factory, text):
    with pytest.raises(SettingsError, match=text):
        factory()


def test_step_size_from_value_rounds_down():
    s = StepSize.from_value(0.6134)
    assert s.value <= 0.6134 and s.mantissa < 256 and s == StepSize(157, -8)


def test_the_weight_deadband_is_a_chip_realisable_host_choice():
    labels = NeuroSettings.closed_loop(weight_deadband_lsb=4, cost_deadband_lsb=16,
                                       deadband_exact_stages=4).option_labels()
    assert {labels[n] for n in ("weight_deadband_lsb", "cost_deadband_lsb",
                                "deadband_exact_stages")} == {"chip-realisable"}
    assert "weight_deadband_lsb" not in NeuroSettings.closed_loop().option_labels()
