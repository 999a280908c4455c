"""Run a suite of scenarios x solvers x seeds on a Dask distributed cluster and write its scorecard.

By default a local cluster of one single-threaded worker process per core (--workers to choose);
--address connects to an existing Dask scheduler instead (same code path). Each cell runs in a
child process of its own and writes DIR/cells/SCENARIO/SOLVER/seedN/ (summary.json, result.json,
cell.log, recording.rrd with --record). A cell that falls, raises, times out or kills its worker is
a result. Re-running with the same DIR skips every cell whose configuration hash is already done
and whose files are intact (a corrupted cell is re-run). A folder belongs to one suite: another
suite's folder is refused unless --reuse names it, and a folder another run is using is refused.
Writes DIR/scorecard.json, .csv, .md and figures.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

MAX_WORKERS = 256  # local worker processes (each holds a Python with the simulation's imports)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("suite", help="a suite file (SUITE.toml) or a built-in suite name "
                                      "(`quadmpc scenarios list` lists them)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--workers", type=int, default=None,
                        help="local cluster: worker processes (default: one per core); with "
                             "--address: wait for this many workers")
    parser.add_argument("--address", default=None,
                        help="scheduler of an existing Dask cluster, e.g. tcp://127.0.0.1:8786")
    parser.add_argument("--record", action="store_true", help="write a Rerun recording per cell")
    parser.add_argument("--retry-failed", action="store_true",
                        help="re-run cells whose stored status is neither success nor fell")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--reuse", type=Path, action="append", default=[], metavar="DIR",
                        help="another suite's output folder: copy its finished cells that have "
                             "the same configuration hash instead of running them (repeatable); "
                             "naming the --out folder itself adopts a folder another suite owns")
    parser.add_argument("--scorecard-only", action="store_true",
                        help="run nothing: write the scorecard over the cells already done")
    parser.add_argument("--solvers", default=None, metavar="LABEL,...",
                        help="run only these solver columns of the suite")
    parser.add_argument("--scenarios", default=None, metavar="NAME,...",
                        help="run only these scenarios of the suite")
    parser.add_argument("--seeds", default=None, metavar="S,...", help="run only these seeds")


def run(args: argparse.Namespace) -> int:
    from experiments.cli.main import one_line
    from experiments.exceptions import ExperimentError
    from experiments.outputs import prepare_output_dir
    from experiments.suites.engine import run_suite
    from experiments.suites.suite import load_suite

    try:
        if args.workers is not None and not 1 <= args.workers <= MAX_WORKERS:
            raise ValueError(f"--workers must be in [1, {MAX_WORKERS}], got {args.workers}")
        suite = load_suite(args.suite)

        def names(text):
            return None if text is None else [t.strip() for t in text.split(",") if t.strip()]

        seeds = names(args.seeds)
        if seeds is not None and not all(t.isdigit() for t in seeds):
            raise ValueError(f"--seeds must be integers >= 0, got {args.seeds!r}")
        suite = suite.subset(solvers=names(args.solvers), scenarios=names(args.scenarios),
                             seeds=None if seeds is None else [int(t) for t in seeds])
        prepare_output_dir(args.out, option="--out")
        for folder in args.reuse:
            if not Path(folder).is_dir():
                raise ValueError(f"--reuse {folder}: not a folder")
    except (ExperimentError, ValueError) as exc:
        print(f"quadmpc suite: error: {one_line(exc)}", file=sys.stderr)
        return 2
    done = run_suite(suite, args.out, workers=args.workers, address=args.address,
                     record=args.record, progress=not args.no_progress,
                     retry_failed=args.retry_failed, reuse=tuple(args.reuse),
                     run=not args.scorecard_only)
    statuses: dict[str, int] = {}
    for r in done.results:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    for note in done.notes:
        print(f"quadmpc suite: {note}", file=sys.stderr)
    if done.corrupted:
        print(f"quadmpc suite: {len(done.corrupted)} corrupted cells "
              + ("re-run" if not args.scorecard_only else "not in the scorecard") + ": "
              + "; ".join(f"{k} ({v})" for k, v in done.corrupted.items()), file=sys.stderr)
    missing = done.scorecard.get("missing_cells", [])
    print(f"suite {suite.name}: {len(done.results)} cells ({len(done.ran)} run on "
          f"{done.workers} workers, {len(done.skipped)} already done) in {done.wall_time_s:.1f} s; "
          + ", ".join(f"{k} {v}" for k, v in sorted(statuses.items()))
          + (f"; {len(missing)} not run" if missing else ""))
    print(f"scorecard: {args.out / 'scorecard.md'}")
    return 0
