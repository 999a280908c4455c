"""Figures (a)-(e) and report.md of `quadmpc bench qp`, drawn only from results.json's content;
`figure_data` returns the numbers each figure plots (docs/bench-qp.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from experiments.outputs import save_figure

PRECISIONS = ("fixed", "float")
TIME_SERIES = {  # label -> (path into a case row, how it is timed)
    "OSQP cold (setup + solve)": ("osqp", "cold"),
    "OSQP warm (update + solve)": ("osqp", "warm"),
    "OSQP to 8 % (setup + solve)": ("osqp", "to_8_percent"),
    "Clarabel": ("clarabel", None),
    "emulator fixed, CPU wall (full budget)": ("emulator", "fixed"),
    "emulator float, CPU wall (full budget)": ("emulator", "float"),
    "Loihi 2 PROJECTED, to 8 %": ("loihi", "fixed"),
}


def _case_time(row: dict[str, Any], where: tuple[str, str | None]) -> float | None:
    top, sub = where
    if top == "clarabel":
        return row["clarabel"]["time_s"]
    if top == "osqp":
        r = row["osqp"][sub]
        return None if r is None else r["time_s"]
    if top == "emulator":
        return row["emulator"][sub]["wall_time_s"]
    return row["emulator"][sub]["projected_loihi_time_to_8_percent_s"]


def _mean_std(traces: list[list[float]]) -> tuple[list[float], list[float]]:
    length = min(len(t) for t in traces)
    arr = np.array([t[:length] for t in traces], dtype=float)
    return arr.mean(axis=0).tolist(), arr.std(axis=0).tolist()


def figure_data(results: dict[str, Any]) -> dict[str, Any]:
    """The plotted numbers of every figure, keyed a..e (see the module docstring)."""
    cases = results["cases"]
    groups = list(results["groups"])
    data: dict[str, Any] = {"a": {}, "b": {}, "c": {}, "d": {}, "e": {}}
    for g in groups:
        rows = [r for r in cases if r["group"] == g]
        for key, metric in (("a", "normalised_cost"), ("b", "relative_violation")):
            data[key][g] = {p: dict(zip(("mean", "std"), _mean_std(
                [r["emulator"][p]["trace"][metric] for r in rows]))) for p in PRECISIONS}
        agg = results["groups"][g]["iterations_to_8_percent"]
        data["c"][g] = {p: {"mean": agg[p]["mean"], "std": agg[p]["std"],
                            "reached": agg[p]["count"], "of": agg[p]["of"]} for p in PRECISIONS}
    data["c"]["paper"] = results["paper"]["iterations_to_8_percent"]
    for label, where in TIME_SERIES.items():
        pts = [(r["n_variables"], _case_time(r, where)) for r in cases]
        pts = [(n, t) for n, t in pts if t is not None]
        data["d"][label] = {"n_variables": [n for n, _ in pts], "time_s": [t for _, t in pts]}
    from neuro_solver.network import paper_network_size

    for g in groups:
        a = results["groups"][g]
        entry = {"n_variables": a["n_variables"], "neurons": a["network"]["neurons"],
                 "synapses": a["network"]["synapses"], "horizon": a["horizon"]}
        if a["horizon"] is not None:
            entry["paper_neurons"], entry["paper_synapses"] = paper_network_size(a["horizon"])
        data["e"][g] = entry
    return data


def make_figures(results: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write fig_a_cost.png ... fig_e_network.png into out_dir; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = figure_data(results)
    out_dir = Path(out_dir)
    paths = []
    note = " (external QPs)" if results["source"] == "external" else " (our MPC QPs)"

    for key, ylabel, fname, log in (("a", "tracking cost / OSQP-optimal  [(J+c)/(J*+c)]",
                                     "fig_a_cost.png", False),
                                    ("b", "relative constraint violation", "fig_b_violation.png",
                                     True)):
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        for ax, p in zip(axes, PRECISIONS):
            for g, by_p in data[key].items():
                m, s = np.array(by_p[p]["mean"]), np.array(by_p[p]["std"])
                it = np.arange(1, len(m) + 1)
                ax.plot(it, m, label=g)
                lo = np.maximum(m - s, 1e-12) if log else m - s
                ax.fill_between(it, lo, m + s, alpha=0.2)
            if key == "a":
                ax.axhline(1.0, color="k", lw=0.8)
                ax.axhspan(1 - 0.08, 1 + 0.08, color="g", alpha=0.08, label="within 8 %")
                ax.set_ylim(0.0, 2.0)
            else:
                ax.set_yscale("log")
                ax.axhline(1e-2, color="k", lw=0.8, ls="--", label="feasibility bound 1e-2")
            ax.set_title(f"emulator, {p} precision{note}")
            ax.set_xlabel("PIPG iteration")
        axes[0].set_ylabel(ylabel)
        axes[1].legend(fontsize=7)
        fig.tight_layout()
        paths.append(out_dir / fname)
        save_figure(fig, paths[-1], dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    groups = [g for g in data["c"] if g != "paper"]
    xs = np.arange(len(groups))
    for offset, p in ((-0.15, "fixed"), (0.15, "float")):
        means = [np.nan if data["c"][g][p]["mean"] is None else data["c"][g][p]["mean"]
                 for g in groups]
        stds = [0.0 if data["c"][g][p]["std"] is None else data["c"][g][p]["std"] for g in groups]
        ax.errorbar(xs + offset, means, yerr=stds, fmt="o", capsize=3, label=f"emulator {p}")
    ax.axhline(data["c"]["paper"], color="r", ls="--", label="paper (Loihi 2): ~55")
    ax.set_xticks(xs, groups)
    ax.set_ylabel("iterations to <= 8 % gap and residual <= 1e-2")
    ax.set_title("iterations to 8 % (mean +- 1 std over QPs that reach it)" + note, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / "fig_c_iterations_to_8pct.png")
    save_figure(fig, paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, series in data["d"].items():
        if series["n_variables"]:
            ax.scatter(series["n_variables"], series["time_s"], s=12, label=label,
                       marker="x" if "PROJECTED" in label else "o")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("variables")
    ax.set_ylabel("time to solution [s]")
    ax.set_title("time to solution (Loihi 2 = projection from published figures)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out_dir / "fig_d_time_to_solution.png")
    save_figure(fig, paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    entries = sorted(data["e"].values(), key=lambda e: e["n_variables"])
    x = [e["horizon"] if e["horizon"] is not None else e["n_variables"] for e in entries]
    ax.plot(x, [e["neurons"] for e in entries], "o-", label="neurons (our network)")
    ax.plot(x, [e["synapses"] for e in entries], "s-", label="synapses (our network, stored)")
    paper = [e for e in entries if "paper_neurons" in e]
    if paper:
        ax.plot([e["horizon"] for e in paper], [e["paper_neurons"] for e in paper], "o--",
                label="neurons (paper formula)")
        ax.plot([e["horizon"] for e in paper], [e["paper_synapses"] for e in paper], "s--",
                label="synapses (paper formula)")
    ax.set_yscale("log")
    ax.set_xlabel("horizon N" if all(e["horizon"] is not None for e in entries) else "N or n")
    ax.set_title("network size", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / "fig_e_network.png")
    save_figure(fig, paths[-1], dpi=110)
    plt.close(fig)
    return paths


def _fmt(v: float | None, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if v is None else f"{scale * v:.{digits}f}"


# The paper's energy claims (as quoted in docs/loihi2-fixed-point.md section 8 and the issue; the
# paper body was not available to check them): over 200x less energy than OSQP on a laptop CPU,
# and an EDP advantage of up to 520x at the largest problem size.
PAPER_ENERGY_RATIO = 200.0
PAPER_EDP_RATIO_LARGEST = 520.0
# CPU powers the calibration table is shown at (experiments.benchmarks.cpu_energy.CPU_POWERS):
# energy scales linearly with the power, so the ratios do too.
CALIBRATION_CPU_POWERS = ("xeon-core", "laptop-package-15w", "laptop-package-28w",
                          "desktop-package")


def energy_calibration_lines(results: dict[str, Any]) -> list[str]:
    """The energy model's inputs and outputs per group, against the paper's stated ratios."""
    from experiments.benchmarks.cpu_energy import CPU_POWERS

    cpu = results.get("cpu_power")
    if not cpu:
        return []
    base_w = cpu["watts"]
    e = results.get("energy_model", {})
    lines = ["", "## Energy per solve: calibration against the paper (PROJECTION)", "",
             (f"Loihi 2: {e.get('label', '')}; parameters in results.json `energy_model` with "
              f"their sources. CPU: {cpu['label']} ({base_w:g} W; {cpu['source']}); OSQP's "
              "energy = its measured solve time (setup + solve, cold, at the smallest budget "
              "meeting the 8 % criterion) x that power. Loihi 2: the emulator's iterations to 8 %, "
              "or its whole budget where it does not reach 8 % (column 'Loihi basis'). Ratios "
              "are CPU / Loihi 2, medians over "
              "the group's QPs; other CPU powers scale them linearly. The paper states > "
              f"{PAPER_ENERGY_RATIO:.0f}x energy against a laptop CPU and up to "
              f"{PAPER_EDP_RATIO_LARGEST:.0f}x EDP at its largest size."), "",
             ("| group | Loihi basis | Loihi TTS [ms] | Loihi ETS [uJ] (static / synops / "
              "neurons / packets) | OSQP TTS [ms] | OSQP ETS [uJ] | energy ratio | EDP ratio | "
              + " | ".join(f"energy / EDP ratio at {CPU_POWERS[n].watts:g} W"
                           for n in CALIBRATION_CPU_POWERS) + " |"),
             "|" + "---|" * (8 + len(CALIBRATION_CPU_POWERS))]
    by_group: dict[str, list[dict]] = {}
    for r in results["cases"]:
        by_group.setdefault(r["group"], []).append(r)
    for g, rs in by_group.items():
        # the emulator's energy to 8 %; where it never gets there, its full budget (marked)
        fixed = [r["emulator"]["fixed"] for r in rs]
        reached = [f["projected_loihi_energy_to_8_percent"] for f in fixed]
        basis = "to 8 %" if all(reached) else (
            f"full budget, {sum(map(bool, reached))}/{len(rs)} reach 8 %")
        chips = reached if all(reached) else [f["projected_loihi_energy_full_budget"]
                                              for f in fixed]
        pairs = [(chip, r["osqp"]["to_8_percent"]) for chip, r in zip(chips, rs)]
        pairs = [(chip, cpu_run["cpu_cost"]) for chip, cpu_run in pairs if chip and cpu_run]
        if not pairs:
            lines.append(f"| {g} | - | - | - | - | - | - | - |"
                         + " - |" * len(CALIBRATION_CPU_POWERS))
            continue

        def med(values: list[float]) -> float:
            return float(np.median(values))

        parts = {k: med([c["energy"][k] for c, _ in pairs])
                 for k in ("static_j", "synops_j", "neurons_active_j", "neurons_inactive_j",
                           "messages_j")}
        e_ratio = med([o["ets_j"] / c["ets_j"] for c, o in pairs])
        edp_ratio = med([o["edp_js"] / c["edp_js"] for c, o in pairs])
        scaled = " | ".join(f"{e_ratio * CPU_POWERS[n].watts / base_w:.0f}x / "
                            f"{edp_ratio * CPU_POWERS[n].watts / base_w:.0f}x"
                            for n in CALIBRATION_CPU_POWERS)
        lines.append(
            f"| {g} | {basis} | {med([c['tts_s'] for c, _ in pairs]) * 1e3:.3f} | "
            f"{med([c['ets_j'] for c, _ in pairs]) * 1e6:.1f} ({parts['static_j'] * 1e6:.1f} / "
            f"{parts['synops_j'] * 1e6:.1f} / "
            f"{(parts['neurons_active_j'] + parts['neurons_inactive_j']) * 1e6:.1f} / "
            f"{parts['messages_j'] * 1e6:.1f}) | {med([o['tts_s'] for _, o in pairs]) * 1e3:.2f} | "
            f"{med([o['ets_j'] for _, o in pairs]) * 1e6:.0f} | {e_ratio:.0f}x | "
            f"{edp_ratio:.0f}x | {scaled} |")
    return lines


def write_report(results: dict[str, Any], path: Path) -> None:
    """report.md: data set, iterations to 8 % vs the paper, times, network, time model, caveats."""
    groups = results["groups"]
    lines = ["# QP benchmark: the Loihi 2 emulator vs OSQP on "
             + ("external QPs" if results["source"] == "external" else "our closed-loop MPC QPs"),
             "", (f"Benchmark wall time (captures included, start-up excluded): "
             f"{results['wall_time_s']:.0f} s. Criterion (the paper's 8 %, "
             "experiments/benchmarks/paper_criterion.py): QP objective gap "
             f"|J - J*|/|J*| <= {results['criterion']['gap']} and relative primal residual "
             f"<= {results['criterion']['relative_violation']}; J* from a tight polished OSQP "
             "(Clarabel cross-check in results.json). Emulator: zero start, "
             f"{results['config']['iterations']} iterations, host scale s = "
             f"{results['config']['scale_exponent']}, automatic step sizes."), "",
             "## Iterations to 8 % (paper, Loihi 2 on its ANYmal QPs: ~55)", "",
             ("First iteration meeting the criterion, mean ± std over the QPs that reach it "
             "(reached/total); 'settled': from then on for the rest of the budget; 'tracking': "
             "the gap on the tracking cost (J - J*)/(J* + c) instead of the QP objective (on QPs "
             "whose objective drops a large constant, the hard ones, the paper's gap passes "
             "almost at once)."), "",
             ("| group | variables | eq rows | ineq rows | fixed | float | fixed settled | "
             "float settled | fixed tracking | float tracking | OSQP cold budget "
             "to 8 % (median) | final eq violation ‖Az-b‖/‖b‖ fixed / float (median) |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    by_group = {}
    for r in results["cases"]:
        by_group.setdefault(r["group"], r)
    for g, a in groups.items():
        r0 = by_group[g]
        cells = []
        for key in ("iterations_to_8_percent", "iterations_to_8_percent_settled",
                    "iterations_to_8_percent_tracking"):
            for p in ("fixed", "float"):
                st = a[key][p]
                cells.append(f"never (0/{st['of']})" if st["mean"] is None else
                             f"{st['mean']:.0f} ± {st['std']:.0f} ({st['count']}/{st['of']})")
        viol = a["final_eq_violation_rel_2norm"]
        lines.append(f"| {g} | {a['n_variables']} | {r0['n_eq']} | {r0['n_ineq']} | "
                     + " | ".join(cells)
                     + f" | {_fmt(a['osqp_iterations_to_8_percent']['median'], 1, 0)} | "
                     f"{_fmt(viol['fixed']['median'], 1, 3)} / {_fmt(viol['float']['median'], 1, 3)} |")
    lines += ["", "## Time to solution, medians [ms] (Loihi 2 column: PROJECTION)", "",
              ("| group | OSQP cold | OSQP warm | OSQP to 8 % | Clarabel | emulator fixed CPU "
              "(full / to 8 %) | emulator float CPU (full / to 8 %) | Loihi 2 projected to 8 % |"),
              "|---|---|---|---|---|---|---|---|"]
    for g, a in groups.items():
        t = {k: v["median"] for k, v in a["time_s"].items()}
        lines.append(
            f"| {g} | {_fmt(t['osqp_cold'], 1e3)} | {_fmt(t['osqp_warm'], 1e3)} | "
            f"{_fmt(t['osqp_to_8_percent'], 1e3)} | {_fmt(t['clarabel'], 1e3)} | "
            f"{_fmt(t['emulator_fixed_cpu_full_budget'], 1e3)} / "
            f"{_fmt(t['emulator_fixed_cpu_to_8_percent'], 1e3)} | "
            f"{_fmt(t['emulator_float_cpu_full_budget'], 1e3)} / "
            f"{_fmt(t['emulator_float_cpu_to_8_percent'], 1e3)} | "
            f"{_fmt(t['loihi_projected_to_8_percent'], 1e3, 3)} |")
    lines += energy_calibration_lines(results)
    data = figure_data(results)
    lines += ["", "## Network size (ours, stored synapses) vs the paper's formulas", "",
              "| group | neurons | synapses | paper neurons | paper synapses |", "|---|---|---|---|---|"]
    for g, e in data["e"].items():
        lines.append(f"| {g} | {e['neurons']} | {e['synapses']} | {e.get('paper_neurons', '-')} "
                     f"| {e.get('paper_synapses', '-')} |")
    tm = results["time_model"]
    lines += ["", "## Loihi 2 time model (a projection, neuro_solver/time_model.py)", "",
              (f"t_step = {tm['t_sync_s'] * 1e6:.3g} us + {tm['s_per_unit'] * 1e9:.3g} ns x "
              "(neurons + synapses) / cores, fitted on three published figures (core counts of "
              "the N = 100 sweep assumed: see the module). Projected runs use the per-core load "
              "of the paper's fastest configuration (at most 128 cores)."), "",
              "| calibration point | published [us/step] | projected [us/step] | error |",
              "|---|---|---|---|"]
    for c in tm["calibration"]:
        lines.append(f"| {c['label']} | {c['published_s'] * 1e6:.2f} | "
                     f"{c['projected_s'] * 1e6:.2f} | {100 * c['relative_error']:+.1f} % |")
    lines += ["", "## Where these QPs differ from the paper's", "",
              ("- Inequality rows (friction pyramid) and variable bounds (force limits, swing feet "
              "f = 0, joint ranges and velocities) are EXTENSIONS of the emulator (ReLU "
              "constraint neurons, clipped variable neurons), not on Intel's chip; the paper's "
              "QPs are equality-only. Our equality rows also include foot-velocity rows "
              "(12 per stage)."),
              ("- Our cost weights (OCS2's ANYmal C values, per second of horizon), our centroidal "
              "model and discretisation (dt = 0.02 s, second order) and our closed-loop states; "
              "J omits the constant of the tracking cost, as the paper's QP objective does."),
              "- Horizons and selection: " + ", ".join(groups) + "; QPs chosen across the spread "
              "of the plan-change proxy (see experiments/benchmarks/qp.py), not the paper's 10 per "
              "horizon from its own data.",
              ("- The emulator stands in for the chip (bit-exact on the published tutorial run); "
              "its CPU wall time is not a chip time. Loihi 2 times are projections only."), ""]
    Path(path).write_text("\n".join(lines))
