"""What the chip must be sent each tick, against how well the robot walks: the default walk of the
emulator on the chip-native QPs under each upload design, per horizon.

Designs (each a host-side choice, labelled chip-realisable in the results):
    full            every weight and bias re-sent every tick (the count of a first load)
    changed         only the synapses and biases whose integer value changed (the default)
    pow2            changed only, the Ruiz factors rounded to powers of two
    refresh-K       changed biases every tick, the weights only every K ticks (stale between)
    deadband-d      changed biases every tick, a weight only when it moved by more than d LSB
                    from the one the chip holds (never stale by more than d LSB)
    deadband-Qc-Ad  the same with c LSB on the cost Q and d on the dynamics rows A
    ...-exact-S     and every changed weight on the first S stages' variables
The count of each tick is exact (`neuro_solver.upload`); its bytes use the labelled assumed
sizes of `UploadFormat`. "full" and "changed" solve the same QPs, so they walk the same walk.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

DESIGNS: dict[str, dict[str, Any]] = {
    "changed": {},
    "pow2": {"power_of_two_scaling": True},
    "refresh-3": {"weight_refresh_ticks": 3},
    "refresh-5": {"weight_refresh_ticks": 5},
    "refresh-7": {"weight_refresh_ticks": 7},
    "refresh-10": {"weight_refresh_ticks": 10},
    "pow2+refresh-5": {"power_of_two_scaling": True, "weight_refresh_ticks": 5},
    "deadband-2": {"weight_deadband_lsb": 2},
    "deadband-4": {"weight_deadband_lsb": 4},
    "deadband-4-exact-4": {"weight_deadband_lsb": 4, "deadband_exact_stages": 4},
    "pow2+deadband-2": {"power_of_two_scaling": True, "weight_deadband_lsb": 2},
    "deadband-Q16-A2": {"weight_deadband_lsb": 2, "cost_deadband_lsb": 16},
    "deadband-Q16-A2-exact-4": {"weight_deadband_lsb": 2, "cost_deadband_lsb": 16,
                                "deadband_exact_stages": 4},
    "deadband-Q16-A2-exact-8": {"weight_deadband_lsb": 2, "cost_deadband_lsb": 16,
                                "deadband_exact_stages": 8},
}


def run_upload_bench(horizons: tuple[int, ...], duration_s: float, out_dir: Path,
                     designs: tuple[str, ...] = tuple(DESIGNS), seed: int = 0,
                     initial_joint_noise_rad: float = 0.0) -> dict[str, Any]:
    """One walk per horizon and design; per row the bytes per tick (mean, p50, max), the cut
    against a full re-upload, the mean speed error and its ratio to the "changed" design's. The
    seed matters only with initial joint noise (the default trot has no other random choice)."""
    from experiments.runs.provenance import provenance
    from experiments.runs.solver_settings import neuro_settings
    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig

    rows = []
    for n in horizons:
        base_error = None
        for name in designs:
            settings = neuro_settings("neuro", formulation="chip_native",
                                      chip_options=DESIGNS[name])
            result = run_walk(WalkConfig(
                mpc=MpcConfig(horizon=n, formulation="chip_native"),
                loop=LoopConfig(duration_s=duration_s, seed=seed,
                                initial_joint_noise_rad=initial_joint_noise_rad), solver="neuro",
                solver_settings=settings, output_dir=out_dir / f"N{n}-{name}", record=False,
                progress=False, name=f"upload-N{n}-{name}"))
            s, tick = result.summary, result.summary["whole_tick"]
            upload, full = tick["upload_bytes"], tick["full_upload_bytes"]["mean"]
            error = s["mean_speed_error_mps"]
            base_error = error if name == "changed" else base_error
            rows.append({
                "horizon": n, "design": name, "fell": s["fell"],
                "upload_bytes": {k: upload[k] for k in ("mean", "p50", "max")},
                "full_bytes": full, "full_over_design": full / upload["mean"],
                "host_ms_p50": 1e3 * tick["host_s"]["p50"],
                "mean_speed_error_mps": error,
                "error_over_changed": None if base_error is None else error / base_error,
                "faithful_ticks": s.get("faithful_to_loihi_ticks"), "ticks": s["ticks"],
                "labels": settings.option_labels()})
    return {"benchmark": "upload", "duration_s": duration_s, "horizons": list(horizons),
            "seed": seed, "initial_joint_noise_rad": initial_joint_noise_rad,
            "rows": rows, "provenance": provenance(seed)}


def format_upload_table(report: dict[str, Any]) -> str:
    lines = [f"upload per tick by design, emulator on the chip-native QPs, {report['duration_s']} s "
             f"trot, seed {report['seed']}, initial joint noise {report['initial_joint_noise_rad']} "
             "rad; bytes by the assumed write sizes (neuro_solver.upload.UploadFormat)",
             f"{'N':>4} {'design':>16} {'mean B':>9} {'p50 B':>9} {'max B':>9} {'full/mean':>9} "
             f"{'host ms':>8} {'speed err':>9} {'vs changed':>10} {'faithful':>9} fell"]
    for r in report["rows"]:
        u = r["upload_bytes"]
        ratio = "-" if r["error_over_changed"] is None else f"{r['error_over_changed']:.3f}x"
        lines.append(f"{r['horizon']:>4} {r['design']:>16} {u['mean']:>9.0f} {u['p50']:>9.0f} "
                     f"{u['max']:>9.0f} {r['full_over_design']:>8.1f}x {r['host_ms_p50']:>8.2f} "
                     f"{r['mean_speed_error_mps']:>9.4f} {ratio:>10} "
                     f"{r['faithful_ticks']!s:>4}/{r['ticks']:<4} {r['fell']}")
    return "\n".join(lines)
