"""Per-tick time breakdown of the closed loop (measure, linearise, build, solve, simulate, log) and
the real-time factor, for several horizons, with the current loop and the earlier one (the
baseline path) measured side by side in one process.

Each repeat runs the default walk (trot at 0.5 m/s) once per path. Without recording the two
paths' loops are stepped in turn in one process, in blocks of `INTERLEAVE_TICKS` ticks (the order
swapped every block), so each path is timed within a second of the other under the same machine
load (on a shared machine whole runs a few seconds apart differed by up to a third); with
recording, whole runs alternate, which path goes first swapped every repeat. The figures are
medians over the repeats and the ratios baseline / current are medians of the per-repeat
ratios. The paths differ only in how the work is done, not in the controller (`LoopPath`):
    current   the defaults: OSQP equilibrated once at setup, its termination tested every 10
              iterations, at most 25 of them on the hard QPs, the result's residuals from the
              adapter's stacked matrix (`OsqpSettings.result_residuals = "stacked"`), each
              tick's equality values gathered into the fixed pattern
              (`MpcConfig.gather_qp_values`), a tick's physics steps and the joint law in one
              compiled call (`LoopConfig.compiled_physics_tick`)
    baseline  the loop before the OSQP-loop work of issue 12: termination tested every 25
              iterations (OSQP's default), at most 50, residuals from the QP's blocks ("qp"),
              the pattern copied and filled block by block every tick, the physics stepped from
              Python around the compiled joint-law step; the same equilibration
The QP builds give the same QP bit for bit and the residuals the same values; the termination
interval and the cap change OSQP's iterates, the compiled tick the physics' last bits (speed
errors are printed beside the times). What
both paths share (the terrain queries' compiled ray loop, the compiled law loaded before the run,
the per-tick constants of the footholds, references and bounds) is not in the ratios.
The earlier path of the first part of issue 12 (OSQP re-equilibrating at every update, NumPy
joint controller) stays selectable through `OsqpSettings.equilibration = "every_update"` and
`LoopConfig.compiled_low_level = False`.

Recording is on unless --no-record, so the logging cost is part of the measurement. Besides the
wall-clock real-time factor, the CPU real-time factor is reported (simulated seconds per CPU
second: of the process over the ticks after the first for whole runs, of the path's own `step`
calls when interleaved): on a shared machine it is the closer estimate of what an idle machine
would do. Interleaved, both real-time factors count the path's `step` calls only (the set-up of
the scene and the model before the first tick is outside). Prints a table and writes JSON.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

PHASES = ("measure", "linearize", "build", "solve", "simulate", "log")
PATHS = ("baseline", "current")
BASELINE_CHECK_TERMINATION = 25  # OSQP's default, the loop's before issue 12's OSQP-loop part
BASELINE_MAX_ITER = 50  # the hard QPs' cap before it
# Interleaved runs alternate in blocks of this many ticks (2 s simulated, about 1 s of wall time
# here): close enough in time to share the machine's load, long enough that the first, cache-cold
# tick after a switch (measured: tick by tick, every phase ran ~1.5x slower) stays under 1 % of
# the ticks, below the p99.
INTERLEAVE_TICKS = 100
RATIO_KEYS = ("tick_p50_ms", "tick_p99_ms", "solve_p50_ms", "simulate_p50_ms", "loop_p50_ms")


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


@dataclass(frozen=True)
class LoopPath:
    """What a path sets: the solver's settings and the loop's and controller's switches."""

    solver_settings: Any
    compiled_low_level: bool = True
    gather_qp_values: bool = True
    compiled_physics_tick: bool = True


def path_settings(path: str, solver: str, formulation: str) -> LoopPath:
    """The settings of a path (see the module docstring)."""
    from experiments.runs.solver_settings import neuro_settings, osqp_settings

    if path not in PATHS:
        raise ValueError(f"path {path!r}: expected one of {PATHS}")
    if solver != "osqp":
        return LoopPath(neuro_settings(solver, formulation=formulation),
                        gather_qp_values=path == "current")
    settings = osqp_settings(formulation=formulation)
    if path == "current":
        return LoopPath(settings)
    return LoopPath(replace(settings, check_termination=BASELINE_CHECK_TERMINATION,
                            max_iter=max(settings.max_iter, BASELINE_MAX_ITER),
                            result_residuals="qp"), gather_qp_values=False,
                    compiled_physics_tick=False)


def _walk_config(horizon: int, duration_s: float, solver: str, path: str, out_dir: Path,
                 record: bool, formulation: str) -> Any:
    from experiments.runs.walk import WalkConfig
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig

    setup = path_settings(path, solver, formulation)
    return WalkConfig(mpc=MpcConfig(horizon=horizon, formulation=formulation,
                                    gather_qp_values=setup.gather_qp_values),
                      loop=LoopConfig(duration_s=duration_s,
                                      compiled_low_level=setup.compiled_low_level,
                                      compiled_physics_tick=setup.compiled_physics_tick),
                      solver=solver, solver_settings=setup.solver_settings,
                      output_dir=out_dir / f"N{horizon}-{path}", record=record, progress=False,
                      name=f"bench-loop-N{horizon}-{path}")


