"""Hostile and careless inputs: every repro of the hostile-inputs review, as a test.

Each malicious file here is built byte by byte (pickle opcodes, .npy headers, a raw deflate
stream), so the tests do not depend on the writers they attack.
"""

from __future__ import annotations

import io
import json
import pickle
import re
import struct
import tracemalloc
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from experiments.cli.main import main
from qp.exceptions import QPFormatError
from qp.io import load_qp

# ---- the pickle class: data files never run code ------------------------------------------------


def _npy_object_member(pickle_bytes: bytes) -> bytes:
    """An .npy member whose header says a 0-d object array, followed by the given pickle."""
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": "|O", "fortran_order": False, "shape": ()})
    return out.getvalue() + pickle_bytes


def _write_npz(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for key, data in members.items():
            zf.writestr(f"{key}.npy", data)
    return path


def _plain_member(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.save(out, array, allow_pickle=False)
    return out.getvalue()


def _short(text: str) -> bytes:
    """SHORT_BINUNICODE: a string of under 256 bytes."""
    return b"\x8c" + bytes([len(text.encode())]) + text.encode()


def _gadgets(marker: Path) -> dict[str, bytes]:
    """Pickles that, once unpickled, create `marker`: three different callables, four protocols."""
    cmd = f"touch {marker}"
    code = f"open({str(marker)!r}, 'w').close()"
    return {
        # protocol 0, GLOBAL opcode: os.system via its module name
        "posix.system/p0": f"cposix\nsystem\n(V{cmd}\ntR.".encode(),
        # protocol 2, GLOBAL + TUPLE1 + REDUCE: builtins.exec
        "builtins.exec/p2": (b"\x80\x02cbuiltins\nexec\nX" + struct.pack("<I", len(code))
                             + code.encode() + b"\x85R."),
        # protocol 4, STACK_GLOBAL: a numpy-namespace function that executes a string (what the
        # old prefix allow-list let through)
        "numpy.runstring/p4": (b"\x80\x04" + _short("numpy.testing._private.utils")
                               + _short("runstring") + b"\x93" + _short(code) + b"}\x86R."),
        # protocol 5 written by pickle itself, from an object whose reduce is subprocess.call
        "subprocess.call/p5": pickle.dumps(_Evil(cmd), protocol=5),
    }


class _Evil:
    def __init__(self, cmd: str) -> None:
        self.cmd = cmd

    def __reduce__(self):
        import subprocess

        return subprocess.call, (["sh", "-c", self.cmd],)


def _qp_members(**overrides: bytes) -> dict[str, bytes]:
    none = _npy_object_member(pickle.dumps(None, protocol=2))
    members = {"P": _plain_member(np.eye(2)), "q": _plain_member(np.ones(2)), "G": none,
               "h": none, "A": none, "b": none, "lb": none, "ub": none}
    members.update(overrides)
    return members


def test_the_gadgets_are_real(tmp_path):
    """The fixtures do what they claim: plain pickle.loads creates the marker (so the tests
    below would fail if the reader unpickled them)."""
    for name, payload in _gadgets(tmp_path / "probe").items():
        marker = tmp_path / "probe"
        marker.unlink(missing_ok=True)
        try:
            pickle.loads(payload)
        except Exception:  # runstring returns None to a dict, etc.; only the side effect counts
            pass
        assert marker.exists(), name


@pytest.mark.parametrize("key", ["P", "G"])
@pytest.mark.parametrize("command", ["solve", "convert", "bench-external"])
def test_pickle_gadgets_run_nothing_and_exit_2_with_one_line(tmp_path, capsys, key, command):
    marker = tmp_path / "marker"
    for name, payload in _gadgets(marker).items():
        path = _write_npz(tmp_path / "evil.npz", _qp_members(**{key: _npy_object_member(payload)}))
        if command == "solve":
            argv = ["solve", str(path), "--solver", "osqp"]
        elif command == "convert":
            argv = ["convert", str(path), "--out", str(tmp_path / "out.npz")]
        else:
            argv = None
        if argv is None:
            from experiments.benchmarks.qp import external_cases
            from experiments.exceptions import BenchQpError

            folder = tmp_path / "ext"
            folder.mkdir(exist_ok=True)
            path.rename(folder / "evil.npz")
            with pytest.raises(BenchQpError, match="none of its 1 .npz files"):
                external_cases(folder)
            capsys.readouterr()
        else:
            assert main(argv) == 2, name
            err = capsys.readouterr().err.strip()
            assert len(err.splitlines()) == 1, (name, err)
            assert f"key {key!r}" in err, (name, err)
            assert "pickle" in err, (name, err)
        assert not marker.exists(), f"{name} ran through {command}"
        assert not (tmp_path / "out.npz").exists()


def test_solve_names_the_convert_command_and_the_pickled_global(tmp_path, capsys):
    evil = _gadgets(tmp_path / "m")["numpy.runstring/p4"]
    path = _write_npz(tmp_path / "evil.npz", _qp_members(P=_npy_object_member(evil)))
    assert main(["solve", str(path)]) == 2
    err = capsys.readouterr().err
    assert "numpy.testing._private.utils.runstring" in err and "quadmpc convert" in err


def test_an_older_sparse_file_converts_and_solves_to_the_same_optimum(tmp_path, capsys):
    """What the previous writer produced (pickled 0-d object arrays holding CSC matrices) is
    refused by the reader and converted by `quadmpc convert` to the same QP."""
    P = sp.csc_matrix(np.array([[4.0, 1.0], [1.0, 2.0]]))
    G = sp.csc_matrix(np.array([[1.0, 1.0]]))

    def obj(value):
        out = np.empty((), dtype=object)
        out[()] = value
        return out

    old = tmp_path / "old.npz"
    np.savez(old, P=obj(P), q=np.array([1.0, 1.0]), G=obj(G), h=np.array([-1.0]),
             A=obj(None), b=obj(None), lb=obj(None), ub=obj(None))
    with pytest.raises(QPFormatError, match="quadmpc convert"):
        load_qp(old)
    new = tmp_path / "new.npz"
    assert main(["convert", str(old), "--out", str(new)]) == 0
    capsys.readouterr()
    qp = load_qp(new)
    np.testing.assert_array_equal(qp.P.toarray(), P.toarray())
    np.testing.assert_array_equal(qp.G.toarray(), G.toarray())
    # min 2x^2 + xy + y^2 + x + y s.t. x + y <= -1: on the line x + y = -1 (the unconstrained
    # optimum (-1/7, -3/7) sums to -4/7 > -1), x = -1/4, y = -3/4 by hand
    assert main(["solve", str(new), "--solver", "osqp", "--json"]) == 0
    out = capsys.readouterr().out
    assert '"objective"' in out
    from qp.registry import solve_once

    result = solve_once(qp, "clarabel")
    np.testing.assert_allclose(result.x, [-0.25, -0.75], atol=1e-7)


def test_an_object_array_that_is_not_none_is_refused_even_when_harmless(tmp_path):
    payload = pickle.dumps(np.array([1.0, 2.0], dtype=object), protocol=4)
    path = _write_npz(tmp_path / "x.npz", _qp_members(q=_npy_object_member(payload)))
    with pytest.raises(QPFormatError, match="'q' holds a pickled Python object"):
        load_qp(path)


# ---- the zip bomb: sizes are checked before anything is inflated ----------------------------------

_CHUNK = 1 << 24  # 16 MiB of zeros per deflate block


def _zip_bomb(path: Path, chunks: int = 255) -> int:
    """A real .npz bomb: one member, a float64 .npy of `chunks` x 16 MiB of zeros (3.98 GiB for
    255), whose raw deflate stream repeats one fully-flushed block, so it is built in about a second
    without compressing gigabytes. Returns the member's inflated size."""
    n_values = chunks * _CHUNK // 8
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (n_values,)})
    head = header.getvalue()
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    first = comp.compress(head) + comp.flush(zlib.Z_FULL_FLUSH)
    block = comp.compress(bytes(_CHUNK)) + comp.flush(zlib.Z_FULL_FLUSH)
    again = comp.compress(bytes(_CHUNK)) + comp.flush(zlib.Z_FULL_FLUSH)
    assert again == block  # after a full flush an identical input gives identical bytes
    data = first + block * chunks + comp.flush(zlib.Z_FINISH)
    size = len(head) + chunks * _CHUNK
    crc = zlib.crc32(head)
    zeros = bytes(_CHUNK)
    for _ in range(chunks):
        crc = zlib.crc32(zeros, crc)
    name = b"q.npy"
    local = struct.pack("<4s5H3L2H", b"PK\x03\x04", 20, 0, 8, 0, 0, crc, len(data), size,
                        len(name), 0) + name
    central = struct.pack("<4s6H3L5H2L", b"PK\x01\x02", 20, 20, 0, 8, 0, 0, crc, len(data), size,
                          len(name), 0, 0, 0, 0, 0, 0) + name
    end = struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, 1, 1, len(central), len(local) + len(data), 0)
    path.write_bytes(local + data + central + end)
    return size


