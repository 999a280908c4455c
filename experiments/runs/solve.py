"""`run_solve(config)`: one QP file solved by a registered solver, with its summary.

The emulator's host scale s (its states hold 2**s times the preconditioned solution) can be
chosen here automatically (`auto_scale_exponent`): the float twin runs the same settings at
s = 0 once, and s is the largest that keeps its largest state and bias (x, w, gamma, p, k, h
over every iteration) a factor `SCALE_HEADROOM` below the chip's 24-bit limit. The float twin is
linear in the right-hand sides, so at scale s its states are exactly 2**s times those at s = 0;
the fixed-point run differs from it by its rounding only. A host-side choice: the chip runs the
scaled problem unchanged.

The chip's 8-bit weights (7 significant bits: mixed-sign mantissas are even) change the problem
by about 0.4 % per entry, which bounds a single run's accuracy near 1e-3 whatever the budget.
`refine` passes of mixed-precision iterative refinement (host side, chip-realisable: the same
weights, new biases) remove that error: each pass solves the correction QP

    min 1/2 d'P d + (P x + q)'d   s.t.  A d = b - A x,  G d <= h - G x,  lb - x <= d <= ub - x

on the emulator and adds d to x; the residuals are measured on the host in float64. Its duals
are the duals of the refined x (its stationarity reads P (x + d) + q + A'y + ... = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from neuro_solver.settings import SCALE_EXPONENT_LIMITS

SCALE_HEADROOM = 4.0  # the float twin's peak state stays this far below 2**23 - 1
SCALE_LIMITS = SCALE_EXPONENT_LIMITS  # HostPreprocessing.scale_exponent's range


@dataclass(frozen=True)
class SolveConfig:
    """What `run_solve` needs, parsed from the command line.

    Attributes:
        file: the QP .npz.
        solver: registered solver name.
        layout: QP file layout ("auto", "qpsolvers", "lava", "quadmpc").
        solver_settings: the solver's settings (None: its defaults).
        out: where to write the solution .npz (None: nowhere).
        as_json: print the summary as JSON.
        auto_scale: choose the emulator's host scale with `auto_scale_exponent`.
        refine: passes of iterative refinement (emulator only; see the module docstring).
        max_file_bytes: the most the file's members may inflate to (`qp.npz_archive`).
    """

    file: Path
    solver: str
    layout: str
    solver_settings: Any
    out: Path | None
    as_json: bool
    auto_scale: bool = False
    refine: int = 0
    max_file_bytes: int = 1 << 30


def auto_scale_exponent(qp: Any, settings: Any) -> tuple[int, float]:
    """(s, peak): the host scale that resolves the solution in 24 bits, and the float twin's
    largest state or bias at s = 0 (see the module docstring)."""
    from neuro_solver.adapter import NeuroSolver
    from neuro_solver.preconditioning import Preconditioner
    from neuro_solver.quantisation import STATE_MAX

    probe = NeuroSolver(settings.with_options(precision="float", scale_exponent=0,
                                              count_events=False))
    probe.setup(qp)
    host = settings.host
    pre = Preconditioner.for_qp(qp, host.ruiz_iterations, 0, host.equilibrate_A_after_D,
                                host.preconditioner).apply(qp)  # the biases at s = 0
    peak = max(float(np.max(np.abs(v[np.isfinite(v)]), initial=0.0))
               for v in (pre.p, pre.k, pre.h))
    state = {"peak": peak}

    def track(j: int, x: np.ndarray, w: np.ndarray, gamma: np.ndarray) -> None:
        state["peak"] = max(state["peak"], float(np.max(np.abs(x), initial=0.0)),
                            float(np.max(np.abs(w), initial=0.0)),
                            float(np.max(np.abs(gamma), initial=0.0)))

    engine = probe.engine
    assert engine is not None  # set by setup
    with np.errstate(all="ignore"):
        engine.run(np.zeros(qp.n_variables), settings.algorithm.iterations, None, track)
    peak = state["peak"]
    if not (math.isfinite(peak) and peak > 0):
        return 0, peak
    s = math.floor(math.log2(STATE_MAX / (SCALE_HEADROOM * peak)))
    return int(min(max(s, SCALE_LIMITS[0]), SCALE_LIMITS[1])), peak


def refine(qp: Any, result: Any, settings: Any, passes: int, auto_scale: bool) -> tuple[Any, int]:
    """Up to `passes` refinement passes on the emulator (module docstring); stops at the first
    pass whose result is not usable. Returns the refined result (status from its residuals on
    the original QP: SOLVED within tolerance, else MAX_ITERATIONS; OUT_OF_RANGE or another
    unusable status of a pass is kept) and the passes done."""
    from neuro_solver.adapter import NeuroSolver, bound_duals
    from neuro_solver.termination import SOLVED_TOLERANCE
    from qp.problem import QP
    from qp.residuals import dual_residual, relative_dual_residual
    from qp.result import SolveStatus

    x, done = result.x, 0
    total_s, total_iterations = result.solve_time_s, result.iterations
    if not result.status.usable:
        return result, done
    for _ in range(passes):
        corr = QP(P=qp.P, q=qp.P @ x + qp.q, A=qp.A, b=qp.b - qp.A @ x, G=qp.G,
                  h=qp.h - qp.G @ x, lb=qp.lb - x, ub=qp.ub - x, name=f"{qp.name} correction")
        pass_settings = settings
        if auto_scale:
            pass_settings = settings.with_options(
                scale_exponent=auto_scale_exponent(corr, settings)[0])
        solver = NeuroSolver(pass_settings)
        solver.setup(corr)
        step = solver.solve()
        total_s, total_iterations = total_s + step.solve_time_s, total_iterations + step.iterations
        if not step.status.usable:
            return replace(step, x=x if np.all(np.isfinite(step.x)) else step.x), done + 1
        x, done, result = x + step.x, done + 1, step
    y_bound = bound_duals(qp, x, result.y_eq, result.y_ineq, x <= qp.lb, x >= qp.ub)
    rel_primal = qp.relative_primal_residual(x)
    rel_dual = relative_dual_residual(qp, x, result.y_eq, result.y_ineq, y_bound)
    solved = rel_primal <= SOLVED_TOLERANCE and rel_dual <= SOLVED_TOLERANCE
    extras = {**result.extras, "relative_primal_residual": rel_primal,
              "relative_dual_residual": rel_dual}
    return replace(result, x=x, status=SolveStatus.SOLVED if solved else SolveStatus.MAX_ITERATIONS,
                   iterations=total_iterations, solve_time_s=total_s,
                   primal_residual=qp.primal_residual(x), objective=qp.objective(x),
                   dual_residual=dual_residual(qp, x, result.y_eq, result.y_ineq, y_bound),
                   extras=extras), done


def run_solve(config: SolveConfig) -> dict[str, Any]:
    """Load, solve, optionally write; returns the printed summary.

    Raises:
        QPFormatError: the file is not a valid QP.
        SolverError: the solver cannot take this QP (e.g. a zero row in lava's preconditioner).
        OutputError: --out could not be written.
    """
    from qp.exceptions import QPFormatError
    from qp.io import load_qp
    from qp.registry import make_solver

    qp = load_qp(config.file, layout=config.layout, max_bytes=config.max_file_bytes)
    if qp.n_variables == 0:
        raise QPFormatError(f"{config.file}: the QP has no variables: nothing to solve")
    settings = config.solver_settings
    scale_info: dict[str, Any] = {}
    if config.auto_scale and config.solver == "neuro":
        s, peak = auto_scale_exponent(qp, settings)
        settings = settings.with_options(scale_exponent=s)
        scale_info = {"scale_exponent_auto": True, "float_twin_peak_at_s0": peak}
    kwargs = {} if settings is None else {"settings": settings}
    solver = make_solver(config.solver, **kwargs)
    solver.setup(qp)
    result = solver.solve()
    if config.refine and config.solver == "neuro":
        result, passes = refine(qp, result, settings, config.refine, config.auto_scale)
        scale_info["refinement_passes"] = passes
    extras = result.extras
    counters = result.counters
    summary: dict[str, Any] = {
        "file": str(config.file), "solver": config.solver, "status": result.status.value,
        "usable": result.status.usable,
        "objective": result.objective, "primal_residual": result.primal_residual,
        "relative_primal_residual": (qp.relative_primal_residual(result.x)
                                     if np.all(np.isfinite(result.x)) else float("nan")),
        "dual_residual": result.dual_residual,
        "relative_dual_residual": extras.get("relative_dual_residual"),
        "iterations": result.iterations,
        "solve_time_s": result.solve_time_s,
        "extensions_used": extras.get("extensions_used", []),
        "faithful_to_loihi": extras.get("faithful_to_loihi", False),
        "out_of_range": extras.get("out_of_range") or None,
        "infeasibility_radius": extras.get("infeasibility_radius"),
        "scale_exponent": extras.get("scale_exponent"), **scale_info,
        "constraint_violation_pre": extras.get("constraint_violation_pre"),
        "total_messages": counters.get("total_messages"),
        "total_synops": counters.get("total_synops"),
        "out_of_range_values": counters.get("out_of_range_values"),
        "alpha_underflow_iteration": counters.get("alpha_underflow_iteration"),
        "network_size": extras.get("network_size"),
        "alpha": extras.get("alpha"), "beta": extras.get("beta"),
        "osqp_status": extras.get("osqp_status"),
        "dual_infeasibility_certificate": _plain(extras.get("dual_infeasibility_certificate")),
        "error": extras.get("error"),
    }
    if config.out is not None:
        _write_solution(config.out, result, counters, summary)
    return summary


def _plain(value: Any) -> Any:
    """A certificate's arrays as lists (the summary is printed and written as JSON)."""
    if isinstance(value, dict):
        return {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in value.items()}
    return value


def _write_solution(path: Path, result: Any, counters: Any, summary: dict[str, Any]) -> None:
    """The solution .npz, written under a temporary name (exactly at `path`, no suffix added)."""
    import json

    from experiments.outputs import atomic_path

    arrays = {k: np.asarray(v) for k, v in counters.items()
              if isinstance(v, list) and k != "vector_overflow"}
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, x=result.x, status=np.array(result.status.value),
                 iterations=np.array(result.iterations), objective=np.array(result.objective),
                 primal_residual=np.array(result.primal_residual),
                 summary_json=np.array(json.dumps(summary, default=str)), **arrays)
