"""Per-iteration wall time of the Loihi 2 emulator's compiled kernel against three bare scipy
sparse mat-vecs on the same integer matrices, side by side, as a ratio; prints a table and writes
JSON (`--baseline REV`: the same at a git revision beside the working tree). `--qp-solvers` times
the host QP solvers along captured QPs instead, `--exact-solvers` the exact riccati and kkt
solvers beside PIQP and OSQP on chip-native captures (experiments.benchmarks.exact_solvers),
`--hard-solvers` the CPU solvers of the hard QPs (experiments.benchmarks.hard_solvers)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from experiments.benchmarks.solver import DEFAULT_HORIZONS, run_bench
from experiments.cli.arg_types import (
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
    positive_int_list,
)


def _capture_folder(out: Path) -> Path:
    """The captures' default folder beside --out: OUT's stem + "-captures" (never OUT itself,
    which the JSON is written to)."""
    return out.parent / (out.stem + "-captures")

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
    parser.add_argument("--baseline", metavar="REV", default=None,
                        help="also run this benchmark at git revision REV (a temporary worktree), "
                             "whole runs alternating with the working tree's, and report the "
                             "ratios baseline / current")
    parser.add_argument("--baseline-repeats", type=positive_int, default=3,
                        help="alternating runs per side with --baseline")
    q = parser.add_argument_group("host QP solvers (--qp-solvers)")
    q.add_argument("--qp-solvers", action="store_true",
                   help="instead of the emulator: the shadow reference candidates and the loop's "
                        "OSQP, new paths beside the earlier ones, per tick along captured QPs")
    q.add_argument("--capture", type=Path, default=None, metavar="DIR",
                   help="a QP capture folder (walk --capture); default: capture a fresh trot")
    q.add_argument("--capture-seconds", type=positive_float, default=2.0,
                   help="simulated seconds of the fresh capture (N = 25)")
    q.add_argument("--accuracy-every", type=positive_int, default=5,
                   help="score against Clarabel at 1e-12 on every k-th tick")
    e = parser.add_argument_group("exact solvers (--exact-solvers)")
    e.add_argument("--exact-solvers", action="store_true",
                   help="instead of the emulator: riccati and kkt beside PIQP (sparse_multistage, "
                        "eps 1e-6) and the loop's OSQP, per tick along captured chip-native "
                        "chains, with the KKT library candidates and a riccati profile")
    e.add_argument("--exact-horizons", type=positive_int_list, default=(25, 100, 175),
                   help="horizons N of the chip-native captures")
    e.add_argument("--exact-passes", type=positive_int, default=1,
                   help="passes over each capture (times from all; also each solver's best "
                        "pass p50)")
    e.add_argument("--capture-root", type=Path, default=None, metavar="DIR",
                   help="DIR/N<h>/qps: reused where a capture exists, else captured there "
                        "(--capture-seconds of chip-native trot); default: OUT-captures beside --out")
    h = parser.add_argument_group("hard-QP solvers (--hard-solvers)")
    h.add_argument("--hard-solvers", action="store_true",
                   help="instead of the emulator: the loop's OSQP beside PIQP at control "
                        "tolerances, per tick along captured hard chains (--capture-root DIR/"
                        "N<h>/qps, reused or captured; docs/hard-qp-solvers.md)")
    h.add_argument("--hard-horizons", type=positive_int_list, default=(25, 100),
                   help="horizons N of the hard captures")
    h.add_argument("--hard-passes", type=positive_int, default=1,
                   help="passes over each capture (times from all; also each solver's best "
                        "pass p50)")
    h.add_argument("--hard-loop-seconds", type=nonnegative_float, default=0.0,
                   help="also walk the default trot this long at each horizon, the loop "
                        "solvers side by side in one process, tick by tick (0: no walk)")


def run_qp_solvers(args: argparse.Namespace) -> int:
    from experiments.benchmarks.qp_solvers import (
        capture_chain,
        format_qp_solver_table,
        run_qp_solver_bench,
    )
    from experiments.outputs import prepare_output_file, write_json
    from experiments.runs.provenance import provenance, to_jsonable

    prepare_output_file(args.out, option="--out")
    if args.capture is not None and not args.capture.is_dir():
        print(f"quadmpc bench solver: --capture {args.capture}: not a folder", file=sys.stderr)
        return 2
    qp_dir = args.capture
    if qp_dir is None:
        qp_dir = capture_chain(_capture_folder(args.out), horizon=25, duration_s=args.capture_seconds)
    report = run_qp_solver_bench(qp_dir, accuracy_every=args.accuracy_every)
    report["provenance"] = provenance(0)
    print(format_qp_solver_table(report))
    write_json(args.out, to_jsonable(report))
    print(f"wrote {args.out}")
    return 0


def _bench_arguments(args: argparse.Namespace) -> list[str]:
    """The options this run was given, as both revisions' `bench solver` take them."""
    out = ["--horizons", ",".join(map(str, args.horizons)), "--iterations", str(args.iterations),
           "--repeats", str(args.repeats), "--precision", args.precision, "--seed", str(args.seed)]
    if args.qp_dir is not None:
        out += ["--qp-dir", str(args.qp_dir.resolve())]
    if args.no_friction:
        out.append("--no-friction")
    if args.with_uncounted:
        out.append("--with-uncounted")
    return out


