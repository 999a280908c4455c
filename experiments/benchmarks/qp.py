"""The paper's QP benchmark on our own closed-loop MPC QPs (or on any folder of qpsolvers .npz):
captured trots, QPs selected across a difficulty proxy, every solver on each, iterations to the
paper's 8 % (`experiments.benchmarks.paper_criterion`: the QP objective within 8 % of OSQP's at a
relative primal residual <= 1e-2), the tracking-cost gap beside it. How and why it measures as it
does: docs/bench-qp.md. Loihi 2 times are a PROJECTION (`neuro_solver.time_model`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.benchmarks.paper_criterion import (
    FEASIBILITY_TOLERANCE,
    GAP_TOLERANCE,
    PaperCriterion,
    first_true,
)
from experiments.exceptions import BenchQpError

PAPER_HORIZONS = (5, 50, 75, 100, 150, 175)
QUICK_HORIZONS = (5, 25)
CAPTURE_OSQP_MAX_ITER = 1000  # the loop's cap fails the long horizons (docs/bench-qp.md)
OSQP_MAX_ITER = 4000  # cold and warm solves at eps 1e-3; unscaled external QPs may hit it
# The emulator's host-side choices per preset (the chip runs either unchanged).
EMULATOR_HOSTS: dict[str, dict[str, Any]] = {
    "lava": {},
    "mpc": {"preconditioner": "kkt", "ruiz_iterations": 10, "weight_rounding": "nearest",
            "mu_floor_fraction": 1.0},
    "closed_loop": {},  # the chip-native closed loop's settings, whatever they are (solver_settings)
}
# The QP layouts a benchmark can capture: (MpcConfig.formulation, project_foot_velocities).
# "chip_native_foot_rows" is the paper's layout: joint velocities and foot-velocity rows kept.
LAYOUTS: dict[str, tuple[str, bool]] = {"hard": ("hard", True),
                                        "chip_native": ("chip_native", True),
                                        "chip_native_foot_rows": ("chip_native", False)}
OSQP_BUDGETS = (1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80, 100, 125, 150, 200,
                250, 300, 400, 500, 700, 1000, 1500, 2000, 3000, 5000)


@dataclass(frozen=True)
class BenchQpConfig:
    """One benchmark run: the options of `quadmpc bench qp` (docs/bench-qp.md). Horizons found
    under `qp_dir` (N<h>/ each; None: out_dir/captures) are loaded, missing ones captured there;
    `cpu_power` names one of `CPU_POWERS` (None: RAPL when readable, else the labelled default).
    `formulations` are QP layouts of `LAYOUTS` ("hard", "chip_native", "chip_native_foot_rows");
    `emulator_start` "zero" (the paper's protocol) or "shifted_duals" (the closed loop's start);
    `emulator_host` "lava" (the tutorial's preconditioning and rounding), "mpc" or "closed_loop"
    (the chip-native closed loop's settings, condensing included).
    """

    horizons: tuple[int, ...] = PAPER_HORIZONS
    qps_per_horizon: int = 10
    duration_s: float = 2.0
    iterations: int = 300
    scale_exponent: int = 12
    out_dir: Path = Path("runs/bench_qp")
    qp_dir: Path | None = None
    external_dir: Path | None = None
    max_file_bytes: int = 1 << 30
    seed: int = 0
    vx_mps: float = 0.5
    cpu_power: str | None = None
    formulations: tuple[str, ...] = ("hard",)
    emulator_host: str = "lava"
    emulator_start: str = "zero"

    def __post_init__(self) -> None:
        unknown = sorted(set(self.formulations) - set(LAYOUTS))
        if not self.formulations or unknown:
            raise BenchQpError(f"formulations must be among {tuple(LAYOUTS)}, got "
                               f"{self.formulations}")
        if self.emulator_start not in ("zero", "shifted_duals"):
            raise BenchQpError(f"emulator_start must be zero or shifted_duals, got "
                               f"{self.emulator_start!r}")
        if self.emulator_host not in EMULATOR_HOSTS:
            raise BenchQpError(f"emulator_host must be one of {tuple(EMULATOR_HOSTS)}, got "
                               f"{self.emulator_host!r}")
        if not self.horizons or min(self.horizons) < 1:
            raise BenchQpError(f"horizons must be >= 1 stage each, got {self.horizons}")
        if self.qps_per_horizon < 1:
            raise BenchQpError(f"qps_per_horizon must be >= 1, got {self.qps_per_horizon}")
        if self.iterations < 2:
            raise BenchQpError(f"iterations must be >= 2, got {self.iterations}")
        if self.duration_s <= 0:
            raise BenchQpError(f"duration_s must be > 0, got {self.duration_s}")

    @classmethod
    def quick(cls, **overrides: Any) -> BenchQpConfig:
        """Horizons (5, 25), 3 QPs each, 0.5 s trots, 150 iterations: well under 2 minutes."""
        base: dict[str, Any] = {"horizons": QUICK_HORIZONS, "qps_per_horizon": 3,
                                "duration_s": 0.5, "iterations": 150}
        base.update(overrides)
        return cls(**base)


@dataclass(frozen=True)
class BenchCase:
    """One QP of the benchmark: its group (horizon or size), warm start and predecessor."""

    label: str
    group: str
    horizon: int | None
    qp: Any
    warm_start: np.ndarray | None = None
    previous_qp: Any = None
    proxy: float = float("nan")
    extra: dict[str, Any] = field(default_factory=dict)


# ---- data ---------------------------------------------------------------------------------------
def group_label(formulation: str, horizon: int) -> str:
    return f"N={horizon}" if formulation == "hard" else f"{formulation} N={horizon}"


def capture_horizon(horizon: int, directory: Path, config: BenchQpConfig,
                    formulation: str = "hard") -> None:
    """Trot for `duration_s` with OSQP in the loop, capturing every tick into `directory`."""
    from experiments.capture.qp_capture import QpCaptureHook
    from experiments.runs.solver_settings import osqp_settings
    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from mpc.reference import CommandProfile, VelocityCommand
    from sim.closed_loop import LoopConfig

    name, project = LAYOUTS[formulation]
    walk = WalkConfig(mpc=MpcConfig(horizon=horizon, formulation=name,
                                    project_foot_velocities=project),
                      loop=LoopConfig(duration_s=config.duration_s, seed=config.seed),
                      command=CommandProfile.constant(VelocityCommand(config.vx_mps, 0.0, 0.0)),
                      solver="osqp", solver_settings=osqp_settings(
                          max_iter=CAPTURE_OSQP_MAX_ITER, formulation=name),
                      output_dir=directory / "walk", record=False, progress=False,
                      name=f"capture-{formulation}-N{horizon}")
    hook = QpCaptureHook(directory, metadata={"seed": config.seed, "horizon": horizon,
                                              "duration_s": config.duration_s,
                                              "vx_mps": config.vx_mps, "solver": "osqp",
                                              "osqp_max_iter": CAPTURE_OSQP_MAX_ITER,
                                              "formulation": formulation})
    run_walk(walk, extra_hooks=(hook,))


def select_spread(proxies: np.ndarray, k: int) -> np.ndarray:
    """Indices of k items at evenly spaced ranks of `proxies` (min, ..., max), no repeats."""
    order = np.argsort(proxies, kind="stable")
    if k >= len(order):
        return np.sort(order)
    ranks = np.unique(np.round(np.linspace(0, len(order) - 1, k)).astype(int))
    return np.sort(order[ranks])


def captured_cases(config: BenchQpConfig) -> tuple[list[BenchCase], dict[str, Any]]:
    """Load (or capture, then load) each horizon and select the QPs; also the data provenance."""
    from experiments.capture.qp_capture import load_capture

    root = Path(config.qp_dir) if config.qp_dir is not None else config.out_dir / "captures"
    cases, info = [], {}
    for formulation in config.formulations:
        for horizon in config.horizons:
            group = group_label(formulation, horizon)
            # hard captures keep the N<h>/ layout of earlier runs; others get a folder each
            directory = (root / f"N{horizon}" if formulation == "hard"
                         else root / formulation / f"N{horizon}")
            t0 = time.perf_counter()
            captured_now = not (directory / "index.json").is_file()
            if captured_now:
                capture_horizon(horizon, directory, config, formulation)
            capture = load_capture(directory)
            status_of = {e["tick"]: e.get("solver_status") for e in capture.index["entries"]}
            # the loop's OSQP flagged some ticks infeasible (e.g. a measured state the bounds
            # cannot reach in one stage): not a benchmark QP; counted in the data section
            infeasible = [e.tick for e in capture.entries
                          if status_of.get(e.tick) in ("primal_infeasible", "dual_infeasible")]
            entries = [e for e in capture.entries if e.tick > 0 and e.tick not in infeasible] or [
                e for e in capture.entries if e.tick not in infeasible]
            by_tick = {e.tick: e for e in capture.entries}
            proxy_of = {e["tick"]: e["plan_change_rel"] for e in capture.index["entries"]}
            proxies = np.array([proxy_of.get(e.tick, np.nan) for e in entries])
            chosen = select_spread(np.nan_to_num(proxies, nan=0.0), config.qps_per_horizon)
            for i in chosen:
                e = entries[i]
                prev = by_tick.get(e.tick - 1)
                cases.append(BenchCase(label=f"{group}/tick{e.tick}", group=group,
                                       horizon=horizon, qp=e.qp, warm_start=e.warm_start,
                                       previous_qp=None if prev is None else prev.qp,
                                       proxy=float(proxies[i]),
                                       extra={"tick": e.tick, "formulation": formulation}))
            info[group] = {
                "directory": str(directory), "captured_now": captured_now,
                "formulation": formulation,
                "capture_wall_s": time.perf_counter() - t0 if captured_now else None,
                "ticks_captured": len(capture.entries), "ticks_infeasible_in_loop": infeasible,
                "loop_status": capture.index.get("metadata", {}).get("loop_status"),
                "selected_ticks": [entries[i].tick for i in chosen],
                "proxy_range": [float(np.nanmin(proxies)), float(np.nanmax(proxies))]
                if len(proxies) else None}
    return cases, info


def external_cases(directory: Path, max_file_bytes: int = 1 << 30
                   ) -> tuple[list[BenchCase], dict[str, Any]]:
    """Every qpsolvers-layout .npz of a folder, grouped by variable count; an invalid file is
    printed, listed under "bad_files" and skipped.

    Raises:
        BenchQpError: the folder is missing, or holds no .npz that is a valid QP.
    """
    import sys

    from mpc.exceptions import MpcError
    from mpc.stage_layout import horizon_of
    from qp.exceptions import QPFormatError
    from qp.io import load_qp

    directory = Path(directory)
    if not directory.is_dir():
        raise BenchQpError(f"--external-dir {directory}: folder does not exist")
    paths = sorted(directory.glob("*.npz"))
    if not paths:
        raise BenchQpError(f"--external-dir {directory}: no .npz files in it")
    cases, bad = [], []
    for path in paths:
        try:
            qp = load_qp(path, layout="qpsolvers", require_ruiz_compatible=False,
                         max_bytes=max_file_bytes)
        except QPFormatError as exc:
            print(f"bench qp: skipping {exc}", file=sys.stderr)
            bad.append({"file": path.name, "reason": str(exc)})
            continue
        try:
            horizon = horizon_of(qp.n_variables)
        except MpcError:
            horizon = None
        cases.append(BenchCase(label=path.stem, group=f"n={qp.n_variables}", horizon=horizon,
                               qp=qp))
    if not cases:
        raise BenchQpError(f"--external-dir {directory}: none of its {len(paths)} .npz files is a "
                           f"valid QP (first: {bad[0]['reason']})")
    return cases, {"external_dir": str(directory), "files": [c.label + ".npz" for c in cases],
                   "bad_files": bad}


# ---- solvers ------------------------------------------------------------------------------------
def cost_offset(qp: Any) -> float | None:
    """c, the constant the QP objective drops from the tracking cost: the builder's
    `metadata["objective_constant"]` when the QP carries one (our MPC QPs; on the chip-native
    ones it is the tracking cost at the linearisation point, so J + c is the tracking cost
    there too), else 1/2 z_ref' P z_ref with P z_ref = -q (on the hard-constrained QPs the two
    agree); None when neither is known (P singular)."""
    from qp.problem import OBJECTIVE_CONSTANT_KEY

    if qp.metadata and OBJECTIVE_CONSTANT_KEY in qp.metadata:
        return qp.objective_constant()
    z_ref = qp.unconstrained_minimiser()
    return None if z_ref is None else float(0.5 * z_ref @ (qp.P @ z_ref))


def gap_denominator(j_star: float, offset: float | None) -> float:
    """J* + c (the optimal tracking cost) when known and positive, else |J*|."""
    if offset is not None and j_star + offset > 0:
        return j_star + offset
    return max(abs(j_star), 1e-12)


def trace_metrics(qp: Any, X: np.ndarray, j_star: float,
                  offset: float | None) -> dict[str, np.ndarray]:
    """Per-row tracking-cost gap, raw-objective gap, normalised cost, relative primal residual
    (`QP.relative_primal_residual`, vectorised) and relative 2-norm equality violation of the
    iterates X (k, n)."""
    PX, AX, GX = (qp.P @ X.T).T, (qp.A @ X.T).T, (qp.G @ X.T).T
    J = 0.5 * np.einsum("ij,ij->i", X, PX) + X @ qp.q
    eq = np.max(np.abs(AX - qp.b), axis=1, initial=0.0)
    ineq = np.maximum(np.max(GX - qp.h, axis=1, initial=0.0), 0.0)
    bound = np.maximum(np.maximum(np.max(qp.lb - X, axis=1, initial=0.0),
                                  np.max(X - qp.ub, axis=1, initial=0.0)), 0.0)
    finite_h = qp.h[np.isfinite(qp.h)]
    scale = np.maximum.reduce([np.full(len(X), np.max(np.abs(qp.b), initial=0.0)),
                               np.full(len(X), np.max(np.abs(finite_h), initial=0.0)),
                               np.max(np.abs(AX), axis=1, initial=0.0),
                               np.max(np.abs(GX), axis=1, initial=0.0)])
    denominator = gap_denominator(j_star, offset)
    gap = (J - j_star) / denominator
    return {"objective": J, "gap": gap, "normalised_cost": 1.0 + gap,
            "raw_objective_gap": (J - j_star) / max(abs(j_star), 1e-12),
            "relative_violation": np.maximum.reduce([eq, ineq, bound]) / (1.0 + scale),
            "eq_violation_rel_2norm": qp.relative_equality_residual(X)}


def _meets(qp: Any, x: np.ndarray, j_star: float, offset: float | None) -> bool:
    """The paper's criterion (`PaperCriterion`) at x, against J* (OSQP's)."""
    return PaperCriterion().meets(qp, x, j_star)


def _summary(result: Any, qp: Any, ref: tuple[float, float | None], time_s: float,
             **more: Any) -> dict[str, Any]:
    ok = np.all(np.isfinite(result.x))
    j_star, offset = ref
    return {"status": result.status.value, "iterations": int(result.iterations),
            "time_s": float(time_s), "solve_time_s": float(result.solve_time_s),
            "gap": float((result.objective - j_star) / gap_denominator(j_star, offset))
            if ok else None,
            "relative_violation": float(qp.relative_primal_residual(result.x)) if ok else None,
            **more}


def run_osqp(case: BenchCase, ref: tuple[float, float | None]) -> dict[str, Any]:
    """OSQP cold (setup + solve), warm (update + solve) and to-8 % (smallest cold budget)."""
    from experiments.runs.solver_settings import OSQP_RHO
    from qp.osqp.adapter import OsqpSettings, OsqpSolver

    # the control loop's rho for the case's formulation (OSQP_RHO: 1 on equality-only QPs)
    rho = OSQP_RHO[LAYOUTS[case.extra.get("formulation", "hard")][0]]

    qp = case.qp
    out: dict[str, Any] = {}
    cold = OsqpSolver(OsqpSettings(max_iter=OSQP_MAX_ITER, rho=rho))
    t0 = time.perf_counter()
    cold.setup(qp)
    setup_s = time.perf_counter() - t0
    res = cold.solve()
    out["cold"] = _summary(res, qp, ref, setup_s + res.solve_time_s, setup_time_s=setup_s)
    out["warm"] = None
    if case.warm_start is not None:
        warm = OsqpSolver(OsqpSettings(max_iter=OSQP_MAX_ITER, rho=rho))
        warm.setup(case.previous_qp if case.previous_qp is not None else qp)
        if case.previous_qp is not None:
            warm.solve()
        t0 = time.perf_counter()
        warm.update(qp)
        update_s = time.perf_counter() - t0
        warm.warm_start(case.warm_start)
        res = warm.solve()
        out["warm"] = _summary(res, qp, ref, update_s + res.solve_time_s,
                               update_time_s=update_s)
    out["to_8_percent"] = None
    for budget in OSQP_BUDGETS:  # check_termination 0: exactly `budget` iterations
        s = OsqpSolver(OsqpSettings(max_iter=budget, check_termination=0, rho=rho))
        t0 = time.perf_counter()
        s.setup(qp)
        setup_s = time.perf_counter() - t0
        res = s.solve()
        if _meets(qp, res.x, *ref):
            out["to_8_percent"] = _summary(res, qp, ref, setup_s + res.solve_time_s,
                                           setup_time_s=setup_s, budget=budget)
            break
    return out


def traced_emulator_solve(qp: Any, settings: Any, start: dict[str, Any] | None = None
                          ) -> tuple[Any, np.ndarray]:
    """(result, X): an emulator solve and its iterates X (iterations, n) in the QP's units,
    from the emulator's own per-iteration trace; `start` = warm_start keyword arguments."""
    from neuro_solver.adapter import NeuroSolver

    solver = NeuroSolver(settings)
    solver.setup(qp)
    if start:
        solver.warm_start(**start)
    result = solver.solve(trace=("x",))
    return result, result.trace["x"]


