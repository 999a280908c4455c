"""`run_suite`: every cell of a suite on a Dask distributed cluster (a local one, or an existing
scheduler with `address`), resumable, then the scorecard. Why Dask, the two behaviours the engine
works around (no retries of a cell that killed its worker; one cell per worker in flight, most
expensive first) and the output folder: docs/suites.md.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.suites.cell import (
    RESULT_FILE,
    SUCCESS,
    execute_cell,
    seal_result,
    verify_cell,
    write_json_atomic,
)
from experiments.suites.ownership import SUITE_FILE, check_owner, suite_lock
from experiments.suites.suite import Cell, Suite


@dataclass
class SuiteRun:
    """What `run_suite` did: every cell's result (in suite order), which ran and which were
    skipped, and the scorecard's files."""

    results: list[dict[str, Any]]
    ran: list[str]
    skipped: list[str]
    scorecard: dict[str, Any]
    wall_time_s: float
    workers: int
    corrupted: dict[str, str] = dataclasses.field(default_factory=dict)  # label -> what was wrong
    notes: list[str] = dataclasses.field(default_factory=list)  # an adopted folder, a stale lock


def finished_result(cell: Cell, out_dir: Path, retry_failed: bool,
                    corrupted: dict[str, str] | None = None) -> dict[str, Any] | None:
    """The cell's stored result if it is done with the same configuration hash and intact
    (`cell.verify_cell`); a corrupted cell's reason goes into `corrupted`."""
    result, problem = verify_cell(out_dir / cell.relative_dir)
    if problem is not None and corrupted is not None:
        corrupted[cell.label] = problem
    if result is None or result.get("config_hash") != cell.config_hash:
        return None
    if retry_failed and result.get("status") not in (SUCCESS, "fell"):
        return None
    return result


def finished_elsewhere(dirs: list[Path]) -> dict[str, Path]:
    """Configuration hash -> folder of every finished cell under other suites' output folders."""
    index: dict[str, Path] = {}
    for base in dirs:
        for path in sorted(Path(base).glob("cells/*/*/*/" + RESULT_FILE)):
            result, _problem = verify_cell(path.parent)
            if result is None:
                continue
            if result.get("status") in (SUCCESS, "fell") and result.get("config_hash"):
                index.setdefault(result["config_hash"], path.parent)
    return index


class _Cluster:
    """A Dask client on a new local cluster or on an existing scheduler (one code path after)."""

    def __init__(self, address: str | None, workers: int | None) -> None:
        import dask
        from distributed import Client, LocalCluster

        self.cluster = None
        if address is None:
            n = workers or os.cpu_count() or 1
            dask.config.set({"distributed.scheduler.allowed-failures": 0})
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        dashboard_address="127.0.0.1:0",  # a free loopback port
                                        silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
        else:
            self.client = Client(address)
            if workers:
                self.client.wait_for_workers(workers, timeout=120)
        self.workers = len(self.client.scheduler_info()["workers"])

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _failed_result(cell: Cell, status: str, detail: str) -> dict[str, Any]:
    return {"label": cell.label, "config_hash": cell.config_hash, "status": status,
            "detail": detail}


def run_suite(suite: Suite, out_dir: Path, *, workers: int | None = None,
              address: str | None = None, record: bool = False, progress: bool = True,
              retry_failed: bool = False, reuse: tuple[Path, ...] = (), run: bool = True,
              cell_fn: Callable[[dict, str, bool], dict] = execute_cell) -> SuiteRun:
    """Run the suite's cells that are not done yet (a cell that falls, raises, times out or kills
    its worker is a result), then write the scorecard over all of them. `cell_fn` runs one cell
    on a worker; a cell finished with the same hash under one of the `reuse` folders is copied
    instead of run; `run=False` runs nothing (the cells not done are the scorecard's
    `missing_cells`). The folder must be this suite's (or named in `reuse`: adopted) and not in
    use by another run (`ownership`); a corrupted cell is re-run and listed in `corrupted`.

    Raises:
        ConfigError: `out_dir` is not a writable folder, holds another suite, or is locked.
    """
    from experiments.outputs import prepare_output_dir

    out_dir = prepare_output_dir(out_dir, option="--out")
    adopt = any(Path(r).resolve() == out_dir.resolve() for r in reuse)
    reuse = tuple(r for r in reuse if Path(r).resolve() != out_dir.resolve())
    check_owner(out_dir, suite, adopt=adopt)  # a refused suite leaves no lock file behind
    with suite_lock(out_dir, suite.name) as stale:
        owner_note = check_owner(out_dir, suite, adopt=adopt)  # again, now that it is ours
        run_ = _run_locked(suite, out_dir, workers=workers, address=address, record=record,
                           progress=progress, retry_failed=retry_failed, reuse=reuse, run=run,
                           cell_fn=cell_fn)
    run_.notes += [n for n in (stale, owner_note) if n]
    return run_


