"""Closed-loop cost of the emulator's chip options on the compare scenario (shadow reference on):
`bench precision` runs the fixed-point emulator with the published 8-bit weights, per-block and
per-row exponents and two synapses per weight against its float twin at the same budget;
`bench sigma-delta` runs plain messages and sigma-delta coding at several thresholds. Both print a
table (tracking, cost gap, synapses, messages, synaptic operations, projected Loihi 2 energy per
tick) and write JSON, Markdown and (sigma-delta) a figure."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments.cli.options import add_scenario_arguments, robot_from_args, scenario_from_args


def _common(parser: argparse.ArgumentParser, out: str) -> None:
    parser.add_argument("--iterations", type=int, default=None,
                        help="PIPG iterations per tick (default: the formulation's closed-loop "
                             "budget)")
    parser.add_argument("--reference", default="piqp", choices=["piqp", "osqp", "clarabel", "none"],
                        help="shadow reference scoring every tick (the cost gap)")
    parser.add_argument("--out", type=Path, default=Path(out), help="output folder")
    add_scenario_arguments(parser)


def add_precision_arguments(parser: argparse.ArgumentParser) -> None:
    from experiments.benchmarks.chip_options import PRECISION_VARIANTS

    parser.add_argument("--variants", default=",".join(PRECISION_VARIANTS),
                        help="comma-separated subset of the variants")
    _common(parser, "runs/bench_precision")


def add_sigma_delta_arguments(parser: argparse.ArgumentParser) -> None:
    from experiments.benchmarks.chip_options import DEFAULT_THRESHOLDS

    parser.add_argument("--thresholds", default=",".join(map(str, DEFAULT_THRESHOLDS)),
                        help="send thresholds in state units (at least four for the curve)")
    parser.add_argument("--halving-iterations", type=int, default=0,
                        help="halve the threshold every this many iterations (0: never)")
    _common(parser, "runs/bench_sigma_delta")


def _config(args: argparse.Namespace):
    from experiments.benchmarks.chip_options import ChipOptionsConfig
    from experiments.runs.walk import WalkConfig

    mpc, loop, command = scenario_from_args(args)
    scenario = WalkConfig(mpc=mpc, loop=loop, command=command, record=not args.no_record,
                          progress=not args.no_progress, robot_path=robot_from_args(args).path)
    return ChipOptionsConfig(scenario=scenario, formulation=args.formulation,
                             iterations=args.iterations, reference=args.reference,
                             output_dir=args.out)


def _errors() -> tuple[type[Exception], ...]:
    from experiments.exceptions import ExperimentError
    from mpc.exceptions import MpcError
    from qp.exceptions import QpError
    from sim.exceptions import SimError

    return (ExperimentError, MpcError, QpError, SimError, ValueError)


def run_precision_command(args: argparse.Namespace) -> int:
    from experiments.benchmarks.chip_options import PRECISION_VARIANTS, run_precision

    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = sorted(set(names) - set(PRECISION_VARIANTS))
    if not names or unknown:
        print(f"quadmpc bench precision: --variants {args.variants!r}: use a subset of "
              f"{', '.join(PRECISION_VARIANTS)}", file=sys.stderr)
        return 2
    try:
        result = run_precision(_config(args), {n: PRECISION_VARIANTS[n] for n in names})
    except _errors() as exc:
        print(f"quadmpc bench precision: {exc}", file=sys.stderr)
        return 2
    print((args.out / "precision.md").read_text())
    print(f"wrote {args.out / 'precision.json'}")
    return 0 if result["rows"] else 1


def run_sigma_delta_command(args: argparse.Namespace) -> int:
    from experiments.benchmarks.chip_options import run_sigma_delta

    try:
        thresholds = tuple(int(t) for t in args.thresholds.split(",") if t.strip())
    except ValueError:
        thresholds = ()
    if not thresholds or min(thresholds) < 0 or args.halving_iterations < 0:
        print(f"quadmpc bench sigma-delta: --thresholds {args.thresholds!r} must be comma-"
              "separated integers >= 0 and --halving-iterations >= 0", file=sys.stderr)
        return 2
    try:
        result = run_sigma_delta(_config(args), thresholds, args.halving_iterations)
    except _errors() as exc:
        print(f"quadmpc bench sigma-delta: {exc}", file=sys.stderr)
        return 2
    print((args.out / "sigma_delta.md").read_text())
    print(f"wrote {args.out / 'sigma_delta.json'} and {result['figure']}")
    return 0
