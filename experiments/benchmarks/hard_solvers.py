"""The CPU solvers of the hard QPs (friction pyramids, force and joint bounds, foot-velocity
rows) per tick along captured hard chains, measured side by side (`quadmpc bench solver
--hard-solvers`; the choice they back: docs/hard-qp-solvers.md).

For each horizon, tick by tick in capture order, every solver runs on the same tick, in an order
that alternates between ticks (so machine load hits them alike), each with its own workspace as
the loop runs it (set up on the first QP, updated after) and its own warm-start chain (its last
usable solution shifted one stage, x0 measured; the captured start when it has none; the interior
points ignore it):
    osqp            the control loop's OSQP (solver_settings.osqp_settings: eps 1e-3, rho 0.003,
                    at most 25 iterations)
    piqp-1e-3 ...   PIQP, sparse_multistage, every tolerance at the named value, the setup's
                    Ruiz scaling reused on update (solver_settings.piqp_settings)
    piqp-1e-4-fresh the same at 1e-4 with the scaling computed again at every update (PIQP's
                    default, as the shadow reference runs it)
Times: `update` and `warm_start` + `solve` separately (wall, perf_counter); tick 0 (the set-up)
is left out. Accuracy against Clarabel at 1e-12 on every `accuracy_every`-th tick of the first
pass: the cost gap (J - J*) / (J* + c) on the tracking cost, the largest solution error in solver
units (forces in units of 100 N), the relative primal residual; a tick Clarabel finds infeasible
counts as agreed when the solver reports no usable solution (`feasibility_disagreements`
otherwise, both ways).

Then the closed loop, side by side (`closed_loop_side_by_side`): the default trot once per loop
solver (osqp and PIQP at each tolerance), all in one process, stepped tick by tick in an order
that alternates between ticks, so machine load hits them alike. A walk is deterministic (same
config and seed, same trajectory: the figures equal `quadmpc walk --solver ...` run alone); what
interleaving buys is times that compare: each loop's real-time factor is its simulated time over
the wall time of its own ticks, its solve phase the loop's update + warm start + solve.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from experiments.benchmarks.qp_solvers import finite_stats, reused_or_captured

SOLVERS = ("osqp", "piqp-1e-3", "piqp-1e-4", "piqp-1e-5", "piqp-1e-4-fresh")
LOOP_SOLVERS = ("osqp", "piqp-1e-3", "piqp-1e-4", "piqp-1e-5")
DEFAULT_HORIZONS = (25, 100)
BASELINE = "osqp"  # per-tick ratios are taken against it


def bench_solver_settings(name: str) -> tuple[str, Any]:
    """(registry name, settings) of one benchmarked solver, as its role runs it."""
    from dataclasses import replace

    from experiments.runs.solver_settings import osqp_settings, piqp_settings

    if name == "osqp":
        return "osqp", osqp_settings(formulation="hard")
    if name.startswith("piqp-"):
        settings = piqp_settings(float(name.removeprefix("piqp-").removesuffix("-fresh")))
        if name.endswith("-fresh"):
            settings = replace(settings, preconditioner_reuse_on_update=False)
        return "piqp", settings
    raise ValueError(f"benchmarked solver {name!r}: expected osqp or piqp-EPS[-fresh]")


def make_hard_bench_solver(name: str) -> Any:
    """A fresh workspace of one benchmarked solver (`bench_solver_settings`)."""
    from qp.registry import make_solver

    solver, settings = bench_solver_settings(name)
    return make_solver(solver, settings=settings)


def bench_hard_chain(qp_dir: Path, accuracy_every: int = 5, passes: int = 1,
                     solvers: tuple[str, ...] = SOLVERS) -> dict[str, Any]:
    """Time and score every solver along one capture (see the module docstring), `passes` times
    (the workspaces and chains go on; accuracy on the first pass)."""
    import numpy as np

    from experiments.capture.qp_capture import load_capture
    from mpc import centroidal_indices as ix
    from mpc.stage_layout import StageLayout
    from qp.clarabel_adapter import ClarabelSettings
    from qp.registry import solve_once

    if accuracy_every < 1 or passes < 1:
        raise ValueError(f"accuracy_every and passes must be >= 1, got {accuracy_every}, {passes}")
    entries = load_capture(qp_dir).entries
    layout = StageLayout.of_qp(entries[0].qp)
    workspaces = {name: make_hard_bench_solver(name) for name in solvers}
    previous: dict[str, Any] = {name: None for name in solvers}
    update_ms = {name: [] for name in solvers}
    solve_ms = {name: [] for name in solvers}
    iterations = {name: [] for name in solvers}
    failures = {name: 0 for name in solvers}
    statuses: dict[str, dict[str, int]] = {name: {} for name in solvers}
    gap = {name: [] for name in solvers}
    x_err = {name: [] for name in solvers}
    violation = {name: [] for name in solvers}
    disagreements = {name: 0 for name in solvers}
    truth_settings = ClarabelSettings(1e-12, 1e-12, 1e-12, max_iter=400)
    timed = [(0, i, entry) for i, entry in enumerate(entries)]
    timed += [(p, i, entry) for p in range(1, passes) for i, entry in enumerate(entries) if i]
    for pass_index, i, entry in timed:
        qp = entry.qp
        results = {}
        for name in (solvers if i % 2 == 0 else tuple(reversed(solvers))):
            solver = workspaces[name]
            prev = previous[name]
            start = (entry.warm_start if prev is None
                     else layout.shift_plan(prev, qp.b[:ix.N_STATE]))
            t0 = time.perf_counter()
            (solver.setup if i == 0 and pass_index == 0 else solver.update)(qp)
            t1 = time.perf_counter()
            solver.warm_start(start)
            result = solver.solve()
            t2 = time.perf_counter()
            update_ms[name].append(1e3 * (t1 - t0))
            solve_ms[name].append(1e3 * (t2 - t1))
            iterations[name].append(result.iterations)
            status = result.status.value
            statuses[name][status] = statuses[name].get(status, 0) + 1
            usable = result.status.usable and bool(np.all(np.isfinite(result.x)))
            previous[name] = result.x if usable else None
            failures[name] += int(not usable)
            results[name] = result if usable else None
        if pass_index or i % accuracy_every:
            continue
        truth = solve_once(qp, "clarabel", settings=truth_settings)
        truth_ok = truth.status.usable and bool(np.all(np.isfinite(truth.x)))
        unit = qp.variable_scale()
        unit = np.ones(qp.n_variables) if unit is None else unit
        for name, result in results.items():
            if not truth_ok or result is None:
                disagreements[name] += int(truth_ok != (result is not None))
                continue
            tracking = truth.objective + qp.objective_constant()
            gap[name].append((result.objective - truth.objective) / max(abs(tracking), 1e-12))
            x_err[name].append(float(np.max(np.abs(result.x - truth.x) / unit)))
            violation[name].append(qp.relative_primal_residual(result.x))
    total = {name: np.add(update_ms[name], solve_ms[name]) for name in solvers}
    per_pass = len(entries) - 1
    rows = {}
    for name in solvers:
        passes_p50 = [float(np.median(total[name][1 + p * per_pass:1 + (p + 1) * per_pass]))
                      for p in range(passes)]
        rows[name] = {
            "update_plus_solve_ms": finite_stats(total[name][1:]),  # tick 0 is the set-up
            "update_ms": finite_stats(update_ms[name][1:]), "solve_ms": finite_stats(solve_ms[name][1:]),
            "setup_ms": float(total[name][0]), "best_pass_p50_ms": min(passes_p50),
            "iterations": finite_stats(iterations[name]), "failures": failures[name],
            "statuses": statuses[name], "accuracy_ticks": len(x_err[name]),
            "cost_gap": finite_stats(gap[name]),
            "x_error_max": float(max(x_err[name])) if x_err[name] else float("nan"),
            "relative_violation": finite_stats(violation[name]),
            "feasibility_disagreements": disagreements[name],
        }
    if BASELINE in solvers:
        for name in solvers:
            per_tick = total[name][1:] / total[BASELINE][1:]
            rows[name]["over_osqp_median_per_tick"] = float(np.median(per_tick))
    return {"capture": str(qp_dir), "ticks": len(entries), "horizon": layout.horizon,
            "accuracy_every": accuracy_every, "passes": passes, "rows": rows}


def closed_loop_side_by_side(horizon: int, duration_s: float,
                             solvers: tuple[str, ...] = LOOP_SOLVERS) -> dict[str, Any]:
    """The default trot at `horizon` once per solver, stepped tick by tick side by side (see the
    module docstring): per solver the walk's summary figures and the side-by-side times."""
    import numpy as np

    from experiments.runs.walk import WalkConfig, build_components, build_scene_for
    from mpc.centroidal_state import state_reader
    from mpc.controller import MpcConfig
    from sim.closed_loop import ClosedLoop, LoopConfig
    from sim.metrics import WALL_PREFIX, percentiles, summarize

    loops, own_wall_s = {}, {}
    for name in solvers:
        solver, settings = bench_solver_settings(name)
        config = WalkConfig(mpc=MpcConfig(horizon=horizon, formulation="hard"),
                            loop=LoopConfig(duration_s=duration_s), solver=solver,
                            solver_settings=settings, record=False, progress=False)
        robot, scene = build_scene_for(config)
        robot, _model, _solver, controller = build_components(config, robot, scene)
        loops[name] = (config, ClosedLoop(robot, controller, state_reader(robot), config.loop,
                                          config.command, scene=scene))
        own_wall_s[name] = 0.0
    for _config, loop in loops.values():
        loop.reset()
    running, tick = list(solvers), 0
    while running:
        for name in (running if tick % 2 == 0 else running[::-1]):
            loop = loops[name][1]
            t0 = time.perf_counter()
            record = loop.step()
            own_wall_s[name] += time.perf_counter() - t0
            if record is None:
                loop.finish()
                running.remove(name)
        tick += 1
    rows, phases = {}, {}
    for name, (config, loop) in loops.items():
        outcome = loop.outcome
        window = max(1, int(round(config.mpc.gait.period_s * config.loop.mpc_rate_hz)))
        summary = summarize(outcome.series, outcome, window_ticks=window,
                            mpc_rate_hz=config.loop.mpc_rate_hz,
                            friction_coefficient=config.mpc.friction_coefficient)
        phases[name] = outcome.series.column(WALL_PREFIX + "solve")
        rows[name] = {key: summary[key] for key in (
            "status", "fell", "fall_time_s", "duration_s", "ticks", "mean_speed_error_mps",
            "rms_speed_error_mps", "mean_yaw_rate_error_radps", "solver_failures",
            "solver_statuses", "iterations", "solve_time_ms", "tick_time_ms")}
        rows[name]["solve_phase_ms"] = percentiles(1e3 * phases[name])
        rows[name]["real_time_factor"] = outcome.sim_time_s / own_wall_s[name]
    if BASELINE in rows:
        n = min(len(p) for p in phases.values())  # ticks all loops ran (one may have fallen)
        for name, row in rows.items():
            row["speed_error_over_osqp"] = (row["mean_speed_error_mps"]
                                            / rows[BASELINE]["mean_speed_error_mps"])
            row["solve_phase_over_osqp_median_per_tick"] = float(
                np.median(phases[name][:n] / phases[BASELINE][:n]))
    return {"horizon": horizon, "duration_s": duration_s, "rows": rows}


