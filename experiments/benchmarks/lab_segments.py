"""The lab's closed-loop segment score: each lab window's scenario runs with OSQP in the loop (the
lab's reference trajectory, deterministic) up to the window's start, then a candidate takes over
the loop for `segment_s` from OSQP's state; its score is the segment's speed error over OSQP's own
on the same segment, geometric mean over windows (a fall or an unstable simulation in a segment:
infinite, ranks last).

This is not an offline QP-replay score: every segment is a closed-loop simulation (MuJoCo, the
controller, the solver), only shorter than a walk and started from OSQP's state. It exists because
no distance to each tick's optimum ranks the configurations that walk (docs/convergence-lab.md).

The hand-over: the OSQP prefix runs once per window; at the window's start the process forks, one
child per candidate. The child sets up a fresh solver on the run's first QP (the QP the
candidate's own loop would have been set up on: its step sizes come from it), puts it in the
controller's place, and the controller warm-starts it as on every tick (the previous plan
shifted, and for a solver that asks, the previous result's duals shifted: OSQP's). It runs the
segment and sends its outcome back through a pipe. OSQP's own segment is a child that keeps the
prefix's OSQP workspace (a fresh OSQP would start from zero duals: OSQP carries its duals across
solves), so it is the uninterrupted run's segment, bit for bit.

The metric is the walk summary's per-tick speed error (`sim.metrics.tracking_series`: heading-frame
base velocity and command, each averaged over the trailing gait period, the prefix included),
averaged over the S ticks whose velocity the candidate's control produced: a tick's record carries
the previous tick's physics, so for S candidate ticks from tick k the scored records are
k+1 ... k+S (the loop runs one tick more).
"""

from __future__ import annotations

import copy
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from experiments.benchmarks.lab_metrics import geometric_mean, speed_error_ratio
from experiments.exceptions import ConfigError, ExperimentError

REFERENCE = "osqp"  # the solver of the prefix and of the reference segment


@dataclass(frozen=True)
class SegmentOutcome:
    """One closed-loop segment.

    Attributes:
        fell: the robot fell, or the simulation became unstable, inside the segment.
        fall_time_s: when (None if it did not).
        mean_speed_error_mps: the mean of the walk's per-tick speed error over the scored ticks.
        solver_failures: the segment's solves the controller did not apply.
        faithful_to_loihi_ticks: the segment's solves faithful to Loihi 2 (None: not the
            emulator).
        ticks: the segment's ticks run (S + 1 when it did not fall).
        base_pos_end_world_m: the base position at the start of the segment's last tick, the end
            of its scored ticks (a re-run that reproduces the trajectory reproduces it bit for
            bit).
        wall_time_s: the child's time from the hand-over to the segment's end.
    """

    fell: bool
    fall_time_s: float | None
    mean_speed_error_mps: float
    solver_failures: int
    faithful_to_loihi_ticks: int | None
    ticks: int
    base_pos_end_world_m: tuple[float, float, float]
    wall_time_s: float


class _FirstQp:
    """Tick hook keeping a copy of the run's first QP (a swapped-in solver is set up on it)."""

    def __init__(self) -> None:
        self.qp: Any = None

    def on_tick(self, loop: Any, record: Any) -> None:
        if self.qp is None:
            self.qp = copy.deepcopy(record.plan.qp)

    def on_end(self, loop: Any, outcome: Any) -> None:
        return None


def segment_ticks(start_s: float, segment_s: float, mpc_rate_hz: float) -> tuple[int, int]:
    """(k, S): the hand-over tick and the segment's ticks at the MPC rate.

    Raises:
        ConfigError: the segment is shorter than one tick or not a whole number of ticks.
    """
    ticks = segment_s * mpc_rate_hz
    if round(ticks) < 1 or abs(ticks - round(ticks)) > 1e-9:
        raise ConfigError(f"segment_s = {segment_s} s must be a whole number >= 1 of MPC ticks "
                          f"(1/{mpc_rate_hz:g} Hz)")
    return int(round(start_s * mpc_rate_hz)), int(round(ticks))


