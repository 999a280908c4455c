"""Errors of the neuro_solver package, under `qp.exceptions.SolverError` so that a loop catching
any registered solver's set-up errors catches ours; trouble in a solve is a `SolveStatus` instead.
"""

from __future__ import annotations

from qp.exceptions import SolverError


class NeuroSolverError(SolverError):
    """Root of the neuro_solver package's errors."""


class SettingsError(NeuroSolverError):
    """A setting is out of range or conflicts with another one; the message names the values."""


class PreconditioningError(NeuroSolverError):
    """Ruiz equilibration cannot run on this matrix (a zero row gives 1/sqrt(0))."""


class SparsityPatternError(NeuroSolverError):
    """`update` got a QP whose sparsity differs from the one given to `setup`."""


class CondensingError(NeuroSolverError):
    """A QP cannot be condensed (not stage-ordered, or not equality-only); names what is off."""


class QuantisationError(NeuroSolverError):
    """A value cannot be represented in the chip's fixed-point formats."""


class TimeModelError(NeuroSolverError):
    """Bad inputs to the Loihi 2 time model (non-positive sizes or cores); names them."""


class EnergyModelError(NeuroSolverError):
    """An energy-model parameter or activity count is out of range."""