def test_the_bomb_is_real(tmp_path):
    """The fixture is a valid archive whose member inflates to what it says (checked on a
    small one by inflating it with zipfile, independent of our reader)."""
    path = tmp_path / "small.npz"
    size = _zip_bomb(path, chunks=2)
    with zipfile.ZipFile(path) as zf:
        assert zf.testzip() is None
        assert len(zf.read("q.npy")) == size
    assert np.load(path)["q"].shape == (2 * _CHUNK // 8,)


def test_a_zip_bomb_is_refused_before_100_mb_of_memory(tmp_path, capsys):
    path = tmp_path / "bomb.npz"
    size = _zip_bomb(path)
    assert path.stat().st_size < 5_000_000 and size > 4_000_000_000
    tracemalloc.start()
    try:
        with pytest.raises(QPFormatError, match="inflate to 4080.0 MiB, more than the limit of 1024.0 MiB"):
            load_qp(path)
        _now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 100 * 2**20
    assert main(["solve", str(path)]) == 2
    assert "--max-file-mb" in capsys.readouterr().err


def test_a_header_that_lies_about_its_payload_is_refused_before_allocating(tmp_path):
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (10**9,)})
    path = _write_npz(tmp_path / "liar.npz", _qp_members(q=header.getvalue() + bytes(16)))
    tracemalloc.start()
    try:
        with pytest.raises(QPFormatError, match=r"declares shape \(1000000000,\)"):
            load_qp(path)
        assert tracemalloc.get_traced_memory()[1] < 10 * 2**20
    finally:
        tracemalloc.stop()


def test_the_limit_can_be_raised(tmp_path):
    path = _write_npz(tmp_path / "ok.npz", _qp_members())
    with pytest.raises(QPFormatError, match="more than the limit"):
        load_qp(path, max_bytes=100)
    assert load_qp(path).n_variables == 2


def test_complex_and_structured_arrays_are_refused_by_name(tmp_path):
    path = _write_npz(tmp_path / "c.npz", _qp_members(P=_plain_member(np.eye(2) * (1 + 1j))))
    with pytest.raises(QPFormatError, match="'P' is complex"):
        load_qp(path)
    rec = np.zeros(2, dtype=[("a", "f8"), ("b", "i4")])
    path = _write_npz(tmp_path / "s.npz", _qp_members(q=_plain_member(rec)))
    with pytest.raises(QPFormatError, match="'q' has dtype"):
        load_qp(path)


# ---- shared helpers for the rest of the review -------------------------------------------------

def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def _toml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


