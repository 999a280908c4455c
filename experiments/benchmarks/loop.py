"""Per-tick time breakdown of the closed loop (measure, linearise, build, solve, simulate, log) and
the real-time factor, for several horizons: the default walk (trot at 0.5 m/s) of the working
tree, `repeats` times per horizon, the figures medians over the repeats.

Recording is on unless --no-record, so the logging cost is part of the measurement. Besides the
wall-clock real-time factor (the run's own), the CPU real-time factor is reported (simulated
seconds per CPU second of the process over the ticks after the first): on a shared machine it is
the closer estimate of what an idle machine would do. An earlier revision is measured beside it
as a git revision (`bench_loop_against_revision`, experiments.benchmarks.baseline), not as a path
of this code. Prints a table and writes JSON.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

PHASES = ("measure", "linearize", "build", "solve", "simulate", "log")


class _CpuClock:
    """A tick hook noting the process CPU time at the first tick and at the end of the run."""

    def __init__(self) -> None:
        self.first: float | None = None
        self.end: float | None = None
        self.ticks = 0

    def on_tick(self, loop: Any, record: Any) -> None:
        if self.first is None:
            self.first = time.process_time()
        self.ticks += 1

    def on_end(self, loop: Any, outcome: Any) -> None:
        self.end = time.process_time()


def _walk_config(horizon: int, duration_s: float, solver: str, out_dir: Path, record: bool,
                 formulation: str, repeat: int, robot: str = "anymal_like") -> Any:
    from experiments.runs.robot_choice import robot_choice, robot_walk_config
    from experiments.runs.solver_settings import neuro_settings, osqp_settings, piqp_settings

    settings = (osqp_settings(formulation=formulation) if solver == "osqp"
                else piqp_settings() if solver == "piqp"
                else neuro_settings(solver, formulation=formulation))
    return robot_walk_config(robot_choice(robot, option="--robot"),
                             mpc={"horizon": horizon, "formulation": formulation},
                             loop={"duration_s": duration_s}, solver=solver,
                             solver_settings=settings, output_dir=out_dir / f"N{horizon}-{repeat}",
                             record=record, progress=False, name=f"bench-loop-N{horizon}")


def _run_figures(horizon: int, ticks: Any, summary: dict[str, Any], cpu_s: float,
                 sim_s: float) -> dict[str, Any]:
    """One run's entry of the report from its tick series and summary; the CPU real-time factor
    is sim_s over cpu_s."""
    import numpy as np

    from sim.metrics import WALL_PREFIX, percentiles

    wall = {p: np.nan_to_num(ticks.column(WALL_PREFIX + p), nan=0.0) for p in PHASES}
    phases = {p: percentiles(1e3 * wall[p]) for p in PHASES}
    total = sum(wall[p] for p in PHASES) if len(ticks) else np.zeros(0)
    variables = int(ticks.column("qp_variables")[0]) if len(ticks) else None
    return {
        "horizon": horizon, "variables": variables,
        "ticks": len(ticks), "fell": summary["fell"], "phases_ms": phases,
        "tick_ms": summary["tick_time_ms"], "loop_iteration_ms": percentiles(1e3 * total),
        "iterations": summary["iterations"],
        "real_time_factor": summary["real_time_factor"],
        "cpu_real_time_factor": sim_s / cpu_s if cpu_s > 0 else float("nan"),
        "logging_share_of_tick": float(np.median(wall["log"] / np.maximum(total, 1e-12))),
        "mean_speed_error_mps": summary["mean_speed_error_mps"],
    }


def _one_run(horizon: int, duration_s: float, solver: str, out_dir: Path, record: bool,
             formulation: str, repeat: int, robot: str = "anymal_like") -> dict[str, Any]:
    """One run (`run_walk`, with its recording when asked)."""
    from experiments.runs.walk import run_walk

    config = _walk_config(horizon, duration_s, solver, out_dir, record, formulation, repeat, robot)
    clock = _CpuClock()
    result = run_walk(config, extra_hooks=(clock,))
    cpu_s = (clock.end - clock.first) if clock.first is not None and clock.end is not None else 0.0
    sim_s = max(clock.ticks - 1, 0) / config.loop.mpc_rate_hz
    return _run_figures(horizon, result.outcome.series, result.summary, cpu_s, sim_s)


def _figures(run: dict[str, Any]) -> dict[str, float]:
    return {"tick_p50_ms": run["tick_ms"]["p50"], "tick_p99_ms": run["tick_ms"]["p99"],
            "solve_p50_ms": run["phases_ms"]["solve"]["p50"],
            "simulate_p50_ms": run["phases_ms"]["simulate"]["p50"],
            "loop_p50_ms": run["loop_iteration_ms"]["p50"],
            "real_time_factor": run["real_time_factor"],
            "cpu_real_time_factor": run["cpu_real_time_factor"]}


def medians(runs: list[dict[str, Any]]) -> dict[str, float]:
    """The headline figures' medians over the repeats."""
    import numpy as np

    return {k: float(np.median([_figures(r)[k] for r in runs])) for k in _figures(runs[0])}


