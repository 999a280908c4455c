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
from pathlib import Path
from typing import Any

from experiments.benchmarks.convergence_lab import LabConfig, SequenceSpec, lab_score
from experiments.benchmarks.lab_metrics import geometric_mean, speed_error_ratio

SCORE_KEYS = ("force_error_n", "u0_error_n", "x1_error", "cost_gap_p50", "eq_residual",
              "velocity_pull")


def closed_loop_walk(spec: SequenceSpec, solver: str, settings: Any, directory: Path,
                     seed: int = 0) -> dict[str, Any]:
    """The walk summary's headline numbers of one run of the spec's scenario (whole duration),
    reused from `directory` when it ran with the same settings."""
    from experiments.runs.provenance import to_jsonable
    from experiments.runs.walk import run_walk

    key = json.dumps(to_jsonable({"solver": solver, "settings": settings, "seed": seed,
                                  "sequence": spec.name}), sort_keys=True)
    done = directory / "lab_walk.json"
    if done.is_file():
        cached = json.loads(done.read_text())
        if cached.get("key") == key:
            return cached["result"]
    s = run_walk(spec.walk_config(solver, settings, directory, seed)).summary
    result = {"fell": bool(s["fell"]), "fall_time_s": s.get("fall_time_s"),
              "mean_speed_error_mps": s["mean_speed_error_mps"],
              "mean_yaw_rate_error_radps": s["mean_yaw_rate_error_radps"],
              "solver_failures": s["solver_failures"],
              "faithful_to_loihi_ticks": s.get("faithful_to_loihi_ticks"), "ticks": s["ticks"]}
    from experiments.outputs import write_json

    write_json(done, {"key": key, "result": result})
    return result


def spearman(x: list[float], y: list[float]) -> float:
    """Spearman's rank correlation (average ranks for ties; inf ranks last)."""
    from scipy.stats import spearmanr

    return float(spearmanr(x, y).statistic)


def rank_correlations(lab_out: dict[str, Any], closed_loop: dict[str, float],
                      ratios: dict[str, dict[str, float]]) -> dict[str, Any]:
    """Spearman of each lab score (and the closed-loop segment score when the lab ran it) with
    the closed-loop metric, over the candidates in `closed_loop`; per sequence, the force error's
    and the segment's against that scenario's closed-loop ratio."""
    labels = list(closed_loop)
    closed = [closed_loop[k] for k in labels]
    candidates = lab_out["candidates"]
    by_score = {key: spearman([lab_score(candidates[k]["sequences"], key) for k in labels], closed)
                for key in SCORE_KEYS}
    names = [n for n in ratios[labels[0]] if n in candidates[labels[0]]["sequences"]]
    out: dict[str, Any] = {"score": by_score["force_error_n"], "by_score": by_score,
                           "candidates": len(labels), "by_sequence_force_error": {
                               n: spearman([candidates[k]["sequences"][n]["force_error_n"]
                                            for k in labels], [ratios[k][n] for k in labels])
                               for n in names}}
    segments = lab_out.get("segments")
    if segments:
        seg = segments["candidates"]
        by_score["segment"] = spearman([seg[k]["score"] for k in labels], closed)
        out["by_sequence_segment"] = {n: spearman([seg[k]["ratios"][n] for k in labels],
                                                  [ratios[k][n] for k in labels]) for n in names}
    return out


def rank_against(lab_out: dict[str, Any], validation_path: Path) -> dict[str, Any]:
    """`rank_correlations` of this lab run's scores against the closed-loop outcomes of an earlier
    validation (its validation.json), over the candidates both have; its commit is named.

    Raises:
        ConfigError: the file is not a validation, or shares no candidate with this run.
    """
    from experiments.exceptions import ConfigError

    try:
        validation = json.loads(Path(validation_path).read_text())
        rows = validation["candidates"]
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"--rank-against {validation_path}: not a lab validation ({exc})"
                          ) from exc
    shared = [k for k in lab_out["candidates"] if k in rows]
    if not shared:
        raise ConfigError(f"--rank-against {validation_path}: no candidate in common")
    closed = {k: float(rows[k]["closed_loop"]) for k in shared}
    ratios = {k: {n: float(v) for n, v in rows[k]["speed_error_ratio"].items()} for k in shared}
    return {"validation": str(validation_path),
            "validation_commit": validation.get("provenance", {}).get("git_commit"),
            "missing": [k for k in lab_out["candidates"] if k not in rows],
            "closed_loop": closed, "spearman": rank_correlations(lab_out, closed, ratios)}


def ranking_text(spearman_out: dict[str, Any]) -> str:
    """The correlations as lines of text (validation.md and the ranking's .md)."""
    lines = [f"Spearman rank correlation with the closed-loop metric over "
             f"{spearman_out['candidates']} candidates, by lab score: "
             + ", ".join(f"{k} {v:.3f}" for k, v in spearman_out["by_score"].items()),
             "", "Per sequence (force error vs that scenario's ratio): "
             + ", ".join(f"{k} {v:.3f}" for k, v in
                         spearman_out["by_sequence_force_error"].items())]
    if "by_sequence_segment" in spearman_out:
        lines += ["", "Per sequence (closed-loop segment vs that scenario's ratio): "
                  + ", ".join(f"{k} {v:.3f}" for k, v in
                              spearman_out["by_sequence_segment"].items())]
    return "\n".join(lines) + "\n"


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
        metric = geometric_mean(list(ratios.values()))
        rows[candidate.label] = {"walks": walks, "speed_error_ratio": ratios,
                                 "closed_loop": metric,
                                 "lab_score": lab_out["candidates"][candidate.label]["score"]}
        log(f"{candidate.label:>16}  lab {rows[candidate.label]['lab_score']:7.3f}  closed loop "
            f"{metric:7.3f}  " + " ".join(f"{n}:{r:.2f}" for n, r in ratios.items()))
    correlations = rank_correlations(lab_out, {k: r["closed_loop"] for k, r in rows.items()},
                                     {k: r["speed_error_ratio"] for k, r in rows.items()})
    out = {"config": to_jsonable(config), "provenance": provenance(config.seed), "osqp": osqp,
           "candidates": rows, "spearman": correlations}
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
    return "\n".join(lines) + "\n\n" + ranking_text(out["spearman"])
