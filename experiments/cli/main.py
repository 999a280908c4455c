"""`quadmpc` command line: a thin dispatcher over one module per command (`add_arguments(parser)`,
`run(args) -> int`, heavy imports inside `run`; a module that fails to import is an error of the
whole command line). Every error reaches the user as one line; the exit codes are the README's.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType

EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

COMMANDS: dict[str, tuple[str, str]] = {
    "walk": ("experiments.cli.walk", "closed-loop walk in MuJoCo under MPC"),
    "compare": ("experiments.cli.compare", "run one scenario once per solver and compare"),
    "solve": ("experiments.cli.solve", "solve one QP .npz file with any solver"),
    "convert": ("experiments.cli.convert", "rewrite an older pickled QP file as plain arrays"),
    "view": ("experiments.cli.view", "open a Rerun recording in the viewer"),
    "scenarios": ("experiments.cli.scenarios", "list or show the built-in scenarios and suites"),
    "suite": ("experiments.cli.suite", "run a suite of scenarios x solvers x seeds on a Dask cluster"),
}
BENCH_COMMANDS: dict[str, tuple[str, str]] = {
    "loop": ("experiments.cli.bench_loop", "per-tick time breakdown of the closed loop"),
    "solver": ("experiments.cli.bench_solver", "emulator iteration time vs bare mat-vecs"),
    "qp": ("experiments.cli.bench_qp", "the paper's QP benchmark on our MPC QPs"),
    "precision": ("experiments.cli.bench_precision",
                  "closed-loop weight precision beyond 8 bits vs the float twin"),
    "sigma-delta": ("experiments.cli.bench_sigma_delta",
                    "closed-loop sigma-delta message coding over thresholds"),
    "soak": ("experiments.cli.bench_soak", "resident memory over a long recorded walk"),
    "horizons": ("experiments.cli.bench_horizons",
                 "the chip against the CPU's best and OSQP per horizon, whole tick included"),
    "upload": ("experiments.cli.bench_upload",
               "the chip's weight-and-bias upload per tick by design, against tracking"),
    "lab": ("experiments.cli.bench_lab",
            "the convergence lab: emulator configurations scored on captured QP sequences"),
}


class _ParseError(Exception):
    """A command-line parse error, already worded for the user."""


class OneLineErrorParser(argparse.ArgumentParser):
    """argparse with parse errors as one line (the option and what is wrong), exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise _ParseError(f"{self.prog}: error: {message} (see {self.prog} --help)")

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        """argparse (3.11) reads `--opt=--` as an empty list that skips the option's type: such a
        value is refused here as a missing argument, like `--opt` alone."""
        parsed, extras = super().parse_known_args(args, namespace)
        for action in self._actions:
            value = getattr(parsed, action.dest, None)
            single = isinstance(action, argparse._StoreAction) and action.nargs is None
            appended = isinstance(action, argparse._AppendAction) and action.nargs is None
            if ((single and isinstance(value, list) and not isinstance(action.default, list))
                    or (appended and isinstance(value, list)
                        and any(isinstance(v, list) for v in value))):
                self.error(f"argument {'/'.join(action.option_strings)}: expected one argument")
        return parsed, extras


def _input_errors() -> tuple[type[BaseException], ...]:
    """Error classes that mean bad input (exit 2) wherever a command raises them."""
    from experiments.exceptions import (
        BenchQpError,
        CaptureError,
        ConfigError,
        RecordingFileError,
    )
    from qp.exceptions import QPFormatError

    return (ConfigError, CaptureError, BenchQpError, RecordingFileError, QPFormatError)


def one_line(exc: BaseException) -> str:
    """The exception's message on one line (its type name when it has none)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _add(subparsers: argparse._SubParsersAction, name: str, module_name: str,
         help_text: str) -> None:
    module: ModuleType = importlib.import_module(module_name)
    parser = subparsers.add_parser(name, help=help_text, description=module.__doc__,
                                   formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    module.add_arguments(parser)
    parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the traceback of an error")
    parser.set_defaults(_run=module.run)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="quadmpc",
        description="Closed-loop quadruped MPC testbed: OSQP vs a Loihi 2 PIPG emulator.",
    )
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in COMMANDS.items():
        _add(sub, name, module_name, help_text)
    bench = sub.add_parser("bench", help="benchmarks that print a table and write JSON")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    for name, (module_name, help_text) in BENCH_COMMANDS.items():
        _add(bench_sub, name, module_name, help_text)
    return parser


def _say(text: str) -> None:
    """Print to stderr; a closed terminal (SIGHUP, a dropped SSH session) is not an error."""
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except _ParseError as exc:
        _say(str(exc))
        return EXIT_BAD_INPUT
    from experiments.signals import terminate_on_signals
    from sim.exceptions import RunTerminated

    prog = " ".join(["quadmpc", args.command] + ([args.bench_command]
                                                 if args.command == "bench" else []))
    debug = bool(getattr(args, "debug", False))
    with terminate_on_signals():
        try:
            return int(args._run(args) or 0)
        except KeyboardInterrupt:
            _say(f"{prog}: interrupted")
            return EXIT_INTERRUPTED
        except RunTerminated as exc:
            _say(f"{prog}: {exc}")
            return 128 + exc.signal_number
        except Exception as exc:
            if debug:
                raise
            if isinstance(exc, _input_errors()):
                _say(f"{prog}: error: {one_line(exc)}")
                return EXIT_BAD_INPUT
            _say(f"{prog}: failed: {type(exc).__name__}: {one_line(exc)} "
                 f"(--debug shows the traceback)")
            return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