def run_hard_solver_bench(root: Path, horizons: tuple[int, ...] = DEFAULT_HORIZONS,
                          capture_seconds: float = 2.0, accuracy_every: int = 5,
                          passes: int = 1, solvers: tuple[str, ...] = SOLVERS,
                          loop_seconds: float = 0.0) -> dict[str, Any]:
    """Every horizon's capture (made or reused) and its side-by-side chain; with `loop_seconds`
    > 0 also the closed loop side by side at each horizon (`closed_loop_side_by_side`)."""
    from experiments.runs.provenance import package_versions

    report: dict[str, Any] = {"benchmark": "hard-solvers", "solvers": list(solvers),
                              "horizons": {}, "solver_packages": package_versions(
                                  ("osqp", "piqp", "clarabel", "scipy", "numpy"))}
    for horizon in horizons:
        qp_dir = reused_or_captured(root, horizon, capture_seconds, "hard")
        report["horizons"][str(horizon)] = bench_hard_chain(qp_dir, accuracy_every, passes,
                                                            solvers)
    if loop_seconds > 0:
        report["closed_loop"] = {str(h): closed_loop_side_by_side(h, loop_seconds)
                                 for h in horizons}
    return report


def format_hard_solver_table(report: dict[str, Any]) -> str:
    lines = ["per tick along captured hard chains (update + warm start + solve; tick 0, the "
             "set-up, left out); accuracy against Clarabel at 1e-12",
             f"{'N':>4} {'solver':>15} {'tick p50':>8} {'p99':>7} {'best':>7} {'update':>6} "
             f"{'/osqp':>6} {'iter p50':>8} {'p99':>4} {'fails':>5} {'gap p50':>8} {'p95':>8} "
             f"{'|dz| max':>8} {'viol p95':>8} {'disagree':>8}"]
    for horizon, h in report["horizons"].items():
        for name, r in h["rows"].items():
            t, g = r["update_plus_solve_ms"], r["cost_gap"]
            lines.append(
                f"{horizon:>4} {name:>15} {t['p50']:8.2f} {t['p99']:7.2f} "
                f"{r['best_pass_p50_ms']:7.2f} {r['update_ms']['p50']:6.2f} "
                f"{r.get('over_osqp_median_per_tick', float('nan')):6.2f} "
                f"{r['iterations']['p50']:8.0f} {r['iterations']['p99']:4.0f} {r['failures']:5d} "
                f"{g['p50']:8.1e} {g['p95']:8.1e} {r['x_error_max']:8.1e} "
                f"{r['relative_violation']['p95']:8.1e} {r['feasibility_disagreements']:8d}")
    if report.get("closed_loop"):
        lines.append("closed loop, default trot, side by side in one process (solve phase: "
                     "update + warm start + solve; RTF: simulated time / own ticks' wall time)")
        lines.append(f"{'N':>4} {'solver':>15} {'status':>9} {'speed err':>9} {'/osqp':>6} "
                     f"{'fails':>5} {'phase p50':>9} {'p99':>6} {'/osqp':>6} {'solve p50':>9} "
                     f"{'p99':>6} {'iter p50':>8} {'RTF':>5}")
        for horizon, h in report["closed_loop"].items():
            for name, r in h["rows"].items():
                ph, so = r["solve_phase_ms"], r["solve_time_ms"]
                lines.append(
                    f"{horizon:>4} {name:>15} {r['status']:>9} {r['mean_speed_error_mps']:9.5f} "
                    f"{r.get('speed_error_over_osqp', float('nan')):6.3f} "
                    f"{r['solver_failures']:5d} {ph['p50']:9.2f} {ph['p99']:6.2f} "
                    f"{r.get('solve_phase_over_osqp_median_per_tick', float('nan')):6.2f} "
                    f"{so['p50']:9.2f} {so['p99']:6.2f} {r['iterations']['p50']:8.0f} "
                    f"{r['real_time_factor']:5.2f}")
    return "\n".join(lines)
