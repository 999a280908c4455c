"""Runs that survive: flat memory over run length, every exit path saved, outputs never corrupt.

Each run here is a subprocess of the real command line (or of `run_walk`), so resident memory and
signals are those of a user's run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiments.cli.main import main
from tests.helpers.recording import read_recording_scalars

REPO = Path(__file__).resolve().parents[2]
QUADMPC = [sys.executable, "-m", "experiments"]
RERUN = Path(sys.executable).with_name("rerun")
ENV = {**os.environ, "MUJOCO_GL": "egl"}

_PEAK_RSS_SCRIPT = """
import resource, sys
from pathlib import Path
from experiments.runs.walk import WalkConfig, run_walk
from sim.closed_loop import LoopConfig
run_walk(WalkConfig(loop=LoopConfig(duration_s=float(sys.argv[1])), output_dir=Path(sys.argv[2]),
                    progress=False))
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # KiB on Linux
"""


def _peak_rss_mib(duration_s: float, out: Path) -> float:
    done = subprocess.run([sys.executable, "-c", _PEAK_RSS_SCRIPT, str(duration_s), str(out)],
                          capture_output=True, text=True, cwd=REPO, env=ENV, check=True)
    return int(done.stdout.split()[-1]) / 1024.0


@pytest.mark.slow
def test_peak_memory_does_not_grow_with_run_length(tmp_path):
    """A 6 s walk (300 ticks) with recording peaks no higher than a 2 s one (100 ticks), within
    noise: keeping each tick's QP and plan (about 0.8 MB a tick at N = 25) would add some 150 MB."""
    short = _peak_rss_mib(2.0, tmp_path / "short")
    long = _peak_rss_mib(6.0, tmp_path / "long")
    assert long - short < 25.0, (short, long)
    assert json.loads((tmp_path / "long" / "summary.json").read_text())["ticks"] == 300


def _wait_for(predicate, timeout_s: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"the run ended early: {proc.communicate()}")
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting for the run to start writing")
        time.sleep(0.05)


@pytest.mark.parametrize("signum, walk_s", [(signal.SIGTERM, 0.5),
                                            pytest.param(signal.SIGHUP, 2.0, marks=pytest.mark.slow)])
def test_a_terminating_signal_saves_the_run(tmp_path, signum, walk_s):
    """SIGTERM (timeout, CI, schedulers) and SIGHUP (a dropped SSH session) end a walk like
    Ctrl-C: summary.json says "terminated", the recording is finished and readable. The signal
    comes `walk_s` of wall time after the recording opened (right before the first tick; the
    loop holds it until the tick in progress has ended)."""
    proc = subprocess.Popen([*QUADMPC, "walk", "--duration", "30", "--no-progress", "--out",
                             str(tmp_path)], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        # the recorder opens its temporary file right before the first tick
        _wait_for(lambda: any(tmp_path.glob(".recording*")), 120.0, proc)
        time.sleep(walk_s)
        proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signum, stderr
    assert stderr.strip().splitlines()[-1] == f"quadmpc walk: terminated by {signum.name}"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "terminated" and summary["ticks"] > 0
    recording = tmp_path / "recording.rrd"
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(recording)], capture_output=True,
                            text=True)
    assert verify.returncode == 0, verify.stderr
    ticks, _ = read_recording_scalars(recording)["tracking/vx_mps"]
    # the run holds the signal while a tick runs: the recording has exactly the ticks the
    # summary counts
    assert len(ticks) == summary["ticks"]
    assert not list(tmp_path.glob(".*partial*"))  # no temporary file left behind


