"""Per-tick time breakdown of the closed loop (linearise, build, solve, simulate, log) and the
real-time factor, for several horizons, measured side by side in one process.

Runs the default walk (trot at 0.5 m/s) with recording on, so the logging cost is part of the
measurement. Prints a table and writes JSON.
"""

from __future__ import annotations

from pathlib import Path

PHASES = ("measure", "linearize", "build", "solve", "simulate", "log")


def bench_loop(horizons: list[int], duration_s: float, solver: str, out_dir: Path,
               record: bool = True) -> dict:
    """Run the default walk once per horizon and collect the per-phase tick times."""
    import numpy as np

    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig
    from sim.metrics import WALL_PREFIX, percentiles

    rows = []
    for n in horizons:
        config = WalkConfig(mpc=MpcConfig(horizon=n), loop=LoopConfig(duration_s=duration_s),
                            solver=solver, output_dir=out_dir / f"N{n}", record=record,
                            progress=False, name=f"bench-loop-N{n}")
        result = run_walk(config)
        ticks = result.outcome.series
        wall = {p: np.nan_to_num(ticks.column(WALL_PREFIX + p), nan=0.0) for p in PHASES}
        phases = {p: percentiles(1e3 * wall[p]) for p in PHASES}
        total = sum(wall[p] for p in PHASES) if len(ticks) else np.zeros(0)
        log = wall["log"]
        rows.append({
            "horizon": n, "variables": 48 * n + 24, "ticks": len(ticks),
            "fell": result.summary["fell"], "phases_ms": phases,
            "tick_ms": result.summary["tick_time_ms"], "loop_iteration_ms": percentiles(1e3 * total),
            "real_time_factor": result.summary["real_time_factor"],
            "logging_share_of_tick": float(np.median(log / np.maximum(total, 1e-12))),
            "mean_speed_error_mps": result.summary["mean_speed_error_mps"],
        })
    from experiments.runs.provenance import provenance

    return {"benchmark": "loop", "solver": solver, "duration_s": duration_s, "record": record,
            "rows": rows, "provenance": provenance(0)}


def format_table(report: dict) -> str:
    head = (f"{'N':>4} {'vars':>5} " + " ".join(f"{p[:8]:>14}" for p in PHASES)
            + f" {'tick p50/p99':>14} {'RTF':>5} {'log%':>5} fell")
    lines = [f"closed-loop tick breakdown, solver {report['solver']}, ms p50/p99", head]
    for r in report["rows"]:
        cells = " ".join(f"{r['phases_ms'][p]['p50']:6.2f}/{r['phases_ms'][p]['p99']:<7.2f}"
                         for p in PHASES)
        lines.append(f"{r['horizon']:>4} {r['variables']:>5} {cells} "
                     f"{r['tick_ms']['p50']:6.2f}/{r['tick_ms']['p99']:<7.2f} "
                     f"{r['real_time_factor']:5.2f} {100 * r['logging_share_of_tick']:5.1f} {r['fell']}")
    return "\n".join(lines)
