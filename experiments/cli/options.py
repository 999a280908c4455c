"""Command-line options shared by `walk`, `compare` and the benchmarks, and their conversion to
the run's configuration dataclasses. Errors name the option."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from typing import Any

from experiments.cli.arg_types import (
    bounded_int,
    finite_float,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
)
from experiments.limits import (
    MAX_HORIZON_STAGES,
    MAX_OSQP_ITERATIONS,
    MAX_PIPG_ITERATIONS,
    MAX_WEIGHT_DEADBAND_LSB,
)
from experiments.runs.solver_settings import (
    formulation_conflict,
    neuro_settings,
    osqp_settings,
    piqp_settings,
)
from neuro_solver.settings import SCALE_EXPONENT_LIMITS

# LoopConfig fields -> the options that set them (errors about a field name its option).
LOOP_FIELD_OPTIONS = {"duration_s": "--duration", "physics_dt_s": "--physics-dt",
                      "mpc_rate_hz": "--mpc-hz", "pushes": "--push", "seed": "--seed",
                      "initial_joint_noise_rad": "--initial-joint-noise"}


@contextlib.contextmanager
def naming(option: str) -> Iterator[None]:
    """Library errors raised while building a configuration from `option` become one
    ConfigError that names it."""
    from experiments.exceptions import ConfigError, ExperimentError
    from mpc.exceptions import MpcError
    from qp.exceptions import QpError
    from sim.exceptions import SimError

    try:
        yield
    except ConfigError:
        raise
    except (ExperimentError, MpcError, QpError, SimError, ValueError) as exc:
        raise ConfigError(f"{option}: {exc}") from exc


def add_scenario_arguments(parser: argparse.ArgumentParser, many_formulations: bool = False
                           ) -> None:
    """What the robot is asked to do, and how it is run (`many_formulations`: --formulation
    takes a comma-separated list, for compare)."""
    g = parser.add_argument_group("scenario")
    g.add_argument("--robot", default="anymal_like", metavar="NAME|FILE.xml",
                   help="the robot: a built-in name (anymal_like, go1, go2, aliengo, b2, a2, "
                        "hyqreal1, hyqreal2, mini_cheetah, spot, pegasus; all but anymal_like "
                        "need quadmpc[robots]) or an MJCF file with a floating base and four "
                        "3-joint legs; the controller's parameters are derived from it "
                        "(docs/robots.md)")
    g.add_argument("--gait", default="trot", choices=["trot", "pace", "bound", "static_walk", "stand"],
                   help="contact schedule (mpc.gait)")
    g.add_argument("--vx", type=finite_float, default=None,
                   help="forward velocity command [m/s] (default: 0.5 on anymal_like, the same "
                        "Froude number on another robot)")
    g.add_argument("--vy", type=finite_float, default=0.0, help="lateral velocity command [m/s]")
    g.add_argument("--yaw-rate", type=finite_float, default=0.0, help="yaw rate command [rad/s]")
    g.add_argument("--command-profile", default=None, metavar="T:VX,VY,WZ;...",
                   help="piecewise-constant command profile, overrides --vx/--vy/--yaw-rate, "
                        "e.g. '0:0.5,0,0;5:0,0,0.5'")
    g.add_argument("--duration", type=positive_float, default=10.0, help="simulated time [s]")
    g.add_argument("--push", action="append", default=[], metavar="START,DUR,FX,FY,FZ",
                   help="external force on the base [s, s, N, N, N]; repeatable, e.g. 5,0.1,0,150,0")
    g.add_argument("--seed", type=nonnegative_int, default=0, help="seed of every random choice")
    g.add_argument("--initial-joint-noise", type=nonnegative_float, default=0.0,
                   help="std of a seeded perturbation of the initial joint angles [rad]")
    m = parser.add_argument_group("controller")
    m.add_argument("--formulation", default="hard", choices=None if many_formulations else
                   ["hard", "chip_native"],
                   help=("compare: one or more, comma-separated; " if many_formulations else "")
                   + "the MPC's QP: hard (friction pyramid, bounds and foot-velocity rows) or "
                        "chip_native (equality rows only, Loihi 2's problem class: foot "
                        "velocities projected out, soft friction cone)")
    m.add_argument("--linearization", default="shooting", choices=["shooting", "rollout"],
                   help="chip_native: linearise along the shifted plan (its dynamics defects "
                        "in the right-hand side) or along an open-loop rollout of its forces "
                        "from the measured state (defects zero, k = 0; diverges on a trot)")
    m.add_argument("--foot-velocity-rows", action="store_true",
                   help="chip_native: keep the joint velocities and the foot-velocity rows as "
                        "equality rows instead of projecting them out")
    m.add_argument("--horizon", type=bounded_int(1, MAX_HORIZON_STAGES), default=25,
                   help="MPC stages N")
    m.add_argument("--stage-dt", type=positive_float, default=0.02, help="MPC stage duration [s]")
    m.add_argument("--mpc-hz", type=positive_float, default=50.0, help="MPC rate [Hz]")
    m.add_argument("--physics-dt", type=positive_float, default=0.001, help="MuJoCo step [s]")
    m.add_argument("--mu", type=positive_float, default=0.5, help="friction coefficient of the MPC's cone")
    m.add_argument("--kp", type=nonnegative_float, default=None,
                   help="joint PD stiffness [N m/rad] (default: 150 on anymal_like, scaled with "
                        "the legs' inertia on another robot)")
    m.add_argument("--kd", type=nonnegative_float, default=None,
                   help="joint PD damping [N m s/rad] (default: 4 on anymal_like, scaled likewise)")
    o = parser.add_argument_group("output")
    o.add_argument("--no-record", action="store_true", help="do not write a Rerun recording")
    o.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def robot_from_args(args: argparse.Namespace):
    """(robot path, `mpc.robot_parameters.RobotParameters`) of --robot, derived once per args.

    Raises:
        ConfigError: naming --robot and what is wrong with the robot (one line).
    """
    cached = getattr(args, "_robot_choice", None)
    if cached is not None and cached[0] == args.robot:
        return cached[1]
    from experiments.runs.robot_choice import robot_choice

    choice = robot_choice(getattr(args, "robot", "anymal_like"), option="--robot")
    args._robot_choice = (args.robot, choice)
    return choice


def scenario_from_args(args: argparse.Namespace):
    """(MpcConfig, LoopConfig, CommandProfile) from parsed options, the defaults the robot's
    derived parameters (`robot_from_args`); errors name the option.

    Raises:
        ConfigError: naming the option(s) whose value the configuration rejects.
    """
    from experiments.runs.robot_choice import robot_loop_fields, robot_mpc_fields
    from mpc.controller import MpcConfig
    from mpc.reference import CommandProfile, VelocityCommand, parse_command_profile
    from sim.closed_loop import LoopConfig
    from sim.disturbances import parse_push
    from sim.exceptions import SimConfigError
    from sim.low_level import JointPdGains

    params = robot_from_args(args).parameters
    vx = params.speed_mps if args.vx is None else args.vx
    if args.command_profile:
        with naming("--command-profile"):
            command = parse_command_profile(args.command_profile)
    else:
        with naming("--vx/--vy/--yaw-rate"):
            command = CommandProfile.constant(VelocityCommand(vx, args.vy, args.yaw_rate))
    with naming("--horizon/--stage-dt/--mu/--gait/--formulation"):
        mpc = MpcConfig(horizon=args.horizon, stage_dt_s=args.stage_dt, friction_coefficient=args.mu,
                        gait=params.gait(args.gait), formulation=args.formulation,
                        linearization=args.linearization,
                        project_foot_velocities=not args.foot_velocity_rows,
                        **robot_mpc_fields(params))
    pushes = []
    for text in args.push:
        with naming(f"--push {text}"):
            pushes.append(parse_push(text))
    with naming("--kp/--kd"):
        gains = JointPdGains(params.kp_nm_per_rad if args.kp is None else args.kp,
                             params.kd_nms_per_rad if args.kd is None else args.kd)
    try:
        loop = LoopConfig(duration_s=args.duration, physics_dt_s=args.physics_dt,
                          mpc_rate_hz=args.mpc_hz, pushes=tuple(pushes),
                          seed=args.seed, initial_joint_noise_rad=args.initial_joint_noise,
                          gains=gains, **robot_loop_fields(params))
    except SimConfigError as exc:
        options = "/".join(LOOP_FIELD_OPTIONS[f] for f in exc.fields if f in LOOP_FIELD_OPTIONS)
        with naming(options or "scenario"):
            raise
    from experiments.limits import check_run_memory

    check_run_memory(mpc.horizon, option="--horizon")
    return mpc, loop, command


def check_solver_formulation(option: str, solver: str, formulation: str,
                             foot_velocity_rows: bool = False) -> None:
    """Refuse a solver the formulation's QPs are outside of, before anything is built.

    Raises:
        ConfigError: naming the option and the formulation it needs.
    """
    from experiments.exceptions import ConfigError

    why = formulation_conflict(solver, formulation, foot_velocity_rows)
    if why is not None:
        raise ConfigError(f"{option} {solver}: {why}")


def add_solver_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("solver settings")
    g.add_argument("--osqp-eps", type=positive_float, default=None,
                   help="OSQP eps_abs = eps_rel (default: the adapter's control-loop setting)")
    g.add_argument("--osqp-max-iter", type=bounded_int(1, MAX_OSQP_ITERATIONS), default=None,
                   help="OSQP iteration cap")
    g.add_argument("--piqp-eps", type=positive_float, default=None,
                   help="piqp: every PIQP tolerance (default: the loop's, "
                        "experiments.runs.solver_settings.PIQP_LOOP_EPS)")
    g.add_argument("--precision", choices=["fixed", "float"], default="fixed",
                   help="neuro: fixed = Loihi 2 integer arithmetic, float = its float64 twin")
    g.add_argument("--iterations", type=bounded_int(1, MAX_PIPG_ITERATIONS), default=None,
                   help="neuro/pipg: PIPG iterations per tick (timesteps = 2 x iterations)")
    g.add_argument("--mu-floor-fraction", type=positive_float, default=None,
                   help="neuro: automatic step sizes use mu >= this fraction of lambda (host-side; "
                        "default per formulation: 0.01 hard, 1.0 chip_native)")
    g.add_argument("--condensing-stages", type=bounded_int(0, MAX_HORIZON_STAGES), default=None,
                   help="neuro, chip_native: the host eliminates the states inside every block "
                        "of this many stages before the chip solves (0: none; default per "
                        "formulation, experiments/runs/solver_settings.py)")
    g.add_argument("--scale-exponent", type=bounded_int(*SCALE_EXPONENT_LIMITS), default=None,
                   help="neuro: host scale s, vectors multiplied by 2**s before the chip "
                        "(host-side; default: the closed loop's 12)")
    c = parser.add_argument_group(
        "emulator chip options (each labelled in the results: published / chip-realisable / "
        "extension; README, Chip options)")
    c.add_argument("--weight-exponents", choices=["matrix", "block", "row"], default=None,
                   help="neuro: one weight exponent per matrix (published), per row block or per "
                        "row (chip-realisable)")
    c.add_argument("--weight-synapses", type=int, choices=[1, 2, 3], default=None,
                   help="neuro: 8-bit synapses per weight (1 published; 2, 3 chip-realisable)")
    c.add_argument("--sigma-delta", type=nonnegative_int, default=None, metavar="THRESHOLD",
                   help="neuro: sigma-delta message coding with this send threshold in state "
                        "LSB (an extension)")
    c.add_argument("--hold-scaling", action="store_true",
                   help="neuro: keep the first QP's Ruiz factors for every tick, so the weights "
                        "change only where the QP does (chip-realisable; a smaller upload)")
    c.add_argument("--power-of-two-scaling", action="store_true",
                   help="neuro: round the Ruiz factors to powers of two, so a weight changes with "
                        "its factor only at a doubling (chip-realisable; a smaller upload)")
    c.add_argument("--weight-refresh-ticks", type=positive_int, default=None, metavar="K",
                   help="neuro: upload new weights every K ticks, only the biases in between "
                        "(chip-realisable; the chip solves with stale weights)")
    c.add_argument("--weight-deadband", type=bounded_int(0, MAX_WEIGHT_DEADBAND_LSB),
                   default=None, metavar="LSB",
                   help="neuro: upload a weight only when it moved by more than LSB from the one "
                        "the chip holds (chip-realisable; held weights within LSB of this tick's)")
    c.add_argument("--cost-deadband", type=bounded_int(0, MAX_WEIGHT_DEADBAND_LSB), default=None,
                   metavar="LSB",
                   help="neuro: the cost matrix Q's own dead-band, else --weight-deadband's "
                        "(chip-realisable)")
    c.add_argument("--deadband-exact-stages", type=bounded_int(1, MAX_HORIZON_STAGES),
                   default=None, metavar="S",
                   help="neuro, with a dead-band: every changed weight on the first S "
                        "stages' variables is uploaded (chip-realisable)")


def solver_settings_from_args(solver: str, args: argparse.Namespace) -> Any:
    """The settings dataclass for `solver` from parsed options (None: the solver's defaults)."""
    if solver == "osqp":
        return osqp_settings(args.osqp_eps, args.osqp_max_iter, args.formulation)
    if solver == "piqp":
        return piqp_settings(args.piqp_eps)
    return neuro_settings(solver, precision=args.precision, iterations=args.iterations,
                          formulation=args.formulation, mu_floor_fraction=args.mu_floor_fraction,
                          chip_options=chip_options_from_args(args),
                          condensing_stages=args.condensing_stages,
                          scale_exponent=args.scale_exponent)


def chip_options_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The emulator options the chip-option flags set (only those given)."""
    options: dict[str, Any] = {}
    if args.weight_exponents is not None:
        options["weight_exponents"] = args.weight_exponents
    if args.weight_synapses is not None:
        options["weight_synapses"] = args.weight_synapses
    if args.sigma_delta is not None:
        from neuro_solver.settings import SigmaDelta

        options["sigma_delta"] = SigmaDelta(threshold=args.sigma_delta)
    if args.hold_scaling:
        options["hold_scaling"] = True
    if args.power_of_two_scaling:
        options["power_of_two_scaling"] = True
    if args.weight_refresh_ticks is not None:
        options["weight_refresh_ticks"] = args.weight_refresh_ticks
    if args.weight_deadband is not None:
        options["weight_deadband_lsb"] = args.weight_deadband
    if args.cost_deadband is not None:
        options["cost_deadband_lsb"] = args.cost_deadband
    if args.deadband_exact_stages is not None:
        options["deadband_exact_stages"] = args.deadband_exact_stages
    return options
