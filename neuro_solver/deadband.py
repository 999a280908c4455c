"""The weight dead-band, an upload design (docs/chip-in-the-loop.md): the host writes a weight
mantissa only when this update's differs from the one the chip holds by more than d LSB, so the
chip solves with weights within d LSB of this update's quantisation (never stale by more, so a
contact switch, a large change, is always written); a changed exponent rewrites its matrix. The
band may differ per matrix (the cost Q tolerates a wider one than the dynamics rows A) and be 0
on the horizon's first stages. A host-side choice: chip-realisable.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from neuro_solver.exceptions import SettingsError
from neuro_solver.quantisation import QuantisedProblem, overflowing_weights

# A dead-band [LSB]: one for all weights, or one per matrix Q, A, G, each an int or one per stored
# weight in the pattern's order.
Band = int | np.ndarray
Deadband = int | tuple[Band, Band, Band]


def deadband_by_stage(entry_stages: tuple[np.ndarray, np.ndarray, np.ndarray],
                      cost_lsb: int, constraint_lsb: int, exact_stages: int) -> Deadband:
    """The dead-band of every stored weight of Q (`cost_lsb`), A and G (`constraint_lsb`), 0 where
    the horizon stage of its variable (column; `entry_stages`, in the patterns' order) is below
    `exact_stages`."""
    q, a, g = (np.where(stages < exact_stages, 0, band)
               for stages, band in zip(entry_stages, (cost_lsb, constraint_lsb, constraint_lsb)))
    return q, a, g


def hold_within_deadband(held: QuantisedProblem | None, current: QuantisedProblem,
                         deadband_lsb: Deadband) -> QuantisedProblem:
    """This update's network as the chip holds it when the host writes a weight mantissa only if
    it moved by more than its dead-band from the held one: every held mantissa is within its
    dead-band of `current`'s, biases and exponents are `current`'s, and a matrix whose exponent
    (or size) changed is `current`'s whole. None (an empty chip) or no dead-band: `current`."""
    bands = (deadband_lsb,) * 3 if isinstance(deadband_lsb, int) else deadband_lsb
    if held is None or not any(np.any(band) for band in bands):
        return current
    if current.layered or held.layered:
        raise SettingsError("the weight dead-band holds the published quantiser's mantissas (one "
                            "exponent per matrix, one synapse per weight); this network is layered")
    mantissas = {}
    for name, band in zip("QAG", bands):
        now, before = getattr(current, f"{name}_m"), getattr(held, f"{name}_m")
        same = (getattr(current, f"{name}_e") == getattr(held, f"{name}_e")
                and now.shape == before.shape)
        mantissas[name] = np.where(np.abs(now - before) > band, now, before) if same else now
    vectors = tuple(n for n in current.vector_overflow if not n.endswith("_weights"))
    return replace(current, Q_m=mantissas["Q"], A_m=mantissas["A"], G_m=mantissas["G"],
                   vector_overflow=vectors + overflowing_weights(
                       mantissas["Q"], mantissas["A"], mantissas["G"]))
