"""Per-tick time breakdown of the closed loop (measure, linearise, build, solve, simulate, log) and
the real-time factor for several horizons, medians over repeated runs of the working tree; prints
a table and writes bench_loop.json."""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.benchmarks.loop import (
    bench_loop,
    bench_loop_against_revision,
    format_revision_table,
    format_table,
)
from experiments.cli.arg_types import positive_float, positive_int, positive_int_list


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--horizons", type=positive_int_list, default=(10, 25, 50),
                        help="comma-separated horizons N")
    parser.add_argument("--duration", type=positive_float, default=5.0,
                        help="simulated seconds per run")
    parser.add_argument("--solver", default="osqp",
                        choices=["osqp", "neuro", "pipg", "piqp", "riccati", "kkt"],
                        help="riccati, kkt: --formulation chip_native only")
    parser.add_argument("--formulation", default="hard", choices=["hard", "chip_native"],
                        help="the MPC's QP formulation")
    parser.add_argument("--robot", default="anymal_like", metavar="NAME|FILE.xml",
                        help="the robot (as walk --robot; not with --baseline)")
    parser.add_argument("--repeats", type=positive_int, default=3,
                        help="runs per horizon (the figures are their medians)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_loop"),
                        help="folder for bench_loop.json and the runs' outputs")
    parser.add_argument("--no-record", action="store_true", help="measure without the recorder")
    parser.add_argument("--baseline", metavar="REV", default=None,
                        help="measure git revision REV beside the working tree (a temporary "
                             "worktree; each run a fresh `quadmpc walk`, whole runs alternating) "
                             "and report the ratios")


def run(args: argparse.Namespace) -> int:
    from experiments.cli.options import check_solver_formulation
    from experiments.exceptions import ConfigError
    from experiments.outputs import prepare_output_dir, write_json
    from experiments.runs.provenance import to_jsonable
    from experiments.runs.robot_choice import robot_choice

    check_solver_formulation("--solver", args.solver, args.formulation)
    if args.baseline is not None and args.robot != "anymal_like":
        raise ConfigError("--robot with --baseline: a revision's walk may not know the robot; "
                          "compare revisions on the default robot")
    robot_choice(args.robot, option="--robot")  # a bad robot is refused before any output
    out = prepare_output_dir(args.out, option="--out")
    if args.baseline is not None:
        report = bench_loop_against_revision(args.baseline, list(args.horizons), args.duration,
                                             args.solver, out, record=not args.no_record,
                                             repeats=args.repeats, formulation=args.formulation)
        table = format_revision_table(report)
    else:
        report = bench_loop(list(args.horizons), args.duration, args.solver, out,
                            record=not args.no_record, repeats=args.repeats,
                            formulation=args.formulation, robot=args.robot)
        table = format_table(report)
    path = write_json(out / "bench_loop.json", to_jsonable(report))
    print(table)
    print(f"\nwritten: {path}")
    return 0
