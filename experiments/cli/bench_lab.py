"""The convergence lab: emulator configurations scored offline on captured closed-loop QP
sequences against their exact optima; `--closed-loop` also walks each configuration and ranks
the lab's score against the closed-loop speed errors (Spearman). Prints a table, writes
lab.json / lab.md (and validation.json / validation.md)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from experiments.benchmarks.convergence_lab import CANDIDATE_SETS, REPLAYS, SEQUENCE_SETS

    parser.add_argument("--captures", type=Path, default=Path("runs/lab/captures"),
                        help="capture root: sequences found there are loaded, missing ones are "
                             "captured (OSQP in the loop)")
    parser.add_argument("--sequences", default="standard",
                        help="comma-separated sequences SCENARIO@N<h>[/foot-rows] or sets: "
                             + ", ".join(SEQUENCE_SETS))
    parser.add_argument("--candidates", default=None,
                        help="a candidate set: " + ", ".join(CANDIDATE_SETS)
                             + " (default: validation, unless --candidate is given)")
    parser.add_argument("--candidate", action="append", default=[], metavar="LABEL:K=V,...",
                        help="a configuration: the chip-native closed-loop defaults with emulator "
                             "options changed, e.g. c5-55:iterations=55,condensing_stages=5 "
                             "(repeatable)")
    parser.add_argument("--replay", default="chained", choices=REPLAYS,
                        help="chained: each solve starts from the candidate's own previous "
                             "solution (the closed loop's start); per_qp: from the previous "
                             "tick's exact solution")
    parser.add_argument("--closed-loop", action="store_true",
                        help="also walk every candidate (and OSQP) on the sequences' scenarios "
                             "and report the rank correlation of the lab's score with the "
                             "closed-loop speed error")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/lab"))


def run(args: argparse.Namespace) -> int:
    from experiments.benchmarks.convergence_lab import (
        CANDIDATE_SETS,
        Candidate,
        LabConfig,
        run_lab,
        sequences_from,
    )
    from experiments.exceptions import ConfigError
    from experiments.outputs import prepare_output_dir

    candidates = tuple(Candidate.parse(c) for c in args.candidate)
    if args.candidates is not None or not candidates:
        name = args.candidates or "validation"
        if name not in CANDIDATE_SETS:
            raise ConfigError(f"--candidates {name!r}: not one of {sorted(CANDIDATE_SETS)}")
        candidates = CANDIDATE_SETS[name] + candidates
    config = LabConfig(captures_dir=args.captures, out_dir=args.out,
                       sequences=sequences_from(args.sequences), candidates=candidates,
                       replay=args.replay, seed=args.seed)
    prepare_output_dir(config.out_dir, option="--out")
    out = run_lab(config)
    print()
    print((config.out_dir / "lab.md").read_text())
    if args.closed_loop:
        from experiments.benchmarks.lab_validation import run_validation

        validation = run_validation(config, out)
        print((config.out_dir / "validation.md").read_text())
        print(f"Spearman (lab score vs closed-loop speed error ratio): "
              f"{validation['spearman']['score']:.3f}")
    print(f"{out['wall_time_s']:.0f} s; outputs in {config.out_dir}")
    return 0