def _run_figures(horizon: int, path: str, ticks: Any, summary: dict[str, Any], wall_s: float,
                 cpu_s: float, sim_s: float) -> dict[str, Any]:
    """One run's entry of the report from its tick series and summary; the real-time factors
    are sim_s over wall_s and cpu_s."""
    import numpy as np

    from sim.metrics import WALL_PREFIX, percentiles

    wall = {p: np.nan_to_num(ticks.column(WALL_PREFIX + p), nan=0.0) for p in PHASES}
    phases = {p: percentiles(1e3 * wall[p]) for p in PHASES}
    total = sum(wall[p] for p in PHASES) if len(ticks) else np.zeros(0)
    variables = int(ticks.column("qp_variables")[0]) if len(ticks) else None
    return {
        "horizon": horizon, "path": path, "variables": variables,
        "ticks": len(ticks), "fell": summary["fell"], "phases_ms": phases,
        "tick_ms": summary["tick_time_ms"], "loop_iteration_ms": percentiles(1e3 * total),
        "iterations": summary["iterations"],
        "real_time_factor": sim_s / wall_s if wall_s > 0 else float("nan"),
        "cpu_real_time_factor": sim_s / cpu_s if cpu_s > 0 else float("nan"),
        "logging_share_of_tick": float(np.median(wall["log"] / np.maximum(total, 1e-12))),
        "mean_speed_error_mps": summary["mean_speed_error_mps"],
    }


def _one_run(horizon: int, duration_s: float, solver: str, path: str, out_dir: Path, record: bool,
             formulation: str) -> dict[str, Any]:
    """One whole run of a path (`run_walk`, with its recording when asked): the wall-clock RTF is
    the run's own, the CPU RTF the process's CPU time over the ticks after the first."""
    from experiments.runs.walk import run_walk

    config = _walk_config(horizon, duration_s, solver, path, out_dir, record, formulation)
    clock = _CpuClock()
    result = run_walk(config, extra_hooks=(clock,))
    cpu_s = (clock.end - clock.first) if clock.first is not None and clock.end is not None else 0.0
    sim_s = max(clock.ticks - 1, 0) / config.loop.mpc_rate_hz
    run = _run_figures(horizon, path, result.outcome.series, result.summary,
                       result.outcome.wall_time_s, cpu_s, sim_s)
    run["real_time_factor"] = result.summary["real_time_factor"]
    return run


def _interleaved_runs(horizon: int, duration_s: float, solver: str, paths: tuple[str, ...],
                      out_dir: Path, formulation: str) -> list[dict[str, Any]]:
    """The paths' loops stepped in turn, `INTERLEAVE_TICKS` ticks each (the order swapped every
    block), in one thread: each path's ticks are timed within a second of the other's, under the
    same machine load. No recording. The RTFs are the simulated time over the summed wall (and thread CPU)
    time of the path's own `step` calls."""
    from experiments.runs.walk import build_components, build_scene_for
    from mpc.centroidal_state import state_reader
    from sim.closed_loop import ClosedLoop
    from sim.metrics import summarize

    loops, configs = {}, {}
    for path in paths:
        config = _walk_config(horizon, duration_s, solver, path, out_dir, False, formulation)
        robot, scene = build_scene_for(config)
        robot, _, _, controller = build_components(config, robot, scene)
        loops[path] = ClosedLoop(robot, controller, state_reader(robot), config.loop, config.command,
                                 (), scene=scene)
        loops[path].reset()
        configs[path] = config
    wall_s = dict.fromkeys(paths, 0.0)
    cpu_s = dict.fromkeys(paths, 0.0)
    active, block = list(paths), 0
    while active:
        for path in (active if block % 2 == 0 else active[::-1]):
            for _ in range(INTERLEAVE_TICKS):
                t0, c0 = time.perf_counter(), time.thread_time()
                record = loops[path].step()
                wall_s[path] += time.perf_counter() - t0
                cpu_s[path] += time.thread_time() - c0
                if record is None:
                    active.remove(path)
                    break
        block += 1
    runs = []
    for path in paths:
        config, outcome = configs[path], loops[path].finish()
        summary = summarize(outcome.series, outcome,
                            window_ticks=max(1, round(config.mpc.gait.period_s
                                                      * config.loop.mpc_rate_hz)),
                            mpc_rate_hz=config.loop.mpc_rate_hz,
                            friction_coefficient=config.mpc.friction_coefficient)
        runs.append(_run_figures(horizon, path, outcome.series, summary, wall_s[path],
                                 cpu_s[path], outcome.sim_time_s))
    return runs


