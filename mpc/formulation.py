"""The QP formulation a controller solves each tick: one protocol (`Formulation`), one module per
formulation, named in `FORMULATIONS` (how to add one: docs/architecture.md). The controller holds
one and never asks which.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mpc import centroidal_indices as ix
from mpc.exceptions import MpcError
from mpc.stage_layout import StageLayout
from qp.problem import QP

GRAVITY_MPS2 = 9.81
MAX_TILT_LIN_RAD = 1.2  # linearisation points stay this far from the ZYX singularity at 90 deg
FORMULATIONS: dict[str, str] = {
    "hard": "mpc.centroidal_qp:HardFormulation",
    "chip_native": "mpc.chip_native_qp:ChipNativeFormulation",
}


@dataclass(frozen=True)
class TickProblem:
    """One tick's problem, the same for every formulation: the measured state (24,), the
    linearisation point xs_lin (N+1, 24), us_lin (N, 24) with the model evaluated along it
    (`CentroidalModel.evaluate_horizon`, its discrete model included), the planned stance (N, 4), the swing
    feet's velocity references (N, 4, 3; zero in stance) and the tracking reference x_ref
    (N+1, 24), u_ref (N, 24)."""

    time_s: float
    name: str
    x_measured: np.ndarray
    xs_lin: np.ndarray
    us_lin: np.ndarray
    model: Any
    contact: np.ndarray
    foot_vel_ref_world_mps: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray


@dataclass(frozen=True)
class FormulatedQP:
    """A formulation's QP for one tick, the solver's primal start in its variables, and what
    `plan` needs to map a solution back (`linearization`: None or the formulation's own record,
    e.g. the chip-native linearisation point)."""

    qp: QP
    start: np.ndarray
    contact: np.ndarray
    linearization: Any = None


@dataclass(frozen=True)
class FormulationContext:
    """What a formulation is constructed from, once per controller: the `MpcConfig`, the compiled
    model (a rollout evaluates it), the stage blocks' structural non-zeros (`StagePatterns`), the
    (12, 12) joint-velocity weight and the (12,) joint ranges (inf where nothing a stride
    reaches)."""

    config: Any
    model: Any
    patterns: Any
    joint_velocity_weight: np.ndarray
    joint_lower_rad: np.ndarray
    joint_upper_rad: np.ndarray
    mass_kg: float


class Formulation(Protocol):
    """Builds a tick's QP and reads its solution; `layout` is the QP's stage layout."""

    name: str
    layout: StageLayout

    def build(self, problem: TickProblem) -> FormulatedQP: ...

    def plan(self, formulated: FormulatedQP, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(xs (N+1, 24), us (N, 24)) of a solution z of `formulated.qp`."""
        ...

    def feasible_point(self, formulated: FormulatedQP, z: np.ndarray) -> np.ndarray:
        """A point of `formulated.qp` derived from z that meets its equality rows exactly: z's
        free inputs kept (projected onto their bounds where the formulation has them), the rest
        rolled out through the QP's own rows from the measured state. Its cost is at least the
        optimum wherever it is feasible, so a cost gap measured there cannot flatter a plan
        that breaks the dynamics."""
        ...

    def counters(self) -> dict[str, int]:
        """Run totals the formulation keeps (e.g. damped projection stages), for the summary."""
        ...


def make_formulation(name: str, context: FormulationContext) -> Formulation:
    """The named formulation of `FORMULATIONS`, constructed from the context.

    Raises:
        MpcError: an unknown name.
    """
    if name not in FORMULATIONS:
        raise MpcError(f"unknown formulation {name!r}; known: {', '.join(FORMULATIONS)}")
    module_name, class_name = FORMULATIONS[name].split(":")
    return getattr(importlib.import_module(module_name), class_name).from_context(context)


def nominal_stance_inputs(contact: np.ndarray, mass_kg: float) -> np.ndarray:
    """(N, 24) inputs of the nominal stance per stage: the weight shared by the stance feet
    (vertical forces), zero joint velocities."""
    contact = np.atleast_2d(contact)
    n_stance = np.maximum(contact.sum(axis=1, keepdims=True), 1)
    u = np.zeros((contact.shape[0], ix.N_INPUT))
    fz = np.where(contact, mass_kg * GRAVITY_MPS2 / n_stance, 0.0)  # (N, 4)
    u[:, ix.FORCES.start + 2:ix.FORCES.stop:3] = fz
    return u


def solve_equality_rows(qp: QP, z: np.ndarray, dependent: np.ndarray) -> np.ndarray:
    """z with its `dependent` variables (as many as the QP has equality rows) solved from
    A z = b, the others kept: the rows' block-triangular stage structure makes that square
    sub-matrix nonsingular (its diagonal blocks are identities and foot Jacobians).

    Raises:
        MpcError: `dependent` does not match the equality rows in number.
    """
    if len(dependent) != qp.n_eq:
        raise MpcError(f"{len(dependent)} dependent variables for {qp.n_eq} equality rows")
    free = np.setdiff1d(np.arange(qp.n_variables), dependent, assume_unique=True)
    A = sp.csc_matrix(qp.A)
    out = np.asarray(z, dtype=float).copy()
    rhs = qp.b - A[:, free] @ out[free]
    out[dependent] = spla.spsolve(A[:, dependent].tocsc(), rhs)
    return out
