"""Run one walking scenario once per solver and compare them in closed loop.

Every tick's QP is also solved by a shadow reference (PIQP at 1e-11 by default) to log the cost gap
(J - J*)/(J* + c) on the tracking cost, the distance to the reference and the constraint violation
of the applied plan.
Writes one .rrd per solver, summary.json (a list `runs` of walk summaries), summary.csv and PNG
plots. The emulator's inequality rows and bounds are labelled extensions (not on Intel's chip).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.cli.arg_types import positive_int, positive_int_list
from experiments.cli.options import add_scenario_arguments, robot_from_args, scenario_from_args

DEFAULT_SOLVERS = "piqp@hard,osqp@hard,osqp@chip_native,riccati@chip_native,neuro@chip_native"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--solvers", default=DEFAULT_SOLVERS,
                        help="comma-separated: osqp, neuro (= neuro-fixed), neuro-float, pipg, "
                             "clarabel, piqp, riccati, kkt (the last two: chip_native only); "
                             "SOLVER@FORMULATION runs it on that formulation, a bare SOLVER on "
                             "each of --formulation. The default compares the chip with the "
                             "strongest CPU baselines: PIQP on the hard QPs (their best, "
                             "docs/hard-qp-solvers.md), OSQP on both ('as in the paper') and the "
                             "exact riccati on the chip-native QPs, and the "
                             "emulator on the chip-native QPs at its faithful default")
    parser.add_argument("--reference", default="piqp", choices=["piqp", "osqp", "clarabel", "none"],
                        help="shadow reference solving every tick's QP (none: pure speed runs)")
    parser.add_argument("--iterations", type=positive_int, default=None,
                        help="PIPG iterations per tick for neuro/pipg (default: the emulator's)")
    parser.add_argument("--sweep-iterations", type=positive_int_list, default=None,
                        metavar="N1,N2,...",
                        help="run the fixed-point emulator at each iteration budget instead of "
                             "--solvers, e.g. 20,55,100,300")
    parser.add_argument("--out", type=Path, default=Path("runs/compare"), help="output folder")
    add_scenario_arguments(parser, many_formulations=True)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from experiments.cli.options import check_solver_formulation, naming
    from experiments.exceptions import ConfigError
    from experiments.outputs import prepare_output_dir
    from experiments.runs.compare import (
        CompareConfig,
        format_break_even,
        format_table,
        parse_solver_spec,
        plot_sweep,
        run_compare,
    )
    from experiments.runs.walk import WalkConfig
    from mpc.formulation import FORMULATIONS

    formulations = [f.strip() for f in args.formulation.split(",") if f.strip()]
    unknown = sorted(set(formulations) - set(FORMULATIONS))
    if not formulations or unknown:
        raise ConfigError(f"--formulation {args.formulation!r}: use one or more of "
                          f"{', '.join(FORMULATIONS)} (comma-separated)")
    args.formulation = formulations[0]
    mpc, loop, command = scenario_from_args(args)
    suffix = (lambda form: f"@{form}") if len(formulations) > 1 else (lambda form: "")
    if args.sweep_iterations:
        runs = tuple(replace(parse_solver_spec("neuro", b, form),
                             label=f"neuro-fixed-{b}it{suffix(form)}")
                     for form in formulations for b in args.sweep_iterations)
    else:
        runs = []
        with naming("--solvers"):
            for spec in (s.strip() for s in args.solvers.split(",") if s.strip()):
                name, _, form = spec.partition("@")
                if form and form not in FORMULATIONS:
                    raise ConfigError(f"--solvers {spec}: unknown formulation {form!r}; use "
                                      f"{', '.join(FORMULATIONS)}")
                for f in ([form] if form else formulations):
                    run = parse_solver_spec(name, args.iterations, f)
                    runs.append(replace(run, label=run.label + (f"@{f}" if form else suffix(f))))
        runs = tuple(runs)
    for run in runs:
        check_solver_formulation("--solvers", run.solver, run.formulation,
                                 args.foot_velocity_rows)
    labels = [r.label for r in runs]
    repeated = sorted({label for label in labels if labels.count(label) > 1})
    if repeated:
        option = "--sweep-iterations" if args.sweep_iterations else "--solvers"
        raise ConfigError(f"{option}: {', '.join(repeated)} given twice (each run writes the "
                          f"folder of its label)")
    prepare_output_dir(args.out, option="--out", files=("summary.json", "summary.csv", "comparison.png"))
    scenario = WalkConfig(mpc=mpc, loop=loop, command=command, record=not args.no_record,
                          progress=not args.no_progress, robot_path=robot_from_args(args).path)
    config = CompareConfig(scenario=scenario, solvers=runs, reference=args.reference,
                           output_dir=args.out)
    combined = run_compare(config)
    print(format_table(combined["table"]))
    if combined.get("break_even"):
        print("\n" + format_break_even(combined["break_even"]))
    if args.sweep_iterations:
        path = plot_sweep(combined["table"], args.out)
        combined.setdefault("plots", []).append(str(path))
    print(f"\nsummary: {args.out / 'summary.json'}  table: {args.out / 'summary.csv'}")
    for p in combined.get("plots", []):
        print(f"plot: {p}")
    for r in combined["runs"]:
        if r.get("recording"):
            print(f"recording ({r['label']}): rerun {r['recording']}")
    return 0
