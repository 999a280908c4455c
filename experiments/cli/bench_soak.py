"""Soak benchmark: a long recorded walk (default 10 simulated minutes) with the process's resident
memory sampled every few seconds; prints start, value at 30 s, peak and end memory and the
slope, and writes bench_soak.json. Takes about as long as it simulates (the default trot runs
near real time with OSQP)."""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.cli.arg_types import positive_float


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=positive_float, default=600.0,
                        help="simulated seconds of walking")
    parser.add_argument("--sample-every", type=positive_float, default=5.0,
                        help="wall seconds between memory samples")
    parser.add_argument("--solver", default="osqp", choices=["osqp", "neuro", "pipg"])
    parser.add_argument("--no-record", action="store_true", help="walk without the recorder")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_soak"),
                        help="folder for bench_soak.json and the walk's outputs")


def run(args: argparse.Namespace) -> int:
    from experiments.benchmarks.soak import bench_soak, format_table
    from experiments.outputs import prepare_output_dir, write_json
    from experiments.runs.provenance import to_jsonable

    out = prepare_output_dir(args.out, option="--out")
    report = bench_soak(args.duration, out, args.sample_every, args.solver,
                        record=not args.no_record)
    path = write_json(out / "bench_soak.json", to_jsonable(report))
    print(format_table(report))
    print(f"\nwritten: {path}")
    return 0
