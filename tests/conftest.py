"""Fixtures shared by every test package.

`stage_qps`: synthetic stage-ordered MPC QPs built through the library's own builder
(`mpc.centroidal_qp.CentroidalQpBuilder`) from random linearisations, for solver tests that need
the MPC's structure without the compiled model. `StageQpFactory.qp(drift)` gives a QP whose
pattern never changes (the factory fixes it) and which has a known feasible point: the right-hand
sides are made from a random plan with forces inside the friction cone, so the dynamics and
foot-velocity rows hold there exactly.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

# A clean clone compiles every compiled loop on its first import, about 50 s of a cold run on one
# core. A second process compiles half of them while this one compiles the other half; numba's
# on-disk cache (`compiled.loop`, cache=True) then hands this process the other half. Warm, both
# only load their caches. QUADMPC_SERIAL_COMPILE=1 compiles in this process alone.
_LOOPS_IN_SECOND_PROCESS = ("qp.riccati_loops", "mpc.foot_projection_loops", "mpc.footstep_loops",
                            "sim.low_level_loops", "sim.terrain_loops", "mpc.terrain_loops",
                            "neuro_solver.condensing_loops")
_LOOPS_HERE = ("neuro_solver.preconditioning_loops", "neuro_solver.engine_loops",
               "mpc.chip_native_loops", "mpc.relaxed_barrier_loops", "mpc.linearization_loops",
               "mpc.qp_pattern_loops", "qp.osqp.stacking_loops", "sim.closed_loop_loops")


def _compile_loops_on_two_processes() -> None:
    if os.environ.get("QUADMPC_SERIAL_COMPILE"):
        return
    second = subprocess.Popen([sys.executable, "-c", "import " + ", ".join(_LOOPS_IN_SECOND_PROCESS)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for name in _LOOPS_HERE:
        importlib.import_module(name)
    second.wait()  # a failure there shows as this process compiling the module itself


_compile_loops_on_two_processes()

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mpc.centroidal_qp import (  # noqa: E402
    CentroidalQpBuilder,
    CostWeights,
    StageLinearization,
    StagePatterns,
)
from mpc.stage_layout import StageLayout  # noqa: E402
from qp.problem import QP  # noqa: E402


@pytest.fixture()
def rng() -> np.random.Generator:
    """A fixed-seed generator, fresh per test (tests do not depend on each other's draws)."""
    return np.random.default_rng(20240601)


NX = NU = 24
MU = 0.5
FZ_MAX_N = 600.0


@dataclass
class StageQpFactory:
    """Random stage matrices with fixed sparsity; `qp(drift)` perturbs their values."""

    rng: np.random.Generator
    horizon: int = 4
    _base: dict = field(init=False)
    builder: CentroidalQpBuilder = field(init=False)

    def __post_init__(self) -> None:
        rng, n = self.rng, self.horizon
        mask_a = (rng.random((NX, NX)) < 0.3) | np.eye(NX, dtype=bool)
        mask_b = rng.random((NX, NU)) < 0.3
        mask_vu = rng.random((12, NU)) < 0.2
        mask_vx = np.zeros((12, NX), dtype=bool)
        self._base = {
            "A": np.eye(NX) + 0.05 * rng.normal(size=(n, NX, NX)) * mask_a,
            "B": 0.02 * rng.normal(size=(n, NX, NU)) * mask_b,
            "Vu": rng.normal(size=(n, 12, NU)) * mask_vu,
            "forces": np.abs(rng.normal(100.0, 20.0, size=(n, 12))),
            "x0": 0.1 * rng.normal(size=NX),
            "state_weights": rng.uniform(0.05, 10.0, NX),
        }
        self.masks = (mask_a, mask_b, mask_vx, mask_vu)
        self.builder = CentroidalQpBuilder(
            layout=StageLayout(n), patterns=StagePatterns(mask_a, mask_b, mask_vx, mask_vu),
            weights=CostWeights(momentum_lin=tuple(self._base["state_weights"][0:3]),
                                momentum_ang=tuple(self._base["state_weights"][3:6]),
                                base_position=tuple(self._base["state_weights"][6:9]),
                                euler_zyx=tuple(self._base["state_weights"][9:12]),
                                joint_angle=float(self._base["state_weights"][12])),
            stage_dt_s=0.02, friction_coefficient=MU, max_normal_force_n=FZ_MAX_N,
            max_joint_velocity_radps=7.5, joint_lower_rad=np.full(12, -np.inf),
            joint_upper_rad=np.full(12, np.inf), joint_velocity_weight=np.eye(12))

    def qp(self, drift: float = 0.0) -> tuple[QP, np.ndarray]:
        """(QP, a feasible plan z) with the stage matrices perturbed by `drift` (relative)."""
        rng, n, base = self.rng, self.horizon, self._base
        mask_a, mask_b, _, mask_vu = self.masks
        A = base["A"] + drift * rng.normal(size=base["A"].shape) * mask_a
        B = base["B"] + drift * rng.normal(size=base["B"].shape) * mask_b
        Vu = base["Vu"] + drift * rng.normal(size=base["Vu"].shape) * mask_vu
        us = 0.3 * rng.normal(size=(n, NU))
        f = base["forces"] * (1.0 + drift * rng.normal(size=base["forces"].shape))
        fz = np.abs(f[:, 2::3]) + 10.0
        us[:, 2:12:3] = fz
        us[:, 0:12:3] = MU * fz * rng.uniform(-0.5, 0.5, size=fz.shape)
        us[:, 1:12:3] = MU * fz * rng.uniform(-0.5, 0.5, size=fz.shape)
        us[:, 12:] = np.clip(us[:, 12:], -7.0, 7.0)
        xs = np.empty((n + 1, NX))
        xs[0] = base["x0"]
        c = 0.01 * rng.normal(size=(n, NX))
        for k in range(n):
            xs[k + 1] = A[k] @ xs[k] + B[k] @ us[k] + c[k]
        foot_vel_u = Vu.reshape(n, 4, 3, NU)
        # with x_lin = u_lin = 0 the rows read Vu u = v_ref - v_lin: v_lin makes z feasible
        v_ref = 0.05 * rng.normal(size=(n, 4, 3))
        v_lin = v_ref - np.einsum("kij,kj->ki", Vu, us).reshape(n, 4, 3)
        lin = StageLinearization(A=A, B=B, c=c, foot_vel=v_lin,
                                 foot_vel_x=np.zeros((n, 4, 3, NX)), foot_vel_u=foot_vel_u,
                                 x_lin=np.zeros((n, NX)), u_lin=np.zeros((n, NU)))
        x_ref = xs + 0.2 * rng.normal(size=xs.shape)
        u_ref = us + 0.2 * rng.normal(size=us.shape)
        qp = self.builder.build(xs[0], lin, np.ones((n, 4), dtype=bool), v_ref, x_ref, u_ref,
                                name="synthetic")
        return qp, self.builder.layout.stack(xs, us)


@pytest.fixture()
def stage_qps(rng: np.random.Generator) -> Callable[[int], StageQpFactory]:
    """horizon -> a StageQpFactory drawing from the test's `rng`."""
    return lambda horizon=4: StageQpFactory(rng, horizon)
