"""Every float -> integer conversion of the emulator (docs/loihi2-fixed-point.md, section 3):
one block exponent per matrix or vector, even 8-bit weight mantissas, 24-bit vectors, and our
extensions' right-hand sides and bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from neuro_solver.preconditioning import PreconditionedProblem
from neuro_solver.settings import WeightExponents, WeightRounding

WEIGHT_BITS = 8
STATE_BITS = 24
STATE_MAX = 2 ** (STATE_BITS - 1) - 1
STATE_MIN = -(2 ** (STATE_BITS - 1))
# Right-hand side of an h = +inf row: far above any reachable G x (24-bit states times 8-bit
# weights times row length), yet small enough to shift left into an int64 accumulator.
INACTIVE_RHS = 2**40
# Integer stand-ins for infinite bounds (the clip never binds).
UNBOUNDED = 2**62


def block_exponent(max_abs: float, bits: int) -> int:
    """e = ceil(log2(max|M|)) - bits + 1, in float64 exactly as the host code computes it."""
    return int(np.ceil(np.log2(np.float64(max_abs)))) - bits + 1


def to_fixed(values: np.ndarray, bits: int) -> tuple[np.ndarray, int]:
    """(mantissa, exponent) with one block exponent; all-zero input gives (zeros, 0)."""
    v = np.asarray(values, dtype=float)
    max_abs = float(np.max(np.abs(v), initial=0.0))
    if max_abs == 0.0:
        return np.zeros(v.shape, dtype=np.int64), 0
    e = block_exponent(max_abs, bits)
    return np.floor(v / 2.0**e).astype(np.int64), e


def force_even(mantissa: np.ndarray) -> np.ndarray:
    """floor(m / 2) * 2: Loihi's mixed-sign weights have an even mantissa (-3 becomes -4)."""
    return (mantissa >> 1) << 1


# Precision options (docs/chip-energy-precision.md, section 3): a weight of k synapses is
# sum_l m_l 2**e_l with even 8-bit m_l, the second 7 bits below the first, a third 6 further.
LAYER_EXPONENT_STEP = WEIGHT_BITS - 1
LATER_LAYER_EXPONENT_STEP = WEIGHT_BITS - 2
# A row group's exponent stays within this many bits of its matrix's: it bounds the aligning shifts.
MAX_EXPONENT_SPREAD = 24


def quantise_weights(data: np.ndarray, rounding: WeightRounding = "floor") -> tuple[np.ndarray, int]:
    """8-bit even mantissas and one block exponent for a synapse matrix's data array: "floor" as
    lava's host code, "nearest" our host-side option, whose mantissas are clipped to +-126 (a
    max |M| within 1 LSB of a power of two rounds to +-128, which no even mantissa of 7 bits'
    magnitude holds; docs/loihi2-fixed-point.md, section 3.3)."""
    if rounding == "floor":
        m, e = to_fixed(data, WEIGHT_BITS)
        return force_even(m), e
    v = np.asarray(data, dtype=float)
    max_abs = float(np.max(np.abs(v), initial=0.0))
    if max_abs == 0.0:
        return np.zeros(v.shape, dtype=np.int64), 0
    e = block_exponent(max_abs, WEIGHT_BITS)
    m = (2 * np.rint(v / 2.0 ** (e + 1))).astype(np.int64)
    limit = 2 ** (WEIGHT_BITS - 1) - 2
    return np.clip(m, -limit, limit), e


@dataclass(frozen=True)
class WeightLayers:
    """A synapse matrix's data as k synapse layers, one array each in the pattern's order: entry
    i weighs sum_l mantissas[l][i] * 2**exponents[l][i], the exponent its row group's; `groups`
    row groups (connection processes per layer)."""

    mantissas: tuple[np.ndarray, ...]
    exponents: tuple[np.ndarray, ...]
    groups: int

    def min_exponent(self) -> int | None:
        """The smallest exponent in use (None for an empty matrix)."""
        return int(min(e.min() for e in self.exponents)) if self.exponents[0].size else None

    def integer_weights(self, unit_exponent: int) -> np.ndarray:
        """The combined weights in units of 2**unit_exponent (all exponents >= it): exact."""
        total = np.zeros(self.mantissas[0].shape, dtype=np.int64)
        for m, e in zip(self.mantissas, self.exponents):
            total += m << (e - unit_exponent)
        return total


def row_groups(n_rows: int, mode: WeightExponents, blocks: tuple = ()) -> tuple[np.ndarray, int]:
    """(group id of every row, number of groups): "matrix" one group, "row" one per row, "block"
    one per named block (name, start, stop) and one more for the rows outside every block."""
    if mode == "matrix" or n_rows == 0:
        return np.zeros(n_rows, dtype=np.int64), 1 if n_rows else 0
    if mode == "row":
        return np.arange(n_rows, dtype=np.int64), n_rows
    group = np.full(n_rows, -1, dtype=np.int64)
    for g, (_, start, stop) in enumerate(blocks):
        group[start:stop] = g
    n = len(blocks)
    if np.any(group < 0):
        group[group < 0] = n
        n += 1
    return group, n