def run_baseline(args: argparse.Namespace) -> int:
    from experiments.benchmarks.solver import format_revision_table, run_against_revision
    from experiments.outputs import write_json
    from experiments.runs.provenance import provenance

    report = run_against_revision(args.baseline, _bench_arguments(args), args.baseline_repeats,
                                  args.out.parent / (args.out.stem + "-runs"))
    report["provenance"] = provenance(args.seed)
    print(format_revision_table(report))
    write_json(args.out, report)
    print(f"wrote {args.out}")
    return 0


def _run_capture_bench(args: argparse.Namespace, bench: Any, table: Any, **options: Any) -> int:
    """One of the benchmarks along captured chains (--exact-solvers, --hard-solvers): the
    captures under --capture-root (default OUT-captures beside --out), the table printed, the
    report with the machine's load and provenance written to --out."""
    import os

    from experiments.outputs import prepare_output_file, write_json
    from experiments.runs.provenance import provenance, to_jsonable

    prepare_output_file(args.out, option="--out")
    if args.capture_root is not None and args.capture_root.exists() and (
            not args.capture_root.is_dir()):
        print(f"quadmpc bench solver: --capture-root {args.capture_root}: not a folder",
              file=sys.stderr)
        return 2
    root = args.capture_root if args.capture_root is not None else _capture_folder(args.out)
    load_before = os.getloadavg()[0]
    report = bench(root, capture_seconds=args.capture_seconds,
                   accuracy_every=args.accuracy_every, **options)
    report["load_average_1min"] = [load_before, os.getloadavg()[0]]
    report["provenance"] = provenance(0)
    print(table(report))
    write_json(args.out, to_jsonable(report))
    print(f"wrote {args.out}")
    return 0


def run_exact_solvers(args: argparse.Namespace) -> int:
    from experiments.benchmarks.exact_solvers import (
        format_exact_solver_table,
        run_exact_solver_bench,
    )

    return _run_capture_bench(args, run_exact_solver_bench, format_exact_solver_table,
                              horizons=tuple(args.exact_horizons), passes=args.exact_passes)


def run_hard_solvers(args: argparse.Namespace) -> int:
    from experiments.benchmarks.hard_solvers import (
        format_hard_solver_table,
        run_hard_solver_bench,
    )

    return _run_capture_bench(args, run_hard_solver_bench, format_hard_solver_table,
                              horizons=tuple(args.hard_horizons), passes=args.hard_passes,
                              loop_seconds=args.hard_loop_seconds)


def run(args: argparse.Namespace) -> int:
    from experiments.outputs import prepare_output_file

    if sum((args.qp_solvers, args.exact_solvers, args.hard_solvers)) > 1:
        print("quadmpc bench solver: --qp-solvers, --exact-solvers and --hard-solvers are "
              "separate benchmarks; give one", file=sys.stderr)
        return 2
    if args.hard_solvers:
        return run_hard_solvers(args)
    if args.exact_solvers:
        return run_exact_solvers(args)
    if args.qp_solvers:
        return run_qp_solvers(args)
    if args.baseline is not None:
        prepare_output_file(args.out, option="--out")
        return run_baseline(args)
    prepare_output_file(args.out, option="--out")
    names = ["fixed", "float"] if args.precision == "both" else [args.precision]
    precisions = [(p, True) for p in names]
    if args.with_uncounted:
        precisions += [(p, False) for p in names]
    import os

    from experiments.outputs import write_json
    from experiments.runs.provenance import provenance

    load_before = os.getloadavg()[0]
    rows = run_bench(list(args.horizons), args.qp_dir, args.iterations, args.repeats, precisions,
                     not args.no_friction, args.seed)
    print(f"{'qp':>10} {'precision':>9} {'counters':>8} {'n':>6} {'neurons':>8} {'(paper)':>8} "
          f"{'synapses':>9} {'(paper)':>8} {'layout':>11} {'floor [us]':>10} "
          f"{'kernel [us]':>11} {'kernel/floor':>12}")
    for r in rows:
        print(f"{r['qp']:>10} {r['precision']:>9} {r['counters']!s:>8} {r['n']:>6} "
              f"{r['neurons']:>8} {r['paper_neurons']!s:>8} {r['synapses']:>9} "
              f"{r['paper_synapses']!s:>8} {r['kernel_layout']:>11} "
              f"{r['floor_time_s'] * 1e6:>10.1f} {r['compiled_time_s'] * 1e6:>11.1f} "
              f"{r['compiled_over_floor']:>12.2f}")
    write_json(args.out, {"iterations": args.iterations, "repeats": args.repeats, "rows": rows,
                          "load_average_1min": [load_before, os.getloadavg()[0]],
                          "provenance": provenance(args.seed)})
    print(f"wrote {args.out}")
    return 0
