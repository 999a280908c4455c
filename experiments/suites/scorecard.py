"""The scorecard of a suite: one row per scenario x solver over its seeds (`ROW_COLUMNS`; what
each means: docs/suites.md), with figures and provenance."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from experiments.outputs import atomic_path, save_figure, write_text
from experiments.suites.cell import SUCCESS, write_json_atomic
from experiments.suites.suite import Cell, Suite, wilson_interval

# Tracking success: a seed that walked with a speed error within this factor of OSQP's.
TRACKING_FACTOR = 1.5
ROW_COLUMNS = ("scenario", "solver", "solver_name", "formulation", "iterations_budget", "n", "successes",
               "success_rate", "success_ci95_low", "success_ci95_high", "tracking_successes",
               "tracking_success_rate", "tracking_reference", "falls", "failures",
               "fall_time_s_median", "fall_time_s_min", "speed_error_mps_median",
               "speed_error_mps_q25", "speed_error_mps_q75", "yaw_rate_error_radps_median",
               "yaw_rate_error_radps_q25", "yaw_rate_error_radps_q75", "cost_gap_p50_median",
               "cost_gap_p95_median", "violation_eq_p95_median", "stance_slip_p95_mps_median",
               "solve_time_ms_p50_median",
               "solve_time_ms_p99_median", "projected_loihi_tick_ms", "tts_ms_p50_median",
               "ets_mj_p50_median", "edp_uJs_p50_median", "tick_path", "tick_host_ms_median",
               "tick_upload_kB_median", "tick_total_ms_median", "tick_energy_mj_median",
               "cost_basis")


def _values(results: list[dict], key: str) -> np.ndarray:
    v = np.array([r.get(key) if r.get(key) is not None else np.nan for r in results], dtype=float)
    return v[np.isfinite(v)]


def _median(results: list[dict], key: str) -> float | None:
    v = _values(results, key)
    return float(np.median(v)) if v.size else None


def _quartiles(results: list[dict], key: str) -> tuple[float | None, float | None]:
    v = _values(results, key)
    return (float(np.percentile(v, 25)), float(np.percentile(v, 75))) if v.size else (None, None)


def _tracking_reference(cells: list[Cell], formulation: str) -> str | None:
    """The label of the suite's OSQP column on the same formulation (else any OSQP column)."""
    osqp = {c.solver.label: c.solver.formulation for c in cells if c.solver.solver == "osqp"}
    same = [label for label, f in osqp.items() if f == formulation]
    return (same or list(osqp) or [None])[0]