def quantise_weight_layers(data: np.ndarray, entry_rows: np.ndarray, row_group: np.ndarray,
                           n_groups: int, layers: int, rounding: WeightRounding) -> WeightLayers:
    """k-synapse weights, one exponent per row group: the published quantiser per group, then each
    layer the residual so far, nearest even (docs/chip-energy-precision.md, section 3)."""
    v = np.asarray(data, dtype=float)
    entry_group = row_group[entry_rows] if v.size else np.zeros(0, dtype=np.int64)
    group_max = np.zeros(max(n_groups, 1))
    if v.size:
        np.maximum.at(group_max, entry_group, np.abs(v))
    # nearest rounding: the exponent puts max |w| at <= 126 LSB, so no first-layer mantissa
    # clips (the published rule allows up to 128 LSB, and 128 is not an 8-bit even mantissa)
    headroom = 1.0 if rounding == "floor" else 128.0 / 126.0
    top = float(group_max.max(initial=0.0))
    e_matrix = block_exponent(top * headroom, WEIGHT_BITS) if top > 0 else 0
    with np.errstate(divide="ignore"):
        e_group = np.where(group_max > 0,
                           np.ceil(np.log2(np.where(group_max > 0, group_max * headroom, 1.0)))
                           - WEIGHT_BITS + 1, e_matrix).astype(np.int64)
    e_group = np.maximum(e_group, e_matrix - MAX_EXPONENT_SPREAD)
    limit = 2 ** (WEIGHT_BITS - 1) - 2
    mantissas, exponents = [], []
    residual = v
    e_entry = e_group[entry_group] if v.size else np.zeros(0, dtype=np.int64)
    for layer in range(layers):
        scale = np.exp2(-e_entry.astype(float))
        if layer == 0 and rounding == "floor":
            m = force_even(np.floor(residual * scale).astype(np.int64))
        else:
            m = (2 * np.rint(residual * scale / 2)).astype(np.int64)
            m = np.clip(m, -(limit + 2), limit)
        mantissas.append(m)
        exponents.append(e_entry.copy())
        residual = residual - m.astype(float) / scale
        e_entry = e_entry - (LAYER_EXPONENT_STEP if layer == 0 else LATER_LAYER_EXPONENT_STEP)
    return WeightLayers(tuple(mantissas), tuple(exponents), n_groups)


def shift_floor(values: np.ndarray, shift: int) -> np.ndarray:
    """floor(values / 2**shift) for integers; a negative shift is a left shift."""
    if shift >= 0:
        return values >> shift
    return values << (-shift)


def quantise_vector(values: np.ndarray) -> tuple[np.ndarray, bool]:
    """Integer neuron bias floor(v) via the 24-bit mantissa path, and whether a mantissa hit 2**23
    (no signed 24-bit register holds it; the chip's behaviour is unknown, so the value stays)."""
    m, e = to_fixed(values, STATE_BITS)
    overflow = bool(m.size and np.max(np.abs(m)) >= 2 ** (STATE_BITS - 1))
    return shift_floor(m, -e), overflow


def quantise_rhs_with_inf(values: np.ndarray) -> tuple[np.ndarray, bool]:
    """Like `quantise_vector` over the finite entries; +inf rows become INACTIVE_RHS (extension)."""
    v = np.asarray(values, dtype=float)
    finite = np.isfinite(v)
    out = np.full(v.shape, INACTIVE_RHS, dtype=np.int64)
    out[v == -np.inf] = -INACTIVE_RHS
    q, overflow = quantise_vector(v[finite])
    out[finite] = q
    return out, overflow


