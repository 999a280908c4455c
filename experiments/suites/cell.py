"""One cell of a suite, run on a worker: the simulation in a child process of its own (a running
engine task cannot be stopped from outside; a crash, a timeout or MuJoCo's global state stay in
one cell; the child dies with its worker, Linux `PR_SET_PDEATHSIG`). `execute_cell` writes
`cell.json`, runs `python -m experiments.suites.cell CELL_DIR`, waits (killing it after the
suite's `cell_timeout_s`) and writes `result.json`, which marks the cell as done. Files and
statuses: docs/suites.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any

from experiments.benchmarks.cpu_energy import DEFAULT_CPU_POWER, CpuPower
from experiments.benchmarks.energy_columns import (
    CostModels,
    cost_columns,
    projected_loihi,
    whole_tick_columns,
)
from experiments.outputs import write_json

CELL_FILE = "cell.json"
RESULT_FILE = "result.json"
SUMMARY_FILE = "summary.json"
LOG_FILE = "cell.log"
PID_FILE = "cell.pid"
SUCCESS = "success"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write a suite file (cell, result, summary, scorecard) atomically, numpy values included."""
    from experiments.runs.provenance import to_jsonable

    write_json(path, to_jsonable(data))


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def result_digest(result: dict[str, Any]) -> str:
    """The hash a result.json records of its own content (every key but `result_sha256`)."""
    body = {k: v for k, v in result.items() if k != "result_sha256"}
    return _digest(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())


def seal_result(result: dict[str, Any]) -> dict[str, Any]:
    """The result with its own hash added (what `verify_cell` checks)."""
    from experiments.runs.provenance import to_jsonable

    plain = json.loads(json.dumps(to_jsonable(result)))  # the values as they read back
    return {**plain, "result_sha256": result_digest(plain)}


def verify_cell(folder: Path) -> tuple[dict[str, Any] | None, str | None]:
    """(result, None) for a cell whose result.json and summary.json are as they were written;
    (None, reason) for a corrupted one; (None, None) for one without a result (not done)."""
    path = folder / RESULT_FILE
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"{RESULT_FILE} unreadable ({exc.strerror or exc})"
    try:
        result = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return None, f"{RESULT_FILE} is not valid JSON (truncated or overwritten)"
    if not isinstance(result, dict):
        return None, f"{RESULT_FILE} is not a result"
    if "result_sha256" not in result:
        return None, f"{RESULT_FILE} has no integrity hash (written by an older quadmpc)"
    if result.get("result_sha256") != result_digest(result):
        return None, f"{RESULT_FILE} was changed after it was written (its hash does not match)"
    want = result.get("summary_sha256")
    if want is not None:
        try:
            have = _digest((folder / SUMMARY_FILE).read_bytes())
        except OSError:
            return None, f"{SUMMARY_FILE} is missing"
        if have != want:
            return None, f"{SUMMARY_FILE} does not match the hash its result recorded"
    return result, None


def _read_summary(folder: Path) -> tuple[dict[str, Any] | None, str | None, str | None]:
    """(summary, its hash, why it is unusable) of what the child wrote."""
    try:
        raw = (folder / SUMMARY_FILE).read_bytes()
    except FileNotFoundError:
        return None, None, None
    except OSError as exc:
        return None, None, f"{SUMMARY_FILE} unreadable ({exc.strerror or exc})"
    try:
        summary = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None, None, f"{SUMMARY_FILE} is not valid JSON"
    if not isinstance(summary, dict):
        return None, None, f"{SUMMARY_FILE} is not a summary"
    return summary, _digest(raw), None


def last_log_line(folder: Path, max_chars: int = 300) -> str | None:
    """The last non-empty line of a cell's log: for a crash it names the exception."""
    try:
        lines = (folder / LOG_FILE).read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.strip():
            return line.strip()[:max_chars]
    return None


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def headline(summary: dict[str, Any]) -> dict[str, Any]:
    """The numbers of a walk summary the scorecard aggregates."""
    def get(*keys):
        value: Any = summary
        for k in keys:
            if not isinstance(value, dict) or value.get(k) is None:
                return None
            value = value[k]
        return value

    return {
        "fell": summary.get("fell"), "fall_time_s": summary.get("fall_time_s"),
        "duration_s": summary.get("duration_s"), "ticks": summary.get("ticks"),
        "mean_speed_error_mps": summary.get("mean_speed_error_mps"),
        "mean_yaw_rate_error_radps": summary.get("mean_yaw_rate_error_radps"),
        "cost_gap_p50": get("cost_gap", "p50"), "cost_gap_p95": get("cost_gap", "p95"),
        "cost_gap_n": get("shadow", "cost/gap_rel", "n"),
        "violation_eq_p95": get("shadow", "violation/eq", "p95"),
        "stance_slip_p50_mps": get("stance_slip_speed_mps", "p50"),
        "stance_slip_p95_mps": get("stance_slip_speed_mps", "p95"),
        "solve_time_ms_p50": get("solve_time_ms", "p50"),
        "solve_time_ms_p99": get("solve_time_ms", "p99"),
        "solver_failures": summary.get("solver_failures"),
        "real_time_factor": summary.get("real_time_factor"),
        "projected_loihi_tick_ms": get("projected_loihi", "time_per_tick_ms"),
        **cost_columns(summary.get("cost_per_tick")),
        **whole_tick_columns(summary.get("whole_tick")),
        "cpu_power_w": get("cost_per_tick", "cpu_power_w"),
    }