def test_unwritable_out_fails_at_once_with_one_line(tmp_path, capsys):
    """A folder under a regular file cannot be created, by root either: the check comes right
    after the options are validated, before any model is built or tick run."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    t0 = time.perf_counter()
    assert main(["walk", "--out", str(blocker / "out"), "--no-progress"]) == 2
    assert time.perf_counter() - t0 < 1.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"quadmpc walk: error: --out {blocker / 'out'}")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> tuple[Path, dict[str, bytes]]:
    """A short recorded walk whose files the failing runs below must leave alone."""
    out = tmp_path_factory.mktemp("previous")
    assert main(["walk", "--duration", "0.2", "--no-progress", "--out", str(out)]) == 0
    return out, {p.name: p.read_bytes() for p in out.iterdir()}


@pytest.mark.parametrize("bad", [["--seed", "-1"], ["--duration", "nan"],
                                 ["--push", "5,0.1,0,150,0"]])
def test_a_rejected_run_leaves_the_previous_outputs_untouched(finished_run, bad, capsys):
    out, before = finished_run
    assert main(["walk", "--duration", "0.2", "--no-progress", "--out", str(out), *bad]) == 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_run_failing_in_setup_leaves_the_previous_outputs_untouched(finished_run):
    from experiments.runs.walk import WalkConfig, run_walk
    from robots.exceptions import RobotFileError

    out, before = finished_run
    config = WalkConfig(output_dir=out, robot_path=out / "missing.xml", progress=False)
    with pytest.raises(RobotFileError):
        run_walk(config)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


WALK_BAD_INPUTS = [
    (["--vx", "nan"], "argument --vx: must be a finite number"),
    (["--vx", "inf"], "argument --vx: must be a finite number"),
    (["--vx", "1e300"], "--vx/--vy/--yaw-rate: velocity command vx_mps must be finite and within"),
    (["--yaw-rate=-inf"], "argument --yaw-rate: must be a finite number"),
    (["--command-profile", "0:nan,0,0"], "--command-profile: command profile segment '0:nan,0,0'"),
    (["--command-profile", "0:0.5,0,0;nan:0,0,0"], "--command-profile: CommandProfile start times "
                                                   "must be finite"),
    (["--mu", "nan"], "argument --mu: must be a finite number"),
    (["--stage-dt", "nan"], "argument --stage-dt: must be a finite number"),
    (["--duration", "nan"], "argument --duration: must be a finite number"),
    (["--duration", "inf"], "argument --duration: must be a finite number"),
    (["--duration", "0.001"], "--duration/--mpc-hz: duration_s = 0.001 s is shorter than one MPC tick"),
    (["--kp", "nan"], "argument --kp: must be a finite number"),
    (["--seed", "-1"], "argument --seed: must be an integer >= 0"),
    (["--initial-joint-noise", "-0.1"], "argument --initial-joint-noise: must be >= 0"),
    (["--push", "5,0.1,0,150,0"], "--push/--duration: push 0 starts at 5.0 s, at or after the end"),
    (["--push", "0.5,0.1,nan,0,0"], "--push 0.5,0.1,nan,0,0: push force must be 3 finite numbers"),
    (["--push", "nan,0.1,0,0,0"], "--push nan,0.1,0,0,0: push needs finite start_s"),
    (["--osqp-eps", "nan"], "argument --osqp-eps: must be a finite number"),
    (["--iterations", "0"], "argument --iterations: must be an integer in [1, 10000000], got '0'"),
]


@pytest.mark.parametrize("args, message", WALK_BAD_INPUTS)
def test_walk_rejects_non_finite_and_out_of_range_numbers(args, message, tmp_path, capsys):
    assert main(["walk", "--duration", "0.3", *args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("args, message", [
    (["--sweep-iterations", "a,b"], "argument --sweep-iterations: 'a' is not an integer"),
    (["--solvers", "osqp,osqp"], "--solvers: osqp given twice"),
    (["--solvers", "neuro,neuro-fixed"], "--solvers: neuro-fixed given twice"),
])
def test_compare_rejects_bad_lists(args, message, tmp_path, capsys):
    assert main(["compare", *args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


@pytest.mark.parametrize("option", ["--out", "--capture"])
def test_output_options_naming_a_file_are_errors(option, tmp_path, capsys):
    existing = tmp_path / "existing"
    existing.write_text("keep me")
    others = [] if option == "--out" else ["--out", str(tmp_path / "run")]
    assert main(["walk", option, str(existing), *others]) == 2
    assert f"{option} {existing}: is a file, not a folder" in capsys.readouterr().err
    assert existing.read_text() == "keep me"


def test_a_huge_push_ends_the_run_as_simulation_unstable(tmp_path):
    """1e9 N makes MuJoCo reset the state ("unstable QACC"); the run must not report it as a
    finished walk of the reset robot."""
    from experiments.runs.walk import WalkConfig, run_walk
    from sim.closed_loop import LoopConfig
    from sim.disturbances import Push

    config = WalkConfig(loop=LoopConfig(duration_s=2.0, pushes=(Push(0.5, 0.1, (1e9, 0.0, 0.0)),)),
                        output_dir=tmp_path, progress=False)
    s = run_walk(config).summary
    assert s["status"] == "simulation_unstable" and s["simulation_unstable"] and not s["fell"]
    assert 0.5 <= s["unstable_time_s"] < 0.52  # within a tick of the push
    assert s["duration_s"] == s["unstable_time_s"]
    assert s["simulator_warnings"].get("mjWARN_BADQACC", 0) >= 1
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "simulation_unstable"
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(tmp_path / "recording.rrd")],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr


def test_soak_report_numbers():
    """start, value at 30 s, peak, end and slope from samples with a known line (2 MiB per
    simulated minute after 30 s, a transient before)."""
    from experiments.benchmarks.soak import memory_report

    samples = [(0.0, 0.0, 50.0), (1.0, 10.0, 180.0)] + [
        (t / 10.0, float(t), 100.0 + 2.0 * (t - 30) / 60.0) for t in range(30, 601, 30)]
    report = memory_report(samples)
    assert report["start_mib"] == 50.0 and report["peak_mib"] == 180.0
    assert report["reference_time_s"] == 30.0 and report["at_reference_mib"] == 100.0
    assert abs(report["slope_mib_per_sim_min"] - 2.0) < 1e-9
    assert abs(report["end_minus_reference_mib"] - 2.0 * 570 / 60) < 1e-9


def test_bench_soak_writes_its_json(tmp_path, capsys):
    assert main(["bench", "soak", "--duration", "0.5", "--sample-every", "0.1", "--out",
                 str(tmp_path)]) == 0
    report = json.loads((tmp_path / "bench_soak.json").read_text())
    assert report["status"] == "finished" and report["ticks"] == 25
    assert report["memory"]["peak_mib"] >= report["memory"]["start_mib"] > 0
    assert report["samples"][-1]["sim_s"] == report["simulated_s"]
    assert "resident memory" in capsys.readouterr().out
