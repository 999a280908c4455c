"""Per-tick cost and accuracy of the host QP solvers along a chain of captured MPC QPs, measured
side by side (`quadmpc bench solver --qp-solvers`): every solver on its own warm-start chain,
interleaved on each tick, scored against Clarabel at 1e-12. The protocol:
docs/reference-solver.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

REFERENCE_SOLVERS = ("piqp", "osqp-reference", "clarabel")
LOOP_SOLVERS = ("osqp",)
RATIOS = (("reference", "osqp-reference", "piqp"),)


def make_bench_solver(name: str, formulation: str = "hard") -> Any:
    """A fresh workspace of one benchmarked solver, with the settings its role runs with."""
    from experiments.runs.shadow import make_reference_solver
    from experiments.runs.solver_settings import osqp_settings
    from qp.registry import make_solver

    if name == "piqp":
        return make_reference_solver("piqp")
    if name == "osqp-reference":
        return make_reference_solver("osqp")
    if name == "clarabel":
        return make_reference_solver("clarabel")
    if name == "osqp":
        return make_solver("osqp", settings=osqp_settings(formulation=formulation))
    raise ValueError(f"benchmarked solver {name!r}: expected one of "
                     f"{REFERENCE_SOLVERS + LOOP_SOLVERS}")


def capture_chain(out_dir: Path, horizon: int, duration_s: float, formulation: str = "hard"
                  ) -> Path:
    """Capture every tick of a default trot (OSQP-driven, the formulation's loop settings) into
    out_dir/qps; returns the folder."""
    from experiments.capture.qp_capture import QpCaptureHook
    from experiments.runs.solver_settings import osqp_settings
    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig

    qp_dir = out_dir / "qps"
    run_walk(WalkConfig(mpc=MpcConfig(horizon=horizon, formulation=formulation),
                        loop=LoopConfig(duration_s=duration_s),
                        solver_settings=osqp_settings(formulation=formulation),
                        record=False, progress=False, output_dir=out_dir / "walk",
                        name="bench-solver-capture"),
             extra_hooks=(QpCaptureHook(qp_dir),))
    return qp_dir


def reused_or_captured(root: Path, horizon: int, duration_s: float, formulation: str) -> Path:
    """root/N<horizon>/qps: reused when it holds a capture, else a fresh trot of the formulation
    captured there (`capture_chain`)."""
    qp_dir = root / f"N{horizon}" / "qps"
    if (qp_dir / "index.json").is_file():
        return qp_dir
    return capture_chain(root / f"N{horizon}", horizon, duration_s, formulation=formulation)


def finite_stats(values: Any) -> dict[str, float]:
    """`sim.metrics.percentiles` (p50, p99, max) of the finite values, and their p95 (NaN for
    each when there are none)."""
    import numpy as np

    from sim.metrics import percentiles

    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return {**percentiles(a), "p95": float(np.percentile(a, 95)) if a.size else float("nan")}


def run_qp_solver_bench(qp_dir: Path, accuracy_every: int = 5,
                        solvers: tuple[str, ...] = REFERENCE_SOLVERS + LOOP_SOLVERS) -> dict[str, Any]:
    """Time and score every solver along the capture's chain (see the module docstring)."""
    import time

    import numpy as np

    from experiments.capture.qp_capture import load_capture
    from mpc import centroidal_indices as ix
    from mpc.stage_layout import StageLayout
    from qp.clarabel_adapter import ClarabelSettings
    from qp.registry import solve_once

    if accuracy_every < 1:
        raise ValueError(f"accuracy_every must be >= 1, got {accuracy_every}")
    capture = load_capture(qp_dir)
    entries = capture.entries
    layout = StageLayout.of_qp(entries[0].qp)
    workspaces = {name: make_bench_solver(name) for name in solvers}
    previous: dict[str, np.ndarray | None] = {name: None for name in solvers}
    times = {name: [] for name in solvers}
    iterations = {name: [] for name in solvers}
    failures = {name: 0 for name in solvers}
    accuracy: dict[str, list[tuple[float, float]]] = {name: [] for name in solvers}
    disagreements = {name: 0 for name in solvers}
    truth_settings = ClarabelSettings(1e-12, 1e-12, 1e-12, max_iter=400)
    for i, entry in enumerate(entries):
        qp = entry.qp
        results = {}
        order = solvers if i % 2 == 0 else tuple(reversed(solvers))
        for name in order:
            solver = workspaces[name]
            t0 = time.perf_counter()
            if i == 0:
                solver.setup(qp)
            else:
                solver.update(qp)
            prev = previous[name]
            solver.warm_start(entry.warm_start if prev is None
                              else layout.shift_plan(prev, qp.b[:ix.N_STATE]))
            result = solver.solve()
            times[name].append(1e3 * (time.perf_counter() - t0))
            iterations[name].append(result.iterations)
            usable = result.status.usable and bool(np.all(np.isfinite(result.x)))
            previous[name] = result.x if usable else None
            failures[name] += int(not usable)
            results[name] = (result, usable)
        if i % accuracy_every:
            continue
        truth = solve_once(qp, "clarabel", settings=truth_settings)
        truth_ok = truth.status.usable and bool(np.all(np.isfinite(truth.x)))
        unit = qp.variable_scale()
        unit = np.ones(qp.n_variables) if unit is None else unit
        tracking = truth.objective + qp.objective_constant() if truth_ok else float("nan")
        for name, (result, usable) in results.items():
            if not truth_ok or not usable:
                disagreements[name] += int(truth_ok != usable)
                continue
            objective_err = (result.objective - truth.objective) / max(abs(tracking), 1e-12)
            x_err = float(np.max(np.abs(result.x - truth.x) / unit))
            accuracy[name].append((objective_err, x_err))
    rows = {}
    for name in solvers:
        acc = np.array(accuracy[name]) if accuracy[name] else np.full((0, 2), np.nan)
        obj = acc[:, 0] if acc.size else np.array([np.nan])
        rows[name] = {
            "group": "reference" if name in REFERENCE_SOLVERS else "loop",
            "tick_ms": finite_stats(times[name]),
            "iterations": finite_stats(iterations[name]),
            "failures": failures[name], "accuracy_ticks": int(len(accuracy[name])),
            "objective_rel_error_max": float(np.max(np.abs(obj))) if acc.size else float("nan"),
            "cost_gap": {"p50": float(np.median(obj)) if acc.size else float("nan"),
                         "p95": float(np.percentile(obj, 95)) if acc.size else float("nan")},
            "solution_error_max": float(np.max(acc[:, 1])) if acc.size else float("nan"),
            "feasibility_disagreements": disagreements[name],
        }
    ratios = {}
    for group, old, new in RATIOS:
        if old in times and new in times:
            per_tick = np.array(times[old]) / np.array(times[new])
            ratios[group] = {"old": old, "new": new,
                             "p50": rows[old]["tick_ms"]["p50"] / rows[new]["tick_ms"]["p50"],
                             "p99": rows[old]["tick_ms"]["p99"] / rows[new]["tick_ms"]["p99"],
                             "median_per_tick": float(np.median(per_tick))}
    return {"benchmark": "qp-solvers", "capture": str(qp_dir), "ticks": len(entries),
            "horizon": layout.horizon, "accuracy_every": accuracy_every, "rows": rows,
            "ratios": ratios}


def format_qp_solver_table(report: dict[str, Any]) -> str:
    head = (f"{'solver':>15} {'group':>9} {'tick ms p50':>11} {'p99':>7} {'max':>8} {'iter p50':>8} "
            f"{'fails':>5} {'|dJ|/J* max':>11} {'gap p95':>9} {'|dz| max':>9}")
    lines = [f"per-tick solve (update + warm start + solve) along {report['ticks']} captured ticks at "
             f"N = {report['horizon']}; accuracy against Clarabel at 1e-12 on every "
             f"{report['accuracy_every']}th tick", head]
    for name, r in report["rows"].items():
        t = r["tick_ms"]
        lines.append(f"{name:>15} {r['group']:>9} {t['p50']:11.2f} {t['p99']:7.2f} {t['max']:8.2f} "
                     f"{r['iterations']['p50']:8.0f} {r['failures']:5d} "
                     f"{r['objective_rel_error_max']:11.1e} {r['cost_gap']['p95']:9.1e} "
                     f"{r['solution_error_max']:9.1e}")
    for group, q in report["ratios"].items():
        lines.append(f"{group}: {q['old']} / {q['new']} tick time: p50 {q['p50']:.1f}x, p99 "
                     f"{q['p99']:.1f}x, median per-tick ratio {q['median_per_tick']:.1f}x")
    return "\n".join(lines)
