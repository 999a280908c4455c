"""`run_walk(config)`: one closed-loop walk, importable, with its outputs (summary.json, .rrd);
everything it depends on is in the frozen `WalkConfig`."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments.runs.hooks import ProgressHook, RecorderHook
from mpc.controller import MpcConfig
from mpc.reference import CommandProfile, VelocityCommand
from robots.loader import DEFAULT_MJCF_PATH
from sim.closed_loop import LoopConfig

SUMMARY_FILE = "summary.json"
RECORDING_FILE = "recording.rrd"
# Simulated seconds per recorder batch. Rerun keeps a few kB per chunk until it writes the file's
# footer (one chunk per entity per batch), so memory grows with the number of batches
# (`quadmpc bench soak`, README).
RECORDING_BATCH_S = 10.0


@dataclass(frozen=True)
class WalkConfig:
    """One closed-loop run (the same config and seed give the same result): a registered solver
    and its settings (None: its defaults), the shadow reference (`experiments.runs.shadow`), and
    a `sim.terrain` terrain generated into the scene from the loop's seed (None: the robot
    file's floor)."""

    mpc: MpcConfig = field(default_factory=MpcConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    command: CommandProfile = field(
        default_factory=lambda: CommandProfile.constant(VelocityCommand(0.5, 0.0, 0.0)))
    solver: str = "osqp"
    solver_settings: Any = None
    output_dir: Path = Path("runs/walk")
    record: bool = True
    robot_path: Path = DEFAULT_MJCF_PATH
    model_cache_dir: Path | None = None
    progress: bool = True
    name: str = "walk"
    reference: str = "none"  # shadow reference solver: "piqp", "osqp", "clarabel" or "none"
    terrain: Any = None


@dataclass
class WalkResult:
    summary: dict[str, Any]
    outcome: Any
    summary_path: Path
    recording_path: Path | None


def build_scene_for(config: WalkConfig):
    """(robot, scene): the robot file loaded and the config's terrain generated around it."""
    from robots.loader import load_robot
    from sim.terrain import build_scene

    robot = load_robot(config.robot_path)
    return robot, build_scene(robot, config.terrain, seed=config.loop.seed)


def build_components(config: WalkConfig, robot=None, scene=None):
    """Robot, compiled centroidal model, solver workspace and controller for a config (the robot
    and scene from `build_scene_for` unless given). The controller sees the scene's ground only
    through its ray-cast height query."""
    from mpc.centroidal_model import CentroidalModel
    from mpc.controller import MpcController
    from qp.registry import make_solver

    if robot is None or scene is None:
        robot, scene = build_scene_for(config)
    model = CentroidalModel(robot, cache_dir=config.model_cache_dir)
    kwargs = {} if config.solver_settings is None else {"settings": config.solver_settings}
    solver = make_solver(config.solver, **kwargs)
    controller = MpcController(robot, model, config.mpc, solver, height_query=scene.height_query())
    return robot, model, solver, controller


def run_walk(config: WalkConfig, extra_hooks: tuple = (), extra_scalars=None,
             cost_models: Any = None) -> WalkResult:
    """Run one walk and write its summary (and recording). Falls, an unstable simulation and
    solver failures are data; an exception, Ctrl-C, SIGTERM or SIGHUP still leave a finished
    recording and a summary with its status, then propagate. Nothing in `output_dir` is touched
    before the loop starts (docs/run-lifecycle.md).

    Raises:
        ConfigError: `output_dir` is not a writable folder.
        OutputError: the recording or the summary could not be written (a summary still written
            has status "write_error").
    """
    from experiments.outputs import prepare_output_dir, write_json
    from experiments.runs.provenance import provenance, to_jsonable
    from experiments.signals import signals_deferred
    from mpc.centroidal_state import state_reader
    from sim.closed_loop import ClosedLoop
    from sim.metrics import summarize
    from sim.records import LoopOutcome

    out_dir = prepare_output_dir(config.output_dir, option="output folder")
    prov = provenance(config.loop.seed)
    config_json = to_jsonable(config)
    robot, scene = build_scene_for(config)
    robot, model, solver, controller = build_components(config, robot, scene)
    from experiments.benchmarks.energy_columns import CostModels, TickCostHook

    # each tick priced (solve and whole tick, `cost_models` or the default CPU power)
    costs = TickCostHook(CostModels.default() if cost_models is None else cost_models)
    hooks: list = [costs, *extra_hooks]
    if config.reference != "none":
        from experiments.runs.shadow import ShadowReferenceHook

        hooks.insert(0, ShadowReferenceHook(config.reference, config.mpc.horizon,
                                            config.mpc.formulation))
    recording_path = None
    recorder_hook = None
    if config.record:
        from experiments.recording.writer import RunRecorder

        recording_path = out_dir / RECORDING_FILE
        recorder = RunRecorder(recording_path, scene.mj_model, run_name=config.name,
                               config=config_json, provenance=prov, robot_every_n_steps=1,
                               batch_ticks=max(1, round(RECORDING_BATCH_S
                                                        * config.loop.mpc_rate_hz)))
        recorder_hook = RecorderHook(recorder, config.mpc.friction_coefficient, extra_scalars)
        hooks.append(recorder_hook)
    hooks.append(ProgressHook(config.loop.n_ticks, config.name, config.progress))
    loop = ClosedLoop(robot, controller, state_reader(robot), config.loop, config.command, tuple(hooks),
                      scene=scene)
    try:
        loop.reset()
    except BaseException:
        if recorder_hook is not None:
            recorder_hook.recorder.discard()
        raise
    window_ticks = max(1, int(round(config.mpc.gait.period_s * config.loop.mpc_rate_hz)))
    summary_path = out_dir / SUMMARY_FILE
    write_error = None
    try:
        # each tick with the stop signals held: a stopped run counts exactly the ticks its hooks saw
        loop.run(step_context=signals_deferred)
    finally:
        with signals_deferred():  # a second Ctrl-C or SIGTERM must not cut the summary short
            outcome = loop.last_outcome or LoopOutcome(status="not started")
            summary = summarize(outcome.series, outcome, window_ticks=window_ticks,
                                mpc_rate_hz=config.loop.mpc_rate_hz,
                                friction_coefficient=config.mpc.friction_coefficient)
            from experiments.runs.shadow import shadow_statistics

            shadow = shadow_statistics(outcome.series.extras())
            summary["shadow"] = shadow
            summary["reference"] = config.reference
            gap = shadow.get("cost/gap_rel")
            summary["cost_gap"] = ({k: gap[k] for k in ("mean", "p50", "p95", "max")} if gap
                                   else None)
            summary["cost_per_tick"] = costs.percentiles()
            summary["whole_tick"] = costs.whole_tick_summary()
            summary["sanitized_linearization_stages"] = controller.sanitized_stages
            summary["damped_projection_stages"] = controller.formulation.counters().get(
                "damped_projection_stages", 0)
            summary.update({"robot": robot.name, "solver": config.solver,
                            "horizon": config.mpc.horizon,
                            "formulation": config.mpc.formulation,
                            "stage_dt_s": config.mpc.stage_dt_s, "gait": config.mpc.gait.name,
                            "name": config.name, "provenance": prov, "config": config_json,
                            "recording": str(recording_path) if recording_path else None})
            write_error = recorder_hook.error if recorder_hook is not None else None
            if write_error is not None:
                _drop_stale(recording_path)  # the previous run's recording beside this summary
                recording_path = None
                summary.update({"status": "write_error", "loop_status": outcome.status,
                                "write_errors": [str(write_error)], "recording": None})
            try:
                write_json(summary_path, to_jsonable(summary))
            except Exception:
                _drop_stale(summary_path)
                raise
    if write_error is not None:
        raise write_error
    return WalkResult(summary=summary, outcome=outcome, summary_path=summary_path,
                      recording_path=recording_path)


def _drop_stale(path: Path | None) -> None:
    """Remove an earlier run's file that this run could not replace (so the folder never holds
    a mix of two runs)."""
    if path is not None:
        with contextlib.suppress(OSError):
            path.unlink()