def classify(summary: dict[str, Any] | None) -> str:
    if summary is None:
        return "error"
    status = str(summary.get("status", ""))
    if status == "finished":
        return SUCCESS
    if status == "fell":
        return "fell"
    return "exception"


def execute_cell(cell: dict[str, Any], cell_dir: str, record: bool = False) -> dict[str, Any]:
    """Run one cell in a child process and write its result.json; returns the result."""
    folder = Path(cell_dir)
    folder.mkdir(parents=True, exist_ok=True)
    for stale in (RESULT_FILE, SUMMARY_FILE):
        (folder / stale).unlink(missing_ok=True)
    write_json_atomic(folder / CELL_FILE, {**cell, "record": bool(record)})
    t0 = time.perf_counter()
    timeout = cell.get("timeout_s")
    status_override = None
    with (folder / LOG_FILE).open("w") as log:
        child = subprocess.Popen([sys.executable, "-m", "experiments.suites.cell", str(folder)],
                                 stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        (folder / PID_FILE).write_text(str(child.pid))
        try:
            code = child.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            child.kill()
            code = child.wait()
            status_override = "timeout"
    summary, summary_sha256, unreadable = _read_summary(folder)
    status = status_override or classify(summary)
    detail = None
    if status_override is None and code != 0 and status in (SUCCESS, "fell", "error"):
        status = "crashed"
    if status == "crashed":
        detail = (f"killed by signal {signal.Signals(-code).name}" if code < 0
                  else f"exit code {code}")
        last = last_log_line(folder) if code > 0 else None
        if last:
            detail = f"{detail}: {last}"
    elif status == "timeout":
        detail = f"still running after {timeout} s"
    elif status == "exception":
        detail = summary.get("status")
    elif status == "error":
        detail = (f"{unreadable} (exit code {code})" if unreadable else
                  f"no summary (exit code {code}): {last_log_line(folder) or 'empty log'}")
    result = {"label": cell["label"], "config_hash": cell["config_hash"], "status": status,
              "detail": detail, "exit_code": code, "wall_time_s": time.perf_counter() - t0,
              "host": os.uname().nodename, "summary_sha256": summary_sha256,
              **({"rerun_reason": cell["rerun_reason"]} if cell.get("rerun_reason") else {}),
              **(headline(summary) if summary else {})}
    result = seal_result(result)
    write_json_atomic(folder / RESULT_FILE, result)
    (folder / PID_FILE).unlink(missing_ok=True)
    return result


class SubsampledHook:
    """Forwards every n-th tick to a tick hook (the tight shadow reference is too slow for every
    tick of a suite)."""

    def __init__(self, inner, every_n_ticks: int) -> None:
        self.inner, self.every = inner, int(every_n_ticks)

    def on_tick(self, loop, record) -> None:
        if record.tick % self.every == 0:
            self.inner.on_tick(loop, record)

    def on_end(self, loop, outcome) -> None:
        self.inner.on_end(loop, outcome)


def run_cell_here(folder: Path) -> int:
    """The child's job: run the walk described by cell.json in `folder`. Returns the exit code."""
    from experiments.runs.provenance import to_jsonable
    from experiments.runs.walk import run_walk
    from experiments.suites.scenario import Scenario
    from experiments.suites.suite import SolverSpec

    cell = json.loads((folder / CELL_FILE).read_text())
    scenario = Scenario(cell["scenario"]["name"], cell["scenario"])
    solver = SolverSpec(**cell["solver"])
    from experiments.suites.scenario import walk_config

    config = walk_config(scenario, seed=cell["seed"], solver=solver.solver,
                         solver_settings=solver.solver_settings(), formulation=solver.formulation,
                         output_dir=folder, record=cell["record"], reference="none",
                         duration_s=cell["duration_s"], name=cell["label"],
                         horizon=solver.horizon)
    models = CostModels.default(cpu_power=DEFAULT_CPU_POWER)  # no measurement in the cell
    if cell.get("cpu_power"):  # the engine's measured or assumed power, one for the suite
        models = dataclasses.replace(models, cpu_power=CpuPower(**cell["cpu_power"]))
    hooks: tuple = ()
    if cell["reference"] != "none":
        from experiments.runs.shadow import ShadowReferenceHook

        shadow = ShadowReferenceHook(cell["reference"], config.mpc.horizon, config.mpc.formulation)
        hooks += (SubsampledHook(shadow, cell["reference_every_n_ticks"]),)
    code = 0
    try:
        result = run_walk(config, extra_hooks=hooks, cost_models=models)
        summary = result.summary
    except Exception:  # the summary says "exception: ..."; the traceback goes to the log
        traceback.print_exc()
        summary = json.loads((folder / SUMMARY_FILE).read_text()) if (folder / SUMMARY_FILE).is_file() else None
        code = 3
    if summary is not None:
        summary["reference"] = cell["reference"]
        summary["reference_every_n_ticks"] = cell["reference_every_n_ticks"]
        summary["projected_loihi"] = (projected_loihi(summary.get("network_size"), solver.iterations_budget)
                                      if solver.solver == "neuro" else None)
        summary["cell"] = {k: cell[k] for k in ("label", "config_hash", "seed")}
        write_json_atomic(folder / SUMMARY_FILE, to_jsonable(summary))
    return code


if __name__ == "__main__":
    sys.exit(run_cell_here(Path(sys.argv[1])))
