"""`run_compare(config)`: one scenario, once per solver (same seed, command, pushes), scored per
tick against a shadow reference; a combined summary (JSON + CSV), a printed table and plots.

Solver specs: "osqp", "neuro" (= "neuro-fixed", the Loihi 2 emulator), "neuro-float" (its float64
twin), "pipg" (textbook float PIPG), "clarabel" (interior point), "piqp" (interior point at the
loop's tolerances, docs/hard-qp-solvers.md), "riccati" and "kkt" (exact, chip-native QPs only).
The neuro and pipg solvers with inequality rows and bounds use labelled extensions that are not
on Intel's chip.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from experiments.benchmarks.energy_columns import cost_columns, projected_loihi, whole_tick_columns
from experiments.outputs import save_figure
from experiments.runs.walk import WalkConfig, run_walk

SOLVER_SPECS = ("osqp", "neuro", "neuro-fixed", "neuro-float", "pipg", "clarabel", "piqp",
                "riccati", "kkt")
CSV_COLUMNS = ("label", "solver", "formulation", "iterations_budget", "fell", "fall_time_s",
               "tick_path", "tick_host_ms", "tick_upload_kB", "tick_solve_ms", "tick_total_ms",
               "tick_energy_mj",
               "duration_s",
               "mean_speed_error_mps", "rms_speed_error_mps", "mean_yaw_rate_error_radps",
               "cost_gap_p50", "cost_gap_p95", "cost_gap_max", "violation_rel_p95",
               "friction_cone_violation_max_n", "solve_time_ms_p50", "solve_time_ms_p99",
               "solver_failures", "real_time_factor", "stance_slip_p95_mps",
               "faithful_to_loihi_ticks", "ticks", "loihi_projected_ms_per_tick",
               "tts_ms_p50", "ets_mj_p50", "edp_uJs_p50", "messages_per_tick_p50",
               "synops_per_tick_p50", "cost_basis")


@dataclass(frozen=True)
class SolverRun:
    """One solver of a comparison: the registry name, its settings and a label for outputs."""

    label: str
    solver: str
    settings: Any = None
    iterations_budget: int | None = None
    formulation: str | None = None  # None: the scenario's


def parse_solver_spec(spec: str, iterations: int | None = None,
                      formulation: str = "hard") -> SolverRun:
    """A solver spec from the command line (see module docstring) as a SolverRun; the emulator's
    default budget is its closed-loop budget for the formulation."""
    from experiments.runs.solver_settings import neuro_settings, osqp_settings, piqp_settings

    spec = spec.strip()
    if spec not in SOLVER_SPECS:
        raise ValueError(f"solver {spec!r} is not one of {', '.join(SOLVER_SPECS)}")
    if spec == "osqp":
        return SolverRun("osqp", "osqp", osqp_settings(formulation=formulation),
                         formulation=formulation)
    if spec == "piqp":
        return SolverRun("piqp", "piqp", piqp_settings(), formulation=formulation)
    if spec in ("clarabel", "riccati", "kkt"):
        return SolverRun(spec, spec, formulation=formulation)
    if spec == "pipg":
        settings = neuro_settings("pipg", iterations=iterations)
        return SolverRun("pipg", "pipg", settings, settings.iterations, formulation)
    precision = "float" if spec == "neuro-float" else "fixed"
    settings = neuro_settings("neuro", precision=precision, iterations=iterations,
                              formulation=formulation)
    return SolverRun(f"neuro-{precision}", "neuro", settings, settings.iterations, formulation)


@dataclass(frozen=True)
class CompareConfig:
    """The walk every solver runs (its solver fields replaced per run), the runs, the shadow
    reference and the output folder (one sub-folder per run, summary.json, summary.csv, plots)."""

    scenario: WalkConfig
    solvers: tuple[SolverRun, ...]
    reference: str = "piqp"
    output_dir: Path = Path("runs/compare")
    plots: bool = True


def _row(label: str, run: SolverRun, s: dict) -> dict[str, Any]:
    shadow = s.get("shadow", {})

    def stat(key, field):
        return shadow.get(key, {}).get(field)

    slip = s.get("stance_slip_speed_mps") or {}
    return {
        "label": label, "solver": s["solver"], "formulation": s.get("formulation"),
        "iterations_budget": run.iterations_budget,
        "fell": s["fell"], "fall_time_s": s["fall_time_s"], "duration_s": s["duration_s"],
        "mean_speed_error_mps": s["mean_speed_error_mps"],
        "rms_speed_error_mps": s["rms_speed_error_mps"],
        "mean_yaw_rate_error_radps": s["mean_yaw_rate_error_radps"],
        "cost_gap_p50": stat("cost/gap_rel", "p50"), "cost_gap_p95": stat("cost/gap_rel", "p95"),
        "cost_gap_max": stat("cost/gap_rel", "max"),
        "violation_rel_p95": stat("violation/relative", "p95"),
        "friction_cone_violation_max_n": stat("violation/friction_cone_n", "max"),
        "solve_time_ms_p50": s["solve_time_ms"]["p50"], "solve_time_ms_p99": s["solve_time_ms"]["p99"],
        "solver_failures": s["solver_failures"], "real_time_factor": s["real_time_factor"],
        "stance_slip_p95_mps": slip.get("p95"), "faithful_to_loihi_ticks":
            s.get("faithful_to_loihi_ticks"), "ticks": s.get("ticks"),
        "loihi_projected_ms_per_tick": (projected_loihi(s.get("network_size"), run.iterations_budget)
                                        or {}).get("time_per_tick_ms"),
        **cost_columns(s.get("cost_per_tick")),
        **whole_tick_columns(s.get("whole_tick")),
    }


def break_even(rows: list[dict], runs: list[dict]) -> list[dict[str, Any]]:
    """For every chip-path run and every CPU-path run (either formulation: a CPU on the hard QPs
    controls the same robot; its formulation is in the pair): the link bandwidth at which the
    chip's whole tick (p50 parts) equals the CPU's whole tick p50, and the ratios of their ticks
    and energies at the run's link (`neuro_solver.upload`)."""
    from neuro_solver.upload import break_even_bandwidth_bytes_per_s

    out = []
    ticks = {r["label"]: s.get("whole_tick") for r, s in zip(rows, runs)}
    for chip_row in rows:
        chip = ticks.get(chip_row["label"])
        if not chip or chip["path"] != "chip":
            continue
        sent = chip["upload_bytes"]["p50"] + chip["readout_bytes"]["p50"]
        for cpu_row in rows:
            cpu = ticks.get(cpu_row["label"])
            if not cpu or cpu["path"] != "cpu":
                continue
            bandwidth = break_even_bandwidth_bytes_per_s(
                cpu["total_s"]["p50"], chip["host_s"]["p50"], chip["solve_s"]["p50"], int(sent),
                chip["link"]["latency_s"])
            out.append({"chip": chip_row["label"], "cpu": cpu_row["label"],
                        "cpu_formulation": cpu_row["formulation"],
                        "break_even_bandwidth_MBps": bandwidth / 1e6,
                        "cpu_over_chip_tick": cpu["total_s"]["p50"] / chip["total_s"]["p50"],
                        "cpu_over_chip_energy": cpu["energy_j"]["p50"] / chip["energy_j"]["p50"],
                        "link": chip["link"]})
    return out