SCENARIO = """name = "probe"
duration_s = 1.0
[command]
vx_mps = 0.5
"""


def _scenario_data(**patch) -> dict:
    import tomllib

    data = tomllib.loads(SCENARIO)
    for key, value in patch.items():
        data[key] = value
    return data


def _tiny_suite(tmp_path: Path, name: str = "tiny", duration_s: float = 0.1,
                seeds: str = "[0]") -> Path:
    """One built-in scenario, one OSQP cell per seed, a few ticks each."""
    return _toml(tmp_path / f"{name}.toml", f"""name = "{name}"
scenarios = ["trot_flat"]
seeds = {seeds}
duration_s = {duration_s}
[[solvers]]
label = "osqp"
solver = "osqp"
""")


# ---- 2, 11: a suite owns its folder, one run at a time -------------------------------------------

def _fake_done_folder(tmp_path: Path, suite_path: Path) -> Path:
    """A folder as a finished run of the suite leaves it, without running the cell: suite.json
    with the suite's fingerprint and one sealed result (for the checks that come before any cell
    runs; the Dask tests below use real runs)."""
    from experiments.suites.cell import seal_result
    from experiments.suites.suite import load_suite

    suite = load_suite(suite_path)
    out = tmp_path / "out"
    cell = suite.cells()[0]
    folder = out / cell.relative_dir
    folder.mkdir(parents=True)
    (folder / "summary.json").write_text('{"status": "finished"}')
    import hashlib

    result = seal_result({"label": cell.label, "config_hash": cell.config_hash, "status": "success",
                          "summary_sha256": hashlib.sha256(b'{"status": "finished"}').hexdigest()})
    (folder / "result.json").write_text(json.dumps(result))
    (out / "suite.json").write_text(json.dumps(suite.as_dict()))
    return out


def test_another_suite_is_refused_in_a_folder_naming_both_and_nothing_is_touched(tmp_path, capsys):
    a = _tiny_suite(tmp_path, "a", duration_s=0.1)
    b = _tiny_suite(tmp_path, "b", duration_s=0.2)
    out = _fake_done_folder(tmp_path, a)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert main(["suite", str(b), "--out", str(out), "--seeds", "0", "--no-progress"]) == 2
    err = _one_line_error(capsys)
    assert "holds suite 'a'" in err and "suite 'b'" in err and "--reuse" in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_subset_of_the_same_suite_is_its_own_folder(tmp_path):
    from experiments.suites.ownership import check_owner
    from experiments.suites.suite import load_suite

    a = _tiny_suite(tmp_path, "a", seeds="[0, 1]")
    out = _fake_done_folder(tmp_path, a)
    check_owner(out, load_suite(a).subset(seeds=[1]))  # no error


def test_a_folder_held_by_a_live_process_is_refused_naming_its_pid(tmp_path):
    import subprocess
    import sys

    from experiments.exceptions import ConfigError
    from experiments.suites.ownership import suite_lock

    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time, pathlib; from experiments.suites.ownership import suite_lock\n"
        f"with suite_lock(pathlib.Path({str(tmp_path)!r}), 'first'):\n"
        "    print('held', flush=True); time.sleep(60)")], stdout=subprocess.PIPE, text=True,
        cwd=Path(__file__).parents[1])
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ConfigError, match=rf"PID {holder.pid} .*suite 'first'"), \
                suite_lock(tmp_path, "second"):
            pass
    finally:
        holder.kill()
        holder.wait()
    # the holder died: its lock file is stale, and is taken over with a note
    with suite_lock(tmp_path, "third") as note:
        assert note is not None and f"stale lock of PID {holder.pid}" in note


# ---- 3, 10: labels, built-in suite names, subsets --------------------------------------------------

@pytest.mark.parametrize("label", ["..", ".", ".hidden", "a/b", "a\\b", "x..y", "", "a b", "é",
                                   "x" * 65, "-rf"])
def test_a_label_outside_the_safe_set_is_refused(tmp_path, label):
    from experiments.suites.scenario import ScenarioError
    from experiments.suites.suite import parse_suite

    data = {"name": "s", "scenarios": ["trot_flat"], "solvers": [{"solver": "osqp", "label": label}]}
    with pytest.raises(ScenarioError, match="label must be 1-64 ASCII"):
        parse_suite(data, "s.toml", tmp_path)


@pytest.mark.parametrize("entry", ["suite:../../../tmp/x", "suite:/etc/passwd", "suite:smoke/..",
                                   "../scenarios/trot_flat"])
def test_builtin_entries_name_builtins_only(tmp_path, entry):
    from experiments.suites.scenario import ScenarioError
    from experiments.suites.suite import parse_suite

    (tmp_path / "x.toml").write_text('name = "x"\nscenarios = ["trot_flat"]\n[[solvers]]\nsolver = "osqp"\n')
    data = {"name": "s", "scenarios": [entry], "solvers": [{"solver": "osqp"}]}
    with pytest.raises(ScenarioError, match="no built-in"):
        parse_suite(data, "s.toml", tmp_path)


def test_a_seed_the_suite_does_not_have_is_refused(capsys):
    from experiments.suites.scenario import ScenarioError
    from experiments.suites.suite import load_suite

    with pytest.raises(ScenarioError, match=r"no seed \[7\]; its scenarios have seeds \[0, 1\]"):
        load_suite("smoke").subset(seeds=[7])
    assert main(["suite", "smoke", "--out", "/nonexistent-never-made", "--seeds", "7"]) == 2
    assert "no seed [7]" in _one_line_error(capsys)
    assert not Path("/nonexistent-never-made").exists()


