"""Solve one QP .npz file (qpsolvers, lava or quadmpc layout, e.g. a file `walk --capture` wrote)
with osqp, neuro (the Loihi 2 emulator), pipg (textbook float PIPG) or the exact riccati and kkt
solvers (equality-only QPs; riccati reads the stage structure a capture keeps); print objective,
residuals, status, iterations, time and counters, and optionally write the solution.

Defaults give a meaningful answer: OSQP at tight tolerances (eps 1e-7, polished); the emulator in
fixed point with host-side choices the chip runs unchanged (a host scale 2**s chosen so that its
states resolve the solution in 24 bits, nearest weight rounding, the KKT preconditioner, 1000
iterations, one pass of iterative refinement on the host). `--chip-exact` gives
lava-optimization's host code instead (s = 0, floor rounding, lava's Ruiz, 300 iterations, no
refinement), as in the published hardware run; any flag given explicitly overrides either.

Inequality rows and variable bounds are solved by the neuro emulator through extensions that are
NOT on Intel's chip; the printed `extensions_used` line says when they were needed. Exit code 0
when the solution is usable (solved, or the budget spent), 1 otherwise (infeasible, out of the
chip's range, numerical trouble).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from experiments.cli.arg_types import (
    add_max_file_argument,
    bounded_int,
    max_file_bytes,
    nonnegative_float,
    positive_float,
    positive_int,
)
from experiments.limits import MAX_OSQP_ITERATIONS, MAX_PIPG_ITERATIONS, MAX_REFINE_PASSES
from experiments.runs.solve import SolveConfig, run_solve

# Emulator settings without a flag given: meaningful answers (default) or lava's host code.
MEANINGFUL_DEFAULTS = {"iterations": 1000, "ruiz_iterations": 10, "weight_rounding": "nearest",
                       "preconditioner": "kkt", "scale_exponent": "auto", "refine": 1}
CHIP_EXACT_DEFAULTS = {"iterations": 300, "ruiz_iterations": 5, "weight_rounding": "floor",
                       "preconditioner": "lava", "scale_exponent": 0, "refine": 0}
OSQP_EPS = 1e-7
OSQP_MAX_ITER = 100_000


def _schedule(text: str, count: int, name: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{name} must be {count} comma-separated ints, got {text!r}") from None
    if len(values) != count:
        raise ValueError(f"{name} must be {count} comma-separated ints, got {text!r}")
    return values


def _scale_exponent(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 'auto' or an integer, got {text!r}") from None
    if not -40 <= value <= 40:
        raise argparse.ArgumentTypeError(f"must be in [-40, 40], got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="QP .npz (qpsolvers keys P,q,G,h,A,b,lb,ub, "
                        "lava keys A=Q,B=A,C=p,D=k, or a quadmpc capture file)")
    parser.add_argument("--solver", choices=("osqp", "neuro", "pipg", "piqp", "riccati", "kkt"),
                        default="neuro",
                        help="piqp: the shadow reference's PIQP (1e-11); riccati: a "
                             "stage-structured equality QP (a chip-native capture); kkt: any "
                             "equality-constrained QP")
    parser.add_argument("--layout", choices=("auto", "qpsolvers", "lava", "quadmpc"),
                        default="auto")
    parser.add_argument("--chip-exact", action="store_true",
                        help="neuro: lava-optimization's host settings (s = 0, floor weight "
                             "rounding, lava Ruiz, 300 iterations) instead of the defaults that "
                             "resolve the solution (auto s, nearest, kkt, 1000 iterations)")
    parser.add_argument("--precision", choices=("fixed", "float"), default="fixed",
                        help="neuro: chip integer arithmetic or its float64 twin")
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--iterations", type=bounded_int(1, MAX_PIPG_ITERATIONS),
                        help="PIPG iterations (default 1000; --chip-exact and pipg: 300)")
    budget.add_argument("--timesteps", type=bounded_int(2, 2 * MAX_PIPG_ITERATIONS),
                        help="chip timesteps T = 2 * iterations (even)")
    parser.add_argument("--alpha-mantissa", type=int, help="fixed: alpha = M * 2**E")
    parser.add_argument("--alpha-exponent", type=int, help="fixed: e.g. -8")
    parser.add_argument("--beta-mantissa", type=int, help="fixed: beta = M * 2**E")
    parser.add_argument("--beta-exponent", type=int, help="fixed: e.g. -10")
    parser.add_argument("--alpha", type=positive_float, help="float precision: alpha_0")
    parser.add_argument("--beta", type=positive_float, help="float precision: beta_0")
    parser.add_argument("--alpha-schedule", default="100,100,0", help="d_idx,d_int,d_fac")
    parser.add_argument("--beta-schedule", default="3,2", help="g_idx,g_fac")
    parser.add_argument("--ruiz-iterations", type=bounded_int(0, 100), default=None,
                        help="host Ruiz passes (default 10; --chip-exact and pipg: 5)")
    parser.add_argument("--weight-rounding", choices=("floor", "nearest"), default=None,
                        help="neuro: host rounding of 8-bit weights (floor = lava; nearest is "
                        "our option, still runnable on the chip; default nearest, "
                        "--chip-exact floor)")
    parser.add_argument("--preconditioner", choices=("lava", "kkt"), default=None,
                        help="neuro: lava's Ruiz (rejects zero rows) or OSQP-style KKT Ruiz "
                             "(our host-side option; default kkt, --chip-exact lava)")
    parser.add_argument("--equilibrate-A-after-D", dest="equilibrate_A_after_D",
                        action="store_true",
                        help="neuro: Ruiz factor of A computed on A D (not what lava does)")
    parser.add_argument("--curvature-margin", type=nonnegative_float, default=0.05,
                        help="auto step sizes: inflation of the lambda and sigma estimates")
    parser.add_argument("--mu-floor-fraction", type=positive_float, default=0.01,
                        help="auto step sizes: mu >= fraction * lambda")
    parser.add_argument("--schedule-product-cap", type=positive_float, default=1.0,
                        help="auto step sizes: cap on rho alpha_0 beta_0 sigma")
    parser.add_argument("--step-mantissa-bits", type=positive_int, default=8,
                        help="auto step sizes: mantissa width (fixed)")
    parser.add_argument("--omega", type=positive_float, help="pipg constant schedule: beta/alpha ratio")
    parser.add_argument("--scale-exponent", type=_scale_exponent, default=None,
                        help="neuro: host scale s (2**s), or 'auto': the largest s whose states "
                             "stay in 24 bits on the float twin (default auto; --chip-exact 0)")
    parser.add_argument("--refine", type=bounded_int(0, MAX_REFINE_PASSES), default=None,
                        help="neuro: passes of host-side iterative refinement, each one more run "
                             "on the same weights (default 1; --chip-exact 0)")
    parser.add_argument("--initial-state", choices=("zero", "warm", "previous"), default="zero")
    parser.add_argument("--correct-warm-start-quirk", action="store_true",
                        help="feed Q x0, A x0 into the first iteration (not what the chip does)")
    parser.add_argument("--no-counters", action="store_true", help="skip event counting")
    parser.add_argument("--textbook-schedule", choices=("constant", "theory"), default="constant",
                        help="pipg: step-size schedule")
    parser.add_argument("--osqp-eps", type=positive_float, default=OSQP_EPS,
                        help="osqp: eps_abs = eps_rel (polished, adaptive rho)")
    parser.add_argument("--osqp-max-iter", type=bounded_int(1, MAX_OSQP_ITERATIONS),
                        default=OSQP_MAX_ITER,
                        help="osqp: iteration cap")
    parser.add_argument("--osqp-closed-loop", action="store_true",
                        help="osqp: the control loop's settings instead (eps 1e-3, 25 "
                             "iterations on the hard QPs, fixed rho; what walk and compare run)")
    parser.add_argument("--out", type=Path, help="write SOLUTION.npz (x, status, iterations, "
                        "counters), exactly at this path")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_max_file_argument(parser)


def _osqp_settings(args: argparse.Namespace) -> Any:
    from dataclasses import replace

    from experiments.runs.solver_settings import osqp_settings
    from qp.osqp.adapter import OsqpSettings

    if args.osqp_closed_loop:
        return osqp_settings()
    return replace(OsqpSettings.reference(), eps_abs=args.osqp_eps, eps_rel=args.osqp_eps,
                   max_iter=args.osqp_max_iter)


def config_from_args(args: argparse.Namespace) -> SolveConfig:
    """Build the solver settings; raises SettingsError/ValueError with a clear message."""
    from neuro_solver.exceptions import SettingsError
    from neuro_solver.settings import (
        AlphaSchedule,
        BetaSchedule,
        ChipAlgorithm,
        HostPreprocessing,
        Implementation,
        NeuroSettings,
        StepSize,
        StepSizeChoice,
        TextbookPipgSettings,
    )

    base = CHIP_EXACT_DEFAULTS if args.chip_exact else MEANINGFUL_DEFAULTS

    def option(name: str) -> Any:
        value = getattr(args, name)
        return base[name] if value is None else value

    iterations = args.iterations
    if args.timesteps is not None:
        if args.timesteps < 2 or args.timesteps % 2:
            raise SettingsError(f"--timesteps must be even and >= 2 (T = 2N), got {args.timesteps}")
        iterations = args.timesteps // 2
    fixed_flags = (args.alpha_mantissa, args.alpha_exponent, args.beta_mantissa,
                   args.beta_exponent)
    settings: Any = None
    auto_scale = False
    choice = StepSizeChoice(curvature_margin=args.curvature_margin,
                            mu_floor_fraction=args.mu_floor_fraction,
                            schedule_product_cap=args.schedule_product_cap,
                            mantissa_bits=args.step_mantissa_bits)
    if args.solver == "neuro":
        if args.precision == "fixed" and (args.alpha is not None or args.beta is not None):
            raise SettingsError("--alpha/--beta are for --precision float; use --alpha-mantissa "
                                "and --alpha-exponent (value = M * 2**E) in fixed precision")

        def pair(m: int | None, e: int | None, name: str) -> StepSize | None:
            if m is None and e is None:
                return None
            if m is None or e is None:
                raise SettingsError(f"--{name}-mantissa and --{name}-exponent go together "
                                    f"(got mantissa={m}, exponent={e})")
            return StepSize(m, e)

        alpha: Any = pair(args.alpha_mantissa, args.alpha_exponent, "alpha")
        beta: Any = pair(args.beta_mantissa, args.beta_exponent, "beta")
        if args.precision == "float":
            alpha = args.alpha if args.alpha is not None else alpha
            beta = args.beta if args.beta is not None else beta
        scale = option("scale_exponent")
        auto_scale = scale == "auto"
        settings = NeuroSettings(
            algorithm=ChipAlgorithm(
                precision=args.precision, iterations=iterations or base["iterations"],
                alpha=alpha, beta=beta,
                alpha_schedule=AlphaSchedule(*_schedule(args.alpha_schedule, 3,
                                                        "--alpha-schedule")),
                beta_schedule=BetaSchedule(*_schedule(args.beta_schedule, 2, "--beta-schedule")),
                initial_state=args.initial_state,
                correct_warm_start_quirk=args.correct_warm_start_quirk),
            host=HostPreprocessing(
                preconditioner=option("preconditioner"), ruiz_iterations=option("ruiz_iterations"),
                equilibrate_A_after_D=args.equilibrate_A_after_D,
                weight_rounding=option("weight_rounding"),
                scale_exponent=0 if auto_scale else scale, step_choice=choice),
            implementation=Implementation(count_events=not args.no_counters))
    else:
        if any(v is not None for v in fixed_flags) or args.alpha is not None or (
                args.beta is not None):
            raise SettingsError(f"step-size flags apply to --solver neuro only, not {args.solver}")
        if args.solver in ("riccati", "kkt", "piqp"):
            settings = None  # piqp: its defaults, the shadow reference's 1e-11
        elif args.solver == "pipg":
            settings = TextbookPipgSettings(iterations=iterations or 300,
                                            ruiz_iterations=(5 if args.ruiz_iterations is None
                                                             else args.ruiz_iterations),
                                            schedule=args.textbook_schedule, omega=args.omega,
                                            step_choice=choice)
        else:
            settings = _osqp_settings(args)
    return SolveConfig(file=args.file, solver=args.solver, layout=args.layout,
                       solver_settings=settings, out=args.out, as_json=args.json,
                       auto_scale=auto_scale,
                       refine=option("refine") if args.solver == "neuro" else 0,
                       max_file_bytes=max_file_bytes(args))


def run(args: argparse.Namespace) -> int:
    from experiments.cli.options import naming
    from experiments.exceptions import ConfigError
    from experiments.outputs import prepare_output_file
    from neuro_solver.exceptions import PreconditioningError
    from qp.exceptions import QPFormatError, SolverError

    with naming("solver settings"):
        config = config_from_args(args)
    if args.out is not None:
        prepare_output_file(args.out, option="--out")
    try:
        summary = run_solve(config)
    except QPFormatError:
        raise
    except PreconditioningError as exc:
        raise ConfigError(f"{args.file}: {exc} (--preconditioner kkt)") from exc
    except (SolverError, ValueError) as exc:
        raise ConfigError(f"{args.file}: {exc}") from exc
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        for key, value in summary.items():
            if value is not None:
                print(f"{key:>26}: {value}")
    return 0 if summary["usable"] else 1