def score_rows(cells: list[Cell], results: list[dict]) -> list[dict[str, Any]]:
    """One row per (scenario, solver) in suite order."""
    groups: dict[tuple[str, str], list[tuple[Cell, dict]]] = {}
    by_cell: dict[tuple[str, str, int], dict] = {}
    for cell, result in zip(cells, results):
        groups.setdefault((cell.scenario.name, cell.solver.label), []).append((cell, result))
        by_cell[(cell.scenario.name, cell.solver.label, cell.seed)] = result
    rows = []
    for (scenario, label), members in groups.items():
        spec = members[0][0].solver
        res = [r for _, r in members]
        ok = [r for r in res if r.get("status") == SUCCESS]
        fell = [r for r in res if r.get("status") == "fell"]
        failures: dict[str, int] = {}
        for r in res:
            if r.get("status") not in (SUCCESS, "fell"):
                failures[r.get("status", "?")] = failures.get(r.get("status", "?"), 0) + 1
        low, high = wilson_interval(len(ok), len(res))
        reference = _tracking_reference(cells, spec.formulation)
        tracked = 0
        for cell, r in members:
            ref = by_cell.get((scenario, reference, cell.seed)) if reference else None
            if (r.get("status") == SUCCESS and ref is not None and ref.get("status") == SUCCESS
                    and r.get("mean_speed_error_mps") is not None
                    and ref.get("mean_speed_error_mps") is not None
                    and r["mean_speed_error_mps"] <= TRACKING_FACTOR * ref["mean_speed_error_mps"]):
                tracked += 1
        sq, yq = _quartiles(ok, "mean_speed_error_mps"), _quartiles(ok, "mean_yaw_rate_error_radps")
        rows.append({
            "scenario": scenario, "solver": label, "solver_name": spec.solver,
            "formulation": spec.formulation,
            "iterations_budget": spec.iterations_budget, "n": len(res), "successes": len(ok),
            "success_rate": len(ok) / len(res), "success_ci95_low": low, "success_ci95_high": high,
            "tracking_successes": tracked if reference else None,
            "tracking_success_rate": tracked / len(res) if reference else None,
            "tracking_reference": reference,
            "falls": len(fell), "failures": failures,
            "fall_time_s_median": _median(fell, "fall_time_s"),
            "fall_time_s_min": float(_values(fell, "fall_time_s").min()) if fell else None,
            "speed_error_mps_median": _median(ok, "mean_speed_error_mps"),
            "speed_error_mps_q25": sq[0], "speed_error_mps_q75": sq[1],
            "yaw_rate_error_radps_median": _median(ok, "mean_yaw_rate_error_radps"),
            "yaw_rate_error_radps_q25": yq[0], "yaw_rate_error_radps_q75": yq[1],
            "cost_gap_p50_median": _median(ok, "cost_gap_p50"),
            "cost_gap_p95_median": _median(ok, "cost_gap_p95"),
            "violation_eq_p95_median": _median(ok, "violation_eq_p95"),
            "stance_slip_p95_mps_median": _median(ok, "stance_slip_p95_mps"),
            "solve_time_ms_p50_median": _median(ok, "solve_time_ms_p50"),
            "solve_time_ms_p99_median": _median(ok, "solve_time_ms_p99"),
            "projected_loihi_tick_ms": _median(res, "projected_loihi_tick_ms"),
            "tts_ms_p50_median": _median(ok, "tts_ms_p50"),
            "ets_mj_p50_median": _median(ok, "ets_mj_p50"),
            "edp_uJs_p50_median": _median(ok, "edp_uJs_p50"),
            "tick_path": next((r["tick_path"] for r in res if r.get("tick_path")), None),
            "tick_host_ms_median": _median(res, "tick_host_ms"),
            "tick_upload_kB_median": _median(res, "tick_upload_kB"),
            "tick_total_ms_median": _median(res, "tick_total_ms"),
            "tick_energy_mj_median": _median(res, "tick_energy_mj"),
            "cost_basis": next((r["cost_basis"] for r in ok if r.get("cost_basis")), None),
        })
    return rows


def budget_curves(rows: list[dict]) -> dict[str, list[dict[str, Any]]]:
    """Per (solver, formulation) run at two or more budgets: pooled success over the scenarios
    (Wilson interval) and the median speed error, per budget, ascending."""
    by_family: dict[str, dict[int, list[dict]]] = {}
    for row in rows:
        if row["iterations_budget"] is None:
            continue
        fam = by_family.setdefault(f"{row['solver_name']}/{row['formulation']}", {})
        fam.setdefault(int(row["iterations_budget"]), []).append(row)
    curves = {}
    for fam, budgets in by_family.items():
        if len(budgets) < 2:
            continue
        points = []
        for budget in sorted(budgets):
            rs = budgets[budget]
            k, n = sum(r["successes"] for r in rs), sum(r["n"] for r in rs)
            tracked = [r["tracking_successes"] for r in rs if r["tracking_successes"] is not None]
            low, high = wilson_interval(k, n)
            errs = [r["speed_error_mps_median"] for r in rs if r["speed_error_mps_median"] is not None]
            points.append({"iterations": budget, "successes": k, "n": n, "success_rate": k / n,
                           "tracking_successes": sum(tracked) if tracked else None,
                           "ci95_low": low, "ci95_high": high,
                           "speed_error_mps_median_of_scenarios": float(np.median(errs)) if errs else None,
                           "per_scenario": {r["scenario"]: r["success_rate"] for r in rs}})
        curves[fam] = points
    return curves


def _fmt(value: Any, spec: str = "{:.3f}") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return spec.format(value)


