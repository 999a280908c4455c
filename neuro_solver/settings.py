"""Settings of the Loihi 2 PIPG emulator and of the textbook PIPG reference, as frozen dataclasses.

`NeuroSettings` groups the emulator's options by concern: what the chip runs (`ChipAlgorithm`),
what the host computes for it (`HostPreprocessing`), options beyond Intel's published solver
(`ChipOptions`) and host-software-only knobs (`Implementation`).

Step sizes follow the lava-optimization convention `value = mantissa * 2**exponent` with a
negative exponent (the right-shift amount on chip is `-exponent`). The schedules count
timesteps, not iterations: iteration j runs at timesteps 2j+1 (constraint neurons) and 2j+2
(gradient neurons).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal, get_args

from neuro_solver.exceptions import SettingsError

# The host scale s's range (2**s multiplies the vectors; beyond it int64 states overflow).
SCALE_EXPONENT_LIMITS = (-40, 40)

# The settings' choices, one type each (`_check_choice` validates them by their arguments).
Precision = Literal["fixed", "float"]
InitialState = Literal["zero", "warm", "previous"]
PreconditionerMethod = Literal["lava", "kkt"]
WeightRounding = Literal["floor", "nearest"]
WeightExponents = Literal["matrix", "block", "row"]
TextbookSchedule = Literal["constant", "theory"]
MAX_WEIGHT_SYNAPSES = 3
# An 8-bit even mantissa spans 252 LSB (-126 ... 126): a wider dead-band would hold any weight.
MAX_WEIGHT_DEADBAND_LSB = 252

# What every option is, against Intel's solver as released ("published"): "chip-realisable" (the
# same neuron programs, another mapping, host-side values or more synapses), "extension" (needs
# neuron programs the published solver lacks). `NeuroSettings.option_labels` applies them.
PUBLISHED = "published"
CHIP_REALISABLE = "chip-realisable"
EXTENSION = "extension"

# A step-size mantissa is a signed 24-bit neuron parameter on chip; 8 bits is what the tutorial
# (160, 7) and our automatic choice use.
MAX_STEP_MANTISSA = 2**23 - 1
MAX_ITERATIONS = 10**7  # PIPG iterations per solve (20 million chip timesteps)
MAX_SHIFT = 62  # int64 arithmetic: larger shifts are meaningless


@dataclass(frozen=True)
class StepSize:
    """A fixed-point step size `mantissa * 2**exponent` (exponent <= 0: a right shift on chip).

    Attributes:
        mantissa: positive integer multiplier, at most 2**23 - 1.
        exponent: non-positive power of two; `-exponent` is the floor right-shift amount.
    """

    mantissa: int
    exponent: int

    def __post_init__(self) -> None:
        if not isinstance(self.mantissa, int) or isinstance(self.mantissa, bool):
            raise SettingsError(f"step mantissa must be an int, got {self.mantissa!r}")
        if not isinstance(self.exponent, int) or isinstance(self.exponent, bool):
            raise SettingsError(f"step exponent must be an int, got {self.exponent!r}")
        if not 1 <= self.mantissa <= MAX_STEP_MANTISSA:
            raise SettingsError(
                f"step mantissa must be in [1, {MAX_STEP_MANTISSA}], got {self.mantissa}"
            )
        if not -MAX_SHIFT <= self.exponent <= 0:
            raise SettingsError(
                f"step exponent must be in [-{MAX_SHIFT}, 0] (a right shift), got {self.exponent}"
            )

    @property
    def value(self) -> float:
        return self.mantissa * 2.0**self.exponent

    @property
    def shift(self) -> int:
        """The chip's right-shift amount, `-exponent`."""
        return -self.exponent

    @classmethod
    def from_value(cls, value: float, mantissa_bits: int = 8) -> StepSize:
        """The largest representable step <= value with a `mantissa_bits`-bit mantissa.

        Rounding down keeps an automatically chosen step inside the convergence region.

        Raises:
            SettingsError: value is not positive and finite, or needs a positive exponent.
        """
        if not (math.isfinite(value) and value > 0):
            raise SettingsError(f"step size must be positive and finite, got {value}")
        if not 1 <= mantissa_bits <= 23:
            raise SettingsError(f"mantissa_bits must be in [1, 23], got {mantissa_bits}")
        exponent = math.floor(math.log2(value)) - mantissa_bits + 1
        exponent = min(exponent, 0)
        if exponent < -MAX_SHIFT:
            raise SettingsError(f"step size {value} is below 2**-{MAX_SHIFT}")
        mantissa = math.floor(value / 2.0**exponent)
        mantissa = min(max(mantissa, 1), MAX_STEP_MANTISSA)
        return cls(mantissa=int(mantissa), exponent=int(exponent))


