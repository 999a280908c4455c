"""NumPy's elementwise rules for two or three floats, for compiled (numba) loops that must give
NumPy's values: np.maximum, np.minimum and np.clip, where a NaN in any operand is the result
(Python's max and min keep or drop a NaN depending on its position). On a tie the first operand
is returned."""

from __future__ import annotations

import numba


@numba.njit(cache=True)
def maximum(a: float, b: float) -> float:
    """np.maximum(a, b)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@numba.njit(cache=True)
def minimum(a: float, b: float) -> float:
    """np.minimum(a, b)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


@numba.njit(cache=True)
def clip(v: float, lo: float, hi: float) -> float:
    """np.clip(v, lo, hi) = minimum(maximum(v, lo), hi)."""
    return minimum(maximum(v, lo), hi)