def markdown(suite: Suite, rows: list[dict], curves: dict, figures: list[str],
             provenance: dict) -> str:
    lines = [f"# Scorecard: suite `{suite.name}`", "", suite.description, "",
             f"{len(rows)} scenario x solver rows; success = the whole duration walked without a "
             "fall or an error; tracking, gap, slip and solve times are medians over the "
             "successful seeds. Loihi 2 times are projections (neuro_solver/time_model.py).", "",
             f"Tracking: seeds that walked with a mean speed error within {TRACKING_FACTOR}x that "
             "of the OSQP column named (same QPs, scenario and seed).", "",
             "| scenario | solver | success | 95 % CI | tracking (vs) | falls (median t) | "
             "failures | speed err m/s median [IQR] | yaw err rad/s median [IQR] | cost gap p50 "
             "(feasible point) | eq. violation p95 | slip p95 m/s | solve ms p50 / p99 | "
             "Loihi 2 ms/tick (proj.) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        fails = ", ".join(f"{k} {v}" for k, v in r["failures"].items()) or "-"
        lines.append(
            f"| {r['scenario']} | {r['solver']} | {r['successes']}/{r['n']} | "
            f"[{_fmt(r['success_ci95_low'], '{:.2f}')}, {_fmt(r['success_ci95_high'], '{:.2f}')}] | "
            + (f"{r['tracking_successes']}/{r['n']} ({r['tracking_reference']}) | "
               if r["tracking_reference"] else "- | ")
            + f"{r['falls']} ({_fmt(r['fall_time_s_median'], '{:.1f} s')}) | {fails} | "
            f"{_fmt(r['speed_error_mps_median'])} [{_fmt(r['speed_error_mps_q25'])}, "
            f"{_fmt(r['speed_error_mps_q75'])}] | {_fmt(r['yaw_rate_error_radps_median'])} "
            f"[{_fmt(r['yaw_rate_error_radps_q25'])}, {_fmt(r['yaw_rate_error_radps_q75'])}] | "
            f"{_fmt(r['cost_gap_p50_median'], '{:.2e}')} | "
            f"{_fmt(r['violation_eq_p95_median'], '{:.1e}')} | {_fmt(r['stance_slip_p95_mps_median'])} | "
            f"{_fmt(r['solve_time_ms_p50_median'], '{:.1f}')} / "
            f"{_fmt(r['solve_time_ms_p99_median'], '{:.1f}')} | "
            f"{_fmt(r['projected_loihi_tick_ms'], '{:.2f}')} |")
    if any(r["cost_basis"] for r in rows):
        lines += ["", "## Time, energy and energy-delay product per tick (p50, median over the "
                  "successful seeds)", "",
                  "The emulator's figures are a PROJECTION of Loihi 2 (neuro_solver/time_model.py, "
                  "neuro_solver/energy_model.py); the CPU solvers' are the measured solve time "
                  "x the CPU power named in the basis column.", "",
                  "The whole tick (median over the seeds of each run's p50): the chip path's host "
                  "work measured on this CPU, its upload and readout through the ASSUMED link "
                  "(neuro_solver/upload.py), its solve projected; a CPU path's tick measured.", "",
                  "| scenario | solver | TTS ms | ETS mJ | EDP uJ s | basis | tick path | host ms | "
                  "upload kB | whole tick ms | tick energy mJ |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['scenario']} | {r['solver']} | {_fmt(r['tts_ms_p50_median'], '{:.3g}')} | "
                         f"{_fmt(r['ets_mj_p50_median'], '{:.3g}')} | "
                         f"{_fmt(r['edp_uJs_p50_median'], '{:.3g}')} | {r['cost_basis'] or '-'} | "
                         f"{r.get('tick_path') or '-'} | {_fmt(r.get('tick_host_ms_median'), '{:.2f}')} | "
                         f"{_fmt(r.get('tick_upload_kB_median'), '{:.1f}')} | "
                         f"{_fmt(r.get('tick_total_ms_median'), '{:.2f}')} | "
                         f"{_fmt(r.get('tick_energy_mj_median'), '{:.3g}')} |")
    for fam, points in curves.items():
        lines += ["", f"## Success vs iterations ({fam}, pooled over scenarios)", "",
                  "| iterations | success | 95 % CI | tracking | median speed error m/s |",
                  "|---|---|---|---|---|"]
        for p in points:
            tracked = "-" if p["tracking_successes"] is None else f"{p['tracking_successes']}/{p['n']}"
            lines.append(f"| {p['iterations']} | {p['successes']}/{p['n']} | "
                         f"[{p['ci95_low']:.2f}, {p['ci95_high']:.2f}] | {tracked} | "
                         f"{_fmt(p['speed_error_mps_median_of_scenarios'])} |")
    if figures:
        lines += ["", "## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    lines += ["", "## Provenance", "", "```"]
    lines += [f"{k}: {v}" for k, v in provenance.items() if k != "packages"]
    lines += [f"packages: {provenance.get('packages')}", "```", ""]
    return "\n".join(lines)


def plot_figures(rows: list[dict], cells: list[Cell], results: list[dict], curves: dict,
                 out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    solvers = list(dict.fromkeys(r["solver"] for r in rows))
    grid = np.full((len(scenarios), len(solvers)), np.nan)
    for r in rows:
        grid[scenarios.index(r["scenario"]), solvers.index(r["solver"])] = r["success_rate"]
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(solvers), 1.0 + 0.38 * len(scenarios)))
    im = ax.imshow(grid, cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto")
    for r in rows:
        i, j = scenarios.index(r["scenario"]), solvers.index(r["solver"])
        ax.text(j, i, f"{r['successes']}/{r['n']}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(solvers)), solvers, rotation=30, ha="right")
    ax.set_yticks(range(len(scenarios)), scenarios)
    fig.colorbar(im, ax=ax, label="success rate")
    ax.set_title("success over seeds")
    fig.tight_layout()
    path = out / "success_heatmap.png"
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    paths.append(str(path))

    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(rows)), 4.5))
    data, labels = [], []
    for r in rows:
        vals = [res.get("mean_speed_error_mps") for c, res in zip(cells, results)
                if c.scenario.name == r["scenario"] and c.solver.label == r["solver"]
                and res.get("status") == SUCCESS and res.get("mean_speed_error_mps") is not None]
        data.append(vals if vals else [np.nan])
        labels.append(f"{r['scenario']}\n{r['solver']}")
    ax.boxplot(data, tick_labels=labels)
    ax.set_ylabel("mean speed error [m/s] (successful seeds)")
    ax.tick_params(axis="x", labelrotation=90, labelsize=7)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    path = out / "tracking_boxplot.png"
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    paths.append(str(path))

    if curves:
        fig, (ax_s, ax_e) = plt.subplots(1, 2, figsize=(11, 4))
        for fam, points in curves.items():
            it = [p["iterations"] for p in points]
            rate = np.array([p["success_rate"] for p in points])
            lo = np.maximum(rate - np.array([p["ci95_low"] for p in points]), 0.0)  # rounding
            hi = np.maximum(np.array([p["ci95_high"] for p in points]) - rate, 0.0)
            ax_s.errorbar(it, rate, yerr=[lo, hi], marker="o", capsize=3, label=fam)
            ax_e.plot(it, [p["speed_error_mps_median_of_scenarios"] or np.nan for p in points],
                      "o-", label=fam)
        for ax in (ax_s, ax_e):
            ax.set_xscale("log")
            ax.set_xlabel("PIPG iterations per tick")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend()
        ax_s.set_ylabel("success rate (pooled, Wilson 95 %)")
        ax_s.set_ylim(-0.05, 1.05)
        ax_e.set_ylabel("median speed error [m/s]")
        fig.tight_layout()
        path = out / "success_vs_iterations.png"
        save_figure(fig, path, dpi=110)
        plt.close(fig)
        paths.append(str(path))
    return paths


