"""QP capture: hook -> folder -> load round trip, qpsolvers export, replay determinism, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments.capture.qp_capture import (
    CAPTURE_FORMAT,
    CAPTURE_VERSION,
    QpCaptureHook,
    load_capture,
    load_captured_qp,
)
from experiments.exceptions import CaptureError
from mpc.stage_layout import StageLayout
from tests.helpers.capture import export_capture, replay

HORIZON = 5


class _KeepQps:
    """Keeps every tick's QP in memory: the independent side of the round trip."""

    def __init__(self) -> None:
        self.qps: dict[int, object] = {}

    def on_tick(self, loop, record) -> None:
        self.qps[record.tick] = record.plan.qp

    def on_end(self, loop, outcome) -> None:
        pass


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    """A 0.3 s trot at N = 5 captured tick by tick (and the QPs as the loop saw them)."""
    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig

    root = tmp_path_factory.mktemp("capture")
    keep = _KeepQps()
    hook = QpCaptureHook(root / "qps", metadata={"seed": 0})
    run_walk(WalkConfig(mpc=MpcConfig(horizon=HORIZON), loop=LoopConfig(duration_s=0.3),
                        record=False, progress=False, output_dir=root / "walk"),
             extra_hooks=(hook, keep))
    return root / "qps", keep.qps