def test_a_subset_of_per_scenario_seeds_keeps_each_scenarios_own(tmp_path):
    from experiments.suites.suite import parse_suite

    one = _toml(tmp_path / "one.toml", 'name = "one"\nseeds = [0, 1]\n')
    two = _toml(tmp_path / "two.toml", 'name = "two"\nseeds = [1, 2]\n')
    suite = parse_suite({"name": "s", "scenarios": [str(one), str(two)],
                         "solvers": [{"solver": "osqp"}]}, "s.toml", tmp_path)
    assert sorted(c.label for c in suite.subset(seeds=[1, 2]).cells()) == [
        "one/osqp/seed1", "two/osqp/seed1", "two/osqp/seed2"]


# ---- 4: one validation path: what the run rejects is rejected while parsing ---------------------

PROBE_HEAD = 'name = "probe"\nduration_s = 1.0\n'
BAD_SCENARIOS = {
    "speed": ("[command]\nvx_mps = 1000.0\n", r"vx_mps must be finite and within \+-5.0"),
    "profile": ("[command]\nprofile = [[0.0, 0.5, 0.0, 0.0], [0.5, 0.0, 0.0, 1000.0]]\n",
                "yaw_rate_radps must be finite and within"),
    "late push": ("[[pushes]]\nstart_s = 2.0\nduration_s = 0.1\nforce_n = [0.0, 100.0, 0.0]\n",
                  "push 0 starts at 2.0 s, at or after the end"),
    "noise": ("[initial]\njoint_noise_rad = 1e300\n",
              r"initial_joint_noise_rad must be a finite number in \[0, 1.0\]"),
    "cells": ('[terrain]\nkind = "rough"\ncell_m = 1e-9\n',
              "height-field cells, more than the 2,000,000 allowed"),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENARIOS))
