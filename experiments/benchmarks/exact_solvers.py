"""The exact solvers (`riccati`, `kkt`) beside PIQP and the loop's OSQP, per tick along captured
chip-native chains, measured side by side (`quadmpc bench solver --exact-solvers`).

For each horizon, tick by tick in capture order, every solver runs on the same tick, in an order
that alternates between ticks (so machine load hits them alike), each with its own workspace
(set up on the first QP, updated after, warm started as the controller does: the recorded start,
zero for the chip-native QPs; the exact solvers and PIQP ignore it):
    riccati   the Riccati recursion (qp.riccati_adapter)
    kkt       QDLDL LDL' with iterative refinement (qp.kkt_adapter)
    piqp      PIQP, sparse_multistage KKT backend, every tolerance 1e-6
    osqp      the control loop's OSQP on chip-native QPs (solver_settings.osqp_settings)
Times: `update` and `solve` separately (wall, perf_counter), reported as update + solve and
solve alone. Accuracy against Clarabel at 1e-12 on every `accuracy_every`-th tick: the largest
solution error relative to the solution's largest entry, and the objective error relative to
1 + |J*|.

Two measurements go with it. The KKT library candidates on the same captured ticks: QDLDL (the
chosen one: a numeric refactorisation per tick after one symbolic analysis) against scipy's
`splu` (SuperLU: ordering and symbolic analysis again at every factorisation); scikit-sparse's
CHOLMOD is reported as not installable when it does not import (it builds only against
SuiteSparse's system headers, which PyPI does not ship). And the Riccati solver alone at each horizon,
caches warm: its update and solve p50, and the time per compiled loop under cProfile.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from experiments.benchmarks.qp_solvers import finite_stats, reused_or_captured

SOLVERS = ("riccati", "kkt", "piqp", "osqp")
DEFAULT_HORIZONS = (25, 100, 175)
PIQP_EPS = 1e-6
KKT_CANDIDATE_TICKS = 10  # ticks per horizon the KKT libraries are timed on


def make_exact_bench_solver(name: str) -> Any:
    """A fresh workspace of one benchmarked solver, with the settings its role runs with."""
    from experiments.runs.solver_settings import osqp_settings
    from qp.piqp_adapter import PiqpSettings
    from qp.registry import make_solver

    if name in ("riccati", "kkt"):
        return make_solver(name)
    if name == "piqp":
        return make_solver("piqp", settings=PiqpSettings(
            eps_abs=PIQP_EPS, eps_rel=PIQP_EPS, eps_duality_gap_abs=PIQP_EPS,
            eps_duality_gap_rel=PIQP_EPS, kkt_solver="sparse_multistage"))
    if name == "osqp":
        return make_solver("osqp", settings=osqp_settings(formulation="chip_native"))
    raise ValueError(f"benchmarked solver {name!r}: expected one of {SOLVERS}")


def bench_chain(qp_dir: Path, accuracy_every: int = 5, passes: int = 1,
                solvers: tuple[str, ...] = SOLVERS) -> dict[str, Any]:
    """Time and score every solver along one capture (see the module docstring), `passes` times
    (the workspaces go on updating; accuracy on the first pass). Besides the p50 over every
    timed tick, each solver's best pass p50: on a shared machine, load comes in bursts that a
    pass may miss, and the side-by-side ratios are per tick either way."""
    import numpy as np

    from experiments.capture.qp_capture import load_capture
    from qp.clarabel_adapter import ClarabelSettings
    from qp.registry import solve_once

    if accuracy_every < 1 or passes < 1:
        raise ValueError(f"accuracy_every and passes must be >= 1, got {accuracy_every}, {passes}")
    entries = load_capture(qp_dir).entries
    workspaces = {name: make_exact_bench_solver(name) for name in solvers}
    update_ms = {name: [] for name in solvers}
    solve_ms = {name: [] for name in solvers}
    iterations = {name: [] for name in solvers}
    failures = {name: 0 for name in solvers}
    x_err = {name: [] for name in solvers}
    obj_err = {name: [] for name in solvers}
    truth_settings = ClarabelSettings(1e-12, 1e-12, 1e-12, max_iter=400)
    timed = [(0, i, entry) for i, entry in enumerate(entries)]
    timed += [(p, i, entry) for p in range(1, passes) for i, entry in enumerate(entries) if i]
    for pass_index, i, entry in timed:
        qp = entry.qp
        results = {}
        for name in (solvers if i % 2 == 0 else tuple(reversed(solvers))):
            solver = workspaces[name]
            t0 = time.perf_counter()
            (solver.setup if i == 0 else solver.update)(qp)
            t1 = time.perf_counter()
            solver.warm_start(entry.warm_start)
            t2 = time.perf_counter()
            result = solver.solve()
            t3 = time.perf_counter()
            update_ms[name].append(1e3 * (t1 - t0))
            solve_ms[name].append(1e3 * (t3 - t2))
            iterations[name].append(result.iterations)
            usable = result.status.usable and bool(np.all(np.isfinite(result.x)))
            failures[name] += int(not usable)
            results[name] = result if usable else None
        if pass_index or i % accuracy_every:
            continue
        truth = solve_once(qp, "clarabel", settings=truth_settings)
        if not truth.status.usable:
            continue
        scale = max(float(np.max(np.abs(truth.x))), 1e-300)
        for name, result in results.items():
            if result is not None:
                x_err[name].append(float(np.max(np.abs(result.x - truth.x))) / scale)
                obj_err[name].append(abs(result.objective - truth.objective)
                                     / (1.0 + abs(truth.objective)))
    total = {name: np.add(update_ms[name], solve_ms[name]) for name in solvers}
    per_pass = len(entries) - 1
    rows = {}
    for name in solvers:
        passes_p50 = [float(np.median(total[name][1 + p * per_pass:1 + (p + 1) * per_pass]))
                      for p in range(passes)]
        solve_p50 = [float(np.median(np.asarray(solve_ms[name])[1 + p * per_pass:
                                                                1 + (p + 1) * per_pass]))
                     for p in range(passes)]
        rows[name] = {
            "update_plus_solve_ms": finite_stats(total[name][1:]),  # tick 0 is the set-up
            "solve_ms": finite_stats(solve_ms[name][1:]), "setup_ms": float(total[name][0]),
            "best_pass_p50_ms": {"update_plus_solve": min(passes_p50), "solve": min(solve_p50)},
            "iterations": finite_stats(iterations[name]), "failures": failures[name],
            "accuracy_ticks": len(x_err[name]),
            "x_rel_error_max": float(max(x_err[name])) if x_err[name] else float("nan"),
            "objective_rel_error_max": float(max(obj_err[name])) if obj_err[name]
            else float("nan"),
        }
    if "riccati" in solvers:
        for name in solvers:
            per_tick = total[name][1:] / total["riccati"][1:]
            rows[name]["over_riccati_median_per_tick"] = float(np.median(per_tick))
    return {"capture": str(qp_dir), "ticks": len(entries), "horizon": entries[0].horizon,
            "accuracy_every": accuracy_every, "passes": passes, "rows": rows}


def kkt_library_candidates(qp_dir: Path, ticks: int = KKT_CANDIDATE_TICKS) -> dict[str, Any]:
    """Per-tick factorisation + one solve of the regularised KKT matrix (the kkt solver's, one
    fixed pattern), QDLDL (numeric refactorisation after one analysis) against scipy's splu
    (everything every time; its answer checks QDLDL's), and whether scikit-sparse's CHOLMOD
    imports here."""
    import importlib

    import numpy as np
    import qdldl
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from experiments.capture.qp_capture import load_capture
    from qp.kkt_adapter import KktSettings, kkt_pattern

    delta = KktSettings().regularization
    entries = load_capture(qp_dir).entries[:ticks + 1]
    pattern = kkt_pattern(sp.csc_matrix(entries[0].qp.P), sp.csc_matrix(entries[0].qp.A))
    pattern.fill(sp.csc_matrix(entries[0].qp.P), sp.csc_matrix(entries[0].qp.A), delta)
    upper = pattern.matrix
    t0 = time.perf_counter()
    ldl = qdldl.Solver(upper, upper=True)
    analysis_ms = 1e3 * (time.perf_counter() - t0)
    times: dict[str, list[float]] = {"qdldl": [], "splu": []}
    disagreement = 0.0
    for entry in entries[1:]:
        qp = entry.qp
        pattern.fill(sp.csc_matrix(qp.P), sp.csc_matrix(qp.A), delta)
        full = (upper + sp.triu(upper, k=1).T).tocsc()
        rhs = np.concatenate([-qp.q, qp.b])
        t0 = time.perf_counter()
        ldl.update(upper, upper=True)
        x_ldl = ldl.solve(rhs)
        t1 = time.perf_counter()
        x_lu = spla.splu(full).solve(rhs)
        t2 = time.perf_counter()
        times["qdldl"].append(1e3 * (t1 - t0))
        times["splu"].append(1e3 * (t2 - t1))
        disagreement = max(disagreement, float(np.max(np.abs(x_ldl - x_lu))
                                               / (1.0 + np.max(np.abs(x_lu)))))
    try:
        importlib.import_module("sksparse.cholmod")
        cholmod = "importable (not timed)"
    except ImportError as exc:
        cholmod = f"not installable from PyPI alone ({exc.__class__.__name__}: {exc})"
    return {"ticks": len(times["qdldl"]), "kkt_size": int(upper.shape[0]),
            "kkt_upper_nnz": int(upper.nnz), "qdldl_first_factorisation_ms": analysis_ms,
            "qdldl_refactor_plus_solve_ms": finite_stats(times["qdldl"]),
            "splu_factor_plus_solve_ms": finite_stats(times["splu"]),
            "splu_over_qdldl_p50": float(np.median(times["splu"]) / np.median(times["qdldl"])),
            "solution_disagreement_rel_max": disagreement,
            "cholmod": cholmod}


def riccati_profile(qp_dir: Path, ticks: int = 50, repeats: int = 3) -> dict[str, Any]:
    """The Riccati solver alone along the capture, caches warm (`repeats` passes over `ticks`
    ticks): update and solve p50 without a profiler, then one pass under cProfile for the
    split per compiled loop (cProfile's per-call cost inflates the Python share; the compiled
    loops are single calls, so theirs stand)."""
    import cProfile
    import pstats

    import numpy as np

    from experiments.capture.qp_capture import load_capture
    from qp.registry import make_solver

    qps = [e.qp for e in load_capture(qp_dir).entries[:ticks + 1]]
    solver = make_solver("riccati")
    solver.setup(qps[0])
    update_ms, solve_ms = [], []
    for _ in range(repeats):
        for qp in qps[1:]:
            t0 = time.perf_counter()
            solver.update(qp)
            t1 = time.perf_counter()
            solver.solve()
            t2 = time.perf_counter()
            update_ms.append(1e3 * (t1 - t0))
            solve_ms.append(1e3 * (t2 - t1))
    profile = cProfile.Profile()
    profile.enable()
    for qp in qps[1:]:
        solver.update(qp)
        solver.solve()
    profile.disable()
    stats = pstats.Stats(profile).stats  # (file, line, name) -> (cc, nc, tottime, cumtime, ..)
    n = len(qps) - 1
    parts: dict[str, float] = {}
    for (path, _line, func), v in stats.items():
        if path.endswith("riccati_loops.py"):
            parts[func] = parts.get(func, 0.0) + v[2]
    total = sum(v[2] for v in stats.values())
    return {"alone_update_ms_p50": float(np.median(update_ms)),
            "alone_solve_ms_p50": float(np.median(solve_ms)),
            "alone_update_plus_solve_ms_p50": float(np.median(np.add(update_ms, solve_ms))),
            "profiled_ms": {**{k: 1e3 * v / n for k, v in
                               sorted(parts.items(), key=lambda kv: -kv[1])},
                            "python_and_numpy": 1e3 * (total - sum(parts.values())) / n,
                            "total": 1e3 * total / n}}


def run_exact_solver_bench(root: Path, horizons: tuple[int, ...] = DEFAULT_HORIZONS,
                           capture_seconds: float = 2.0, accuracy_every: int = 5,
                           passes: int = 1) -> dict[str, Any]:
    """Every horizon's capture (made or reused), its side-by-side chain, the KKT candidates and
    the Riccati profile."""
    from experiments.runs.provenance import package_versions

    report: dict[str, Any] = {"benchmark": "exact-solvers", "piqp_eps": PIQP_EPS,
                              "solvers": list(SOLVERS), "horizons": {},
                              "solver_packages": package_versions(
                                  ("piqp", "qdldl", "numba", "osqp", "clarabel", "scipy"))}
    for horizon in horizons:
        qp_dir = reused_or_captured(root, horizon, capture_seconds, "chip_native")
        entry = bench_chain(qp_dir, accuracy_every, passes)
        entry["kkt_candidates"] = kkt_library_candidates(qp_dir)
        entry["riccati_profile"] = riccati_profile(qp_dir)
        report["horizons"][str(horizon)] = entry
    return report


def format_exact_solver_table(report: dict[str, Any]) -> str:
    lines = ["per tick along captured chip-native chains (tick 0, the set-up, left out; best: the "
             "best pass's p50); accuracy against Clarabel at 1e-12",
             f"{'N':>4} {'solver':>8} {'upd+solve p50':>13} {'p99':>7} {'best':>7} "
             f"{'solve p50':>9} {'p99':>7} {'best':>7} {'/riccati':>8} {'iter p50':>8} "
             f"{'fails':>5} {'|dz|/|z*| max':>13} {'|dJ| max':>9}"]
    for horizon, h in report["horizons"].items():
        for name, r in h["rows"].items():
            t, s, best = r["update_plus_solve_ms"], r["solve_ms"], r["best_pass_p50_ms"]
            lines.append(f"{horizon:>4} {name:>8} {t['p50']:13.3f} {t['p99']:7.3f} "
                         f"{best['update_plus_solve']:7.3f} {s['p50']:9.3f} {s['p99']:7.3f} "
                         f"{best['solve']:7.3f} "
                         f"{r.get('over_riccati_median_per_tick', float('nan')):8.2f} "
                         f"{r['iterations']['p50']:8.0f} {r['failures']:5d} "
                         f"{r['x_rel_error_max']:13.1e} {r['objective_rel_error_max']:9.1e}")
    lines.append("KKT libraries, factorisation + one solve per tick [ms]:")
    for horizon, h in report["horizons"].items():
        c = h["kkt_candidates"]
        lines.append(f"  N = {horizon}: qdldl p50 {c['qdldl_refactor_plus_solve_ms']['p50']:.2f} "
                     f"(first, with analysis: {c['qdldl_first_factorisation_ms']:.2f}), splu p50 "
                     f"{c['splu_factor_plus_solve_ms']['p50']:.2f} "
                     f"({c['splu_over_qdldl_p50']:.1f}x); CHOLMOD: {c['cholmod']}")
    lines.append("riccati alone, caches warm, per tick [ms]: p50 update, solve, update + solve; "
                 "then the compiled loops under cProfile")
    for horizon, h in report["horizons"].items():
        p = h["riccati_profile"]
        lines.append(f"  N = {horizon}: {p['alone_update_ms_p50']:.3f}, {p['alone_solve_ms_p50']:.3f}, "
                     f"{p['alone_update_plus_solve_ms_p50']:.3f}; "
                     + ", ".join(f"{k} {v:.3f}" for k, v in p["profiled_ms"].items()))
    return "\n".join(lines)