def shifted_reference_duals(case: BenchCase) -> dict[str, Any] | None:
    """The closed loop's start of the emulator on `case`: the captured primal warm start and the
    previous tick's optimal duals (a tight OSQP on the previous QP) shifted one stage; None
    without a previous QP."""
    from experiments.runs.shadow import reference_settings
    from mpc.stage_layout import StageLayout
    from qp.osqp.adapter import OsqpSolver

    if case.previous_qp is None or case.warm_start is None:
        return None
    solver = OsqpSolver(reference_settings())
    solver.setup(case.previous_qp)
    previous = solver.solve()
    if not previous.status.usable:
        return None
    y_eq, y_ineq, _ = StageLayout.of_qp(case.qp).shift_duals(previous.y_eq, previous.y_ineq)
    return {"x": case.warm_start, "y_eq": y_eq, "y_ineq": y_ineq}


def run_emulator(qp: Any, ref: tuple[float, float | None], precision: str, config: BenchQpConfig,
                 models: Any, start: dict[str, Any] | None = None) -> dict[str, Any]:
    """Timed solve plus traced solve, iterations to 8 %, projected Loihi time and energy
    (TTS/ETS/EDP, `experiments.benchmarks.energy_columns`); from zero, or from `start`
    (warm_start keyword arguments) when given."""
    from experiments.benchmarks.energy_columns import chip_cost
    from neuro_solver.adapter import NeuroSolver
    from neuro_solver.settings import NeuroSettings, StepSizeChoice
    from neuro_solver.time_model import paper_calibration_points

    run_options = {"precision": precision, "iterations": config.iterations,
                   "scale_exponent": config.scale_exponent,
                   "initial_state": "warm" if start else "zero"}
    if config.emulator_host == "closed_loop":
        from experiments.runs.solver_settings import neuro_settings

        settings = neuro_settings("neuro", formulation="chip_native").with_options(
            **run_options)
    else:
        host = dict(EMULATOR_HOSTS[config.emulator_host])
        choice = StepSizeChoice(mu_floor_fraction=host.pop("mu_floor_fraction", 0.01))
        settings = NeuroSettings().with_options(step_choice=choice, **run_options, **host)
    timed = NeuroSolver(settings)
    t0 = time.perf_counter()
    timed.setup(qp)
    setup_s = time.perf_counter() - t0
    if start:
        timed.warm_start(**start)
    res = timed.solve()
    traced, X = traced_emulator_solve(qp, settings, start)
    if np.all(np.isfinite(res.x)) and not np.array_equal(res.x, traced.x):
        raise BenchQpError(f"QP {qp.name!r}: two emulator solves differ (not deterministic)")
    m = trace_metrics(qp, X, *ref)
    # the paper's criterion is the raw-objective gap at the feasibility bound (PaperCriterion);
    # the tracking-cost gap at the same bound beside it
    criterion = PaperCriterion()
    k8 = criterion.first_iteration(m["objective"], m["relative_violation"], ref[0])
    k8_settled = criterion.settled_iteration(m["objective"], m["relative_violation"], ref[0])
    k8_tracking = first_true(criterion.within(m["gap"], m["relative_violation"]))
    size = res.extras.get("network_size", {})
    neurons, synapses = int(size.get("neurons", 0)), int(size.get("synapses", 0))
    time_model = models.time_model
    fastest = paper_calibration_points()[-1]
    cores = time_model.cores_for(neurons, synapses, fastest) if neurons else None
    per_iter_s = res.solve_time_s / config.iterations
    return {
        "precision": precision, "status": res.status.value, "iterations": config.iterations,
        "setup_time_s": setup_s, "wall_time_s": res.solve_time_s,
        "wall_time_to_8_percent_s": None if k8 is None else per_iter_s * k8,
        "iterations_to_8_percent": k8, "iterations_to_8_percent_settled": k8_settled,
        "iterations_to_8_percent_tracking": k8_tracking,
        "final_eq_violation_rel_2norm": float(m["eq_violation_rel_2norm"][-1]),
        "final_gap": float(m["gap"][-1]), "final_relative_violation":
            float(m["relative_violation"][-1]),
        "neurons": neurons, "synapses": synapses, "projected_cores": cores,
        "projected_loihi_time_to_8_percent_s": (None if k8 is None or not neurons else
                                                time_model.time_to_solution_s(neurons, synapses,
                                                                              cores, k8)),
        "projected_loihi_time_full_budget_s": (None if not neurons else
                                               time_model.time_to_solution_s(
                                                   neurons, synapses, cores, config.iterations)),
        "projected_loihi_energy_to_8_percent": (None if k8 is None or not neurons or
                                                not res.counters else
                                                chip_cost(models, res.counters, size, k8)),
        "projected_loihi_energy_full_budget": (None if not neurons or not res.counters else
                                               chip_cost(models, res.counters, size,
                                                         config.iterations)),
        "extensions_used": res.extras.get("extensions_used", []),
        "out_of_range_values": res.counters.get("out_of_range_values"),
        "trace": {"gap": m["gap"].tolist(), "normalised_cost": m["normalised_cost"].tolist(),
                  "relative_violation": m["relative_violation"].tolist(),
                  "raw_objective_gap": m["raw_objective_gap"].tolist(),
                  "eq_violation_rel_2norm": m["eq_violation_rel_2norm"].tolist()},
    }