def run_in_child(work: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """`work()` in a forked child (a copy of this process's state), its JSON result read back
    through a pipe; the parent's state is untouched.

    Raises:
        ExperimentError: the child raised (its error named) or ended without a result.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the parent's code
        os.close(read_fd)
        code = 0
        try:
            payload = {"result": work()}
        except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises
            payload, code = {"error": f"{type(exc).__name__}: {exc}"}, 1
        try:
            with os.fdopen(write_fd, "w") as pipe:
                pipe.write(json.dumps(payload))
        finally:
            os._exit(code)
    os.close(write_fd)
    with os.fdopen(read_fd) as pipe:
        text = pipe.read()
    _, status = os.waitpid(pid, 0)
    if not text:
        raise ExperimentError(f"segment child {pid} ended without a result (wait status {status})")
    payload = json.loads(text)
    if "error" in payload:
        raise ExperimentError(f"segment child {pid}: {payload['error']}")
    return payload["result"]


class WindowLoop:
    """A lab window's scenario in closed loop with the reference solver (OSQP unless given, with
    its settings), run to the hand-over tick; `segment` runs (in a forked child) the next S
    ticks with another solver, or the reference's workspace kept."""

    def __init__(self, spec: Any, segment_s: float, seed: int = 0,
                 reference: tuple[str, Any] | None = None) -> None:
        from experiments.runs.solver_settings import osqp_settings
        from experiments.runs.walk import build_components, build_scene_for
        from mpc.centroidal_state import state_reader
        from sim.closed_loop import ClosedLoop

        solver, settings = reference or (REFERENCE, osqp_settings(formulation="chip_native"))
        walk = spec.walk_config(solver, settings, Path("unused"), seed)  # nothing is written
        rate = walk.loop.mpc_rate_hz
        self.start_tick, self.n_segment = segment_ticks(spec.start_s, segment_s, rate)
        walk = replace(walk, loop=replace(walk.loop, duration_s=(self.start_tick + self.n_segment
                                                                  + 1) / rate))
        self.window_ticks = max(1, int(round(walk.mpc.gait.period_s * rate)))
        robot, scene = build_scene_for(walk)
        robot, _, _, controller = build_components(walk, robot, scene)
        self._first = _FirstQp()
        self.loop = ClosedLoop(robot, controller, state_reader(robot), walk.loop, walk.command,
                               (self._first,), scene=scene)
        self.spec = spec
        t0 = time.perf_counter()
        self.loop.reset()
        for _ in range(self.start_tick):
            if self.loop.step() is None:
                raise ExperimentError(f"{spec.name}: the {solver} closed loop ended before the "
                                      f"window's start ({spec.start_s} s): {self.loop.outcome.status}")
        self.prefix_wall_time_s = time.perf_counter() - t0

    def segment(self, solver: str | None, settings: Any = None) -> SegmentOutcome:
        """The segment with `solver` (None: the reference's workspace kept), run in a forked
        child."""
        fields = run_in_child(lambda: asdict(self._run_segment(solver, settings)))
        return SegmentOutcome(**{**fields, "base_pos_end_world_m": tuple(
            fields["base_pos_end_world_m"])})

    def _run_segment(self, solver: str | None, settings: Any) -> SegmentOutcome:
        from qp.registry import make_solver
        from sim.metrics import tracking_series

        t0 = time.perf_counter()
        loop, k, n = self.loop, self.start_tick, self.n_segment
        if solver is not None:
            workspace = make_solver(solver, **({} if settings is None else {"settings": settings}))
            workspace.setup(self._first.qp)
            loop.controller.solver = workspace
        while loop.step() is not None:
            pass
        outcome = loop.finish()
        series = outcome.series
        speed = tracking_series(series, self.window_ticks)["speed_error_avg_mps"][k + 1:k + 1 + n]
        faithful = series.column("faithful_to_loihi")[k:]
        fell = bool(outcome.fell or outcome.simulation_unstable)
        return SegmentOutcome(
            fell=fell,
            fall_time_s=(outcome.fall_time_s if outcome.fell else outcome.unstable_time_s)
            if fell else None,
            mean_speed_error_mps=float(np.mean(speed)) if speed.size else math.nan,
            solver_failures=int(np.sum(series.column("applied")[k:] == 0.0)),
            faithful_to_loihi_ticks=(int(np.sum(faithful == 1.0))
                                     if np.any(np.isfinite(faithful)) else None),
            ticks=len(series) - k,
            base_pos_end_world_m=tuple(float(v) for v in series.column("base_pos_world_m",
                                                                       (3,))[-1]),
            wall_time_s=time.perf_counter() - t0)


