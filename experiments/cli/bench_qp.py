"""The paper's QP benchmark on our closed-loop MPC QPs (or any folder of qpsolvers .npz files):
iterations to an 8 % gap, times to solution, projected Loihi 2 time; writes results.json,
report.md and figures."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from experiments.benchmarks.qp import BenchQpConfig, run_bench_qp
from experiments.cli.arg_types import (
    add_max_file_argument,
    max_file_bytes,
    nonnegative_int,
    positive_float,
    positive_int,
)
from experiments.exceptions import BenchQpError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = BenchQpConfig()
    parser.add_argument("--quick", action="store_true",
                        help="horizons 5,25, 3 QPs each, 0.5 s trots, 150 iterations")
    parser.add_argument("--horizons", default=None,
                        help=f"comma-separated N (default {','.join(map(str, d.horizons))})")
    parser.add_argument("--qps-per-horizon", type=positive_int, default=None)
    parser.add_argument("--duration", type=positive_float, default=None,
                        help=f"simulated trot per horizon [s] (default {d.duration_s})")
    parser.add_argument("--iterations", type=positive_int, default=None,
                        help=f"emulator iterations per solve (default {d.iterations})")
    parser.add_argument("--qp-dir", type=Path, default=None,
                        help="capture root (N<h>/ folders): load what is there, capture the rest")
    parser.add_argument("--external-dir", type=Path, default=None,
                        help="benchmark every qpsolvers-layout .npz in this folder instead")
    add_max_file_argument(parser)
    parser.add_argument("--formulation", default="hard",
                        help="QP layouts to capture, comma-separated: hard, chip_native, "
                             "chip_native_foot_rows (the paper's: joint velocities and "
                             "foot-velocity rows kept), e.g. hard,chip_native")
    parser.add_argument("--emulator-host", default="lava", choices=("lava", "mpc", "closed_loop"),
                        help="the emulator's host-side choices: lava's (tutorial), mpc (kkt "
                             "preconditioner, nearest rounding, mu = lambda) or closed_loop (the "
                             "chip-native closed loop's settings, experiments/runs/"
                             "solver_settings.py)")
    parser.add_argument("--cpu-power", default=None,
                        help="CPU power behind OSQP's energy per solve: xeon-core (default when "
                             "no RAPL), desktop-package, laptop-package-15w, laptop-package-28w")
    parser.add_argument("--emulator-start", default="zero", choices=("zero", "shifted_duals"),
                        help="the emulator's start: zero (the paper's protocol) or the closed "
                             "loop's (captured primal warm start, previous optimal duals shifted "
                             "one stage)")
    parser.add_argument("--seed", type=nonnegative_int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_qp"))


def config_from_args(args: argparse.Namespace) -> BenchQpConfig:
    """BenchQpConfig from parsed options (--quick first, explicit options override it)."""
    config = BenchQpConfig.quick() if args.quick else BenchQpConfig()
    overrides: dict[str, Any] = {"out_dir": args.out, "qp_dir": args.qp_dir,
                                 "external_dir": args.external_dir, "seed": args.seed,
                                 "max_file_bytes": max_file_bytes(args),
                                 "formulations": tuple(f.strip() for f in
                                                       args.formulation.split(",") if f.strip()),
                                 "emulator_host": args.emulator_host,
                                 "cpu_power": args.cpu_power,
                                 "emulator_start": args.emulator_start}
    if args.horizons:
        try:
            overrides["horizons"] = tuple(int(h) for h in args.horizons.split(","))
        except ValueError as exc:
            raise BenchQpError(f"--horizons {args.horizons!r}: expected integers like 5,50") from exc
    for name, key in (("qps_per_horizon", "qps_per_horizon"), ("duration", "duration_s"),
                      ("iterations", "iterations")):
        if getattr(args, name) is not None:
            overrides[key] = getattr(args, name)
    return replace(config, **overrides)


def run(args: argparse.Namespace) -> int:
    import sys

    from experiments.capture.qp_capture import CaptureError
    from experiments.outputs import prepare_output_dir

    try:
        config = config_from_args(args)
        prepare_output_dir(config.out_dir, option="--out")
        results = run_bench_qp(config)
    except (BenchQpError, CaptureError) as exc:
        print(f"bench qp: {exc}", file=sys.stderr)
        return 2
    print(f"{'group':>10} {'n':>6} {'it8 fixed':>14} {'it8 float':>14} {'osqp cold ms':>13} "
          f"{'emu fixed ms':>13} {'loihi* ms':>10}")
    for g, a in results["groups"].items():
        def it(p, a=a):
            s = a["iterations_to_8_percent"][p]
            return "-" if s["mean"] is None else f"{s['mean']:.0f}±{s['std']:.0f} ({s['count']}/{s['of']})"

        def ms(key, a=a):
            v = a["time_s"][key]["median"]
            return "-" if v is None else f"{1e3 * v:.2f}"
        print(f"{g:>10} {a['n_variables']:>6} {it('fixed'):>14} {it('float'):>14} "
              f"{ms('osqp_cold'):>13} {ms('emulator_fixed_cpu_full_budget'):>13} "
              f"{ms('loihi_projected_to_8_percent'):>10}")
    print(f"(* Loihi 2 time is a projection; paper: ~55 iterations to 8 %.) "
          f"{results['wall_time_s']:.0f} s; outputs in {config.out_dir}")
    return 0