def run_case(case: BenchCase, config: BenchQpConfig, models: Any) -> dict[str, Any]:
    """Every solver on one QP; J* from a tight OSQP, cross-checked against Clarabel."""
    from experiments.benchmarks.energy_columns import cpu_cost
    from experiments.runs.shadow import reference_settings
    from qp.clarabel_adapter import ClarabelSolver
    from qp.osqp.adapter import OsqpSolver
    from qp.result import SolveStatus

    qp = case.qp
    ref_solver = OsqpSolver(reference_settings())
    ref_solver.setup(qp)
    osqp_ref = ref_solver.solve()
    clar = ClarabelSolver()
    clar.setup(qp)
    cres = clar.solve()
    if osqp_ref.status == SolveStatus.SOLVED:
        j_star, ref_name = osqp_ref.objective, "osqp"
    elif cres.status == SolveStatus.SOLVED:
        j_star, ref_name = cres.objective, "clarabel"
    else:
        raise BenchQpError(f"QP {case.label}: neither reference solver solved it "
                           f"(osqp {osqp_ref.status.value}, clarabel {cres.status.value})")
    offset = cost_offset(qp)
    ref = (float(j_star), offset)
    start = shifted_reference_duals(case) if config.emulator_start == "shifted_duals" else None
    row: dict[str, Any] = {
        "label": case.label, "group": case.group, "horizon": case.horizon,
        "n_variables": qp.n_variables, "n_eq": qp.n_eq, "n_ineq": qp.n_ineq,
        "n_bounded": int(np.sum(np.isfinite(qp.lb) | np.isfinite(qp.ub))),
        "difficulty_proxy": case.proxy, **case.extra,
        "reference": {"solver": ref_name, "objective": float(j_star), "cost_offset": offset,
                      "gap_denominator": gap_denominator(j_star, offset),
                      "gap_kind": "tracking" if offset is not None and j_star + offset > 0
                      else "raw_objective",
                      "osqp_status": osqp_ref.status.value, "clarabel_status": cres.status.value,
                      "osqp_clarabel_objective_rel_diff": float(
                          abs(osqp_ref.objective - cres.objective) / max(abs(j_star), 1e-12))},
        "clarabel": {**_summary(cres, qp, ref, cres.solve_time_s),
                     "cpu_cost": cpu_cost(models, cres.solve_time_s)},
        "osqp": {kind: (None if v is None else {**v, "cpu_cost": cpu_cost(models, v["time_s"])})
                 for kind, v in run_osqp(case, ref).items()},
        "emulator": {p: run_emulator(qp, ref, p, config, models, start)
                     for p in ("fixed", "float")},
        "emulator_start": "shifted_duals" if start else "zero",
    }
    return row


