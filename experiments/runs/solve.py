"""`run_solve(config)`: one QP file solved by a registered solver, with its summary."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class SolveConfig:
    """What `run_solve` needs, parsed from the command line."""

    file: Path
    solver: str
    layout: str
    solver_settings: Any
    out: Path | None
    as_json: bool


def run_solve(config: SolveConfig) -> dict[str, Any]:
    """Load, solve, optionally write; returns the printed summary."""
    import numpy as np

    from qp.io import load_qp
    from qp.registry import make_solver

    qp = load_qp(config.file, layout=config.layout)
    kwargs = {} if config.solver_settings is None else {"settings": config.solver_settings}
    solver = make_solver(config.solver, **kwargs)
    solver.setup(qp)
    result = solver.solve()
    extras = result.extras
    counters = result.counters
    summary: dict[str, Any] = {
        "file": str(config.file), "solver": config.solver, "status": result.status.value,
        "objective": result.objective, "primal_residual": result.primal_residual,
        "relative_primal_residual": (qp.relative_primal_residual(result.x)
                                     if np.all(np.isfinite(result.x)) else float("nan")),
        "dual_residual": result.dual_residual, "iterations": result.iterations,
        "solve_time_s": result.solve_time_s,
        "extensions_used": extras.get("extensions_used", []),
        "faithful_to_loihi": extras.get("faithful_to_loihi", False),
        "constraint_violation_pre": extras.get("constraint_violation_pre"),
        "total_messages": counters.get("total_messages"),
        "total_synops": counters.get("total_synops"),
        "out_of_range_values": counters.get("out_of_range_values"),
        "alpha_underflow_iteration": counters.get("alpha_underflow_iteration"),
        "network_size": extras.get("network_size"),
        "alpha": extras.get("alpha"), "beta": extras.get("beta"),
        "error": extras.get("error"),
    }
    if config.out is not None:
        arrays = {k: np.asarray(v) for k, v in counters.items()
                  if isinstance(v, list) and k != "vector_overflow"}
        np.savez(config.out, x=result.x, status=np.array(result.status.value),
                 iterations=np.array(result.iterations), objective=np.array(result.objective),
                 primal_residual=np.array(result.primal_residual),
                 summary_json=np.array(json.dumps(summary, default=str)), **arrays)
    return summary
