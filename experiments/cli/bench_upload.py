"""The chip's weight-and-bias upload per tick under each upload design (full re-upload, changed
values only, power-of-two scaling, weights refreshed every K ticks, a weight dead-band) against
the walk's tracking, per horizon; prints a table and writes bench_upload.json."""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.cli.arg_types import (
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int_list,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from experiments.benchmarks.upload import DESIGNS

    parser.add_argument("--horizons", type=positive_int_list, default=(25, 100),
                        help="comma-separated horizons N")
    parser.add_argument("--duration", type=positive_float, default=10.0,
                        help="simulated seconds per walk")
    parser.add_argument("--designs", default=",".join(DESIGNS),
                        help=f"comma-separated, of {', '.join(DESIGNS)}")
    parser.add_argument("--seed", type=nonnegative_int, default=0,
                        help="seed of the initial joint noise (no effect without it)")
    parser.add_argument("--initial-joint-noise", type=nonnegative_float, default=0.0,
                        help="std of a seeded perturbation of the initial joint angles [rad]")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_upload"),
                        help="folder for bench_upload.json and the walks' outputs")


def run(args: argparse.Namespace) -> int:
    from experiments.benchmarks.upload import DESIGNS, format_upload_table, run_upload_bench
    from experiments.exceptions import ConfigError
    from experiments.outputs import prepare_output_dir, write_json
    from experiments.runs.provenance import to_jsonable

    designs = tuple(d.strip() for d in args.designs.split(",") if d.strip())
    unknown = sorted(set(designs) - set(DESIGNS))
    if unknown or not designs:
        raise ConfigError(f"--designs {args.designs!r}: unknown {unknown}; use {', '.join(DESIGNS)}")
    if "changed" not in designs:
        designs = ("changed", *designs)  # the ratios' baseline
    out = prepare_output_dir(args.out, option="--out")
    report = run_upload_bench(tuple(args.horizons), args.duration, out, designs, args.seed,
                              args.initial_joint_noise)
    path = write_json(out / "bench_upload.json", to_jsonable(report))
    print(format_upload_table(report))
    print(f"\nwritten: {path}")
    return 0
