"""The emulator's host options on the command line reach its settings, within their bounds."""

from __future__ import annotations


def test_walk_sets_the_host_scale_and_refuses_one_outside_its_range(capsys):
    from experiments.cli.main import build_parser, main
    from experiments.cli.options import solver_settings_from_args
    from neuro_solver.settings import SCALE_EXPONENT_LIMITS

    def settings(*extra: str):
        args = build_parser().parse_args(["walk", "--solver", "neuro", "--formulation",
                                          "chip_native", *extra])
        return solver_settings_from_args("neuro", args)
    assert settings().host.scale_exponent == 12  # the closed loop's default
    assert settings("--scale-exponent", "10").host.scale_exponent == 10
    too_large = str(SCALE_EXPONENT_LIMITS[1] + 1)
    assert main(["walk", "--solver", "neuro", "--scale-exponent", too_large]) == 2
    assert "--scale-exponent" in capsys.readouterr().err