def bench_loop(horizons: list[int], duration_s: float, solver: str, out_dir: Path,
               record: bool = True, repeats: int = 1, formulation: str = "hard",
               robot: str = "anymal_like") -> dict[str, Any]:
    """Run the default walk per horizon and repeat and collect the per-phase tick times."""
    from experiments.runs.provenance import provenance

    rows = []
    for n in horizons:
        runs = []
        for rep in range(repeats):
            run = _one_run(n, duration_s, solver, out_dir, record, formulation, rep, robot)
            run["repeat"] = rep
            runs.append(run)
        rows.append({"horizon": n, "runs": runs, "medians": medians(runs)})
    return {"benchmark": "loop", "robot": robot, "solver": solver, "formulation": formulation,
            "duration_s": duration_s, "record": record, "repeats": repeats, "rows": rows,
            "provenance": provenance(0)}


def format_table(report: dict[str, Any]) -> str:
    head = (f"{'N':>4} " + " ".join(f"{p[:8]:>13}" for p in PHASES)
            + f" {'tick p50/p99':>13} {'RTF':>5} {'cpuRTF':>6} {'iter p50/p99':>12} {'speed err':>9} fell")
    lines = [f"closed-loop tick breakdown, solver {report['solver']} ({report['formulation']}), ms "
             f"p50/p99 of the last of {report['repeats']} run(s), recording "
             f"{'on' if report['record'] else 'off'}; tick times and RTF are medians over the "
             f"runs", head]
    for row in report["rows"]:
        r, m = row["runs"][-1], row["medians"]
        cells = " ".join(f"{r['phases_ms'][p]['p50']:6.2f}/{r['phases_ms'][p]['p99']:<6.2f}"
                         for p in PHASES)
        lines.append(f"{row['horizon']:>4} {cells} "
                     f"{m['tick_p50_ms']:6.2f}/{m['tick_p99_ms']:<6.2f} "
                     f"{m['real_time_factor']:5.2f} {m['cpu_real_time_factor']:6.2f} "
                     f"{r['iterations']['p50']:6.0f}/{r['iterations']['p99']:<5.0f} "
                     f"{r['mean_speed_error_mps']:9.5f} {r['fell']}")
    return "\n".join(lines)


REVISION_FIGURES = {"tick_p50_ms": ("tick_time_ms", "p50"), "tick_p99_ms": ("tick_time_ms", "p99"),
                    "solve_p50_ms": ("solve_time_ms", "p50"),
                    "real_time_factor": ("real_time_factor", None),
                    "mean_speed_error_mps": ("mean_speed_error_mps", None)}


def _summary_figures(summary: dict[str, Any]) -> dict[str, float]:
    return {name: float(summary[key] if sub is None else summary[key][sub])
            for name, (key, sub) in REVISION_FIGURES.items()}