def _same_qp(a, b) -> None:
    for name in ("P", "A", "G"):
        ma, mb = getattr(a, name), getattr(b, name)
        assert ma.shape == mb.shape
        assert (ma != mb).nnz == 0, name
    for name in ("q", "b", "h", "lb", "ub"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_saved_qp_equals_loaded_qp(captured):
    directory, seen = captured
    capture = load_capture(directory)
    assert len(capture.entries) == len(seen) == 15
    assert capture.index["horizon"] == HORIZON
    for entry in capture.entries:
        _same_qp(entry.qp, seen[entry.tick])
        assert entry.qp.eq_blocks == seen[entry.tick].eq_blocks
        assert entry.contact.shape == (HORIZON, 4)
    index = json.loads((directory / "index.json").read_text())
    assert index["provenance"]["git_commit"] is not None
    assert [e["tick"] for e in index["entries"]] == sorted(seen)


def test_warm_start_is_the_one_the_controller_used(captured):
    directory, _ = captured
    entries = load_capture(directory).entries
    first, second = entries[0], entries[1]
    assert np.all(np.isnan(first.previous_solution))
    np.testing.assert_array_equal(second.previous_solution, first.solution)
    # the controller's start: the previous plan one stage on (inside the linearisation domain
    # on this calm trot, so sanitising changes nothing), x_0 measured; the controller re-samples
    # the plan at the new stage times, which is this shift up to rounding of the times
    xs, us = StageLayout(HORIZON).split(first.solution)
    expected = StageLayout(HORIZON).stack(np.vstack([xs[1:], xs[-1:]]), np.vstack([us[1:], us[-1:]]))
    expected[:24] = second.qp.b[:24]
    np.testing.assert_allclose(second.warm_start, expected, rtol=1e-12, atol=1e-12)
    # first tick: the measured state held over the horizon, the weight shared by stance feet
    xs0, us0 = StageLayout(HORIZON).split(first.warm_start)
    np.testing.assert_array_equal(xs0, np.tile(first.qp.b[:24], (HORIZON + 1, 1)))
    assert np.all(us0[:, 2:12:3].sum(axis=1) > 400.0)


@pytest.mark.parametrize("solver_name", ["osqp", pytest.param("neuro", marks=pytest.mark.slow)])
def test_replay_from_recorded_starts_reproduces_the_run_bit_for_bit(tmp_path, solver_name):
    from experiments.runs.solver_settings import neuro_settings
    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig

    settings = neuro_settings("neuro", iterations=60) if solver_name == "neuro" else None
    hook = QpCaptureHook(tmp_path / "qps")
    run_walk(WalkConfig(mpc=MpcConfig(horizon=HORIZON), loop=LoopConfig(duration_s=0.2),
                        solver=solver_name, solver_settings=settings, record=False,
                        progress=False, output_dir=tmp_path / "walk"), extra_hooks=(hook,))
    capture = load_capture(tmp_path / "qps")
    if solver_name == "neuro":  # the emulator asked for the shifted duals from tick 1 on
        assert capture.entries[0].warm_start_y_eq is None
        assert all(e.warm_start_y_eq is not None for e in capture.entries[1:])
    replayed = replay(capture, solver_name, settings, start="recorded")
    for entry, result in zip(capture.entries, replayed):
        assert result.status.usable
        np.testing.assert_array_equal(result.x, entry.solution)


def test_captured_files_load_as_plain_qps(captured):
    from qp.io import load_qp

    directory, seen = captured
    path = sorted(directory.glob("qp_*.npz"))[2]
    qp = load_qp(path)
    _same_qp(qp, seen[2])
    np.testing.assert_array_equal(qp.variable_scale(), seen[2].variable_scale())
    assert qp.objective_constant() == seen[2].objective_constant()


@pytest.mark.slow  # ~7 s: three QPs loaded (dense PSD check) and solved twice
def test_export_loads_with_qp_io_and_solves_to_the_same_optimum(captured, tmp_path):
    from experiments.runs.shadow import reference_settings
    from qp.io import load_qp
    from qp.registry import solve_once

    directory, _ = captured
    paths = export_capture(directory, tmp_path / "exported")
    capture = load_capture(directory)
    assert len(paths) == len(capture.entries)
    for path, entry in list(zip(paths, capture.entries))[::7]:
        loaded = load_qp(path, layout="qpsolvers")
        _same_qp(loaded, entry.qp)
        # Clarabel: its path does not depend on the QP's block names, which the layout drops
        a = solve_once(loaded, "clarabel")
        b = solve_once(entry.qp, "clarabel")
        assert a.objective == pytest.approx(b.objective, rel=1e-9)
        # OSQP without the block names runs unscaled (no force-unit scaling): eps 1e-7 then
        # leaves ~1e-6 relative on this objective, which is dominated by a dropped constant
        c = solve_once(loaded, "osqp", settings=reference_settings())
        assert c.objective == pytest.approx(b.objective, rel=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("solver_name", ["osqp", "neuro"])
def test_two_replays_are_identical(captured, solver_name):
    from neuro_solver.settings import NeuroSettings

    settings = (NeuroSettings().with_options(iterations=40, scale_exponent=12) if solver_name == "neuro"
                else None)
    directory, _ = captured
    a = np.array([r.x for r in replay(directory, solver_name, settings, start="own_chain")])
    b = np.array([r.x for r in replay(directory, solver_name, settings, start="own_chain")])
    assert a.shape == (15, StageLayout(HORIZON).n_variables)
    assert np.all(np.isfinite(a))
    np.testing.assert_array_equal(a, b)


def test_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(CaptureError, match="does not exist"):
        load_capture(tmp_path / "nowhere")


def test_folder_without_index_is_a_clear_error(tmp_path):
    with pytest.raises(CaptureError, match="no index.json"):
        load_capture(tmp_path)


def test_index_listing_nothing_is_a_clear_error(tmp_path):
    (tmp_path / "index.json").write_text(json.dumps(
        {"format": CAPTURE_FORMAT, "version": CAPTURE_VERSION, "horizon": 5, "entries": []}))
    with pytest.raises(CaptureError, match="lists no QP"):
        load_capture(tmp_path)


def test_corrupt_qp_file_names_the_file(captured, tmp_path):
    import shutil

    directory, _ = captured
    copy = tmp_path / "copy"
    shutil.copytree(directory, copy)
    victim = sorted(copy.glob("qp_*.npz"))[3]
    victim.write_bytes(b"not a zip file at all")
    with pytest.raises(CaptureError, match=victim.name):
        load_capture(copy)
    with pytest.raises(CaptureError, match="does not exist"):
        load_captured_qp(copy / "qp_999999.npz")


def test_bad_decimation_is_rejected(tmp_path):
    with pytest.raises(CaptureError, match="every_n_ticks"):
        QpCaptureHook(tmp_path, every_n_ticks=0)


def test_decimated_capture_keeps_every_nth_tick(tmp_path):
    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from sim.closed_loop import LoopConfig

    hook = QpCaptureHook(tmp_path / "qps", every_n_ticks=4)
    run_walk(WalkConfig(mpc=MpcConfig(horizon=HORIZON), loop=LoopConfig(duration_s=0.2),
                        record=False, progress=False, output_dir=tmp_path / "walk"),
             extra_hooks=(hook,))
    capture = load_capture(tmp_path / "qps")
    assert [e.tick for e in capture.entries] == [0, 4, 8]
    assert Path(capture.entries[1].path).name == "qp_000004.npz"
    replayed = replay(capture, "osqp", start="own_chain")  # ticks four apart: shifts four stages
    assert all(np.all(np.isfinite(r.x)) for r in replayed)


def test_chip_native_capture_exports_the_lava_layout(tmp_path):
    """A chip-native run's QPs written in lava-optimization's tutorial layout (A = Q, B = A, C = p,
    D = k) load back as the same QP, and the emulator gives the same answer on either."""
    from experiments.runs.walk import WalkConfig, run_walk
    from mpc.controller import MpcConfig
    from neuro_solver.settings import NeuroSettings
    from qp.io import load_qp
    from qp.registry import solve_once
    from sim.closed_loop import LoopConfig

    hook = QpCaptureHook(tmp_path / "qps", export_layouts=("qpsolvers", "lava"))
    run_walk(WalkConfig(mpc=MpcConfig(horizon=HORIZON, formulation="chip_native"),
                        loop=LoopConfig(duration_s=0.1), record=False, progress=False,
                        output_dir=tmp_path / "walk"), extra_hooks=(hook,))
    capture = load_capture(tmp_path / "qps")
    lava_files = sorted((tmp_path / "qps" / "lava").glob("*.npz"))
    assert len(lava_files) == len(capture.entries) == 5
    raw = np.load(lava_files[2])
    assert sorted(raw.files) == ["A", "B", "C", "D"]
    entry = capture.entries[2]
    lava_qp = load_qp(lava_files[2], layout="lava")
    _same_qp(lava_qp, entry.qp)
    settings = NeuroSettings().with_options(iterations=30, scale_exponent=12)
    a = solve_once(lava_qp, "neuro", settings=settings)
    b = solve_once(entry.qp, "neuro", settings=settings)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.extras["faithful_to_loihi"] and a.extras["extensions_used"] == []
    with pytest.raises(CaptureError, match="not among"):
        QpCaptureHook(tmp_path / "bad", export_layouts=("csv",))


def test_solve_reads_a_capture_file(captured, capsys):
    """`quadmpc solve` on a file `walk --capture` wrote: OSQP's default answer is Clarabel's."""
    import json

    from experiments.cli.main import main
    from qp.registry import solve_once

    directory, seen = captured
    path = sorted(directory.glob("qp_*.npz"))[3]
    reference = solve_once(seen[3], "clarabel")
    assert main(["solve", str(path), "--solver", "osqp", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert abs(summary["objective"] - reference.objective) < 1e-6 * (1 + abs(reference.objective))
