"""Per-iteration wall time of the Loihi 2 emulator against three bare scipy sparse mat-vecs on the
same integer matrices, side by side; prints a table and writes JSON."""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.benchmarks.solver import DEFAULT_HORIZONS, run_bench
from experiments.cli.arg_types import nonnegative_int, positive_int, positive_int_list


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--horizons", type=positive_int_list, default=tuple(DEFAULT_HORIZONS),
                        help="synthetic MPC horizons N")
    parser.add_argument("--qp-dir", type=Path, help="use captured QP .npz files instead")
    parser.add_argument("--iterations", type=positive_int, default=100,
                        help="iterations per timed run")
    parser.add_argument("--repeats", type=positive_int, default=7,
                        help="timed runs per case (median)")
    parser.add_argument("--precision", choices=("fixed", "float", "both"), default="both")
    parser.add_argument("--no-friction", action="store_true",
                        help="equality-only synthetic QPs (Intel's solver class)")
    parser.add_argument("--with-uncounted", action="store_true",
                        help="also time runs with event counting off")
    parser.add_argument("--seed", type=nonnegative_int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench_solver.json"))


def run(args: argparse.Namespace) -> int:
    from experiments.outputs import prepare_output_file, write_json

    prepare_output_file(args.out, option="--out")
    horizons = list(args.horizons)
    names = ["fixed", "float"] if args.precision == "both" else [args.precision]
    precisions = [(p, True) for p in names]
    if args.with_uncounted:
        precisions += [(p, False) for p in names]
    rows = run_bench(horizons, args.qp_dir, args.iterations, args.repeats, precisions,
                     not args.no_friction, args.seed)
    print(f"{'qp':>16} {'precision':>9} {'counters':>8} {'n':>6} {'neurons':>8} "
          f"{'(paper)':>8} {'synapses':>9} {'(paper)':>8} {'iter [us]':>10} {'floor [us]':>11} "
          f"{'ratio':>6}")
    for r in rows:
        print(f"{r['qp']:>16} {r['precision']:>9} {r['counters']!s:>8} {r['n']:>6} "
              f"{r['neurons']:>8} {r['paper_neurons']!s:>8} {r['synapses']:>9} "
              f"{r['paper_synapses']!s:>8} "
              f"{r['iteration_time_s'] * 1e6:>10.1f} {r['floor_time_s'] * 1e6:>11.1f} "
              f"{r['ratio']:>6.2f}")
    write_json(args.out, {"iterations": args.iterations, "repeats": args.repeats, "rows": rows})
    print(f"wrote {args.out}")
    return 0