@dataclass(frozen=True)
class AlphaSchedule:
    """Alpha halving on even timesteps: at t == d_idx, alpha /= 2, d_fac += 1, d_idx += d_int*d_fac.

    Default (100, 100, 0) halves at t = 100, 200, 400, 700, 1100, ... A d_idx of 0 is replaced by
    1, as the chip does.
    """

    d_idx: int = 100
    d_int: int = 100
    d_fac: int = 0

    def __post_init__(self) -> None:
        for name in ("d_idx", "d_int", "d_fac"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise SettingsError(f"alpha schedule {name} must be an int >= 0, got {v!r}")


@dataclass(frozen=True)
class BetaSchedule:
    """Beta doubling on odd timesteps: at t == g_idx, beta *= 2, g_idx += 2*g_fac, g_fac *= 2.

    Default (3, 2) doubles at t = 3, 7, 15, 31, ... = 2**(n+2) - 1.
    """

    g_idx: int = 3
    g_fac: int = 2

    def __post_init__(self) -> None:
        for name in ("g_idx", "g_fac"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise SettingsError(f"beta schedule {name} must be an int >= 0, got {v!r}")


@dataclass(frozen=True)
class SigmaDelta:
    """Sigma-delta message coding (an EXTENSION: the published solver's neurons send their state
    every timestep; here a neuron sends only when its state has moved by more than `threshold`
    since its last message, and the receivers integrate the deltas, as lava's sigma-delta
    neurons do).

    Attributes:
        threshold: the send threshold in state units (LSB of the integer states); 0 sends every
            change, which is bit-identical to plain coding with fewer messages.
        halving_iterations: halve the threshold every this many iterations (0: never), so late
            iterations send finer changes.
    """

    threshold: int = 0
    halving_iterations: int = 0

    def __post_init__(self) -> None:
        _check_int("sigma_delta threshold", self.threshold, 0, 2**40)
        _check_int("sigma_delta halving_iterations", self.halving_iterations, 0, 10**7)


@dataclass(frozen=True)
class StepSizeChoice:
    """How unset step sizes are chosen from curvature bounds (see `neuro_solver.curvature`).

    Attributes:
        curvature_margin: relative inflation of the estimated lambda and sigma. The estimates come
            from Lanczos and approach the true values from below; alpha_0 = 2/(mu + 2 lambda) and
            beta_0 = mu/(2 sigma) satisfy alpha_0 (lambda + beta_0 sigma) = 1 exactly, so lambda
            and sigma must be upper bounds: an underestimate by more than the margin puts the
            first iterations outside the convergence region.
        mu_floor_fraction: mu is replaced by max(mu, fraction * lambda). mu only sets the
            alpha/beta ratio (not the stability product), so a factor-of-2 error is harmless;
            the floor keeps beta_0 > 0 on merely convex problems (mu = 0).
        schedule_product_cap: cap on rho alpha_0 beta_0 sigma, rho being the growth of
            alpha_j beta_j under the chip's schedules (see `neuro_solver.curvature`).
        mantissa_bits: mantissa width of the quantised step sizes (rounded down).
        lanczos_tol: relative tolerance of the eigenvalue estimates.
    """

    curvature_margin: float = 0.05
    mu_floor_fraction: float = 0.01
    schedule_product_cap: float = 1.0
    mantissa_bits: int = 8
    lanczos_tol: float = 1e-3

    def __post_init__(self) -> None:
        if not (math.isfinite(self.curvature_margin) and 0 <= self.curvature_margin <= 10):
            raise SettingsError(f"curvature_margin must be in [0, 10], got {self.curvature_margin}")
        if not (math.isfinite(self.mu_floor_fraction) and 0 < self.mu_floor_fraction <= 1):
            raise SettingsError(
                f"mu_floor_fraction must be in (0, 1], got {self.mu_floor_fraction}"
            )
        if not (math.isfinite(self.schedule_product_cap) and self.schedule_product_cap > 0):
            raise SettingsError(
                f"schedule_product_cap must be positive and finite, got {self.schedule_product_cap}"
            )
        if not 1 <= self.mantissa_bits <= 23:
            raise SettingsError(f"mantissa_bits must be in [1, 23], got {self.mantissa_bits}")
        if not (math.isfinite(self.lanczos_tol) and 0 < self.lanczos_tol < 1):
            raise SettingsError(f"lanczos_tol must be in (0, 1), got {self.lanczos_tol}")


def _check_step(name: str, step: StepSize | float | None, precision: str) -> None:
    if step is None:
        return
    if precision == "fixed":
        if not isinstance(step, StepSize):
            raise SettingsError(
                f"precision='fixed' needs {name} as StepSize(mantissa, exponent), got {step!r}; "
                f"use StepSize.from_value({step!r})"
            )
        return
    if isinstance(step, StepSize):
        return
    if isinstance(step, bool) or not isinstance(step, (int, float)):
        raise SettingsError(f"{name} must be a float or StepSize, got {step!r}")
    if not (math.isfinite(step) and step > 0):
        raise SettingsError(f"{name} must be positive and finite, got {step}")


def _check_int(name: str, value: object, low: int, high: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise SettingsError(f"{name} must be an int in [{low}, {high}], got {value!r}")


def _check_choice(name: str, value: object, choices: Any) -> None:
    """`value` is one of the Literal type `choices`' arguments."""
    allowed = get_args(choices)
    if value not in allowed:
        raise SettingsError(f"{name} must be one of {allowed}, got {value!r}")


def _check_type(name: str, value: object, kind: type) -> None:
    if not isinstance(value, kind):
        raise SettingsError(f"{name} must be {kind.__name__}, got {value!r}")


@dataclass(frozen=True)
class ChipAlgorithm:
    """What the chip runs: PIPG in fixed point (or its float twin), its budget, step sizes and
    schedules, and the neurons' start state.

    Attributes:
        precision: "fixed" (the chip's integer arithmetic) or "float" (the same protocol and
            schedules in float64; isolates what quantisation costs).
        iterations: PIPG iterations per solve; the chip runs 2 * iterations timesteps.
        alpha, beta: initial step sizes. fixed: StepSize(mantissa, exponent); float: a float or a
            StepSize (its value). None: chosen from curvature bounds (`HostPreprocessing.
            step_choice`) and quantised to a StepSize in BOTH precisions, so switching precision
            changes only the arithmetic.
        alpha_schedule, beta_schedule: the chip's halving/doubling schedules (in timesteps).
        initial_state: "zero" always starts from x = 0 (the tutorial); "warm" uses the last
            `warm_start` x when one was given (else zero); "previous" also starts from the last
            solution when no warm start was given since (OSQP's warm_starting behaviour).
        correct_warm_start_quirk: False (the chip) feeds Q*0 and A*0 into the first iteration
            because synapse buffers start empty; True feeds Q x_0 and A x_0 (textbook PIPG).
    """

    precision: Precision = "fixed"
    iterations: int = 300
    alpha: StepSize | float | None = None
    beta: StepSize | float | None = None
    alpha_schedule: AlphaSchedule = field(default_factory=AlphaSchedule)
    beta_schedule: BetaSchedule = field(default_factory=BetaSchedule)
    initial_state: InitialState = "warm"
    correct_warm_start_quirk: bool = False

    def __post_init__(self) -> None:
        _check_choice("precision", self.precision, Precision)
        _check_int("iterations", self.iterations, 1, MAX_ITERATIONS)
        _check_step("alpha", self.alpha, self.precision)
        _check_step("beta", self.beta, self.precision)
        _check_type("alpha_schedule", self.alpha_schedule, AlphaSchedule)
        _check_type("beta_schedule", self.beta_schedule, BetaSchedule)
        _check_choice("initial_state", self.initial_state, InitialState)


@dataclass(frozen=True)
class HostPreprocessing:
    """What the host computes before the chip runs (the chip runs the resulting values
    unchanged): preconditioning, quantisation, scale, step sizes, start states.

    Attributes:
        preconditioner: "lava" (Ruiz on Q for D, Ruiz on A for E: lava's host code) or "kkt"
            (our host-side option, NOT lava's: D from OSQP's modified Ruiz on the KKT matrix,
            `ruiz_iterations` passes, E = 0.99 / row 2-norms of A D).
        ruiz_iterations: Ruiz equilibration passes (0 disables it).
        equilibrate_A_after_D: compute A's Ruiz factor E on A D instead of the raw A (NOT what
            lava does; see `neuro_solver.preconditioning`).
        weight_rounding: rounding of the 8-bit weight mantissas: "floor" (lava's host code) or
            "nearest" (our option).
        scale_exponent: host scale s; p, k, h and bounds are multiplied by 2**s so the integer
            states resolve the solution (s >= 12 for O(1) solutions). The readout divides it out.
        step_choice: how unset step sizes are chosen.
        retune_on_update: recompute automatic step sizes on every `update` (costs a Lanczos run);
            False keeps the ones chosen at `setup`.
        dual_warm_start: ask the MPC controller to pass the previous tick's duals shifted by one
            stage to `warm_start` (the constraint neurons then start from w = 2**s y / E instead
            of zero; our addition, the tutorial starts w at zero).
        hold_scaling: keep the Ruiz factors of the first QP for every later one, so the weights
            the chip holds change only where the QP's values do (the upload shrinks).
        power_of_two_scaling: round every Ruiz factor to the nearest power of two, so a weight
            changes with its factor only when the factor moves by a doubling.
        weight_refresh_ticks: send new weights every this many updates (and whenever a value
            becomes or stops being zero: a contact switch), only the biases in between: the chip
            then solves with the last refresh's weights (1: every update).
        weight_deadband_lsb: 0 writes every weight mantissa that changed; d > 0 writes one only
            when this update's mantissa differs from the one the chip holds by more than d LSB of
            the matrix's exponent, so the chip solves with weights within d LSB of this update's
            quantisation (fixed precision, published weights; the mantissas are even, so d = 1
            holds nothing). An exponent change rewrites the matrix (`neuro_solver.deadband`).
        cost_deadband_lsb: the cost matrix Q's own dead-band (None: `weight_deadband_lsb`): the
            closed loop tolerates a far wider one on Q than on the dynamics rows A.
        deadband_exact_stages: with a dead-band, the weights on the variables of the horizon's
            first this many stages are written whenever they change (d = 0 there): they set the
            plan the robot applies. The QP must declare its stages (`qp.problem.HORIZON_KEY`).
        condensing_stages: 0 solves the QP as given; c >= 1 has the host eliminate the states
            inside every block of c stages through their dynamics rows first, so the chip solves
            the same QP as a chain of N / c blocks (`neuro_solver.condensing`; the QP must declare
            its stage structure and have equality rows only).
    """

    preconditioner: PreconditionerMethod = "lava"
    ruiz_iterations: int = 5
    equilibrate_A_after_D: bool = False
    weight_rounding: WeightRounding = "floor"
    scale_exponent: int = 0
    step_choice: StepSizeChoice = field(default_factory=StepSizeChoice)
    retune_on_update: bool = False
    dual_warm_start: bool = False
    hold_scaling: bool = False
    power_of_two_scaling: bool = False
    weight_refresh_ticks: int = 1
    weight_deadband_lsb: int = 0
    cost_deadband_lsb: int | None = None
    deadband_exact_stages: int = 0
    condensing_stages: int = 0

    def __post_init__(self) -> None:
        _check_int("weight_refresh_ticks", self.weight_refresh_ticks, 1, 10**6)
        _check_int("weight_deadband_lsb", self.weight_deadband_lsb, 0, MAX_WEIGHT_DEADBAND_LSB)
        if self.cost_deadband_lsb is not None:
            _check_int("cost_deadband_lsb", self.cost_deadband_lsb, 0, MAX_WEIGHT_DEADBAND_LSB)
        _check_int("deadband_exact_stages", self.deadband_exact_stages, 0, 10**4)
        if self.deadband_exact_stages and not self.has_deadband:
            raise SettingsError(f"deadband_exact_stages={self.deadband_exact_stages} grades a "
                                "weight dead-band: it needs weight_deadband_lsb or "
                                f"cost_deadband_lsb > 0, got {self.weight_deadband_lsb} and "
                                f"{self.cost_deadband_lsb}")
        _check_choice("preconditioner", self.preconditioner, PreconditionerMethod)
        _check_int("condensing_stages", self.condensing_stages, 0, 10**4)
        _check_int("ruiz_iterations", self.ruiz_iterations, 0, 100)
        _check_choice("weight_rounding", self.weight_rounding, WeightRounding)
        _check_int("scale_exponent", self.scale_exponent, *SCALE_EXPONENT_LIMITS)
        _check_type("step_choice", self.step_choice, StepSizeChoice)

    @property
    def has_deadband(self) -> bool:
        """Some weight is held within a dead-band (`neuro_solver.deadband`)."""
        return bool(self.weight_deadband_lsb or self.cost_deadband_lsb)


@dataclass(frozen=True)
class ChipOptions:
    """Options beyond Intel's solver as released: precision the chip can realise with more
    connection processes, and message coding its neurons would need new programs for.

    Attributes:
        weight_exponents: "matrix" (published: one block exponent per synapse matrix), "block"
            (one per named row block of the QP) or "row" (one per row): chip-realisable, one
            connection process per group, each with its own weight exponent.
        weight_synapses: 8-bit synapses combined per weight (1 published; 2 or 3
            chip-realisable: w ~ m_1 2**e + m_2 2**(e-7) + ..., one more connection process per
            layer); more than 1 needs weight_rounding="nearest".
        sigma_delta: `SigmaDelta` message coding (extension; fixed precision); None sends every
            non-zero state (published).
    """

    weight_exponents: WeightExponents = "matrix"
    weight_synapses: int = 1
    sigma_delta: SigmaDelta | None = None

    def __post_init__(self) -> None:
        _check_choice("weight_exponents", self.weight_exponents, WeightExponents)
        _check_int("weight_synapses", self.weight_synapses, 1, MAX_WEIGHT_SYNAPSES)
        if self.sigma_delta is not None:
            _check_type("sigma_delta", self.sigma_delta, SigmaDelta)

    @property
    def published_weights(self) -> bool:
        """One exponent per matrix and one synapse per weight (Intel's quantiser)."""
        return self.weight_exponents == "matrix" and self.weight_synapses == 1

    @property
    def published(self) -> bool:
        """Published weights and plain messages (Intel's solver)."""
        return self.published_weights and self.sigma_delta is None


@dataclass(frozen=True)
class Implementation:
    """Host software only: what the emulator records, not what the chip computes.

    Attributes:
        count_events: record per-iteration messages and synaptic operations (cheap, on by
            default).
    """

    count_events: bool = True


_GROUPS: dict[str, type] = {"algorithm": ChipAlgorithm, "host": HostPreprocessing,
                            "chip_options": ChipOptions, "implementation": Implementation}
# Every option's group, by its name (the names are unique across the groups).
OPTION_GROUPS: dict[str, str] = {f.name: group for group, cls in _GROUPS.items()
                                 for f in fields(cls)}


@dataclass(frozen=True)
class NeuroSettings:
    """Settings of the Loihi 2 PIPG emulator (`NeuroSolver`), by concern.

    Defaults reproduce the lava tutorial-01 hardware run except the step sizes, which are chosen
    automatically when unset (the tutorial's are alpha=StepSize(160, -8), beta=StepSize(7, -10)).
    `with_options(name=value, ...)` changes options by name whatever their group.

    Attributes:
        algorithm: what the chip runs (`ChipAlgorithm`).
        host: the host's preprocessing (`HostPreprocessing`).
        chip_options: precision and message options beyond the published solver (`ChipOptions`).
        implementation: host-software-only knobs (`Implementation`).
    """

    algorithm: ChipAlgorithm = field(default_factory=ChipAlgorithm)
    host: HostPreprocessing = field(default_factory=HostPreprocessing)
    chip_options: ChipOptions = field(default_factory=ChipOptions)
    implementation: Implementation = field(default_factory=Implementation)

    def __post_init__(self) -> None:
        for name, cls in _GROUPS.items():
            _check_type(name, getattr(self, name), cls)
        options = self.chip_options
        if options.weight_synapses > 1 and self.host.weight_rounding != "nearest":
            raise SettingsError(f"weight_synapses={options.weight_synapses} needs "
                                f"weight_rounding='nearest' (a floor-rounded first synapse leaves "
                                f"residuals the next one cannot hold), got "
                                f"{self.host.weight_rounding!r}")
        if self.host.has_deadband and (self.algorithm.precision != "fixed"
                                       or not options.published_weights):
            raise SettingsError(f"the weight dead-band (weight_deadband_lsb="
                                f"{self.host.weight_deadband_lsb}, cost_deadband_lsb="
                                f"{self.host.cost_deadband_lsb}) holds the mantissas of the "
                                "published quantiser (fixed precision, one exponent per matrix, "
                                f"one synapse per weight), got precision="
                                f"{self.algorithm.precision!r}, weight_exponents="
                                f"{options.weight_exponents!r}, weight_synapses="
                                f"{options.weight_synapses}")
        if options.sigma_delta is not None and self.algorithm.precision != "fixed":
            raise SettingsError("sigma_delta coding runs in fixed precision, got "
                                f"precision={self.algorithm.precision!r}")

    def with_options(self, **options: Any) -> NeuroSettings:
        """A copy with the named options changed, each in its group (`OPTION_GROUPS`).

        Raises:
            SettingsError: an unknown option name, or a value its group refuses.
        """
        unknown = sorted(set(options) - set(OPTION_GROUPS))
        if unknown:
            raise SettingsError(f"unknown emulator option(s) {unknown}; the options are "
                                f"{sorted(OPTION_GROUPS)}")
        changes: dict[str, dict[str, Any]] = {}
        for name, value in options.items():
            changes.setdefault(OPTION_GROUPS[name], {})[name] = value
        return replace(self, **{group: replace(getattr(self, group), **values)
                                for group, values in changes.items()})

    @property
    def iterations(self) -> int:
        """The budget per solve (`algorithm.iterations`), under the name every PIPG solver's
        settings give it (`TextbookPipgSettings.iterations`)."""
        return self.algorithm.iterations

    def option_labels(self, extensions_used: tuple[str, ...] | list[str] = ()) -> dict[str, str]:
        """The label of every option in use that departs from the lava tutorial's run, plus the
        arithmetic: published / chip-realisable / extension (see the module constants).

        Host-side choices (step sizes, preconditioner, rounding, scale, initial states) change
        only the values the chip is loaded with: chip-realisable.
        """
        t = NeuroSettings.loihi_tutorial()
        a, h, o = self.algorithm, self.host, self.chip_options
        labels: dict[str, str] = {"precision": PUBLISHED if a.precision == "fixed" else EXTENSION}
        host = {"preconditioner": h.preconditioner != t.host.preconditioner,
                "weight_rounding": h.weight_rounding != t.host.weight_rounding,
                "scale_exponent": h.scale_exponent != t.host.scale_exponent,
                "equilibrate_A_after_D": h.equilibrate_A_after_D,
                "dual_warm_start": h.dual_warm_start,
                "hold_scaling": h.hold_scaling,
                "power_of_two_scaling": h.power_of_two_scaling,
                "weight_refresh_ticks": h.weight_refresh_ticks != 1,
                "weight_deadband_lsb": h.weight_deadband_lsb > 0,
                "cost_deadband_lsb": h.cost_deadband_lsb is not None,
                "deadband_exact_stages": h.deadband_exact_stages > 0,
                "initial_state": a.initial_state != t.algorithm.initial_state,
                "condensing_stages": h.condensing_stages > 0}
        labels.update({name: CHIP_REALISABLE for name, used in host.items() if used})
        # priming the synapse buffers with x_0 takes one extra timestep of the same programs
        if a.correct_warm_start_quirk:
            labels["correct_warm_start_quirk"] = CHIP_REALISABLE
        labels["weight_exponents"] = (PUBLISHED if o.weight_exponents == "matrix"
                                      else CHIP_REALISABLE)
        labels["weight_synapses"] = PUBLISHED if o.weight_synapses == 1 else CHIP_REALISABLE
        if o.sigma_delta is not None:
            labels["sigma_delta"] = EXTENSION
        labels.update({name: EXTENSION for name in extensions_used})
        return labels

    @classmethod
    def closed_loop(cls, **overrides: Any) -> NeuroSettings:
        """The emulator's closed-loop defaults (`quadmpc walk/compare`), chosen from the measurements in
        docs/neuro-closed-loop.md: s = 12 (the states resolve O(1e-3) of the preconditioned
        solution) and nearest weight rounding (floor turns the MPC's many tiny negative A entries
        into -2 LSB weights) plus three host-side choices the chip runs unchanged, none of them
        lava's: the "kkt" preconditioner, the previous tick's duals shifted one stage as the
        constraint neurons' start state, and 1000 iterations (the smallest budget that completes the
        default trot on the hard-constrained QPs). Keep iterations below ~1400: the 8-bit alpha
        mantissa reaches 0 after 8 halvings while beta keeps doubling, and the fixed run diverges.
        Chip faithfulness is unchanged: friction rows and bounds remain extensions. `overrides` as
        in `with_options`."""
        base: dict[str, Any] = {"precision": "fixed", "iterations": 1000, "scale_exponent": 12,
                                "weight_rounding": "nearest", "preconditioner": "kkt",
                                "ruiz_iterations": 10, "dual_warm_start": True}
        return cls().with_options(**{**base, **overrides})

    @classmethod
    def loihi_tutorial(cls, **overrides: Any) -> NeuroSettings:
        """The settings of the published tutorial-01 Loihi 2 run (the golden test); `overrides`
        as in `with_options`."""
        base: dict[str, Any] = {
            "precision": "fixed", "iterations": 300, "alpha": StepSize(160, -8),
            "beta": StepSize(7, -10), "ruiz_iterations": 5, "scale_exponent": 0,
            "initial_state": "zero", "weight_rounding": "floor", "equilibrate_A_after_D": False,
            "correct_warm_start_quirk": False,
        }
        return cls().with_options(**{**base, **overrides})


@dataclass(frozen=True)
class TextbookPipgSettings:
    """Settings of the textbook float PIPG (Yu, Elango, Acikmese), the algorithm's reference.

    One iteration, no timestep protocol, no warm-start quirk, projections native:
        x+ = pi_X(x - alpha (Q x + p + H' v));  w+ = pi_K(w + beta (H x+ - g));
        v+ = pi_K(w+ + beta (H x+ - g))
    with K = {0} for equality rows and the non-negative orthant for inequality rows.

    Attributes:
        iterations: PIPG iterations per solve.
        ruiz_iterations: the same host-side Ruiz preconditioning as the emulator.
        schedule: "constant": alpha = 2/(sqrt(lambda^2 + 4 omega sigma) + lambda),
            beta = omega alpha (alpha (lambda + beta sigma) = 1); "theory": alpha_j =
            2/((j+1) mu + 2 lambda), beta_j = (j+1) mu / (2 sigma) (needs mu > 0).
        omega: beta/alpha ratio of the constant schedule; None uses lambda / sigma.
        step_choice: curvature estimation margins (shared with the emulator).
    """

    iterations: int = 300
    ruiz_iterations: int = 5
    schedule: TextbookSchedule = "constant"
    omega: float | None = None
    step_choice: StepSizeChoice = field(default_factory=StepSizeChoice)

    def __post_init__(self) -> None:
        _check_int("iterations", self.iterations, 1, MAX_ITERATIONS)
        _check_int("ruiz_iterations", self.ruiz_iterations, 0, 100)
        _check_choice("schedule", self.schedule, TextbookSchedule)
        if self.omega is not None and not (math.isfinite(self.omega) and self.omega > 0):
            raise SettingsError(f"omega must be positive and finite, got {self.omega}")
        _check_type("step_choice", self.step_choice, StepSizeChoice)