def bench_loop_against_revision(rev: str, horizons: list[int], duration_s: float, solver: str,
                                out_dir: Path, record: bool = True, repeats: int = 3,
                                formulation: str = "hard") -> dict[str, Any]:
    """The default walk of the working tree and of git revision `rev` (a temporary worktree),
    each run as `quadmpc walk` in a fresh process, whole runs alternating per horizon (the order
    swapped every repeat). Per horizon: each side's medians of tick p50/p99, solve p50, the
    real-time factor and the speed error, and the medians of the per-repeat ratios (times:
    baseline / current; the real-time factor and the speed error: current / baseline)."""
    import numpy as np

    from experiments.benchmarks.baseline import (
        WORKING_TREE,
        alternate,
        by_repeat,
        resolve_revision,
        revision_tree,
        walk_summary,
    )
    from experiments.runs.provenance import provenance

    commit = resolve_revision(rev)
    rows = []
    with revision_tree(rev) as tree:
        for n in horizons:
            args = ["--horizon", str(n), "--duration", str(duration_s), "--solver", solver,
                    "--formulation", formulation, "--reference", "none", "--no-progress"]
            if not record:
                args.append("--no-record")

            def one(side: str, rep: int, n: int = n, args: list[str] = args) -> dict[str, Any]:
                root = WORKING_TREE if side == "current" else tree
                return walk_summary(root, args, out_dir / f"N{n}-{side}-{rep}")

            pairs = by_repeat(alternate(repeats, one))
            figures = [(_summary_figures(c), _summary_figures(b)) for c, b in pairs]
            med = {side: {k: float(np.median([f[i][k] for f in figures]))
                          for k in REVISION_FIGURES} for i, side in enumerate(("current",
                                                                              "baseline"))}
            ratios = {k: float(np.median([b[k] / c[k] for c, b in figures]))
                      for k in ("tick_p50_ms", "tick_p99_ms", "solve_p50_ms")}
            ratios.update({k: float(np.median([c[k] / b[k] for c, b in figures]))
                           for k in ("real_time_factor", "mean_speed_error_mps")})
            rows.append({"horizon": n, "runs": figures, "medians": med, "ratios": ratios})
    return {"benchmark": "loop", "baseline": {"revision": rev, "commit": commit},
            "solver": solver, "formulation": formulation, "duration_s": duration_s,
            "record": record, "repeats": repeats, "rows": rows, "provenance": provenance(0)}


def format_revision_table(report: dict[str, Any]) -> str:
    base = report["baseline"]
    lines = [f"closed loop, working tree vs {base['revision']} ({base['commit'][:12]}), solver "
             f"{report['solver']} ({report['formulation']}), {report['repeats']} alternating "
             f"runs per side, recording {'on' if report['record'] else 'off'}; medians",
             f"{'N':>4} {'side':>9} {'tick p50/p99 ms':>16} {'solve p50':>9} {'RTF':>6} "
             f"{'speed err':>10}"]
    for row in report["rows"]:
        for side in ("current", "baseline"):
            m = row["medians"][side]
            lines.append(f"{row['horizon']:>4} {side:>9} {m['tick_p50_ms']:7.2f}/"
                         f"{m['tick_p99_ms']:<8.2f} {m['solve_p50_ms']:9.2f} "
                         f"{m['real_time_factor']:6.2f} {m['mean_speed_error_mps']:10.6f}")
        q = row["ratios"]
        lines.append(f"{row['horizon']:>4} {'ratio':>9} baseline/current: tick p50 "
                     f"{q['tick_p50_ms']:.3f}x, p99 {q['tick_p99_ms']:.3f}x, solve p50 "
                     f"{q['solve_p50_ms']:.3f}x; current/baseline: RTF "
                     f"{q['real_time_factor']:.3f}x, speed error "
                     f"{100 * (q['mean_speed_error_mps'] - 1):+.2f} %")
    return "\n".join(lines)