def format_break_even(pairs: list[dict[str, Any]]) -> str:
    """One line per chip / CPU pair of `break_even`."""
    if not pairs:
        return ""
    link = pairs[0]["link"]
    lines = [f"whole tick, chip (projected solve, measured host, modelled link: "
             f"{link['bandwidth_bytes_per_s'] / 1e6:.0f} MB/s, {1e6 * link['latency_s']:.0f} us, "
             f"ASSUMED) vs CPU (measured): break-even link bandwidth and ratios at that link"]
    for p in pairs:
        bw = p["break_even_bandwidth_MBps"]
        bw_text = "never (the rest of the chip's tick is already slower)" if not np.isfinite(bw) \
            else f"{bw:.1f} MB/s"
        lines.append(f"  {p['chip']} vs {p['cpu']}: break-even {bw_text}; CPU/chip tick "
                     f"{p['cpu_over_chip_tick']:.2f}x, energy {p['cpu_over_chip_energy']:.2f}x")
    return "\n".join(lines)


def run_compare(config: CompareConfig) -> dict[str, Any]:
    """Run every solver on the scenario; write and return the combined summary.

    The combined summary.json and summary.csv are written on every exit path (with the runs
    done so far and `status`: "finished", or the status of the run that ended it early).
    """
    import io

    from experiments.benchmarks.energy_columns import CostModels
    from experiments.exceptions import ConfigError
    from experiments.outputs import prepare_output_dir, write_json, write_text
    from experiments.runs.provenance import provenance, to_jsonable
    from experiments.signals import signals_deferred
    from sim.metrics import EXTRAS_PREFIX, tracking_series

    out = prepare_output_dir(config.output_dir, option="output folder")
    runs, rows, series = [], [], {}
    labels = [run.label for run in config.solvers]
    duplicates = sorted({x for x in labels if labels.count(x) > 1})
    if duplicates:
        raise ConfigError(f"--solvers: each run needs its own label and folder; repeated: "
                          f"{', '.join(duplicates)}")
    models = CostModels.default()
    status = "running"
    try:
        for run in config.solvers:
            mpc = (config.scenario.mpc if run.formulation is None
                   else replace(config.scenario.mpc, formulation=run.formulation))
            walk_cfg = replace(config.scenario, mpc=mpc, solver=run.solver,
                               solver_settings=run.settings, output_dir=out / run.label,
                               name=f"compare-{run.label}", reference=config.reference)
            try:
                result = run_walk(walk_cfg, cost_models=models)
            except BaseException:
                partial = out / run.label / "summary.json"
                if partial.is_file():  # the run wrote its summary before it ended the comparison
                    summary = json.loads(partial.read_text())
                    runs.append({**summary, "label": run.label,
                                 "iterations_budget": run.iterations_budget})
                    status = summary.get("status", "exception")
                raise
            summary = dict(result.summary)
            summary["label"] = run.label
            summary["iterations_budget"] = run.iterations_budget
            runs.append(summary)
            rows.append(_row(run.label, run, summary))
            ticks = result.outcome.series
            window = max(1, int(round(walk_cfg.mpc.gait.period_s * walk_cfg.loop.mpc_rate_hz)))
            ts = tracking_series(ticks, window)
            series[run.label] = {
                "time_s": ts.get("time_s", np.zeros(0)),
                "speed_error_mps": ts.get("speed_error_avg_mps", np.zeros(0)),
                "cost_gap_rel": ticks.column(EXTRAS_PREFIX + "cost/gap_rel"),
                "fall_time_s": summary["fall_time_s"],
            }
        status = "finished"
    finally:
        if status == "running":
            status = "ended early"
        with signals_deferred():
            combined = {"status": status, "runs": runs, "table": rows,
                        "break_even": break_even(rows, runs),
                        "reference": config.reference,
                        "scenario": to_jsonable(config.scenario),
                        "provenance": provenance(config.scenario.loop.seed)}
            write_json(out / "summary.json", to_jsonable(combined))
            text = io.StringIO(newline="")
            writer = csv.DictWriter(text, fieldnames=CSV_COLUMNS)
            writer.writeheader()
            for row in rows:
                writer.writerow(to_jsonable(row))
            write_text(out / "summary.csv", text.getvalue())
    if config.plots:
        combined["plots"] = [str(p) for p in plot_comparison(series, out)]
    return combined


