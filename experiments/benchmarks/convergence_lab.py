"""The convergence lab: score an emulator configuration offline, in seconds, by what moves the robot.

A lab sequence is a window of consecutive closed-loop ticks of one scenario (OSQP in the loop on
the chip-native QPs, the QPs the emulator is compared on), captured once with every QP and the
start the controller gave it (`experiments.capture.qp_capture`). A candidate configuration
replays each window and is scored on every tick against the exact optimum of that tick's QP (a
sparse KKT solve: the chip-native QPs are equality-only; checked against Clarabel):

    force error     mean |f - f*| over the first `FIRST_STAGES` stages' contact forces [N]:
                    what the robot applies next
    u0 error        max |u_0 - u_0*| [N]
    x1 error        max |x_1 - x_1*| (the first predicted state)
    cost gap        (J(z_f) - J*) / (J* + c) at z_f = the formulation's `feasible_point` of the
                    plan (its forces rolled out through the QP's own rows): cannot undercut 0
    eq residual     ||A z - b|| / ||b||
    velocity pull   ||mean_t (v*_1 - v_ref)|| / ||mean_t (v_1 - v_ref)||: how much harder than the
                    optimum the plan pulls the predicted CoM velocity of stage 1 (of the plan's
                    rollout, as for the cost gap) toward the tracking reference v_ref (the QP's
                    unconstrained minimiser), on average over the window; > 1 more, < 1 less
    failed          solves the controller would not apply

How a window is replayed (`REPLAYS`):
  * "chained" (the default): the emulator's start comes from its own previous solution in the
    chain, as in the closed loop. The capture's QPs are linearised along OSQP's plans, in
    deviation coordinates around each tick's linearisation point, so the candidate's previous
    plan, shifted one stage, is the capture's start plus the shifted difference between the
    candidate's solution and OSQP's, start_i = w_i + shift(z_{i-1} - z^osqp_{i-1}) (x_0 fixed by
    the measurement), and its duals its own, shifted. Replaying the capturing configuration this
    way reproduces its run bit for bit. The first tick of a window starts from the recorded start
    (OSQP records no duals: then from the previous tick's exact duals, shifted); the first
    `WARMUP_TICKS` ticks are not scored.
  * "per_qp": every QP from the capture's primal start and the previous tick's exact duals
    shifted (the start a perfect predecessor would give): what one solve does from a good start,
    without the chain's accumulated error.
The chain is what the closed loop does to the solver (the duals are carried across ticks, and
the emulator's per-tick convergence is far from complete: docs/convergence-lab.md); per_qp is
kept as the contrast the validation measures.

The headline score is the geometric mean over sequences of the force error [N] (OSQP's own plans,
scored the same way, are listed beside: on these QPs OSQP in the loop is within ~0.01 N of the
optimum). `experiments.benchmarks.lab_validation` ranks it, and each other score, against
closed-loop speed errors. No distance to the optimum ranks the configurations that walk (the
closed loop tracks better than the exact plans do); the velocity pull ranks them better, but it
was found on the configurations it ranks and is not the headline (docs/convergence-lab.md).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from experiments.benchmarks.lab_metrics import geometric_mean
from experiments.exceptions import ConfigError
from mpc import centroidal_indices as ix

FIRST_STAGES = 3
WARMUP_TICKS = 10
REPLAYS = ("chained", "per_qp")
EXACT_FILE = "lab_exact.npz"


@dataclass(frozen=True)
class SequenceSpec:
    """One lab sequence: a window of a scenario's closed loop (seed 0 unless given).

    Attributes:
        scenario: a built-in scenario name (`experiments/suites/builtin/scenarios`).
        horizon: MPC stages N.
        foot_velocity_rows: the chip-native variant that keeps the joint velocities and the
            foot-velocity rows (the paper's layout, 48 variables per stage).
        start_s, duration_s: the window [s].
    """

    scenario: str
    horizon: int = 25
    foot_velocity_rows: bool = False
    start_s: float = 2.0
    duration_s: float = 2.0

    @property
    def name(self) -> str:
        return f"{self.scenario}@N{self.horizon}" + ("/foot-rows" if self.foot_velocity_rows
                                                     else "")

    @property
    def folder(self) -> str:
        return self.name.replace("@", "_").replace("/", "_")

    def walk_config(self, solver: str, settings: Any, output_dir: Path, seed: int = 0,
                    duration_s: float | None = None, name: str | None = None) -> Any:
        """The `WalkConfig` of this sequence's scenario (the whole of it unless `duration_s`) on
        the chip-native QPs at its horizon and layout; no recording, no shadow reference."""
        from experiments.suites.scenario import walk_config
        from experiments.suites.suite import builtin_scenario

        walk = walk_config(builtin_scenario(self.scenario), seed=seed, solver=solver,
                           solver_settings=settings, formulation="chip_native",
                           output_dir=output_dir, record=False, reference="none",
                           duration_s=duration_s, name=name or f"lab-{self.folder}")
        return replace(walk, mpc=replace(walk.mpc, horizon=self.horizon,
                                         project_foot_velocities=not self.foot_velocity_rows))


# Windows where each scenario is at its hardest: on the terrain feature (from x = 1 m), across
# the push (4 s; the stand's at 3 s), across the turn of the start-stop-turn profile (6 s).
_WINDOWS = {"trot_slope_up": 2.5, "trot_slope_down": 2.5, "trot_step": 2.5,
            "trot_low_friction": 2.5, "trot_push_front": 3.8, "trot_push_side": 3.8,
            "stand_push_side": 2.8, "trot_start_stop_turn": 5.5}
STANDARD_SCENARIOS = ("trot_flat", "pace_flat", "bound_flat", "static_walk_flat",
                      "stand_push_side", "trot_slope_up", "trot_slope_down", "trot_step",
                      "trot_rough", "trot_low_friction", "trot_push_front", "trot_push_side",
                      "trot_start_stop_turn", "trot_joint_noise")
SEQUENCE_SETS: dict[str, tuple[SequenceSpec, ...]] = {
    "standard": tuple(SequenceSpec(s, start_s=_WINDOWS.get(s, 2.0)) for s in STANDARD_SCENARIOS),
    "horizons": (SequenceSpec("trot_flat", 100), SequenceSpec("trot_flat", 175,
                                                              duration_s=1.5)),
    "paper_layout": (SequenceSpec("trot_flat", foot_velocity_rows=True),),
}
SEQUENCE_SETS["all"] = sum(SEQUENCE_SETS.values(), ())


def parse_sequence(text: str) -> SequenceSpec:
    """'SCENARIO@N<h>[/foot-rows]' or a set name of `SEQUENCE_SETS` (use `sequences_from`).

    Raises:
        ConfigError: a malformed name.
    """
    scenario, _, rest = text.partition("@")
    horizon, foot = 25, False
    if rest:
        head, _, tail = rest.partition("/")
        if not head.startswith("N") or not head[1:].isdigit() or tail not in ("", "foot-rows"):
            raise ConfigError(f"lab sequence {text!r}: expected SCENARIO@N<horizon>[/foot-rows]")
        horizon, foot = int(head[1:]), tail == "foot-rows"
    start = _WINDOWS.get(scenario, 2.0)
    return SequenceSpec(scenario, horizon, foot, start, 1.5 if horizon > 150 else 2.0)


def sequences_from(text: str) -> tuple[SequenceSpec, ...]:
    """Comma-separated sequence names or set names."""
    out: list[SequenceSpec] = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        out.extend(SEQUENCE_SETS[item] if item in SEQUENCE_SETS else (parse_sequence(item),))
    return tuple(dict.fromkeys(out))


# ---- candidates ---------------------------------------------------------------------------------
_STEP_CHOICE_KEYS = ("mu_floor_fraction", "schedule_product_cap", "curvature_margin",
                     "mantissa_bits")
_SCHEDULE_KEYS = {"alpha_halving": ("alpha_schedule", ("d_idx", "d_int", "d_fac")),
                  "beta_doubling": ("beta_schedule", ("g_idx", "g_fac"))}


@dataclass(frozen=True)
class Candidate:
    """An emulator configuration: the chip-native closed-loop defaults with `options` changed.

    `options` are `NeuroSettings` option names (`with_options`), the `StepSizeChoice` fields
    (mu_floor_fraction, schedule_product_cap, curvature_margin, mantissa_bits), and
    alpha_halving = "d_idx:d_int:d_fac", beta_doubling = "g_idx:g_fac" for the schedules.
    """

    label: str
    options: tuple[tuple[str, Any], ...] = ()

    def settings(self) -> Any:
        """The `NeuroSettings` it runs.

        Raises:
            ConfigError: an unknown option or a value the settings refuse (names both).
        """
        from experiments.runs.solver_settings import neuro_settings
        from neuro_solver.exceptions import SettingsError
        from neuro_solver.settings import AlphaSchedule, BetaSchedule

        options = dict(self.options)
        try:
            settings = neuro_settings("neuro", formulation="chip_native",
                                      iterations=options.pop("iterations", None))
            choice = {k: options.pop(k) for k in _STEP_CHOICE_KEYS if k in options}
            if choice:
                options["step_choice"] = replace(settings.host.step_choice, **choice)
            for key, (name, fields_) in _SCHEDULE_KEYS.items():
                if key in options:
                    values = [int(v) for v in str(options.pop(key)).split(":")]
                    schedule = AlphaSchedule if name == "alpha_schedule" else BetaSchedule
                    options[name] = schedule(**dict(zip(fields_, values, strict=True)))
            return settings.with_options(**options)
        except (SettingsError, ValueError, TypeError) as exc:
            raise ConfigError(f"lab candidate {self.label!r}: {exc}") from exc

    @classmethod
    def parse(cls, text: str) -> Candidate:
        """'LABEL:key=value,key=value' (ints, floats, true/false, words)."""
        label, _, rest = text.partition(":")
        if not label:
            raise ConfigError(f"lab candidate {text!r}: expected LABEL:key=value,...")
        options = []
        for item in (t.strip() for t in rest.split(",") if t.strip()):
            key, sep, value = item.partition("=")
            if not sep:
                raise ConfigError(f"lab candidate {text!r}: {item!r} is not key=value")
            options.append((key.strip(), _value(value.strip())))
        return cls(label, tuple(options))


def _value(text: str) -> Any:
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _grid(budgets: tuple[int, ...], stages: tuple[int, ...]) -> tuple[Candidate, ...]:
    return tuple(Candidate(f"c{c}-{it}", (("iterations", it), ("condensing_stages", c)))
                 for c in stages for it in budgets)


CANDIDATE_SETS: dict[str, tuple[Candidate, ...]] = {
    # the closed-loop validation: budgets and condensing, and single levers at 55 iterations
    # (every "c0" names its condensing: the chip-native default is no longer 0)
    "validation": _grid((25, 55, 100), (0, 5)) + (
        Candidate("c0-75", (("iterations", 75), ("condensing_stages", 0))),
        Candidate("c2-55", (("iterations", 55), ("condensing_stages", 2))),
        Candidate("c10-55", (("iterations", 55), ("condensing_stages", 10))),
        Candidate("c5-40", (("iterations", 40), ("condensing_stages", 5))),
        Candidate("c0-55-mu0.01", (("iterations", 55), ("condensing_stages", 0),
                                   ("mu_floor_fraction", 0.01))),
        Candidate("c0-55-retune", (("iterations", 55), ("condensing_stages", 0),
                                   ("retune_on_update", True))),
        Candidate("c5-55-float", (("iterations", 55), ("condensing_stages", 5),
                                  ("precision", "float")))),
    "condensing": _grid((55,), (0, 1, 2, 3, 4, 5, 6, 8, 10, 13)),
    "budget": _grid((25, 40, 55, 75, 100), (0, 5)),
}


# ---- data ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LabSequence:
    """A loaded window: its QPs in tick order, the set-up QP (tick 0: the closed loop's step
    sizes come from it), the exact primal and dual optima, the formulation for feasible points."""

    spec: SequenceSpec
    setup_qp: Any
    entries: tuple[Any, ...]
    exact_z: np.ndarray  # (ticks + 1, n): the tick before the window first
    exact_y: np.ndarray
    formulation: Any


def capture_sequence(spec: SequenceSpec, directory: Path, seed: int = 0) -> None:
    """Run the scenario with OSQP in the loop on the chip-native QPs up to the window's end,
    capturing every tick into `directory`."""
    from experiments.capture.qp_capture import QpCaptureHook
    from experiments.runs.solver_settings import osqp_settings
    from experiments.runs.walk import run_walk

    walk = spec.walk_config("osqp", osqp_settings(formulation="chip_native"), directory / "walk",
                            seed, duration_s=spec.start_s + spec.duration_s,
                            name=f"lab-capture-{spec.folder}")
    hook = QpCaptureHook(directory, metadata={"seed": seed, "sequence": spec.name,
                                              "solver": "osqp", "formulation": "chip_native"})
    run_walk(walk, extra_hooks=(hook,))


def exact_solution(qp: Any) -> tuple[np.ndarray, np.ndarray]:
    """(z*, y*) of an equality-only QP from its KKT system [[P, A'], [A, 0]] (sparse LU)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    n = qp.n_variables
    kkt = sp.bmat([[qp.P, qp.A.T], [qp.A, None]], format="csc")
    solution = spla.splu(kkt).solve(np.concatenate([-qp.q, qp.b]))
    return solution[:n], solution[n:]


def _formulation_for(spec: SequenceSpec, cache: dict[tuple, Any]) -> Any:
    """The controller's formulation of the spec's layout (for `feasible_point`); built once per
    layout from the robot and the compiled model."""
    key = (spec.horizon, spec.foot_velocity_rows)
    if key not in cache:
        from mpc.centroidal_model import CentroidalModel
        from mpc.controller import MpcConfig, MpcController
        from robots.loader import load_robot

        if "model" not in cache:
            robot = load_robot()
            cache["model"] = (robot, CentroidalModel(robot))
        robot, model = cache["model"]
        config = MpcConfig(horizon=spec.horizon, formulation="chip_native",
                           project_foot_velocities=not spec.foot_velocity_rows)
        cache[key] = MpcController(robot, model, config, solver=None).formulation
    return cache[key]


def load_sequence(spec: SequenceSpec, root: Path, seed: int = 0,
                  cache: dict[tuple, Any] | None = None) -> LabSequence:
    """The window of `spec` from `root/<folder>` (captured first when missing), with its exact
    optima (computed once and kept in the folder).

    Raises:
        CaptureError: a capture file is missing or corrupt.
    """
    from experiments.capture.qp_capture import INDEX_FILE, load_captured_qp

    directory = Path(root) / spec.folder
    if not (directory / INDEX_FILE).is_file():
        capture_sequence(spec, directory, seed)
    tick_s = 0.02  # the MPC period of every built-in scenario (50 Hz)
    first = int(round(spec.start_s / tick_s))
    last = int(round((spec.start_s + spec.duration_s) / tick_s))
    entries = tuple(load_captured_qp(directory / f"qp_{t:06d}.npz")
                    for t in range(first - 1, last))
    setup = load_captured_qp(directory / "qp_000000.npz").qp
    ticks = np.array([e.tick for e in entries])
    exact_path = directory / EXACT_FILE
    cached = np.load(exact_path) if exact_path.is_file() else None
    if cached is not None and np.array_equal(cached["ticks"], ticks):
        z, y = cached["z"], cached["y"]
    else:
        solved = [exact_solution(e.qp) for e in entries]
        z, y = np.array([s[0] for s in solved]), np.array([s[1] for s in solved])
        np.savez(exact_path, ticks=ticks, z=z, y=y)
    return LabSequence(spec=spec, setup_qp=setup, entries=entries[1:], exact_z=z, exact_y=y,
                       formulation=_formulation_for(spec, {} if cache is None else cache))


# ---- replay and scores --------------------------------------------------------------------------
@dataclass(frozen=True)
class TickScores:
    """Per-tick scores of one replayed window (arrays over the scored ticks; the velocity
    offsets (ticks, 3) [m/s])."""

    force_error_n: np.ndarray
    u0_error_n: np.ndarray
    x1_error: np.ndarray
    cost_gap: np.ndarray
    eq_residual: np.ndarray
    velocity_offset_mps: np.ndarray
    exact_velocity_offset_mps: np.ndarray
    failed: np.ndarray
    faithful: np.ndarray
    solve_time_s: np.ndarray


def velocity_offset(qp: Any, z: np.ndarray, z_ref: np.ndarray) -> np.ndarray:
    """v_1 - v_ref [m/s] (3,): the CoM velocity of stage 1 of a dynamically consistent plan z
    minus that of the QP's unconstrained minimiser z_ref (the tracking reference)."""
    from mpc.stage_layout import StageLayout

    v = StageLayout.of_qp(qp).x_indices()[1, ix.MOMENTUM_LIN]
    return np.asarray(z, dtype=float)[v] - z_ref[v]


def score_plan(sequence: LabSequence, i: int, z: np.ndarray) -> dict[str, Any]:
    """The scores of plan z on the window's i-th QP against its exact optimum."""
    from mpc.formulation import FormulatedQP
    from mpc.stage_layout import StageLayout

    entry = sequence.entries[i]
    qp = entry.qp
    z_star = sequence.exact_z[i + 1]
    layout = StageLayout.of_qp(qp)
    forces = layout.u_indices()[:, :12]
    first = forces[:FIRST_STAGES]
    feasible = sequence.formulation.feasible_point(
        FormulatedQP(qp=qp, start=entry.warm_start, contact=entry.contact), z)
    j_star = qp.objective(z_star)
    denominator = max(j_star + qp.objective_constant(), 1e-12)
    z_ref = qp.unconstrained_minimiser()
    if z_ref is None:
        raise ConfigError(f"lab QP {qp.name!r}: P is singular, no tracking reference")
    return {"force_error_n": float(np.mean(np.abs(z[first] - z_star[first]))),
            "u0_error_n": float(np.max(np.abs(z[forces[0]] - z_star[forces[0]]))),
            "x1_error": float(np.max(np.abs(z[layout.x_indices()[1]]
                                            - z_star[layout.x_indices()[1]]))),
            "cost_gap": float((qp.objective(feasible) - j_star) / denominator),
            "eq_residual": qp.relative_equality_residual(z),
            "velocity_offset_mps": velocity_offset(qp, feasible, z_ref),
            "exact_velocity_offset_mps": velocity_offset(qp, z_star, z_ref)}


def replayed_plans(sequence: LabSequence, settings: Any, replay: str = "chained"):
    """Yield (i, plan, result, usable) along the window with the emulator at `settings` (see the
    module docstring): the plan is the solution, or the start where the loop would not have
    applied the solve.

    Raises:
        ConfigError: an unknown replay mode.
    """
    from mpc.stage_layout import StageLayout
    from neuro_solver.adapter import NeuroSolver

    if replay not in REPLAYS:
        raise ConfigError(f"lab replay {replay!r} is not one of {REPLAYS}")
    solver = NeuroSolver(settings)
    solver.setup(sequence.setup_qp)
    layout = StageLayout.of_qp(sequence.setup_qp)
    asks_duals = solver.capabilities.dual_warm_start
    # the chain: this solver's previous plan, its duals (None after a failed solve: the
    # controller then passes none) and the plan OSQP applied on that tick
    previous: tuple[np.ndarray, np.ndarray | None, np.ndarray] | None = None
    for i, entry in enumerate(sequence.entries):
        solver.update(entry.qp)
        y: np.ndarray | None
        if previous is None and replay == "chained" and entry.warm_start_y_eq is not None:
            y, start = entry.warm_start_y_eq, entry.warm_start  # the recorded start
        elif replay == "per_qp" or previous is None:
            y = layout.shift_duals(sequence.exact_y[i], np.zeros(0))[0]
            start = entry.warm_start
        else:
            z_prev, y_prev, z_capture = previous
            start = entry.warm_start + layout.shift_plan(z_prev - z_capture, np.zeros(ix.N_STATE))
            y = None if y_prev is None else layout.shift_duals(y_prev, np.zeros(0))[0]
        solver.warm_start(start, **({"y_eq": y} if asks_duals and y is not None else {}))
        result = solver.solve()
        usable = result.status.usable and bool(np.all(np.isfinite(result.x)))
        z = result.x if usable else start
        y_out = result.y_eq if (usable and result.y_eq is not None
                                and np.all(np.isfinite(result.y_eq))) else None
        previous = (z, y_out, entry.solution)
        yield i, z, result, usable


def replay_sequence(sequence: LabSequence, settings: Any, replay: str = "chained",
                    warmup_ticks: int = WARMUP_TICKS) -> TickScores:
    """Replay a window (`replayed_plans`) and score every tick after the warm-up."""
    rows = [{**score_plan(sequence, i, z), "failed": float(not usable),
             "faithful": float(bool(result.extras.get("faithful_to_loihi", False))),
             "solve_time_s": float(result.solve_time_s)}
            for i, z, result, usable in replayed_plans(sequence, settings, replay)
            if i >= warmup_ticks]
    return TickScores(**{k: np.array([r[k] for r in rows]) for k in TickScores.__annotations__})


def osqp_scores(sequence: LabSequence, warmup_ticks: int = WARMUP_TICKS) -> TickScores:
    """The same scores of the plans OSQP applied in the captured run."""
    rows = [{**score_plan(sequence, i, e.solution), "failed": 0.0, "faithful": 0.0,
             "solve_time_s": 0.0}
            for i, e in enumerate(sequence.entries) if i >= warmup_ticks]
    return TickScores(**{k: np.array([r[k] for r in rows]) for k in TickScores.__annotations__})


def velocity_pull(offsets_mps: np.ndarray, exact_offsets_mps: np.ndarray) -> float:
    """||mean exact offset|| / ||mean offset|| over a window's ticks (module docstring)."""
    return float(np.linalg.norm(np.mean(exact_offsets_mps, axis=0))
                 / max(float(np.linalg.norm(np.mean(offsets_mps, axis=0))), 1e-12))


def summarize_scores(scores: TickScores) -> dict[str, float]:
    """Means (median for the cost gap, whose tail is the rollout's) over the scored ticks, and
    the window's velocity pull."""
    return {"force_error_n": float(np.mean(scores.force_error_n)),
            "u0_error_n": float(np.mean(scores.u0_error_n)),
            "x1_error": float(np.mean(scores.x1_error)),
            "cost_gap_p50": float(np.median(scores.cost_gap)),
            "eq_residual": float(np.mean(scores.eq_residual)),
            "velocity_pull": velocity_pull(scores.velocity_offset_mps,
                                           scores.exact_velocity_offset_mps),
            "failed": int(np.sum(scores.failed)), "ticks": int(scores.failed.size),
            "faithful_share": float(np.mean(scores.faithful)),
            "solve_time_ms_p50": float(1e3 * np.median(scores.solve_time_s))}


# ---- the lab ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LabConfig:
    """One lab run.

    Attributes:
        captures_dir: root of the sequences' capture folders (captured there when missing).
        out_dir: where lab.json and lab.md go.
        sequences: the windows to score.
        candidates: the configurations to score.
        replay: "chained" or "per_qp" (module docstring).
        seed: the scenarios' seed.
        segment_s: when given, also the closed-loop segment score of every candidate: each
            window's loop handed over from OSQP's state for this long
            (`experiments.benchmarks.lab_segments`; not an offline score).
    """

    captures_dir: Path = Path("runs/lab/captures")
    out_dir: Path = Path("runs/lab")
    sequences: tuple[SequenceSpec, ...] = SEQUENCE_SETS["standard"]
    candidates: tuple[Candidate, ...] = CANDIDATE_SETS["validation"]
    replay: str = "chained"
    seed: int = 0
    warmup_ticks: int = field(default=WARMUP_TICKS)
    segment_s: float | None = None

    def __post_init__(self) -> None:
        if self.segment_s is not None and not (math.isfinite(self.segment_s)
                                               and self.segment_s > 0):
            raise ConfigError(f"lab segment_s must be a finite number > 0 s, got {self.segment_s}")
        if self.replay not in REPLAYS:
            raise ConfigError(f"lab replay {self.replay!r} is not one of {REPLAYS}")
        if not self.sequences or not self.candidates:
            raise ConfigError("the lab needs at least one sequence and one candidate")
        labels = [c.label for c in self.candidates]
        if len(set(labels)) != len(labels):
            raise ConfigError(f"lab candidate labels repeat: {labels}")


def lab_score(per_sequence: dict[str, dict[str, float]], key: str = "force_error_n") -> float:
    """Geometric mean over sequences of one score (default: the force error [N])."""
    return geometric_mean([s[key] for s in per_sequence.values()])


def run_lab(config: LabConfig, log: Any = print) -> dict[str, Any]:
    """Score every candidate on every sequence; write lab.json and lab.md into out_dir."""
    from experiments.outputs import write_json, write_text
    from experiments.runs.provenance import provenance, to_jsonable

    t_start = time.perf_counter()
    cache: dict[tuple, Any] = {}
    sequences = [load_sequence(s, config.captures_dir, config.seed, cache)
                 for s in config.sequences]
    osqp = {s.spec.name: summarize_scores(osqp_scores(s, config.warmup_ticks))
            for s in sequences}
    results: dict[str, Any] = {}
    for candidate in config.candidates:
        settings = candidate.settings()
        t0 = time.perf_counter()
        per_sequence = {s.spec.name: summarize_scores(replay_sequence(s, settings, config.replay,
                                                                      config.warmup_ticks))
                        for s in sequences}
        results[candidate.label] = {
            "options": dict(candidate.options), "score": lab_score(per_sequence),
            "sequences": per_sequence, "wall_time_s": time.perf_counter() - t0,
            "option_labels": settings.option_labels()}
        log(f"{candidate.label:>16}  score {results[candidate.label]['score']:7.3f}  "
            f"({results[candidate.label]['wall_time_s']:.1f} s)")
    out = {"config": to_jsonable(config), "provenance": provenance(config.seed),
           "first_stages": FIRST_STAGES, "osqp": osqp, "candidates": results}
    if config.segment_s is not None:
        from experiments.benchmarks.lab_segments import run_segments

        out["segments"] = run_segments(config.sequences, config.candidates, config.segment_s,
                                       config.seed, log)
    out["wall_time_s"] = time.perf_counter() - t_start
    Path(config.out_dir).mkdir(parents=True, exist_ok=True)
    write_json(Path(config.out_dir) / "lab.json", to_jsonable(out))
    write_text(Path(config.out_dir) / "lab.md", lab_table(out))
    return out


def lab_table(out: dict[str, Any]) -> str:
    """Markdown: one row per candidate, the headline score, the means over sequences and the
    wall time; with segments, the closed-loop segment score and its wall time beside them, and
    the segments' table (`lab_segments.segment_table`)."""
    segments = out.get("segments")
    seg_head = (f" closed-loop segment ({segments['segment_s']:g} s from OSQP's state), geo. "
                "mean | segment wall [s] |" if segments else "")
    lines = ["| candidate | score: force err, geo. mean [N] | force err, mean [N] | u0 err [N] | x1 err | "
             "cost gap p50 | eq residual | velocity pull, geo. mean | failed | faithful | "
             "offline wall [s] |" + seg_head,
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|---:|" if segments
                                                                        else "")]
    for label, r in out["candidates"].items():
        seqs = r["sequences"].values()

        def mean(key: str, seqs=seqs) -> float:
            return float(np.mean([s[key] for s in seqs]))
        seg = ""
        if segments:
            c = segments["candidates"][label]
            seg = (" fell |" if math.isinf(c["score"]) else f" {c['score']:.3f} |") + \
                f" {c['wall_time_s']:.1f} |"
        lines.append(f"| {label} | {r['score']:.2f} | {mean('force_error_n'):.1f} | "
                     f"{mean('u0_error_n'):.1f} | {mean('x1_error'):.4f} | "
                     f"{mean('cost_gap_p50'):.3f} | {mean('eq_residual'):.3f} | "
                     f"{lab_score(r['sequences'], 'velocity_pull'):.4f} | "
                     f"{sum(s['failed'] for s in seqs)} | {mean('faithful_share'):.2f} | "
                     f"{r['wall_time_s']:.1f} |" + seg)
    osqp = list(out["osqp"].values())

    def osqp_mean(key: str) -> float:
        return float(np.mean([s[key] for s in osqp]))
    lines.append(f"| OSQP (captured) | {lab_score(out['osqp']):.3f} | "
                 f"{osqp_mean('force_error_n'):.1f} | {osqp_mean('u0_error_n'):.1f} | "
                 f"{osqp_mean('x1_error'):.4f} | {osqp_mean('cost_gap_p50'):.3f} | "
                 f"{osqp_mean('eq_residual'):.3f} | {lab_score(out['osqp'], 'velocity_pull'):.4f} | "
                 f"0 | - | - |" + (" 1 | - |" if segments else ""))
    text = "\n".join(lines) + "\n"
    if segments:
        from experiments.benchmarks.lab_segments import segment_table

        text += "\n" + segment_table(segments)
    return text