def run_segments(sequences: tuple[Any, ...], candidates: tuple[Any, ...], segment_s: float,
                 seed: int = 0, log: Any = print) -> dict[str, Any]:
    """Every candidate's segment on every window beside OSQP's; the score per candidate."""
    osqp: dict[str, SegmentOutcome] = {}
    per: dict[str, dict[str, SegmentOutcome]] = {c.label: {} for c in candidates}
    prefix_s: dict[str, float] = {}
    for spec in sequences:
        window = WindowLoop(spec, segment_s, seed)
        prefix_s[spec.name] = window.prefix_wall_time_s
        osqp[spec.name] = window.segment(None)
        log(f"segment {spec.name}: OSQP prefix {window.start_tick} ticks "
            f"({window.prefix_wall_time_s:.1f} s), OSQP's segment speed error "
            f"{osqp[spec.name].mean_speed_error_mps:.4f} m/s")
        for candidate in candidates:
            per[candidate.label][spec.name] = window.segment("neuro", candidate.settings())
    results: dict[str, Any] = {}
    for candidate in candidates:
        runs = per[candidate.label]
        ratios = {name: speed_error_ratio(asdict(run), asdict(osqp[name]))
                  for name, run in runs.items()}
        results[candidate.label] = {
            "score": geometric_mean(list(ratios.values())), "ratios": ratios,
            "sequences": {name: asdict(run) for name, run in runs.items()},
            "wall_time_s": float(sum(run.wall_time_s for run in runs.values()))}
        log(f"{candidate.label:>16}  segment {results[candidate.label]['score']:7.3f}  "
            f"({results[candidate.label]['wall_time_s']:.1f} s)")
    return {"segment_s": segment_s, "reference": REFERENCE,
            "osqp": {name: asdict(run) for name, run in osqp.items()},
            "prefix_wall_time_s": prefix_s, "candidates": results}


def segment_table(segments: dict[str, Any]) -> str:
    """Markdown: each candidate's segment speed error over OSQP's per window, OSQP's own, and the
    prefix's wall time."""
    names = list(segments["osqp"])
    head = f"closed-loop segment ({segments['segment_s']:g} s from OSQP's state)"
    lines = [f"| candidate | {head}, geo. mean | " + " | ".join(names) + " |",
             "|---|---:|" + "---:|" * len(names)]

    def cell(value: float) -> str:
        return "fell" if math.isinf(value) else f"{value:.2f}"
    for label, c in segments["candidates"].items():
        lines.append(f"| {label} | {cell(c['score'])} | "
                     + " | ".join(cell(c["ratios"][n]) for n in names) + " |")
    lines.append("| OSQP's segment speed error [m/s] | | " + " | ".join(
        f"{segments['osqp'][n]['mean_speed_error_mps']:.4f}" for n in names) + " |")
    lines.append("| OSQP prefix wall [s] (once per window) | | " + " | ".join(
        f"{segments['prefix_wall_time_s'][n]:.1f}" for n in names) + " |")
    return "\n".join(lines) + "\n"
