"""The product's question per horizon: the default trot at N in {25, 50, 100, 175}, each horizon a
`quadmpc compare` of PIQP (their CPU best) and OSQP on the hard QPs, OSQP ('as in the paper') and
the exact riccati (the CPU's best) on the chip-native QPs, and the Loihi 2 emulator on the
chip-native QPs.

Per horizon: tracking, each path's solve and whole tick (`energy_columns.whole_tick`), the
break-even link bandwidth of the chip against each CPU path, and the paper's per-solve ratios
(energy, EDP) of the chip against OSQP and against riccati. The chip's solve and energy are a
PROJECTION (neuro_solver.time_model, energy_model); its host work is measured here; its link and
the CPU's power are labelled assumptions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

HORIZONS = (25, 50, 100, 175)
RUNS = ("piqp@hard", "osqp@hard", "osqp@chip_native", "riccati@chip_native", "neuro@chip_native")
PAPER_RATIOS = {"energy": 200.0, "edp": 520.0}  # the paper's headline against OSQP, largest N


def run_horizons(horizons: tuple[int, ...], duration_s: float, out_dir: Path,
                 iterations: int | None = None) -> dict[str, Any]:
    """One comparison per horizon (the runs of `RUNS`, no recording, no shadow reference)."""
    from dataclasses import replace

    from experiments.runs.compare import CompareConfig, parse_solver_spec, run_compare
    from experiments.runs.provenance import provenance
    from experiments.runs.walk import WalkConfig
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig

    rows = []
    for n in horizons:
        runs = []
        for spec in RUNS:
            name, _, form = spec.partition("@")
            run = parse_solver_spec(name, iterations if name == "neuro" else None, form)
            runs.append(replace(run, label=f"{run.label}@{form}"))
        scenario = WalkConfig(mpc=MpcConfig(horizon=n), loop=LoopConfig(duration_s=duration_s),
                              record=False, progress=False)
        combined = run_compare(CompareConfig(scenario=scenario, solvers=tuple(runs),
                                             reference="none", output_dir=out_dir / f"N{n}",
                                             plots=False))
        rows.append({"horizon": n, "table": combined["table"],
                     "break_even": combined["break_even"],
                     "paper_ratios": paper_ratios(combined["table"])})
    return {"benchmark": "horizons", "duration_s": duration_s, "horizons": list(horizons),
            "rows": rows, "provenance": provenance(0)}


def paper_ratios(table: list[dict]) -> dict[str, Any]:
    """The chip's per-solve energy and EDP advantage (p50s) over each CPU run on the chip-native
    QPs, beside the paper's headline against OSQP."""
    chip = next((r for r in table if r["solver"] == "neuro"), None)
    out: dict[str, Any] = {"paper": PAPER_RATIOS}
    if chip is None or not chip.get("ets_mj_p50"):
        return out
    for r in table:
        if r["solver"] in ("osqp", "riccati") and r["formulation"] == "chip_native":
            out[r["label"]] = {"energy": r["ets_mj_p50"] / chip["ets_mj_p50"],
                               "edp": r["edp_uJs_p50"] / chip["edp_uJs_p50"],
                               "time": r["tts_ms_p50"] / chip["tts_ms_p50"]}
    return out


def format_horizons(report: dict[str, Any]) -> str:
    def f(v: Any, fmt: str) -> str:
        return "-" if v is None else fmt.format(v)

    lines = [f"the default trot ({report['duration_s']} s) per horizon: tracking, solve and whole "
             "tick p50 (the chip's solve and energy PROJECTED, its link ASSUMED; CPU measured)",
             f"{'N':>4} {'run':<26} {'speed err':>9} {'solve p50/p99 ms':>17} {'host ms':>8} "
             f"{'upload kB':>9} {'tick ms':>8} {'tick mJ':>8} {'solve mJ':>9}"]
    for row in report["rows"]:
        for r in row["table"]:
            lines.append(
                f"{row['horizon']:>4} {r['label']:<26} {f(r['mean_speed_error_mps'], '{:.4f}'):>9} "
                f"{f(r['tts_ms_p50'], '{:.2f}'):>8}/"
                f"{'proj.' if r['solver'] == 'neuro' else f(r['solve_time_ms_p99'], '{:.2f}'):<8} "
                f"{f(r['tick_host_ms'], '{:.2f}'):>8} {f(r['tick_upload_kB'], '{:.1f}'):>9} "
                f"{f(r['tick_total_ms'], '{:.2f}'):>8} {f(r['tick_energy_mj'], '{:.3f}'):>8} "
                f"{f(r['ets_mj_p50'], '{:.3f}'):>9}")
        for pair in row["break_even"]:
            bw = pair["break_even_bandwidth_MBps"]
            lines.append(f"{'':>4} break-even vs {pair['cpu']}: "
                         f"{'never' if bw == float('inf') else f'{bw:.1f} MB/s'}; CPU/chip whole "
                         f"tick {pair['cpu_over_chip_tick']:.2f}x, energy "
                         f"{pair['cpu_over_chip_energy']:.2f}x")
        for label, ratio in row["paper_ratios"].items():
            if label != "paper":
                lines.append(f"{'':>4} per solve, {label} / chip: energy {ratio['energy']:.1f}x, "
                             f"EDP {ratio['edp']:.1f}x, time {ratio['time']:.2f}x (paper vs OSQP: "
                             f"{PAPER_RATIOS['energy']:.0f}x, {PAPER_RATIOS['edp']:.0f}x)")
    return "\n".join(lines)