def write_scorecard(suite: Suite, cells: list[Cell], results: list[dict], out: Path,
                    figures: bool = True, missing: list[str] = (),
                    corrupted: dict[str, str] | None = None) -> dict[str, Any]:
    """Write scorecard.json, .csv, .md and the figures; return the JSON content. `corrupted`:
    cells found corrupted on resume (label -> what was wrong), re-run or, not run, missing."""
    from experiments.runs.provenance import provenance

    rows = score_rows(cells, results)
    curves = budget_curves(rows)
    prov = provenance(0)
    prov.pop("seed")
    paths = plot_figures(rows, cells, results, curves, out) if figures and rows else []
    card = {"suite": suite.as_dict(), "rows": rows, "budget_curves": curves,
            "cells": [{**r, "scenario": c.scenario.name, "solver": c.solver.label, "seed": c.seed,
                       "folder": str(c.relative_dir)} for c, r in zip(cells, results)],
            "missing_cells": list(missing),
            "corrupted_cells": [{"label": k, "reason": v} for k, v in (corrupted or {}).items()],
            "figures": [Path(p).name for p in paths],
            "provenance": prov}
    write_json_atomic(out / "scorecard.json", card)
    with atomic_path(out / "scorecard.csv") as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=ROW_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({**row, "failures": ";".join(f"{k}={v}" for k, v in row["failures"].items())})
    text = markdown(suite, rows, curves, paths, prov)
    if missing:
        text += (f"\n{len(missing)} cells of the suite are not in this scorecard (not run): "
                 + ", ".join(missing) + "\n")
    if corrupted:
        text += (f"\n{len(corrupted)} cells were found corrupted and "
                 + ("re-run" if not missing else "re-run or left out (see above)") + ": "
                 + "; ".join(f"{k} ({v})" for k, v in corrupted.items()) + "\n")
    write_text(out / "scorecard.md", text)
    return card