# ---- aggregation --------------------------------------------------------------------------------
def _stats(values: list[float | None]) -> dict[str, Any]:
    got = np.array([v for v in values if v is not None], dtype=float)
    if not got.size:
        return {"count": 0, "of": len(values), "mean": None, "std": None, "median": None}
    return {"count": int(got.size), "of": len(values), "mean": float(got.mean()),
            "std": float(got.std()), "median": float(np.median(got))}


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per group: iterations to 8 % (fixed, float) and median times of every solver."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["group"], []).append(r)
    out = {}
    for g, rs in groups.items():
        def times(get, rs=rs):
            return _stats([get(r) for r in rs])
        out[g] = {
            "horizon": rs[0]["horizon"], "n_variables": rs[0]["n_variables"], "qps": len(rs),
            "iterations_to_8_percent": {p: _stats([r["emulator"][p]["iterations_to_8_percent"]
                                                   for r in rs]) for p in ("fixed", "float")},
            **{f"iterations_to_8_percent_{kind}": {
                p: _stats([r["emulator"][p][f"iterations_to_8_percent_{kind}"] for r in rs])
                for p in ("fixed", "float")} for kind in ("settled", "tracking")},
            "final_eq_violation_rel_2norm": {p: _stats([r["emulator"][p][
                "final_eq_violation_rel_2norm"] for r in rs]) for p in ("fixed", "float")},
            "time_s": {
                "osqp_cold": times(lambda r: r["osqp"]["cold"]["time_s"]),
                "osqp_warm": times(lambda r: r["osqp"]["warm"]["time_s"]
                                   if r["osqp"]["warm"] else None),
                "osqp_to_8_percent": times(lambda r: r["osqp"]["to_8_percent"]["time_s"]
                                           if r["osqp"]["to_8_percent"] else None),
                "clarabel": times(lambda r: r["clarabel"]["time_s"]),
                **{f"emulator_{p}_cpu_full_budget": times(
                    lambda r, p=p: r["emulator"][p]["wall_time_s"]) for p in ("fixed", "float")},
                **{f"emulator_{p}_cpu_to_8_percent": times(
                    lambda r, p=p: r["emulator"][p]["wall_time_to_8_percent_s"])
                    for p in ("fixed", "float")},
                "loihi_projected_to_8_percent": times(
                    lambda r: r["emulator"]["fixed"]["projected_loihi_time_to_8_percent_s"]),
            },
            **{f"{quantity}": {
                "loihi_projected_to_8_percent": _stats([
                    r["emulator"]["fixed"]["projected_loihi_energy_to_8_percent"][key]
                    if r["emulator"]["fixed"]["projected_loihi_energy_to_8_percent"] else None
                    for r in rs]),
                **{f"osqp_{kind}_cpu": _stats([r["osqp"][kind]["cpu_cost"][key]
                                               if r["osqp"][kind] else None for r in rs])
                   for kind in ("cold", "warm", "to_8_percent")},
            } for quantity, key in (("energy_j", "ets_j"), ("edp_js", "edp_js"))},
            "osqp_iterations_to_8_percent": _stats([r["osqp"]["to_8_percent"]["budget"]
                                                    if r["osqp"]["to_8_percent"] else None
                                                    for r in rs]),
            "network": {"neurons": rs[0]["emulator"]["fixed"]["neurons"],
                        "synapses": rs[0]["emulator"]["fixed"]["synapses"]},
        }
    return out


