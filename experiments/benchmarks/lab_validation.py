"""Does the convergence lab predict the closed loop? Each lab candidate walks every scenario of the
lab's sequences (whole scenario, its seed, no shadow reference), OSQP on the same chip-native QPs
beside it, and the lab's score is rank-correlated (Spearman) with the closed-loop speed error.

Closed-loop metric per candidate: the geometric mean over scenarios of its mean speed error over
OSQP's on the same scenario; a run that fell ranks below every run that did not (infinite ratio).
Walks are kept in out_dir/closed_loop/<candidate>/<sequence>/ with the settings they ran, and a
later validation with the same settings reuses them.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from experiments.benchmarks.convergence_lab import LabConfig, SequenceSpec, lab_score

SCORE_KEYS = ("force_error_n", "u0_error_n", "x1_error", "cost_gap_p50", "eq_residual",
              "velocity_pull")


def closed_loop_walk(spec: SequenceSpec, solver: str, settings: Any, directory: Path,
                     seed: int = 0) -> dict[str, Any]:
    """The walk summary's headline numbers of one run of the spec's scenario (whole duration),
    reused from `directory` when it ran with the same settings."""
    from experiments.runs.provenance import to_jsonable
    from experiments.runs.walk import run_walk
    from experiments.suites.scenario import walk_config
    from experiments.suites.suite import builtin_scenario

    key = json.dumps(to_jsonable({"solver": solver, "settings": settings, "seed": seed,
                                  "sequence": spec.name}), sort_keys=True)
    done = directory / "lab_walk.json"
    if done.is_file():
        cached = json.loads(done.read_text())
        if cached.get("key") == key:
            return cached["result"]
    walk = walk_config(builtin_scenario(spec.scenario), seed=seed, solver=solver,
                       solver_settings=settings, formulation="chip_native", output_dir=directory,
                       record=False, reference="none", name=f"lab-{spec.folder}")
    walk = replace(walk, mpc=replace(walk.mpc, horizon=spec.horizon,
                                     project_foot_velocities=not spec.foot_velocity_rows))
    s = run_walk(walk).summary
    result = {"fell": bool(s["fell"]), "fall_time_s": s.get("fall_time_s"),
              "mean_speed_error_mps": s["mean_speed_error_mps"],
              "mean_yaw_rate_error_radps": s["mean_yaw_rate_error_radps"],
              "solver_failures": s["solver_failures"],
              "faithful_to_loihi_ticks": s.get("faithful_to_loihi_ticks"), "ticks": s["ticks"]}
    from experiments.outputs import write_json

    write_json(done, {"key": key, "result": result})
    return result


def speed_error_ratio(run: dict[str, Any], osqp: dict[str, Any]) -> float:
    """The run's mean speed error over OSQP's (inf when it fell)."""
    if run["fell"]:
        return math.inf
    return run["mean_speed_error_mps"] / max(osqp["mean_speed_error_mps"], 1e-9)


def spearman(x: list[float], y: list[float]) -> float:
    """Spearman's rank correlation (average ranks for ties; inf ranks last)."""
    from scipy.stats import spearmanr

    return float(spearmanr(x, y).statistic)


def run_validation(config: LabConfig, lab_out: dict[str, Any], log: Any = print
                   ) -> dict[str, Any]:
    """Walk every candidate and OSQP on the lab's scenarios; write validation.json / .md."""
    from experiments.outputs import write_json, write_text
    from experiments.runs.provenance import provenance, to_jsonable
    from experiments.runs.solver_settings import osqp_settings

    root = Path(config.out_dir) / "closed_loop"
    specs = list(config.sequences)
    osqp = {s.name: closed_loop_walk(s, "osqp", osqp_settings(formulation="chip_native"),
                                     root / "osqp" / s.folder, config.seed) for s in specs}
    rows: dict[str, Any] = {}
    for candidate in config.candidates:
        settings = candidate.settings()
        walks = {s.name: closed_loop_walk(s, "neuro", settings, root / candidate.label / s.folder,
                                          config.seed) for s in specs}
        ratios = {name: speed_error_ratio(w, osqp[name]) for name, w in walks.items()}
        metric = float(math.exp(np.mean(np.log(list(ratios.values())))))
        rows[candidate.label] = {"walks": walks, "speed_error_ratio": ratios,
                                 "closed_loop": metric,
                                 "lab_score": lab_out["candidates"][candidate.label]["score"]}
        log(f"{candidate.label:>16}  lab {rows[candidate.label]['lab_score']:7.3f}  closed loop "
            f"{metric:7.3f}  " + " ".join(f"{n}:{r:.2f}" for n, r in ratios.items()))
    labels = list(rows)
    closed = [rows[k]["closed_loop"] for k in labels]
    per_key = {key: spearman([lab_score(lab_out["candidates"][k]["sequences"], key)
                              for k in labels], closed) for key in SCORE_KEYS}
    per_sequence = {s.name: spearman([lab_out["candidates"][k]["sequences"][s.name][
        "force_error_n"] for k in labels], [rows[k]["speed_error_ratio"][s.name] for k in labels])
        for s in specs}
    out = {"config": to_jsonable(config), "provenance": provenance(config.seed), "osqp": osqp,
           "candidates": rows, "spearman": {"score": per_key["force_error_n"], "by_score": per_key,
                                            "by_sequence_force_error": per_sequence}}
    write_json(Path(config.out_dir) / "validation.json", to_jsonable(out))
    write_text(Path(config.out_dir) / "validation.md", validation_table(out))
    return out


def validation_table(out: dict[str, Any]) -> str:
    """Markdown: lab score beside the closed-loop speed-error ratios, and the correlations."""
    names = list(out["osqp"])
    lines = ["| candidate | lab score [N] | closed loop (speed err / OSQP's, geo. mean) | "
             + " | ".join(names) + " |", "|---|---:|---:|" + "---:|" * len(names)]
    for label, r in sorted(out["candidates"].items(), key=lambda kv: kv[1]["lab_score"]):
        cells = ["fell" if math.isinf(r["speed_error_ratio"][n]) else
                 f"{r['speed_error_ratio'][n]:.2f}" for n in names]
        metric = "fell" if math.isinf(r["closed_loop"]) else f"{r['closed_loop']:.2f}"
        lines.append(f"| {label} | {r['lab_score']:.2f} | {metric} | " + " | ".join(cells) + " |")
    lines.append("| OSQP speed error [m/s] | | | " + " | ".join(
        f"{out['osqp'][n]['mean_speed_error_mps']:.3f}" for n in names) + " |")
    sp = out["spearman"]
    lines += ["", "Spearman rank correlation with the closed-loop metric, by lab score: "
              + ", ".join(f"{k} {v:.3f}" for k, v in sp["by_score"].items()),
              "", "Per sequence (force error vs that scenario's ratio): "
              + ", ".join(f"{k} {v:.3f}" for k, v in sp["by_sequence_force_error"].items())]
    return "\n".join(lines) + "\n"
