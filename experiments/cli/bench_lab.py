"""The convergence lab: emulator configurations scored offline on captured closed-loop QP
sequences against their exact optima; `--segment-s` adds the closed-loop segment score (each
window's loop handed over from OSQP's state: closed loop, not offline); `--closed-loop` also walks
each configuration and ranks the lab's scores against the closed-loop speed errors (Spearman),
`--rank-against` ranks them against an earlier validation's walks. Prints a table, writes
lab.json / lab.md (and validation.json / .md, ranking.json / .md)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from experiments.benchmarks.convergence_lab import CANDIDATE_SETS, REPLAYS, SEQUENCE_SETS
    from experiments.cli.arg_types import positive_float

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
    parser.add_argument("--segment-s", type=positive_float, default=None, metavar="S",
                        help="also score every candidate by a closed-loop segment: each window's "
                             "scenario run with OSQP to the window's start, then the candidate in "
                             "the loop for S s (a whole number of MPC ticks), its speed error "
                             "over OSQP's on the same segment (a fall ranks last)")
    parser.add_argument("--rank-against", type=Path, default=None, metavar="VALIDATION_JSON",
                        help="rank the lab's scores against the closed-loop outcomes of an earlier "
                             "validation (its validation.json) instead of walking")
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
                       replay=args.replay, seed=args.seed, segment_s=args.segment_s)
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
    if args.rank_against is not None:
        from experiments.benchmarks.lab_validation import rank_against, ranking_text
        from experiments.outputs import write_json, write_text
        from experiments.runs.provenance import to_jsonable

        ranking = rank_against(out, args.rank_against)
        text = (f"Against {ranking['validation']} (commit {ranking['validation_commit']}; not in "
                f"it: {ranking['missing'] or 'none'})\n\n" + ranking_text(ranking["spearman"]))
        write_json(config.out_dir / "ranking.json", to_jsonable(ranking))
        write_text(config.out_dir / "ranking.md", text)
        print(text)
    print(f"{out['wall_time_s']:.0f} s; outputs in {config.out_dir}")
    return 0