def run_bench_qp(config: BenchQpConfig) -> dict[str, Any]:
    """Run the benchmark and write results.json, report.md and the figures into out_dir."""
    from dataclasses import asdict

    from experiments.benchmarks.energy_columns import CostModels
    from experiments.benchmarks.qp_figures import make_figures, write_report
    from experiments.runs.provenance import provenance, to_jsonable
    from neuro_solver.energy_model import PROJECTION_LABEL, SOURCES
    from neuro_solver.time_model import calibration_errors

    t_start = time.perf_counter()
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if config.external_dir is not None:
        cases, data_info = external_cases(config.external_dir, config.max_file_bytes)
        source = "external"
    else:
        cases, data_info = captured_cases(config)
        source = "captured"
    models = CostModels.default(config.cpu_power)
    model = models.time_model
    rows, skipped = [], []
    for case in cases:
        try:
            rows.append(run_case(case, config, models))
        except BenchQpError as exc:  # no reference optimum: reported, not benchmarked
            skipped.append({"label": case.label, "reason": str(exc)})
    if not rows:
        raise BenchQpError(f"no QP could be benchmarked: {skipped}")
    results = {
        "source": source, "config": to_jsonable(config), "provenance": provenance(config.seed),
        "criterion": {"gap": GAP_TOLERANCE, "relative_violation": FEASIBILITY_TOLERANCE},
        "paper": {"iterations_to_8_percent": 55, "horizons": list(PAPER_HORIZONS)},
        "data": data_info,
        "time_model": {"t_sync_s": model.t_sync_s, "s_per_unit": model.s_per_unit,
                       "calibration": calibration_errors(model),
                       "label": "PROJECTION calibrated on published figures, not a measurement"},
        "energy_model": {"parameters": asdict(models.energy_model.parameters),
                         "sources": SOURCES, "label": PROJECTION_LABEL},
        "cpu_power": {"watts": models.cpu_power.watts, "label": models.cpu_power.label,
                      "source": models.cpu_power.source},
        "groups": aggregate(rows), "cases": rows, "skipped": skipped,
    }
    results["wall_time_s"] = time.perf_counter() - t_start
    results["figures"] = [p.name for p in make_figures(results, out)]
    (out / "results.json").write_text(json.dumps(to_jsonable(results)))
    write_report(results, out / "report.md")
    return results