def test_the_scenario_parser_show_and_suite_refuse_what_the_run_rejects(tmp_path, capsys, case):
    import tomllib

    from experiments.suites.scenario import ScenarioError, parse_scenario

    body, word = BAD_SCENARIOS[case]
    text = PROBE_HEAD + body
    with pytest.raises(ScenarioError, match=word):
        parse_scenario(tomllib.loads(text), "probe.toml")
    scenario = _toml(tmp_path / "probe.toml", text)
    assert main(["scenarios", "show", str(scenario)]) == 2
    assert re.search(word, _one_line_error(capsys))
    suite = _toml(tmp_path / "s.toml", 'name = "s"\nscenarios = ["probe.toml"]\n'
                  '[[solvers]]\nsolver = "osqp"\n')
    assert main(["suite", str(suite), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert re.search(word, _one_line_error(capsys))
    assert not (tmp_path / "out").exists()


def test_a_push_moved_past_the_end_by_the_suites_duration_is_refused(tmp_path, capsys):
    _toml(tmp_path / "p.toml", PROBE_HEAD + "[[pushes]]\nstart_s = 0.5\nduration_s = 0.1\n"
          "force_n = [0.0, 100.0, 0.0]\n")
    suite = _toml(tmp_path / "s.toml", 'name = "s"\nscenarios = ["p.toml"]\nduration_s = 0.3\n'
                  '[[solvers]]\nsolver = "osqp"\n')
    assert main(["suite", str(suite), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = _one_line_error(capsys)
    assert "with the suite's duration_s = 0.3" in err and "push 0 starts at 0.5 s" in err


def test_a_suites_solver_settings_are_checked_as_the_run_builds_them(tmp_path):
    from experiments.suites.scenario import ScenarioError
    from experiments.suites.suite import parse_suite

    data = {"name": "s", "scenarios": ["trot_flat"],
            "solvers": [{"solver": "neuro", "settings": {"iterations": 10**8}}]}
    with pytest.raises(ScenarioError, match="iterations"):
        parse_suite(data, "s.toml", tmp_path)


def test_binary_or_huge_toml_names_the_file(tmp_path, capsys):
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe" + bytes(range(256)))
    assert main(["suite", str(binary), "--out", str(tmp_path / "o")]) == 2
    err = _one_line_error(capsys)
    assert str(binary) in err and "not UTF-8 text" in err
    assert main(["scenarios", "show", str(binary)]) == 2
    assert str(binary) in _one_line_error(capsys)
    nested = _toml(tmp_path / "deep.toml", "x = " + "[" * 5000 + "]" * 5000 + "\n")
    assert main(["scenarios", "show", str(nested)]) == 2
    assert str(nested) in _one_line_error(capsys)


# ---- 6: every size-like option has one documented bound -----------------------------------------

def test_the_parsers_mirrors_of_the_bounds_are_the_configs_own():
    from experiments import limits
    from mpc.config import MAX_HORIZON_STAGES
    from neuro_solver.settings import MAX_ITERATIONS, MAX_WEIGHT_DEADBAND_LSB

    assert limits.MAX_HORIZON_STAGES == MAX_HORIZON_STAGES
    assert limits.MAX_PIPG_ITERATIONS == MAX_ITERATIONS
    assert limits.MAX_WEIGHT_DEADBAND_LSB == MAX_WEIGHT_DEADBAND_LSB
    assert set(limits.bounds()) >= {"--horizon", "--iterations", "--refine", "--osqp-max-iter", "terrain"}


@pytest.mark.parametrize("argv, word", [
    (["walk", "--horizon", "100000"], "--horizon: must be an integer in [1, 1000]"),
    (["walk", "--iterations", "100000000", "--solver", "neuro"], "--iterations: must be an integer in"),
    (["solve", "QP.npz", "--refine", "1000000"], "--refine: must be an integer in [0, 100]"),
    (["solve", "QP.npz", "--iterations", "100000000"], "--iterations: must be an integer in"),
    (["solve", "QP.npz", "--timesteps", "1" + "0" * 50], "not an integer of at most 40 digits"),
    (["solve", "QP.npz", "--osqp-max-iter", "10000000000"], "--osqp-max-iter: must be an integer in"),
])
def test_size_options_beyond_their_bound_exit_2_at_once(tmp_path, capsys, argv, word):
    import time

    t0 = time.perf_counter()
    assert main([a.replace("QP.npz", str(tmp_path / "QP.npz")) for a in argv]) == 2
    assert time.perf_counter() - t0 < 5.0
    assert word in _one_line_error(capsys)


def test_a_horizon_whose_run_does_not_fit_in_memory_is_refused():
    from experiments.exceptions import ConfigError
    from experiments.limits import available_memory_bytes, check_run_memory, horizon_memory_bytes

    available = available_memory_bytes()
    if available is None:
        pytest.skip("no /proc/meminfo")
    check_run_memory(25)
    # the estimate grows with N (4 MiB a stage) and is refused beyond what is free
    n = int(available / (4 * 2**20)) + 10
    assert horizon_memory_bytes(n) > available
    with pytest.raises(ConfigError, match=rf"--horizon: a run at N = {n} needs about"):
        check_run_memory(n)


def test_what_the_fuzzer_found_is_a_one_line_error(tmp_path, capsys):
    """A zip whose central directory claims version 23.5 (zipfile: NotImplementedError) and a
    rate x step product that underflows to 0 (ZeroDivisionError) were the fuzzer's two finds."""
    data = _npz_bytes_with_version(tmp_path)
    with pytest.raises(QPFormatError, match="not a readable .npz file"):
        load_qp(data)
    assert main(["walk", "--mpc-hz", "5e-245", "--physics-dt", "5e-245"]) == 2
    assert "whole number of physics steps" in _one_line_error(capsys)
    assert main(["walk", "--duration", "1e300"]) == 2
    assert "3600 s" in _one_line_error(capsys)


def _npz_bytes_with_version(tmp_path: Path) -> Path:
    path = _write_npz(tmp_path / "v.npz", {"P": _plain_member(np.eye(1))})
    raw = bytearray(path.read_bytes())
    central = raw.index(b"PK\x01\x02")
    raw[central + 6] = 235  # "version needed to extract": 23.5
    path.write_bytes(bytes(raw))
    return path


# ---- 7, 12: honest solve statuses ---------------------------------------------------------------

def _qp_file(path: Path, **parts) -> Path:
    np.savez(path, **parts)
    return path


def test_the_unbounded_lp_is_dual_infeasible_with_its_direction(tmp_path, capsys):
    """min x (P = 0, q = 1, nothing else): the objective falls without end along d = -1."""
    path = _qp_file(tmp_path / "lp.npz", P=np.zeros((1, 1)), q=np.ones(1))
    assert main(["solve", str(path), "--solver", "neuro", "--json"]) == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "dual_infeasible" and summary["usable"] is False
    cert = summary["dual_infeasibility_certificate"]
    np.testing.assert_allclose(cert["direction"], [-1.0])
    assert cert["objective_slope"] == pytest.approx(-1.0)
    assert main(["solve", str(path), "--solver", "osqp", "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["status"] == "dual_infeasible"


@pytest.mark.parametrize("solver", ["neuro", "pipg"])
def test_pipg_solvers_certify_an_unbounded_qp_against_its_closed_form_direction(solver):
    """min (x1 - x2)^2 / 2 - x1 - x2 - x3 s.t. x3 <= 1: P = [[1, -1, 0], [-1, 1, 0], [0, 0, 1]]
    is singular along (1, 1, 0), on which q'd = -2 < 0 and no row or bound holds it: the
    direction is (1, 1, 0) / 1 by hand, while x3 stays at its bound."""
    from neuro_solver.settings import TextbookPipgSettings
    from qp.problem import make_qp
    from qp.registry import make_solver
    from qp.result import SolveStatus

    P = sp.csc_matrix(np.array([[1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    qp = make_qp(P, -np.ones(3), None, None, sp.csc_matrix(np.array([[0.0, 0.0, 1.0]])),
                 np.array([1.0]), None, None)
    # the growth must dwarf the bounded part's approach (x3 from 0 to 1): textbook PIPG's default
    # 300 iterations reach x1 = x2 = 98, so it runs 3000 here
    solver_ = make_solver(solver, **({"settings": TextbookPipgSettings(iterations=3000)}
                                     if solver == "pipg" else {}))
    solver_.setup(qp)
    result = solver_.solve()
    assert result.status is SolveStatus.DUAL_INFEASIBLE and not result.status.usable
    cert = result.extras["dual_infeasibility_certificate"]
    np.testing.assert_allclose(cert["direction"], [1.0, 1.0, 0.0], atol=1e-2)
    assert cert["objective_slope"] == pytest.approx(-2.0, rel=1e-2)


@pytest.mark.parametrize("solver", ["neuro", "pipg"])
def test_a_bounded_problem_far_from_a_cold_start_is_not_taken_for_unbounded(solver):
    """min -x1 - x2 s.t. x1 + x2 <= 200, (x1 - x2)^2 / 2 + ...: it moves far from 0 along a
    direction with q'd < 0, but the row stops it: no certificate."""
    from qp.problem import make_qp
    from qp.registry import make_solver
    from qp.result import SolveStatus

    P = sp.csc_matrix(np.array([[1.0, -1.0], [-1.0, 1.0]]))
    qp = make_qp(P, -np.ones(2), None, None, sp.csc_matrix(np.ones((1, 2))), np.array([200.0]),
                 None, None)
    solver_ = make_solver(solver)
    solver_.setup(qp)
    result = solver_.solve()
    assert result.status is not SolveStatus.DUAL_INFEASIBLE


def test_overflow_after_scaling_is_named_not_non_convex(tmp_path, capsys):
    path = _qp_file(tmp_path / "big.npz", P=1e300 * np.eye(3), q=np.ones(3), A=np.ones((1, 3)),
                    b=np.ones(1))
    for solver in ("osqp", "neuro", "pipg"):
        assert main(["solve", str(path), "--solver", solver]) == 2
        err = _one_line_error(capsys)
        assert "magnitude 1e+300" in err and "overflow" in err and "non convex" not in err


# ---- 9: one line and exit 2 for every bad input and output path, before any model ---------------

@pytest.mark.parametrize("argv", [["walk", "--osqp-eps", "0"],
                                  ["solve", "X.npz", "--solver", "osqp", "--osqp-eps", "0"]])
def test_osqp_eps_zero_is_refused_while_parsing(tmp_path, capsys, argv):
    assert main([a.replace("X.npz", str(tmp_path / "X.npz")) for a in argv]) == 2
    assert "--osqp-eps: must be > 0" in _one_line_error(capsys)


def test_osqp_settings_refuse_both_tolerances_zero():
    from qp.exceptions import SolverError
    from qp.osqp.adapter import OsqpSettings

    with pytest.raises(SolverError, match="cannot both be 0"):
        OsqpSettings(eps_abs=0.0, eps_rel=0.0)


def test_suite_with_an_out_under_a_file_exits_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["suite", "smoke", "--out", str(blocker / "sub"), "--no-progress"]) == 2
    err = _one_line_error(capsys)
    assert "is a file, not a folder" in err and "NotADirectoryError" not in err


@pytest.mark.parametrize("command, name", [("walk", "summary.json"), ("walk", "recording.rrd"),
                                           ("compare", "summary.csv")])
def test_an_output_file_that_is_a_folder_is_found_before_the_run(tmp_path, capsys, command, name):
    import time

    (tmp_path / name).mkdir()
    t0 = time.perf_counter()
    assert main([command, "--out", str(tmp_path), "--duration", "0.1", "--no-progress"]) == 2
    assert time.perf_counter() - t0 < 20.0  # nothing ran (a run builds the model first)
    assert f"{tmp_path / name} is a folder" in _one_line_error(capsys)


@pytest.mark.slow
def test_a_full_disk_gives_one_line_with_rerun_folded_in(tmp_path):
    """A 300 KiB tmpfs (needs root and mount; skipped elsewhere): the recording fills it."""
    import subprocess
    import sys

    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(disk)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        env = {k: v for k, v in __import__("os").environ.items() if k != "RUST_LOG"}
        run = subprocess.run([sys.executable, "-m", "experiments", "walk", "--duration", "2",
                              "--no-progress", "--out", str(disk / "run")], capture_output=True,
                             text=True, cwd=Path(__file__).parents[1], env=env, timeout=600)
    finally:
        subprocess.run(["umount", str(disk)], check=False)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 1 and len(lines) == 1, run.stderr
    assert "recording could not be written" in lines[0] and "No space left on device" in lines[0]


# ---- 8: a corrupted cell is found, re-run, and reported ------------------------------------------

def test_a_truncated_summary_or_an_edited_result_is_a_corrupted_cell(tmp_path):
    from experiments.suites.cell import verify_cell

    out = _fake_done_folder(tmp_path, _tiny_suite(tmp_path))
    folder = next(out.glob("cells/*/*/seed0"))
    result, problem = verify_cell(folder)
    assert problem is None and result["status"] == "success"
    summary = folder / "summary.json"
    original = summary.read_bytes()
    summary.write_bytes(original[:5])
    assert verify_cell(folder) == (None, "summary.json does not match the hash its result recorded")
    summary.write_bytes(original)
    edited = json.loads((folder / "result.json").read_text())
    edited["status"] = "fell"
    (folder / "result.json").write_text(json.dumps(edited))
    assert verify_cell(folder)[1] == "result.json was changed after it was written (its hash does not match)"
    (folder / "result.json").write_text('{"status": "succ')
    assert "not valid JSON" in verify_cell(folder)[1]


# ---- 2, 8, 11 on a real local Dask cluster --------------------------------------------------------

@pytest.mark.slow
def test_suites_on_a_real_cluster_own_their_folder_lock_it_and_rerun_corrupted_cells(tmp_path):
    import subprocess
    import sys
    import time

    from experiments.exceptions import ConfigError
    from experiments.suites.engine import run_suite
    from experiments.suites.suite import load_suite

    a_path = _tiny_suite(tmp_path, "a", duration_s=0.1, seeds="[0, 1]")
    b_path = _tiny_suite(tmp_path, "b", duration_s=0.2, seeds="[0, 1]")
    out = tmp_path / "out"
    first = run_suite(load_suite(a_path), out, workers=2, progress=False)
    assert sorted(r["status"] for r in first.results) == ["success", "success"]
    files = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != ".suite.lock"}

    # 2: B on A's folder (a subset of B, as in the repro) is refused; A's files are untouched
    with pytest.raises(ConfigError, match="holds suite 'a'.*suite 'b'"):
        run_suite(load_suite(b_path).subset(seeds=[0]), out, workers=1, progress=False)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != ".suite.lock"} == files

    # 8: a truncated summary and an edited result are re-run, and the scorecard says so
    cell0, cell1 = sorted(out.glob("cells/*/*/seed*"))
    (cell0 / "summary.json").write_bytes((cell0 / "summary.json").read_bytes()[:40])
    edited = json.loads((cell1 / "result.json").read_text())
    edited["mean_speed_error_mps"] = 0.0
    (cell1 / "result.json").write_text(json.dumps(edited))
    again = run_suite(load_suite(a_path), out, workers=2, progress=False)
    assert sorted(again.ran) == ["trot_flat/osqp/seed0", "trot_flat/osqp/seed1"]
    assert set(again.corrupted) == set(again.ran)
    card = json.loads((out / "scorecard.json").read_text())
    assert {c["label"] for c in card["corrupted_cells"]} == set(again.ran)
    assert "found corrupted and re-run" in (out / "scorecard.md").read_text()
    assert json.loads((cell0 / "result.json").read_text())["rerun_reason"].startswith("summary.json")
    assert run_suite(load_suite(a_path), out, workers=1, progress=False).ran == []

    # 11: two suites on one folder: the second is refused while the first runs, which finishes
    race = tmp_path / "race"
    first_run = subprocess.Popen([sys.executable, "-m", "experiments", "suite", str(a_path),
                                  "--out", str(race), "--workers", "1", "--no-progress"],
                                 cwd=Path(__file__).parents[1], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
    lock = race / ".suite.lock"
    for _ in range(600):
        if lock.is_file() and lock.read_text().strip():
            break
        time.sleep(0.1)
    with pytest.raises(ConfigError, match=rf"another suite is running there: PID {first_run.pid}"):
        run_suite(load_suite(a_path), race, workers=1, progress=False)
    out_text, err_text = first_run.communicate(timeout=600)
    assert first_run.returncode == 0, err_text
    assert "2 cells (2 run" in out_text
    assert sorted(p.parent.name for p in race.glob("cells/*/*/*/result.json")) == ["seed0", "seed1"]


# ---- fuzzing: the .npz reader, the scenario/suite TOML parser, the CLI's numeric options ---------
# Each property runs twice: a few dozen cases in the default run, and FUZZ_CASES in a slow-marked
# twin. The full run and its counts (--hypothesis-show-statistics prints "N passing examples"):
#   pytest -m slow -k fuzz tests/test_hostile_inputs.py --hypothesis-show-statistics -p no:cacheprovider

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

FUZZ_CASES = 10_000
QUICK_CASES = 30
_QUICK = settings(max_examples=QUICK_CASES, deadline=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
_FULL = settings(max_examples=FUZZ_CASES, deadline=None, suppress_health_check=list(HealthCheck))


def _assert_one_line(exc: BaseException) -> None:
    text = str(exc)
    assert text and "\n" not in text and len(text) < 2000, repr(text)


_DESCRS = ["<f8", "<f4", ">f8", "<i8", "|u1", "|b1", "<c16", "|O", "|S3", "<U2", "<M8[s]", "|V4", "<f2"]
_KEYS = ["P", "q", "G", "h", "A", "b", "lb", "ub", "meta", "P_data", "P_indices", "P_indptr",
         "P_shape", "x", "../evil", "A\x00"]


@st.composite
def _npy_member(draw) -> bytes:
    kind = draw(st.sampled_from(["bytes", "header", "array"]))
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    if kind == "array":
        shape = draw(st.lists(st.integers(0, 4), min_size=0, max_size=2))
        values = draw(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                                         st.sampled_from([1e300, -1e300, 1e151, 0.0])),
                               min_size=int(np.prod(shape)) if shape else 1,
                               max_size=int(np.prod(shape)) if shape else 1))
        return _plain_member(np.array(values, dtype=float).reshape(shape))
    header = io.BytesIO()
    shape = tuple(draw(st.lists(st.integers(0, 2**40), max_size=3)))
    np.lib.format.write_array_header_1_0(header, {"descr": draw(st.sampled_from(_DESCRS)),
                                                  "fortran_order": draw(st.booleans()),
                                                  "shape": shape})
    return header.getvalue() + draw(st.binary(max_size=200))


@st.composite
def _npz_bytes(draw) -> bytes:
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=500))
    out = io.BytesIO()
    method = draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
    with zipfile.ZipFile(out, "w", compression=method) as zf:
        for key in draw(st.lists(st.sampled_from(_KEYS), min_size=1, max_size=9, unique=True)):
            zf.writestr(f"{key}.npy", draw(_npy_member()))
    data = out.getvalue()
    if draw(st.integers(0, 4)) == 0 and data:  # flip or cut bytes of a valid archive
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:] if draw(st.booleans()) else data[:i]
    return data


def _npz_case(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "fuzz.npz"
    path.write_bytes(data)
    try:
        load_qp(path, max_bytes=1 << 20)
    except QPFormatError as exc:
        _assert_one_line(exc)


@_QUICK
@given(data=_npz_bytes())
def test_fuzz_npz_reader_quick(data):
    _npz_case(_FUZZ_DIR(), data)


@pytest.mark.slow
@_FULL
@given(data=_npz_bytes())
def test_fuzz_npz_reader_full(data):
    _npz_case(_FUZZ_DIR(), data)


def _FUZZ_DIR() -> Path:
    """One scratch folder for every case (a fixture per case would cost more than the case)."""
    import tempfile

    global _fuzz_dir
    if _fuzz_dir is None:
        _fuzz_dir = Path(tempfile.mkdtemp(prefix="quadmpc-fuzz-"))
    return _fuzz_dir


_fuzz_dir: Path | None = None

_TOML_SCALARS = st.one_of(st.integers(-2**70, 2**70), st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from([0, 1, -1, 0.5, 1e300, 1e-300, 10**400]),
                          st.text(max_size=12), st.booleans(),
                          st.sampled_from(["trot", "pace", "stand", "rough", "slope", "step", "flat",
                                           "friction_patch", "osqp", "neuro", "pipg", "clarabel",
                                           "hard", "chip_native", "fixed", "float", "..", "suite:smoke",
                                           "suite:../x", "trot_flat", "/etc/passwd", "a.toml"]))
_TOML_VALUES = st.recursive(_TOML_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(
        ["name", "kind", "vx_mps", "vy_mps", "yaw_rate_radps", "profile", "ramp_s", "start_s",
         "duration_s", "force_n", "joint_noise_rad", "cell_m", "angle_deg", "amplitude_m",
         "period_s", "duty_factor", "solver", "label", "formulation", "settings", "eps",
         "max_iter", "iterations", "precision", "x"]), inner, max_size=4)), max_leaves=12)
_TOP_KEYS = ["name", "description", "gait", "terrain", "command", "pushes", "duration_s", "initial",
             "friction", "seeds", "scenarios", "solvers", "reference", "reference_every_n_ticks",
             "cell_timeout_s", "other"]


@st.composite
def _toml_table(draw) -> dict:
    data = {"name": draw(st.sampled_from(["probe", "p-1", "..", "", "a/b"]))} if draw(st.booleans()) else {}
    for key in draw(st.lists(st.sampled_from(_TOP_KEYS), max_size=6, unique=True)):
        data[key] = draw(_TOML_VALUES)
    return data


def _toml_case(data: dict, text: str | None) -> None:
    from experiments.suites.scenario import ScenarioError, parse_scenario, read_toml
    from experiments.suites.suite import parse_suite

    for parse in (lambda: parse_scenario(data, "fuzz.toml"),
                  lambda: parse_suite(data, "fuzz.toml", _FUZZ_DIR())):
        try:
            parse()
        except ScenarioError as exc:
            _assert_one_line(exc)
    if text is not None:
        path = _FUZZ_DIR() / "fuzz.toml"
        path.write_bytes(text.encode("utf-8", "surrogatepass"))
        try:
            read_toml(path, "scenario")
        except ScenarioError as exc:
            _assert_one_line(exc)


_TOML_TEXT = st.one_of(st.none(), st.text(max_size=200), st.text(
    alphabet=st.sampled_from(list('[]{}="\'.,#\n =-+_0123456789eEinfatrue')),
    max_size=200))


@_QUICK
@given(data=_toml_table(), text=_TOML_TEXT)
def test_fuzz_scenario_and_suite_parser_quick(data, text):
    _toml_case(data, text)


@pytest.mark.slow
@_FULL
@given(data=_toml_table(), text=_TOML_TEXT)
def test_fuzz_scenario_and_suite_parser_full(data, text):
    _toml_case(data, text)


_WALK_NUMERIC = ["--vx", "--vy", "--yaw-rate", "--duration", "--horizon", "--stage-dt", "--mpc-hz",
                 "--physics-dt", "--mu", "--kp", "--kd", "--seed", "--initial-joint-noise",
                 "--osqp-eps", "--osqp-max-iter", "--iterations", "--mu-floor-fraction", "--push",
                 "--command-profile"]
_SOLVE_NUMERIC = ["--iterations", "--timesteps", "--alpha-mantissa", "--alpha-exponent",
                  "--beta-mantissa", "--beta-exponent", "--alpha", "--beta", "--alpha-schedule",
                  "--beta-schedule", "--ruiz-iterations", "--curvature-margin", "--mu-floor-fraction",
                  "--schedule-product-cap", "--step-mantissa-bits", "--omega", "--scale-exponent",
                  "--refine", "--osqp-eps", "--osqp-max-iter", "--max-file-mb"]
_NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**30, 10**30).map(str), st.integers(-5, 3000).map(str),
    st.sampled_from(["0", "-0", "1e308", "1e309", "-1e-320", "nan", "inf", "-inf", "0x10", "1_000",
                     "", " ", "1,2", "0:0.5,0,0;5:0,0,0.5", "5,0.1,0,150,0", "1e9,1,1,1,1",
                     "auto", "100,100,0", "3,2", "9" * 60, "1e-9", "٣"]),
    st.text(alphabet=st.sampled_from(list("0123456789.,:;-+eE ")), max_size=24))


def _cli_case(command: str, pairs: list[tuple[str, str]], solver: str) -> None:
    from experiments.cli.main import _ParseError, build_parser
    from experiments.cli.options import (
        check_solver_formulation,
        naming,
        scenario_from_args,
        solver_settings_from_args,
    )
    from experiments.exceptions import ConfigError

    argv = [command] + (["X.npz"] if command == "solve" else []) + ["--solver", solver]
    for option, value in pairs:
        argv += [f"{option}={value}"]
    try:
        args = (_PARSER[0] if _PARSER else build_parser()).parse_args(argv)
    except _ParseError as exc:
        _assert_one_line(exc)
        return
    try:
        if command == "walk":
            check_solver_formulation("--solver", args.solver, args.formulation)
            scenario_from_args(args)
            with naming("--solver settings"):
                solver_settings_from_args(args.solver, args)
        else:
            from experiments.cli.solve import config_from_args

            with naming("solver settings"):
                config_from_args(args)
    except ConfigError as exc:
        _assert_one_line(exc)


_PARSER: list = []


@st.composite
def _cli_args(draw):
    command = draw(st.sampled_from(["walk", "solve"]))
    options = _WALK_NUMERIC if command == "walk" else _SOLVE_NUMERIC
    chosen = draw(st.lists(st.sampled_from(options), min_size=1, max_size=3, unique=True))
    solver = draw(st.sampled_from(["osqp", "neuro", "pipg"]))
    return command, [(o, draw(_NUMBER_TEXT)) for o in chosen], solver


def _parser_once() -> None:
    if not _PARSER:
        from experiments.cli.main import build_parser

        _PARSER.append(build_parser())


@_QUICK
@given(case=_cli_args())
def test_fuzz_cli_numeric_options_quick(case):
    _parser_once()
    _cli_case(*case)


@pytest.mark.slow
@_FULL
@given(case=_cli_args())
def test_fuzz_cli_numeric_options_full(case):
    _parser_once()
    _cli_case(*case)


@pytest.mark.parametrize("option", ["--vx=--", "--push=--", "--mu-floor-fraction=--"])
def test_an_option_given_the_double_dash_is_a_missing_argument(option, capsys):
    """Python 3.11's argparse reads `--opt=--` as an empty list past the option's type (the
    fuzzer's find): refused as a missing argument, exit 2, one line naming the option."""
    from experiments.cli.main import main

    assert main(["walk", option, "--no-record"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and option.split("=")[0] in err and "expected one argument" in err