def plot_comparison(series: dict[str, dict], out: Path) -> list[Path]:
    """Cost gap and tracking error over time, all solvers on shared axes (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_gap, ax_err) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for label, s in series.items():
        line, = ax_gap.plot(s["time_s"], np.abs(s["cost_gap_rel"]), label=label, lw=1)
        ax_err.plot(s["time_s"], s["speed_error_mps"], label=label, lw=1, color=line.get_color())
        if s["fall_time_s"] is not None:
            for ax in (ax_gap, ax_err):
                ax.axvline(s["fall_time_s"], color=line.get_color(), ls="--", lw=0.8)
    ax_gap.set_yscale("log")
    ax_gap.set_ylabel("|cost gap| (J - J*)/J*\n(tracking cost)")
    ax_gap.axhline(0.08, color="grey", lw=0.8, ls=":", label="8 %")
    ax_gap.legend(loc="upper right")
    ax_gap.grid(True, which="both", alpha=0.3)
    ax_err.set_ylabel("speed error [m/s]\n(1-gait-period average)")
    ax_err.set_xlabel("simulated time [s]")
    ax_err.grid(True, alpha=0.3)
    fig.suptitle("closed-loop comparison (dashed: fall)")
    fig.tight_layout()
    path = out / "comparison.png"
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return [path]


def plot_sweep(rows: list[dict], out: Path) -> Path:
    """Time walked, tracking error, cost gap and projected Loihi 2 time per tick against the
    emulator's iteration budget, one line per formulation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(17, 4))
    formulations = list(dict.fromkeys(r.get("formulation") or "hard" for r in rows))
    for i, form in enumerate(formulations):
        rs = sorted((r for r in rows if (r.get("formulation") or "hard") == form),
                    key=lambda r: r["iterations_budget"])
        budgets = [r["iterations_budget"] for r in rs]
        width = 0.8 / len(formulations)
        pos = np.arange(len(budgets)) + (i - (len(formulations) - 1) / 2) * width
        axes[0].bar(pos, [r["duration_s"] for r in rs], width=width, label=form,
                    edgecolor=["tab:red" if r["fell"] else "none" for r in rs], linewidth=2)
        axes[0].set_xticks(np.arange(len(budgets)), [str(b) for b in budgets])
        axes[1].plot(budgets, [r["mean_speed_error_mps"] for r in rs], "o-", label=form)
        axes[2].plot(budgets, [abs(r["cost_gap_p50"] or np.nan) for r in rs], "o-",
                     label=f"{form} p50")
        axes[3].plot(budgets, [r.get("loihi_projected_ms_per_tick") or np.nan for r in rs], "o-",
                     label=form)
    axes[0].set_title("time walked [s] (red edge: fell)")
    axes[0].set_xlabel("PIPG iterations per tick")
    axes[0].legend()
    axes[1].set_title("mean speed error [m/s]")
    axes[1].set_yscale("log")
    axes[2].set_title("|cost gap| p50")
    axes[2].set_yscale("log")
    axes[3].set_title("Loihi 2 time per tick [ms]\n(PROJECTION, neuro_solver/time_model.py)")
    for ax in axes[1:]:
        ax.set_xscale("log")
        ax.set_xlabel("PIPG iterations per tick")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path = out / "iteration_sweep.png"
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def format_table(rows: list[dict]) -> str:
    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v)

    head = (f"{'run':<30}{'fell':>6}{'walked':>8}{'speed err':>10}{'yaw err':>9}"
            f"{'gap p50':>10}{'gap p95':>10}{'gap max':>10}{'viol p95':>10}{'solve p50':>10}{'p99':>9}"
            f"{'loihi*':>9}{'ETS':>10}{'EDP':>11}{'host':>8}{'upload':>9}{'tick':>9}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['label']:<30}{str(r['fell']):>6}{f(r['duration_s'], '{:.1f}s'):>8}"
            f"{f(r['mean_speed_error_mps'], '{:.3f}'):>10}{f(r['mean_yaw_rate_error_radps'], '{:.3f}'):>9}"
            f"{f(r['cost_gap_p50'], '{:.2e}'):>10}{f(r['cost_gap_p95'], '{:.2e}'):>10}"
            f"{f(r['cost_gap_max'], '{:.2e}'):>10}{f(r['violation_rel_p95'], '{:.1e}'):>10}"
            f"{f(r['solve_time_ms_p50'], '{:.1f}ms'):>10}{f(r['solve_time_ms_p99'], '{:.1f}ms'):>9}"
            f"{f(r.get('loihi_projected_ms_per_tick'), '{:.2f}ms'):>9}"
            f"{f(r.get('ets_mj_p50'), '{:.3f}mJ'):>10}{f(r.get('edp_uJs_p50'), '{:.2f}uJs'):>11}"
            f"{f(r.get('tick_host_ms'), '{:.1f}ms'):>8}{f(r.get('tick_upload_kB'), '{:.1f}kB'):>9}"
            f"{f(r.get('tick_total_ms'), '{:.1f}ms'):>9}")
    return "\n".join(lines)
