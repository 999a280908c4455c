"""The settings each solver runs with in the closed loop (walk, compare, benchmarks).

The emulator runs `NeuroSettings.closed_loop()` there, not the emulator's tutorial-like defaults
(s = 0 and floor rounding cannot resolve the MPC's solution); the measurements behind it are in
docs/neuro-closed-loop.md.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

# OSQP's fixed rho per formulation: the hard QPs' 0.003 (docs/osqp-settings.md); on the
# equality-only chip-native QPs 10: on 10 s trot captures it converges in 30 iterations at
# N = 25, 100 and 175 (p99 40, 40, 30) to 2e-5 ... 2e-3 of the exact solution, where rho = 1
# (effectively rho / c with the cost scale c of the first, standing QP) ran into the cap of 50 at
# N >= 100 and stopped 4e-2 (N = 100) and 4e-1 (N = 175) away from it
# (docs/chip-native-formulation.md).
OSQP_RHO = {"hard": 0.003, "chip_native": 10.0}
# OSQP's iteration cap per formulation: 25 on the hard QPs walks the default trot and the built-in
# scenarios as 30 and 50 did, with the p99 solve at 25 iterations (docs/osqp-settings.md); 20
# on the chip-native QPs at rho = 10: 1e-3 ... 4e-3 (p50) from the exact solution at N = 25, 100,
# 175, against 1e-5 ... 3e-4 at 30, and the 10 s trot's speed error the same to 0.1 % at all three
# (docs/chip-native-formulation.md).
OSQP_MAX_ITER = {"hard": 25, "chip_native": 20}


def osqp_settings(eps: float | None = None, max_iter: int | None = None,
                  formulation: str = "hard") -> Any:
    """The control loop's OSQP settings for the formulation, with the tolerance and iteration cap
    overridden if given."""
    from qp.osqp.adapter import OsqpSettings

    settings = OsqpSettings(rho=OSQP_RHO[formulation],
                            max_iter=OSQP_MAX_ITER[formulation] if max_iter is None else max_iter)
    if eps is not None:
        settings = replace(settings, eps_abs=eps, eps_rel=eps)
    return settings


# PIQP as a loop solver (the shadow reference keeps PiqpSettings' 1e-11): every tolerance at
# PIQP_LOOP_EPS, and the setup's Ruiz scaling reused on update, which cuts PIQP's update without
# changing its iterations (docs/hard-qp-solvers.md).
PIQP_LOOP_EPS = 1e-4


def piqp_settings(eps: float | None = None) -> Any:
    """PIQP's loop settings (sparse_multistage), every tolerance at `eps` if given."""
    from qp.piqp_adapter import PiqpSettings

    eps = PIQP_LOOP_EPS if eps is None else eps
    return PiqpSettings(eps_abs=eps, eps_rel=eps, eps_duality_gap_abs=eps, eps_duality_gap_rel=eps,
                        kkt_solver="sparse_multistage", preconditioner_reuse_on_update=True)


# The exact solvers take equality-only QPs (docs/exact-solvers.md): kkt any chip-native QP,
# riccati the stage-structured ones (initial-state and dynamics rows only).
EXACT_SOLVERS = ("riccati", "kkt")


def formulation_conflict(solver: str, formulation: str, foot_velocity_rows: bool = False
                         ) -> str | None:
    """Why `solver` cannot solve the formulation's QPs (a sentence naming the option to use),
    or None when it can."""
    if solver in EXACT_SOLVERS and formulation != "chip_native":
        return (f"{solver} solves equality-only QPs: it needs --formulation chip_native "
                f"(got {formulation})")
    if solver == "riccati" and foot_velocity_rows:
        return ("riccati takes initial-state and dynamics rows only: it needs --formulation "
                "chip_native without --foot-velocity-rows (kkt solves that variant)")
    return None


# The emulator's closed-loop budget, step-size choice and host condensing per formulation, from
# the measurements in docs/neuro-closed-loop.md (hard QPs), docs/chip-native-formulation.md and
# docs/convergence-lab.md (chip-native QPs). On the chip-native QPs: mu = lambda in the automatic
# step sizes, and the host condenses blocks of 2 stages (`neuro_solver.condensing`;
# chip-realisable: the host reparametrises the QP; the hard QPs' inequality rows and bounds it does
# not take). With condensing, the paper's 55 iterations walk every standard scenario (70 of 70
# cells, 65 within 1.2x OSQP's speed error) and the 10 s trot at N = 25 ... 175 at about half
# OSQP's speed error; 100 iterations fall at N = 175 (the step schedule doubles the dual step at
# iteration 63), and without condensing 55 falls.
NEURO_ITERATIONS = {"hard": 1000, "chip_native": 55}
NEURO_MU_FLOOR_FRACTION = {"hard": 0.01, "chip_native": 1.0}
NEURO_CONDENSING_STAGES = {"hard": 0, "chip_native": 2}


def neuro_settings(solver: str, precision: str = "fixed", iterations: int | None = None,
                   formulation: str = "hard", mu_floor_fraction: float | None = None,
                   chip_options: dict[str, Any] | None = None,
                   condensing_stages: int | None = None,
                   scale_exponent: int | None = None) -> Any:
    """Closed-loop settings of the emulator ("neuro") or the textbook PIPG ("pipg"); None for any
    other solver (its own defaults). The emulator's defaults (budget, condensing) depend on the
    formulation; the host scale s is `NeuroSettings.closed_loop`'s unless `scale_exponent` is
    given; `chip_options` sets further emulator options by name
    (`NeuroSettings.with_options`: the precision and message options, the upload designs), each
    labelled in its results."""
    if solver == "neuro":
        from neuro_solver.settings import NeuroSettings, StepSizeChoice

        return NeuroSettings.closed_loop(
            precision=precision,
            iterations=NEURO_ITERATIONS[formulation] if iterations is None else iterations,
            step_choice=StepSizeChoice(mu_floor_fraction=NEURO_MU_FLOOR_FRACTION[formulation]
                                       if mu_floor_fraction is None else mu_floor_fraction),
            condensing_stages=(NEURO_CONDENSING_STAGES[formulation] if condensing_stages is None
                               else condensing_stages),
            **({} if scale_exponent is None else {"scale_exponent": scale_exponent}),
            **(chip_options or {}))
    if solver == "pipg":
        from neuro_solver.settings import TextbookPipgSettings

        return TextbookPipgSettings() if iterations is None else TextbookPipgSettings(
            iterations=iterations)
    return None