def _run_locked(suite: Suite, out_dir: Path, *, workers: int | None, address: str | None,
                record: bool, progress: bool, retry_failed: bool, reuse: tuple[Path, ...],
                run: bool, cell_fn: Callable[[dict, str, bool], dict]) -> SuiteRun:
    import shutil
    import time

    from distributed import as_completed
    from distributed.client import FutureCancelledError
    from distributed.scheduler import KilledWorker

    from experiments.runs.provenance import provenance
    from experiments.suites.scorecard import write_scorecard

    t0 = time.perf_counter()
    write_json_atomic(out_dir / SUITE_FILE, {**suite.as_dict(), "provenance": provenance(0)})
    cells = suite.cells()
    results: dict[str, dict[str, Any]] = {}
    todo = []
    corrupted: dict[str, str] = {}
    elsewhere = finished_elsewhere(list(reuse)) if reuse else {}
    for cell in cells:
        done = finished_result(cell, out_dir, retry_failed, corrupted)
        if done is None and cell.config_hash in elsewhere:
            target = out_dir / cell.relative_dir
            shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(elsewhere[cell.config_hash], target)
            done = finished_result(cell, out_dir, retry_failed)
        if done is None:
            todo.append(cell)
        else:
            results[cell.label] = done
    skipped = [c.label for c in cells if c.label in results]
    missing = [] if run else [c.label for c in todo]
    if not run:
        todo = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cells), initial=len(skipped), desc=f"suite {suite.name}", unit="cell")
    n_workers = 0
    if todo:
        # one CPU power for every cell's energy column, measured (RAPL) or assumed once here:
        # measured inside the cells it would cost each a busy window and read the other workers'
        # load with it
        from experiments.benchmarks.cpu_energy import measured_or_assumed_power

        cpu_power = dataclasses.asdict(measured_or_assumed_power())
        cluster = _Cluster(address, workers)
        n_workers = cluster.workers
        try:
            index = {c.label: i for i, c in enumerate(cells)}
            queue = sorted(todo, key=lambda c: -c.cost_estimate)
            futures: dict = {}
            pending = as_completed()

            def submit_next() -> None:
                cell = queue.pop(0)
                rerun = {"rerun_reason": corrupted[cell.label]} if cell.label in corrupted else {}
                fut = cluster.client.submit(
                    cell_fn, {**cell.as_dict(), "cpu_power": cpu_power, **rerun},
                    str(out_dir / cell.relative_dir), record, pure=False,
                    key=f"cell-{index[cell.label]}-{cell.config_hash[:12]}-{os.getpid()}")
                futures[fut] = cell
                pending.add(fut)

            for _ in range(min(len(queue), max(cluster.workers, 1))):
                submit_next()
            for fut in pending:
                cell = futures.pop(fut)
                try:
                    result = fut.result()
                except KilledWorker as exc:
                    result = _failed_result(cell, "worker died", str(exc))
                except FutureCancelledError as exc:
                    result = _failed_result(cell, "failed", f"cancelled: {exc}")
                except Exception as exc:  # the task itself raised: a result, not a crash
                    result = _failed_result(cell, "failed", f"{type(exc).__name__}: {exc}")
                slots = max(sum(cluster.client.nthreads().values()), 1)  # workers come and go
                while queue and len(futures) < slots:
                    submit_next()
                if result.get("status") in ("worker died", "failed"):
                    folder = out_dir / cell.relative_dir
                    folder.mkdir(parents=True, exist_ok=True)
                    result = seal_result(result)
                    write_json_atomic(folder / RESULT_FILE, result)
                results[cell.label] = result
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"{cell.label}: {result.get('status')}")
        finally:
            cluster.close()
    if bar is not None:
        bar.close()
    scored = [c for c in cells if c.label in results]
    ordered = [results[c.label] for c in scored]
    scorecard = write_scorecard(suite, scored, ordered, out_dir, missing=missing,
                                corrupted=corrupted)
    return SuiteRun(results=ordered, ran=[c.label for c in todo], skipped=skipped,
                    scorecard=scorecard, wall_time_s=time.perf_counter() - t0, workers=n_workers,
                    corrupted=corrupted)