def _figures(run: dict[str, Any]) -> dict[str, float]:
    return {"tick_p50_ms": run["tick_ms"]["p50"], "tick_p99_ms": run["tick_ms"]["p99"],
            "solve_p50_ms": run["phases_ms"]["solve"]["p50"],
            "simulate_p50_ms": run["phases_ms"]["simulate"]["p50"],
            "loop_p50_ms": run["loop_iteration_ms"]["p50"],
            "real_time_factor": run["real_time_factor"],
            "cpu_real_time_factor": run["cpu_real_time_factor"]}


def summarize_side_by_side(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians over repeats per path, and the medians of the per-repeat ratios."""
    import numpy as np

    by_path = {p: [r for r in runs if r["path"] == p] for p in PATHS}
    medians = {p: {k: float(np.median([_figures(r)[k] for r in rs])) for k in _figures(rs[0])}
               for p, rs in by_path.items() if rs}
    ratios: dict[str, float] = {}
    if all(by_path.values()):
        pairs = list(zip(by_path["baseline"], by_path["current"]))
        for key in RATIO_KEYS:  # times: baseline / current (> 1: the current path is faster)
            ratios[key] = float(np.median([_figures(b)[key] / _figures(c)[key] for b, c in pairs]))
        for key in ("real_time_factor", "cpu_real_time_factor"):  # current / baseline
            ratios[key] = float(np.median([_figures(c)[key] / _figures(b)[key] for b, c in pairs]))
        ratios["mean_speed_error"] = float(np.median(  # current / baseline (the walk itself)
            [c["mean_speed_error_mps"] / b["mean_speed_error_mps"] for b, c in pairs]))
    return {"medians": medians, "ratios": ratios}


def bench_loop(horizons: list[int], duration_s: float, solver: str, out_dir: Path,
               record: bool = True, repeats: int = 1, baseline: bool = True,
               formulation: str = "hard") -> dict[str, Any]:
    """Run the default walk per horizon, path and repeat and collect the per-phase tick times."""
    from experiments.runs.provenance import provenance

    paths = PATHS if baseline else ("current",)
    interleaved = not record
    rows = []
    for n in horizons:
        runs = []
        for rep in range(repeats):
            order = paths if rep % 2 == 0 else tuple(reversed(paths))
            if interleaved:
                batch = _interleaved_runs(n, duration_s, solver, order, out_dir, formulation)
            else:
                batch = [_one_run(n, duration_s, solver, path, out_dir, record, formulation)
                         for path in order]
            for run in batch:
                run["repeat"] = rep
                runs.append(run)
        rows.append({"horizon": n, "runs": runs, **summarize_side_by_side(runs)})
    return {"benchmark": "loop", "solver": solver, "formulation": formulation,
            "duration_s": duration_s, "record": record, "repeats": repeats, "paths": list(paths),
            "interleaved": interleaved, "rows": rows, "provenance": provenance(0)}


def format_table(report: dict[str, Any]) -> str:
    head = (f"{'N':>4} {'path':>9} " + " ".join(f"{p[:8]:>13}" for p in PHASES)
            + f" {'tick p50/p99':>13} {'RTF':>5} {'cpuRTF':>6} {'iter p50/p99':>12} {'speed err':>9} fell")
    mode = (f"the paths interleaved {INTERLEAVE_TICKS} ticks at a time" if report.get("interleaved")
            else "whole runs alternating")
    lines = [f"closed-loop tick breakdown, solver {report['solver']} ({report['formulation']}), ms "
             f"p50/p99, {report['repeats']} side-by-side repeat(s) ({mode}), the last run of each "
             f"path shown; RTF and ratios are medians over the repeats", head]
    for row in report["rows"]:
        for path in report["paths"]:
            r = [x for x in row["runs"] if x["path"] == path][-1]
            m = row["medians"][path]
            cells = " ".join(f"{r['phases_ms'][p]['p50']:6.2f}/{r['phases_ms'][p]['p99']:<6.2f}"
                             for p in PHASES)
            lines.append(f"{row['horizon']:>4} {path:>9} {cells} "
                         f"{m['tick_p50_ms']:6.2f}/{m['tick_p99_ms']:<6.2f} "
                         f"{m['real_time_factor']:5.2f} {m['cpu_real_time_factor']:6.2f} "
                         f"{r['iterations']['p50']:6.0f}/{r['iterations']['p99']:<5.0f} "
                         f"{r['mean_speed_error_mps']:9.5f} {r['fell']}")
        if row["ratios"]:
            q = row["ratios"]
            lines.append(f"{row['horizon']:>4} {'ratio':>9}  baseline/current: tick p50 "
                         f"{q['tick_p50_ms']:.2f}x, p99 {q['tick_p99_ms']:.2f}x, solve p50 "
                         f"{q['solve_p50_ms']:.2f}x, simulate p50 {q['simulate_p50_ms']:.2f}x, "
                         f"loop p50 {q['loop_p50_ms']:.2f}x; current/baseline: RTF "
                         f"{q['real_time_factor']:.2f}x, CPU RTF {q['cpu_real_time_factor']:.2f}x, "
                         f"speed error {100 * (q['mean_speed_error'] - 1):+.2f} %")
    return "\n".join(lines)
