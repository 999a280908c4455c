#!/usr/bin/env python
"""Time lava-optimization's PIPGeq QP solver (CPU backend) on the tutorial-01 ANYmal QP.

Run with lava-optimization's own Python 3.10 virtual environment (never the project's):
    LAVA_VENV/bin/python tools/lava_comparison/run_lava.py --data anymal_n5_qp.npz --iterations 300

Prints one JSON object on stdout (lava's own warnings go to stderr).

What runs: exactly what `OptimizationSolver.solve(config)` does in lava-optimization 0.5.0
(solvers/generic/solver.py), split into timed phases:
    problem   QP(...) + problem.precondition_problem(iterations=5, type="ruiz")   (host)
    build     OptimizationSolver(problem), _validate_input_solve, _prepare_solver
              (creates the solver Process tree, run config and run condition)
    compile   solver_process.compile(run_cfg)             (lava compiler)
    init      solver_process.create_runtime(executable=)  (spawns one OS process per model)
    run       solver_process.run(RunSteps(2*iterations))  (the timesteps only)
    readout   _get_results + _get_probing                 (Var.get of the solution)
    stop      solver_process.stop()                       (tears the OS processes down)
"end_to_end" = problem + build + compile + init + run + readout + stop;
"solve_call" = end_to_end - problem (what OptimizationSolver(problem).solve(config) costs).
With --check-api, each repeat also times the public OptimizationSolver(problem).solve(config)
as one call, to show the phased path costs the same.

Precision: the CPU backend of lava-optimization 0.5.0 has ONLY floating-point process
models for the PIPGeq neurons (PyProjGradPIPGeqModel / PyPIneurPIPGeqModel, float64) and
float Sparse connections; the fixed-point model that produced the tutorial's hardware number
(NcL2ModelPG / NcL2ModelPI) is in the non-public lava-loihi package and needs a Loihi 2.
So this script runs the float CPU model with the float equivalents of the published hardware
settings: alpha = 160 * 2**-8, beta = 7 * 2**-10, lr_change_type "computed_schedule" with
decay_schedule_parameters (100, 100, 0) and growth_schedule_parameters (3, 2), zero start.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import statistics
import sys
import time
import warnings

T_IMPORT0 = time.perf_counter()
import numpy as np  # noqa: E402

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from lava.lib.optimization.problems.problems import QP  # noqa: E402
    from lava.lib.optimization.solvers.generic.solver import (  # noqa: E402
        OptimizationSolver,
        SolverConfig,
    )
T_IMPORT = time.perf_counter() - T_IMPORT0

HW_VIOLATION = 48.039681825128646


def hyperparameters() -> dict:
    return {
        "neuron_model": "qp-lp_pipg",
        "alpha": 160 * 2.0**-8,
        "beta": 7 * 2.0**-10,
        "lr_change_type": "computed_schedule",
        "decay_schedule_parameters": (100, 100, 0),
        "growth_schedule_parameters": (3, 2),
        # mantissa/exponent keys are what the Loihi2 backend reads; the CPU backend
        # ignores them (kept so the config is literally the tutorial's plus the float keys)
        "alpha_mantissa": 160, "alpha_exponent": -8,
        "beta_mantissa": 7, "beta_exponent": -10,
    }


def load_arrays(path: str):
    a = np.load(path)
    return a["A"], a["B"], np.squeeze(a["C"]), np.squeeze(a["D"])


def make_problem(Q, A, p, k):
    problem = QP(hessian=Q, linear_offset=p, equality_constraints_weights=A,
                 equality_constraints_biases=k)
    problem.precondition_problem(iterations=5, type="ruiz")
    return problem


def config(timesteps: int) -> SolverConfig:
    return SolverConfig(timeout=timesteps, backend="CPU", hyperparameters=hyperparameters())


def quiet():
    """lava prints a few lines on stdout; keep stdout for the JSON."""
    return contextlib.redirect_stdout(io.StringIO())


def phased_solve(arrays, timesteps: int) -> tuple[dict, np.ndarray, object]:
    t = {}
    c0 = time.perf_counter()
    problem = make_problem(*arrays)
    c1 = time.perf_counter()
    t["problem"] = c1 - c0
    solver = OptimizationSolver(problem=problem)
    cfg = config(timesteps)
    solver._validate_input_solve(cfg)
    run_condition, run_cfg = solver._prepare_solver(cfg)
    c2 = time.perf_counter()
    t["build"] = c2 - c1
    proc = solver.solver_process
    executable = proc.compile(run_cfg, None)
    c3 = time.perf_counter()
    t["compile"] = c3 - c2
    proc.create_runtime(executable=executable)
    c4 = time.perf_counter()
    t["init"] = c4 - c3
    proc.run(condition=run_condition)
    c5 = time.perf_counter()
    t["run"] = c5 - c4
    best_state, _, _ = solver._get_results(cfg)
    solver._get_probing(cfg)
    c6 = time.perf_counter()
    t["readout"] = c6 - c5
    proc.stop()
    c7 = time.perf_counter()
    t["stop"] = c7 - c6
    t["end_to_end"] = c7 - c0
    t["solve_call"] = c7 - c1
    return t, np.asarray(best_state, dtype=float), problem


def api_solve(arrays, timesteps: int) -> tuple[dict, np.ndarray, object]:
    c0 = time.perf_counter()
    problem = make_problem(*arrays)
    c1 = time.perf_counter()
    report = OptimizationSolver(problem=problem).solve(config=config(timesteps))
    c2 = time.perf_counter()
    return ({"problem": c1 - c0, "solve_call": c2 - c1, "end_to_end": c2 - c0},
            np.asarray(report.best_state, dtype=float), problem)


def violations(problem, x_pre, A, k) -> dict:
    A_pre = problem.constraint_hyperplanes_eq
    k_pre = problem.constraint_biases_eq
    x = problem.postconditioner @ x_pre
    Q, p = problem.hessian, problem.linear_offset
    return {
        "constraint_violation_pre": float(np.linalg.norm(A_pre @ x_pre - k_pre)),
        "constraint_violation_orig": float(np.linalg.norm(A @ x - k)),
        "objective_pre": float(0.5 * x_pre @ Q @ x_pre + p @ x_pre),
    }


def stats(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values),
            "n": len(values), "samples": values}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=300, help="PIPG iterations (2 timesteps each)")
    ap.add_argument("--repeats", type=int, default=5, help="timed solves")
    ap.add_argument("--warmup", type=int, default=1, help="untimed solves first (0: none)")
    ap.add_argument("--warmup-iterations", type=int, default=None,
                    help="iterations of the warm-up solves (default: --iterations)")
    ap.add_argument("--check-api", action="store_true",
                    help="also time the public OptimizationSolver.solve() once per repeat")
    ap.add_argument("--data", required=True,
                    help="the tutorial QP (.npz with A = Q, B = A, C = p, D = k)")
    ap.add_argument("--save-x", default=None, help="save the preconditioned solution to this .npy")
    args = ap.parse_args()
    timesteps = 2 * args.iterations
    arrays = load_arrays(args.data)
    Q, A, p, k = arrays

    out: dict = {"solver": "lava-optimization PIPGeq, CPU backend (float64 models)",
                 "iterations": args.iterations, "timesteps": timesteps,
                 "python": platform.python_version(), "pid": os.getpid(),
                 "import_s": T_IMPORT}
    try:
        from importlib.metadata import version
        out["versions"] = {n: version(n) for n in ("lava-nc", "lava-optimization", "numpy", "scipy")}
    except Exception as exc:  # noqa: BLE001
        out["versions"] = repr(exc)

    cold = []
    with quiet(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(args.warmup):
            t, _, _ = phased_solve(arrays, 2 * (args.warmup_iterations or args.iterations))
            cold.append(t)
        samples, api_samples = [], []
        x_pre = problem = None
        for _ in range(args.repeats):
            t, x_pre, problem = phased_solve(arrays, timesteps)
            samples.append(t)
            if args.check_api:
                ta, xa, _ = api_solve(arrays, timesteps)
                api_samples.append(ta)
                if not np.array_equal(xa, x_pre):
                    out.setdefault("warnings", []).append("api and phased solutions differ")
    out["warmup"] = cold
    out["warmup_iterations"] = args.warmup_iterations or args.iterations
    keys = ["end_to_end", "solve_call", "problem", "build", "compile", "init", "run",
            "readout", "stop"]
    out["timing_s"] = {key: stats([s[key] for s in samples]) for key in keys}
    if api_samples:
        out["api_timing_s"] = {key: stats([s[key] for s in api_samples])
                               for key in ("end_to_end", "solve_call")}
    out["run_us_per_timestep_median"] = 1e6 * out["timing_s"]["run"]["median"] / timesteps
    if x_pre is not None:
        out.update(violations(problem, x_pre, A, k))
        out["reproduces_hardware_48.039681825128646"] = bool(
            abs(out["constraint_violation_pre"] - HW_VIOLATION) <= 1e-9 * HW_VIOLATION)
        if args.save_x:
            np.save(args.save_x, x_pre)
            out["saved_x"] = args.save_x
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    sys.exit(main())
