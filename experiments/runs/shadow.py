"""Shadow reference: every tick's QP is also solved by a high-accuracy reference and the applied plan
is scored against it (`score_plan`, into `record.extras`: the `cost/*`, `violation/*` and
`reference/*` metrics of walk's summary.json in the README). A loop hook; it never changes what
the robot does.

The cost gap (J - J*) / (J* + c), on the tracking cost J + c, is measured at a feasible point
derived from the plan (`Formulation.feasible_point`: its inputs rolled out through the QP's own
rows from the measured state), so a plan that breaks the dynamics cannot undercut the optimum: on
the equality-only QPs the gap is >= 0 by construction. The plan's own gap
(`cost/plan_gap_rel`, which can be negative) and its violations stand beside it.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from mpc.stage_layout import StageLayout
from qp.osqp.adapter import OsqpSettings
from qp.registry import make_solver
from qp.residuals import violations_by_family

# piqp at 1e-11 (the default), osqp at 1e-7 polished, clarabel at 1e-9 (docs/reference-solver.md)
REFERENCES = ("piqp", "osqp", "clarabel", "none")
# qp.residuals family -> shadow metric (units in the name); others: "violation/<kind>_<name>"
FAMILY_METRICS = {
    "eq/initial_state": "violation/initial_state",
    "eq/dynamics": "violation/dynamics",
    "eq/foot_velocity": "violation/foot_velocity_mps",
    "ineq/friction_cone": "violation/friction_cone_n",
    "bound/force_n": "violation/force_bound_n",
    "bound/joint_angle_rad": "violation/joint_angle_bound_rad",
    "bound/joint_velocity_radps": "violation/joint_velocity_bound_radps",
}


def reference_settings() -> OsqpSettings:
    """OSQP tight enough to be a reference and polished (cross-checked against Clarabel in tests)."""
    return replace(OsqpSettings.reference(), eps_abs=1e-7, eps_rel=1e-7, max_iter=50000)


def make_reference_solver(reference: str) -> Any:
    """The reference's solver workspace, with its reference settings."""
    if reference == "osqp":
        return make_solver("osqp", settings=reference_settings())
    if reference == "piqp":
        from qp.piqp_adapter import PiqpSettings

        return make_solver("piqp", settings=PiqpSettings())
    return make_solver(reference)


def score_plan(qp, z: np.ndarray, z_ref: np.ndarray, j_ref: float, layout: StageLayout,
               z_feasible: np.ndarray) -> dict[str, float]:
    """The shadow metrics of plan z, and of the feasible point derived from it, against the
    reference solution z_ref (see the module docstring)."""
    c = float(qp.metadata.get("objective_constant", 0.0))
    scale = max(abs(j_ref + c), 1e-12)
    j, j_feasible = qp.objective(z), qp.objective(z_feasible)
    families = violations_by_family(qp, z)
    remaining = qp.violations(z_feasible)
    n_u = layout.u_indices()
    u0, u0_ref = z[n_u[0]], z_ref[n_u[0]]
    return {
        "cost/gap_rel": float((j_feasible - j_ref) / scale),
        "cost/plan_gap_rel": float((j - j_ref) / scale),
        "cost/feasible_objective": float(j_feasible + c),
        "cost/feasible_point_violation": float(max(remaining.values())),
        "cost/objective": float(j + c),
        "cost/reference_objective": float(j_ref + c),
        "cost/distance_rel": float(np.max(np.abs(z - z_ref)) / (1.0 + np.max(np.abs(z_ref)))),
        "cost/u0_distance": float(np.max(np.abs(u0 - u0_ref))),
        "violation/eq": qp.violations(z)["eq"],
        **{FAMILY_METRICS.get(k, "violation/" + k.replace("/", "_")): v
           for k, v in families.items()},
        "violation/relative": float(qp.relative_primal_residual(z)),
        "violation/eq_rel_2norm": qp.relative_equality_residual(z),
    }


class ShadowReferenceHook:
    """Solves each tick's QP with the reference (warm-started along its own chain) and scores the
    plan the controller applied. Put it before the recorder in the hook list."""

    def __init__(self, reference: str, horizon: int, formulation: str = "hard") -> None:
        if reference not in REFERENCES:
            raise ValueError(f"--reference {reference!r}: expected one of {REFERENCES}")
        self.reference = reference
        # chip-native QPs are in deviation coordinates around the shifted plan: their own zero
        # is the shifted previous optimum's counterpart, so the chain starts each tick at zero
        self.deviation_coordinates = formulation == "chip_native"
        self.layout = StageLayout(horizon)  # replaced by the first QP's own layout
        self._solver: Any = None
        self._set_up = False
        self._previous: np.ndarray | None = None

    def _solve(self, qp):
        if not self._set_up:
            self.layout = StageLayout.of_qp(qp)
        if self._solver is None:
            self._solver = make_reference_solver(self.reference)
        if not self._set_up:
            self._solver.setup(qp)
            self._set_up = True
        else:
            self._solver.update(qp)
        if self.deviation_coordinates:
            self._solver.warm_start(np.zeros(qp.n_variables))
        elif self._previous is not None:
            self._solver.warm_start(self.layout.shift_plan(self._previous))
        return self._solver.solve()

    def on_tick(self, loop, record) -> None:
        if self.reference == "none":
            return
        plan = record.plan
        ref = self._solve(plan.qp)
        if not (ref.status.usable and np.all(np.isfinite(ref.x))):
            record.extras["reference/failed"] = 1.0
            return
        self._previous = ref.x
        # the applied plan in the QP's own variables (the warm start when the solve failed)
        z = plan.result.x if plan.applied_new_solution else plan.warm_start.z
        z_feasible = loop.formulation.feasible_point(plan.formulated, z)
        record.extras.update(score_plan(plan.qp, z, ref.x, ref.objective, self.layout,
                                        z_feasible))
        record.extras["reference/solve_time_ms"] = 1e3 * ref.solve_time_s
        record.extras["reference/iterations"] = float(ref.iterations)
        record.extras["reference/failed"] = 0.0

    def on_end(self, loop, outcome) -> None:
        pass


def shadow_statistics(extras: dict[str, np.ndarray]) -> dict[str, Any]:
    """Summary statistics of the shadow metrics over a run (mean, p50, p95, max), from the
    per-tick hook metrics (`TickSeries.extras()`: NaN where a tick has none)."""
    from sim.metrics import tail_statistics

    out: dict[str, Any] = {}
    for key in sorted(k for k in extras if k.startswith(("cost/", "violation/", "reference/"))):
        values = np.asarray(extras[key], dtype=float)
        stats = tail_statistics(values)
        if stats is not None:
            out[key] = {"mean": float(np.mean(values[np.isfinite(values)])), **stats}
    return out
