"""Closed-loop walk: MuJoCo simulates, the centroidal MPC plans each tick, a solver solves its QP.

Defaults: trot forward at 0.5 m/s for 10 s, horizon 25 stages of 0.02 s, MPC at 50 Hz, physics at
1 kHz, OSQP. Writes summary.json and recording.rrd into --out and prints a summary table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.cli.options import (
    add_scenario_arguments,
    add_solver_arguments,
    scenario_from_args,
    solver_settings_from_args,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--solver", default="osqp",
                        choices=["osqp", "neuro", "pipg", "piqp", "riccati", "kkt"],
                        help="QP solver of the MPC (neuro: the Loihi 2 emulator; pipg: textbook "
                             "float PIPG; piqp: the interior point at control tolerances, "
                             "--piqp-eps; riccati, kkt: exact, --formulation chip_native only)")
    add_scenario_arguments(parser)
    add_solver_arguments(parser)
    parser.add_argument("--reference", default="none", choices=["piqp", "osqp", "clarabel", "none"],
                        help="shadow reference solving every tick's QP to log the cost gap and "
                             "violation of the applied plan (costs a tight solve per tick)")
    parser.add_argument("--capture-layouts", default="", metavar="LAYOUT,...",
                        help="with --capture: also write every QP in these layouts, one "
                             "sub-folder each: qpsolvers (qpsolvers/qpbenchmark .npz), lava "
                             "(lava-optimization's tutorial keys A=Q, B=A, C=p, D=k; needs "
                             "--formulation chip_native)")
    parser.add_argument("--capture", type=Path, default=None, metavar="DIR",
                        help="save every tick's QP (with warm start, contact schedule, state) into "
                             "DIR for `quadmpc bench qp --qp-dir` and `solve`")
    parser.add_argument("--out", type=Path, default=Path("runs/walk"), help="output folder")


SUMMARY_ROWS = (
    ("status", "status", "{}"),
    ("fell", "fell", "{}"),
    ("simulated", "duration_s", "{:.2f} s"),
    ("mean speed error", "mean_speed_error_mps", "{:.3f} m/s"),
    ("rms speed error", "rms_speed_error_mps", "{:.3f} m/s"),
    ("mean yaw-rate error", "mean_yaw_rate_error_radps", "{:.3f} rad/s"),
    ("mean forward speed", "mean_forward_speed_mps", "{:.3f} m/s"),
    ("mean base height", "mean_base_height_m", "{:.3f} m"),
    ("solver failures", "solver_failures", "{}"),
    ("real-time factor", "real_time_factor", "{:.2f}"),
)


def format_summary(summary: dict) -> str:
    lines = [f"{'solver':<22}{summary['solver']} (N = {summary['horizon']}, {summary['mpc_hz']:g} Hz)"]
    for label, key, fmt in SUMMARY_ROWS:
        value = summary.get(key)
        if value is None:
            text = "-"
        elif isinstance(value, (int, float, str)):
            text = fmt.format(value)
        else:
            text = str(value)
        lines.append(f"{label:<22}{text}")
    for label, key in (("solve time", "solve_time_ms"), ("tick time", "tick_time_ms")):
        s = summary[key]
        lines.append(f"{label:<22}p50 {s['p50']:.2f}  p99 {s['p99']:.2f}  max {s['max']:.2f} ms")
    if summary.get("fall_time_s") is not None:
        lines.append(f"{'fall time':<22}{summary['fall_time_s']:.2f} s")
    if summary.get("simulation_unstable"):
        lines.append(f"{'simulation unstable':<22}after {summary['unstable_time_s']:.3f} s "
                     f"(MuJoCo reset the state: {summary['simulator_warnings']})")
    return "\n".join(lines)


def capture_layouts_from_args(args: argparse.Namespace) -> tuple[str, ...]:
    """The --capture-layouts list, checked against the layouts and the formulation.

    Raises:
        ConfigError: naming --capture-layouts.
    """
    from experiments.capture.qp_capture import EXPORT_LAYOUTS
    from experiments.exceptions import ConfigError

    layouts = tuple(v.strip() for v in args.capture_layouts.split(",") if v.strip())
    if not layouts:
        return ()
    if args.capture is None:
        raise ConfigError("--capture-layouts needs --capture DIR")
    unknown = sorted(set(layouts) - set(EXPORT_LAYOUTS))
    if unknown:
        raise ConfigError(f"--capture-layouts {args.capture_layouts!r}: unknown {unknown}; "
                         f"use {', '.join(EXPORT_LAYOUTS)}")
    if "lava" in layouts and args.formulation != "chip_native":
        raise ConfigError("--capture-layouts lava: the lava layout holds equality-only QPs; "
                         "use --formulation chip_native")
    return layouts


def run(args: argparse.Namespace) -> int:
    from experiments.cli.options import check_solver_formulation, naming, robot_from_args
    from experiments.outputs import prepare_output_dir
    from experiments.runs.walk import WalkConfig, run_walk

    check_solver_formulation("--solver", args.solver, args.formulation, args.foot_velocity_rows)
    mpc, loop, command = scenario_from_args(args)
    with naming("--solver settings"):
        settings = solver_settings_from_args(args.solver, args)
    layouts = capture_layouts_from_args(args)
    config = WalkConfig(mpc=mpc, loop=loop, command=command, solver=args.solver,
                        solver_settings=settings, output_dir=args.out, record=not args.no_record,
                        progress=not args.no_progress, name=f"walk-{args.solver}",
                        reference=args.reference, robot_path=robot_from_args(args).path)
    # everything is validated: now check where the outputs go, before anything runs
    prepare_output_dir(args.out, option="--out", files=("summary.json", "recording.rrd"))
    hooks = ()
    if args.capture is not None:
        from experiments.capture.qp_capture import QpCaptureHook

        prepare_output_dir(args.capture, option="--capture")
        hooks = (QpCaptureHook(args.capture, metadata={"seed": args.seed},
                               export_layouts=layouts),)
    result = run_walk(config, extra_hooks=hooks)
    print(format_summary(result.summary))
    print(f"\nsummary: {result.summary_path}")
    if args.capture is not None:
        print(f"captured QPs: {args.capture}")
    if result.recording_path:
        print(f"recording: {result.recording_path}  (view: rerun {result.recording_path})")
    return 1 if result.summary["fell"] or result.summary["simulation_unstable"] else 0