def quantise_bounds(lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer box [ceil(lb), floor(ub)] (extension); a sub-unit interval at its rounded midpoint."""
    lo = np.full(lb.shape, -UNBOUNDED, dtype=np.int64)
    hi = np.full(ub.shape, UNBOUNDED, dtype=np.int64)
    fl, fu = np.isfinite(lb), np.isfinite(ub)
    lo[fl] = np.clip(np.ceil(lb[fl]), -UNBOUNDED, UNBOUNDED).astype(np.int64)
    hi[fu] = np.clip(np.floor(ub[fu]), -UNBOUNDED, UNBOUNDED).astype(np.int64)
    empty = lo > hi
    if np.any(empty):
        mid = np.round(0.5 * (lb[empty] + ub[empty])).astype(np.int64)
        lo[empty] = mid
        hi[empty] = mid
    return lo, hi


def quantise_state(x_internal: np.ndarray) -> np.ndarray:
    """A float state (e.g. a warm start) -> integer neuron states, rounded to nearest."""
    x = np.nan_to_num(np.asarray(x_internal, dtype=float), nan=0.0, posinf=STATE_MAX,
                      neginf=STATE_MIN)
    return np.clip(np.rint(x), -UNBOUNDED, UNBOUNDED).astype(np.int64)


@dataclass(frozen=True)
class QuantisedProblem:
    """The chip's integer view of a preconditioned problem in its patterns: mantissas and block
    exponents with the correction c (the smallest used), biases P, K, H, the box (extension), the
    values at 2**23 or weights ("<M>_weights") at 2**7 (`vector_overflow`), and with a precision
    option the weights as synapse layers."""

    Q_m: np.ndarray
    Q_e: int
    A_m: np.ndarray
    A_e: int
    G_m: np.ndarray
    G_e: int
    c: int
    P: np.ndarray
    K: np.ndarray
    H: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    vector_overflow: tuple[str, ...]
    Q_layers: WeightLayers | None = None
    A_layers: WeightLayers | None = None
    G_layers: WeightLayers | None = None

    @property
    def layered(self) -> bool:
        return self.Q_layers is not None


def overflowing_weights(Q_m: np.ndarray, A_m: np.ndarray, G_m: np.ndarray) -> tuple[str, ...]:
    """"Q_weights", ... for each matrix holding a mantissa of magnitude 2**7 (floor rounding of a
    max |M| that is an exact power of two): no 8-bit even mantissa, so the chip's behaviour is
    unknown; flagged like the vectors' 2**23."""
    return tuple(f"{name}_weights" for name, m in (("Q", Q_m), ("A", A_m), ("G", G_m))
                 if m.size and np.max(np.abs(m)) >= 2 ** (WEIGHT_BITS - 1))


RowGroups = tuple[tuple[np.ndarray, int], tuple[np.ndarray, int], tuple[np.ndarray, int]]


def weight_row_groups(pre: PreconditionedProblem, mode: WeightExponents, eq_blocks: tuple = (),
                      ineq_blocks: tuple = ()) -> RowGroups:
    """(group of every row, groups) for Q, A and G under a `settings.WeightExponents` mode; in "block"
    mode Q is one group (the QP names constraint rows only)."""
    q_mode = "matrix" if mode == "block" else mode
    return (row_groups(pre.n_variables, q_mode), row_groups(pre.n_eq, mode, eq_blocks),
            row_groups(pre.n_ineq, mode, ineq_blocks))


def quantise_problem(pre: PreconditionedProblem, weight_rounding: WeightRounding = "floor",
                     weight_synapses: int = 1,
                     groups: RowGroups | None = None) -> QuantisedProblem:
    """Quantise weights, biases and bounds of a preconditioned, scaled problem; with a precision
    option (`groups` from `weight_row_groups`, or `weight_synapses` > 1) also as synapse layers."""
    Q_m, Q_e = quantise_weights(pre.Q, weight_rounding)
    A_m, A_e = quantise_weights(pre.A, weight_rounding)
    G_m, G_e = quantise_weights(pre.G, weight_rounding)
    # Exponents of empty matrices are meaningless: leave them out of the correction.
    c = min([Q_e] + ([A_e] if pre.n_eq else []) + ([G_e] if pre.n_ineq else []))
    A_e, G_e = (A_e if pre.n_eq else c), (G_e if pre.n_ineq else c)
    P, p_over = quantise_vector(pre.p)
    K, k_over = quantise_vector(pre.k)
    H, h_over = quantise_rhs_with_inf(pre.h)
    lb, ub = quantise_bounds(pre.lb, pre.ub)
    overflow = (tuple(n for n, f in (("p", p_over), ("k", k_over), ("h", h_over)) if f)
                + overflowing_weights(Q_m, A_m, G_m))
    layers: dict[str, WeightLayers | None] = {"Q": None, "A": None, "G": None}
    if groups is not None or weight_synapses > 1:
        groups = groups or weight_row_groups(pre, "matrix")
        for name, pattern, data, (group, n_groups) in zip(
                "QAG", (pre.Q_pattern, pre.A_pattern, pre.G_pattern), (pre.Q, pre.A, pre.G),
                groups):
            layers[name] = quantise_weight_layers(data, pattern.rows, group, n_groups,
                                                  weight_synapses, weight_rounding)
    return QuantisedProblem(Q_m=Q_m, Q_e=Q_e, A_m=A_m, A_e=A_e, G_m=G_m, G_e=G_e, c=c, P=P, K=K,
                            H=H, lb=lb, ub=ub, vector_overflow=overflow, Q_layers=layers["Q"],
                            A_layers=layers["A"], G_layers=layers["G"])

