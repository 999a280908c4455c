"""Record one closed-loop run into a Rerun `.rrd` file: `RunRecorder`, a loop hook that buffers
what the loop hands it and sends it as columns (`send_columns`) every `batch_ticks` ticks, to its
own stream. The file's entity paths, timelines and how it is finished: docs/recording.md.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import threading
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import rerun as rr

from experiments.exceptions import OutputError, RecorderClosedError, RecordingInputError
from experiments.outputs import partial_path
from experiments.recording.blueprint import (
    COMMAND_PREFIX,
    CONTACTS_ROOT,
    EVENTS_ENTITY,
    METRICS_ROOT,
    RUN_INFO_ENTITY,
    WORLD_ROOT,
    build_blueprint,
    metric_group,
)
from experiments.recording.robot_mirror import RobotMirror
from experiments.signals import signals_deferred

APPLICATION_ID = "quadmpc"
SIM_TIME_TIMELINE = "sim_time"
TICK_TIMELINE = "tick"
FORCE_ARROW_SCALE_M_PER_N = 1e-3
LEG_NAMES: tuple[str, ...] = ("LF", "RF", "LH", "RH")
N_FEET = len(LEG_NAMES)
STANCE, SWING = "stance", "swing"
EVENT_LEVELS: dict[str, str] = {
    "trace": rr.TextLogLevel.TRACE, "debug": rr.TextLogLevel.DEBUG,
    "info": rr.TextLogLevel.INFO, "warn": rr.TextLogLevel.WARN,
    "warning": rr.TextLogLevel.WARN, "error": rr.TextLogLevel.ERROR,
    "critical": rr.TextLogLevel.CRITICAL,
}
_SCALAR_KEY_PATTERN = re.compile(r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$")
_SCALARS_DESCRIPTOR = rr.Scalars.descriptor_scalars()
_PLANNED_FORCE_RGBA = np.array([40, 120, 255, 255], dtype=np.uint8)
_MEASURED_FORCE_RGBA = np.array([255, 80, 40, 255], dtype=np.uint8)
_STANCE_RGBA = np.array([40, 200, 80, 255], dtype=np.uint8)
_SWING_RGBA = np.array([150, 150, 150, 255], dtype=np.uint8)
_SERIES_RGBA = np.array([30, 144, 255, 255], dtype=np.uint8)  # a measured or single series
_COMMAND_RGBA = np.array([170, 170, 170, 255], dtype=np.uint8)  # its commanded twin
_FOOT_POINT_RADIUS_M = 0.02
# The final flush waits at most this long: on a full disk Rerun's file writer stops and an
# unbounded flush can wait forever.
FLUSH_TIMEOUT_S = 60.0
_ABANDONED_STREAMS: list[rr.RecordingStream] = []  # streams whose file writer hung (never dropped)


def _write_cause(folder: Path) -> str | None:
    """Why files cannot be written in `folder` now (a full disk, a read-only file system), found
    by writing a probe: Rerun's own error names only its writer thread."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".quadmpc-space-probe-", dir=folder)
    except OSError as exc:
        return exc.strerror or str(exc)
    try:
        os.write(fd, bytes(1 << 16))
        os.fsync(fd)
    except OSError as exc:
        return exc.strerror or str(exc)
    finally:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(probe)
    return None


def seconds_to_ns(time_s: float) -> int:
    """Sim time in [s] -> the "sim_time" timeline's integer nanoseconds (rounded)."""
    return round(time_s * 1e9)


def _check_shape(name: str, value: Any, shape: tuple[int, ...] | None) -> np.ndarray:
    """`value` as float64 of `shape` (None: any (n, 3)), or an error naming `name`."""
    array = np.array(value, dtype=np.float64)  # a copy: the loop may reuse its arrays
    ok = array.shape == shape if shape is not None else (array.ndim == 2 and array.shape[1] == 3)
    if not ok:
        want = shape if shape is not None else "(n, 3)"
        raise RecordingInputError(f"{name}: expected shape {want}, got {array.shape}")
    return array


def _check_contact(name: str, value: Any) -> np.ndarray:
    """`value` as a (4,) bool copy, or an error naming `name`."""
    state = np.array(value, dtype=bool)
    if state.shape != (N_FEET,):
        raise RecordingInputError(f"{name}: expected shape ({N_FEET},), got {state.shape}")
    return state


def _markdown_table(title: str, values: Mapping[str, Any]) -> str:
    """A flattened mapping as a two-column markdown table (nested keys joined by ".")."""
    rows: list[tuple[str, str]] = []

    def walk(prefix: str, obj: Any) -> None:
        if isinstance(obj, Mapping) and obj:
            for k, v in obj.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            rows.append((prefix, str(obj)))

    walk("", values)
    lines = [f"## {title}", "", "| key | value |", "|---|---|"]
    escaped_bar = "\\|"
    lines += [f"| {k} | {v.replace('|', escaped_bar)} |" for k, v in rows]
    return "\n".join(lines)


class _TimedRows:
    """Rows of one per-tick channel: (tick, sim time ns, array) appended, taken at flush."""

    __slots__ = ("ticks", "times_ns", "values")

    def __init__(self) -> None:
        self.ticks: list[int] = []
        self.times_ns: list[int] = []
        self.values: list[Any] = []

    def append(self, tick: int, time_ns: int, value: Any) -> None:
        self.ticks.append(tick)
        self.times_ns.append(time_ns)
        self.values.append(value)

    def clear(self) -> None:
        self.ticks, self.times_ns, self.values = [], [], []

    def take(self, n_rows: int, shared_index: list[rr.TimeColumn]
             ) -> tuple[list[rr.TimeColumn], list[Any]] | None:
        """Empty the rows; reuse `shared_index` if this channel has a row at every tick.

        A channel gets at most one row per `log_tick` and is emptied with the scalar rows,
        so `n_rows` rows here means exactly the batch's ticks.
        """
        if not self.ticks:
            return None
        if len(self.ticks) == n_rows:
            indexes = shared_index
        else:
            indexes = _time_columns(np.asarray(self.times_ns, dtype=np.int64),
                                    np.asarray(self.ticks, dtype=np.int64))
        values = self.values
        self.ticks, self.times_ns, self.values = [], [], []
        return indexes, values


def _time_columns(times_ns: np.ndarray, ticks: np.ndarray) -> list[rr.TimeColumn]:
    """The two timelines for these rows. Copies: pyarrow wraps numpy memory without copying
    and Rerun serialises later, so a view of a reused buffer would be overwritten."""
    times_ns, ticks = np.array(times_ns, dtype=np.int64), np.array(ticks, dtype=np.int64)
    return [
        rr.TimeColumn(SIM_TIME_TIMELINE, duration=times_ns.astype("timedelta64[ns]")),
        rr.TimeColumn(TICK_TIMELINE, sequence=ticks),
    ]


class RunRecorder:
    """Writes one run to an `.rrd` file (docs/recording.md), which appears at `path` at `close`
    (the run closes it with its status on every exit path) or never (`discard`, a run that fails
    before its first tick); `config` and `provenance` are shown in the run info document.

    Raises:
        RecordingInputError: `robot_every_n_steps` or `batch_ticks` is below 1.
    """

    def __init__(
        self,
        path: Path,
        mj_model: mujoco.MjModel,
        *,
        run_name: str,
        config: Mapping[str, Any],
        provenance: Mapping[str, Any],
        robot_every_n_steps: int = 20,
        batch_ticks: int = 50,
    ) -> None:
        if robot_every_n_steps < 1:
            raise RecordingInputError(f"robot_every_n_steps={robot_every_n_steps} must be >= 1")
        if batch_ticks < 1:
            raise RecordingInputError(f"batch_ticks={batch_ticks} must be >= 1")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.run_name = run_name
        self.robot_every_n_steps = int(robot_every_n_steps)
        self.batch_ticks = int(batch_ticks)
        self._config = dict(config)
        self._provenance = dict(provenance)
        self._closed = False
        self.status: str | None = None

        self._partial_path = partial_path(self.path)
        self._stream = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        self._stream.save(self._partial_path)
        self._stream.send_recording_name(run_name)

        self._robot = RobotMirror(mj_model, capacity_frames=self.batch_ticks)
        self._robot_calls = 0
        self._last_time_ns = 0
        self._last_tick = 0

        # Scalars: one row per log_tick; each key owns a value column and a presence mask
        # so that a key missing at some ticks (or a NaN on purpose) round-trips exactly.
        self._rows = 0
        self._row_tick = np.empty(self.batch_ticks, dtype=np.int64)
        self._row_time_ns = np.empty(self.batch_ticks, dtype=np.int64)
        self._values: dict[str, np.ndarray] = {}
        self._present: dict[str, np.ndarray] = {}
        self._blueprint_groups: tuple[str, ...] | None = None

        self._channels: dict[str, _TimedRows] = {
            name: _TimedRows() for name in (
                "planned_forces", "measured_forces", "feet", "base_trajectory",
                "com_trajectory", "footholds")
        }
        self._contact_changes = {"planned": _TimedRows(), "measured": _TimedRows()}
        self._last_contact: dict[str, np.ndarray | None] = {"planned": None, "measured": None}

        self._log_static()

    # ----------------------------------------------------------------- static content
    def _info_markdown(self, status: str) -> str:
        return "\n\n".join([
            f"# {self.run_name}",
            f"**status:** {status}",
            _markdown_table("config", self._config),
            _markdown_table("provenance", self._provenance),
        ])

    def _log_static(self) -> None:
        stream = self._stream
        stream.log(WORLD_ROOT, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._robot.log_static(stream)
        stream.log(RUN_INFO_ENTITY, rr.TextDocument(self._info_markdown("running"),
                                                    media_type=rr.MediaType.MARKDOWN),
                   static=True)
        stream.log(f"{WORLD_ROOT}/forces/planned",
                   rr.Arrows3D.from_fields(colors=_PLANNED_FORCE_RGBA), static=True)
        stream.log(f"{WORLD_ROOT}/forces/measured",
                   rr.Arrows3D.from_fields(colors=_MEASURED_FORCE_RGBA), static=True)
        for kind in ("planned", "measured"):
            for leg in LEG_NAMES:
                stream.log(f"{CONTACTS_ROOT}/{kind}/{leg}",
                           rr.StateConfiguration(values=[STANCE, SWING],
                                                 colors=[_STANCE_RGBA, _SWING_RGBA]),
                           static=True)

    # ----------------------------------------------------------------- hooks
    def _check_open(self, what: str) -> None:
        if self._closed:
            raise RecorderClosedError(f"{self.path}: {what} after close({self.status!r})")

    def log_robot(self, time_s: float, tick: int, body_pos_world_m: np.ndarray,
                  body_quat_wxyz: np.ndarray) -> None:
        """Buffer the body poses (MuJoCo's xpos (nbody, 3) and xquat (nbody, 4), row 0 the world),
        keeping one call in every `robot_every_n_steps`."""
        self._check_open("log_robot")
        keep = self._robot_calls % self.robot_every_n_steps == 0
        self._robot_calls += 1
        if not keep:
            return
        time_ns = seconds_to_ns(time_s)
        self._last_time_ns, self._last_tick = time_ns, tick
        self._robot.buffer(time_ns, tick, body_pos_world_m, body_quat_wxyz)
        if self._robot.is_full:
            self._robot.flush(self._stream)

    def log_tick(
        self,
        time_s: float,
        tick: int,
        scalars: Mapping[str, float],
        *,
        planned_forces_world_n: np.ndarray | None = None,
        measured_forces_world_n: np.ndarray | None = None,
        foot_pos_world_m: np.ndarray | None = None,
        contact_planned: np.ndarray | None = None,
        contact_measured: np.ndarray | None = None,
        planned_base_traj_world_m: np.ndarray | None = None,
        planned_com_traj_world_m: np.ndarray | None = None,
        footholds_world_m: np.ndarray | None = None,
    ) -> None:
        """Buffer one control tick; every `batch_ticks` calls the buffers are sent.

        Args:
            scalars: key -> value; "group/name" is logged at "metrics/group/name" and plotted in
                the "group" view. Keys may differ between ticks.
            planned_forces_world_n / measured_forces_world_n: (4, 3), drawn from the feet
                (`foot_pos_world_m`, required with them); contacts (4,) bool, True in stance;
                trajectories (N+1, 3); footholds (4, 3).

        Raises:
            RecordingInputError: a bad key, a non-numeric value or a wrong shape.
            RecorderClosedError: after `close`.
        """
        self._check_open("log_tick")
        time_ns = seconds_to_ns(time_s)
        self._last_time_ns, self._last_tick = time_ns, tick
        row = self._rows
        self._row_tick[row] = tick
        self._row_time_ns[row] = time_ns
        values, present = self._values, self._present
        for key, value in scalars.items():
            column = values.get(key)
            if column is None:
                column = self._add_scalar_key(key)
            try:
                column[row] = value
            except (TypeError, ValueError) as exc:
                raise RecordingInputError(
                    f"scalar {key!r} at tick {tick}: {value!r} is not a number") from exc
            present[key][row] = True
        self._rows = row + 1

        channels = self._channels
        if foot_pos_world_m is not None:
            feet = _check_shape("foot_pos_world_m", foot_pos_world_m, (N_FEET, 3))
            contact = None
            if contact_measured is not None:
                contact = _check_contact("contact_measured", contact_measured)
            channels["feet"].append(tick, time_ns, (feet, contact))
        for name, forces in (("planned_forces", planned_forces_world_n),
                             ("measured_forces", measured_forces_world_n)):
            if forces is None:
                continue
            if foot_pos_world_m is None:
                raise RecordingInputError(
                    f"tick {tick}: {name}_world_n given without foot_pos_world_m (the arrows' "
                    "origins)")
            vectors = _check_shape(f"{name}_world_n", forces, (N_FEET, 3))
            channels[name].append(tick, time_ns, (feet, vectors * FORCE_ARROW_SCALE_M_PER_N))
        if planned_base_traj_world_m is not None:
            channels["base_trajectory"].append(
                tick, time_ns, _check_shape("planned_base_traj_world_m",
                                            planned_base_traj_world_m, None))
        if planned_com_traj_world_m is not None:
            channels["com_trajectory"].append(
                tick, time_ns, _check_shape("planned_com_traj_world_m",
                                            planned_com_traj_world_m, None))
        if footholds_world_m is not None:
            channels["footholds"].append(
                tick, time_ns, _check_shape("footholds_world_m", footholds_world_m, (N_FEET, 3)))
        if contact_planned is not None:
            self._buffer_contact_changes("planned", tick, time_ns, contact_planned)
        if contact_measured is not None:
            self._buffer_contact_changes("measured", tick, time_ns, contact_measured)

        if self._rows >= self.batch_ticks:
            self.flush()

    def log_event(self, time_s: float, tick: int, text: str, level: str = "info") -> None:
        """Log a discrete event (fall, solver failure, push) right away at one of `EVENT_LEVELS`.

        Raises:
            RecordingInputError: unknown level. RecorderClosedError: after `close`.
        """
        self._check_open("log_event")
        self._send_event(seconds_to_ns(time_s), tick, text, level)

    def _send_event(self, time_ns: int, tick: int, text: str, level: str) -> None:
        rr_level = EVENT_LEVELS.get(level.lower())
        if rr_level is None:
            raise RecordingInputError(
                f"event level {level!r} is not one of {sorted(EVENT_LEVELS)}")
        self._stream.send_columns(
            EVENTS_ENTITY,
            indexes=_time_columns(np.array([time_ns], dtype=np.int64),
                                  np.array([tick], dtype=np.int64)),
            columns=rr.TextLog.columns(text=[text], level=[rr_level]),
        )

    # ----------------------------------------------------------------- buffering helpers
    def _add_scalar_key(self, key: str) -> np.ndarray:
        if not isinstance(key, str) or not _SCALAR_KEY_PATTERN.match(key):
            raise RecordingInputError(
                f"scalar key {key!r}: use parts of letters, digits, '_', '-', '.' joined by '/'")
        column = np.full(self.batch_ticks, np.nan)
        self._values[key] = column
        self._present[key] = np.zeros(self.batch_ticks, dtype=bool)
        # each series' line style, once: a commanded twin grey and thin under its measured one,
        # every line named by its key (the plots carry no legend: their titles say this)
        commanded = key.rpartition("/")[2].startswith(COMMAND_PREFIX)
        self._stream.log(f"{METRICS_ROOT}/{key}",
                         rr.SeriesLines(colors=[_COMMAND_RGBA if commanded else _SERIES_RGBA],
                                        widths=[1.5 if commanded else 2.0], names=[key]),
                         static=True)
        return column

    def _buffer_contact_changes(self, kind: str, tick: int, time_ns: int, contact: Any) -> None:
        state = _check_contact(f"contact_{kind}", contact)
        last = self._last_contact[kind]
        if last is not None and np.array_equal(last, state):
            return
        changed = range(N_FEET) if last is None else np.flatnonzero(last != state)
        for leg in changed:
            self._contact_changes[kind].append(tick, time_ns, (int(leg), bool(state[leg])))
        self._last_contact[kind] = state.copy()

    # ----------------------------------------------------------------- sending
    def flush(self) -> None:
        """Send every buffer now (the loop need not call this; `log_tick` and `close` do).

        Ctrl-C, SIGTERM and SIGHUP are deferred until the buffers are sent and emptied: an
        interrupt between sending a column and clearing it would otherwise send that batch twice
        at close.
        """
        with signals_deferred():
            self._flush()

    def _flush(self) -> None:
        stream = self._stream
        n = self._rows
        # Building time columns costs more than sending a chunk: every entity whose rows are
        # exactly this batch's rows shares one index.
        shared_index = _time_columns(self._row_time_ns[:n], self._row_tick[:n]) if n else []
        if n:
            for key, column in self._values.items():
                mask = self._present[key][:n]
                if mask.all():
                    indexes, values = shared_index, column[:n]
                elif mask.any():
                    indexes = _time_columns(self._row_time_ns[:n][mask], self._row_tick[:n][mask])
                    values = column[:n][mask]
                else:
                    continue
                # Same data as `rr.Scalars.columns(scalars=values)`, a fifth of the cost.
                stream.send_columns(
                    f"{METRICS_ROOT}/{key}", indexes=indexes,
                    columns=[rr.ComponentColumn(_SCALARS_DESCRIPTOR,
                                                rr.components.ScalarBatch(values.copy()))],
                )
                column[:n] = np.nan
                mask[:] = False
            self._rows = 0
        self._flush_channels(n, shared_index)
        self._robot.flush(stream)
        groups = tuple(dict.fromkeys(metric_group(k) for k in self._values))
        if self._blueprint_groups is None or set(groups) - set(self._blueprint_groups):
            stream.send_blueprint(build_blueprint(self._values), make_active=True,
                                  make_default=True)
            self._blueprint_groups = groups

    def _flush_channels(self, n_rows: int, shared_index: list[rr.TimeColumn]) -> None:
        stream = self._stream
        for name in ("planned_forces", "measured_forces"):
            taken = self._channels[name].take(n_rows, shared_index)
            if taken is not None:
                indexes, rows = taken
                origins = np.concatenate([r[0] for r in rows])
                vectors = np.concatenate([r[1] for r in rows])
                kind = name.split("_")[0]
                stream.send_columns(
                    f"{WORLD_ROOT}/forces/{kind}", indexes=indexes,
                    columns=rr.Arrows3D.columns(origins=origins, vectors=vectors).partition(
                        [N_FEET] * len(rows)))
        taken = self._channels["feet"].take(n_rows, shared_index)
        if taken is not None:
            indexes, rows = taken
            positions = np.concatenate([r[0] for r in rows])
            colors = np.concatenate([
                np.where(r[1][:, None], _STANCE_RGBA, _SWING_RGBA) if r[1] is not None
                else np.broadcast_to(_SWING_RGBA, (N_FEET, 4)) for r in rows])
            stream.send_columns(
                f"{WORLD_ROOT}/feet", indexes=indexes,
                columns=rr.Points3D.columns(positions=positions, colors=colors,
                                            radii=np.full(len(positions), _FOOT_POINT_RADIUS_M)
                                            ).partition([N_FEET] * len(rows)))
        for name, entity in (("base_trajectory", "plan/base_trajectory"),
                             ("com_trajectory", "plan/com_trajectory")):
            taken = self._channels[name].take(n_rows, shared_index)
            if taken is not None:
                indexes, strips = taken
                if len({strip.shape for strip in strips}) == 1:
                    strips = np.stack(strips)  # Rerun's numpy fast path: no per-strip loop
                stream.send_columns(f"{WORLD_ROOT}/{entity}", indexes=indexes,
                                    columns=rr.LineStrips3D.columns(strips=strips))
        taken = self._channels["footholds"].take(n_rows, shared_index)
        if taken is not None:
            indexes, rows = taken
            stream.send_columns(
                f"{WORLD_ROOT}/plan/footholds", indexes=indexes,
                columns=rr.Points3D.columns(positions=np.concatenate(rows)).partition(
                    [N_FEET] * len(rows)))
        for kind, changes in self._contact_changes.items():
            if not changes.ticks:
                continue
            ticks = np.asarray(changes.ticks, dtype=np.int64)
            times_ns = np.asarray(changes.times_ns, dtype=np.int64)
            legs = np.array([v[0] for v in changes.values])
            states = np.array([STANCE if v[1] else SWING for v in changes.values])
            changes.clear()
            for leg_index, leg in enumerate(LEG_NAMES):
                mask = legs == leg_index
                if mask.any():
                    stream.send_columns(
                        f"{CONTACTS_ROOT}/{kind}/{leg}",
                        indexes=_time_columns(times_ns[mask], ticks[mask]),
                        columns=rr.StateChange.columns(state=states[mask]))

    # ----------------------------------------------------------------- lifetime
    def close(self, status: str = "finished") -> Path:
        """Send everything buffered, record the status (the last event, and in the run info
        document) and finish the file; returns its path. Idempotent.

        Raises:
            OutputError: the file could not be finished (disk full); nothing is written at `path`.
        """
        if self._closed:
            return self.path
        self._closed = True
        self.status = status
        with signals_deferred():  # a second signal must not leave the file without its footer
            try:
                self._finish(status)
                os.replace(self._partial_path, self.path)
            except (RuntimeError, OSError) as exc:  # Rerun reports a dead file writer as RuntimeError
                cause = _write_cause(self.path.parent)  # before the partial file frees its space
                with contextlib.suppress(OSError):
                    self._partial_path.unlink()
                raise OutputError(f"{self.path}: the recording could not be written ({exc}"
                                  + (f"; {cause}" if cause else "") + ")") from exc
        return self.path

    def discard(self) -> None:
        """Close without keeping anything: the temporary file is removed, `path` untouched (for
        a run that fails before its first tick)."""
        if self._closed:
            return
        self._closed = True
        self.status = "discarded"
        with signals_deferred():
            try:
                with contextlib.suppress(Exception):  # discarding: a broken stream changes nothing
                    self._disconnect()
            finally:
                with contextlib.suppress(OSError):
                    self._partial_path.unlink()

    def _finish(self, status: str) -> None:
        try:
            self._flush()
            level = "info" if status == "finished" else (
                "error" if status.startswith("exception") else "warn")
            self._send_event(self._last_time_ns, self._last_tick, f"run ended: {status}", level)
            self._stream.log(RUN_INFO_ENTITY, rr.TextDocument(self._info_markdown(status),
                                                              media_type=rr.MediaType.MARKDOWN),
                             static=True)
            self._stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
        finally:
            self._disconnect()

    def _disconnect(self) -> None:
        """Write the RRD footer and close the file. After Rerun's file writer died (disk full),
        `disconnect` can wait forever for it (rerun-sdk 0.46); it then runs in a daemon thread
        given FLUSH_TIMEOUT_S, and the recording counts as not written."""
        done = threading.Event()
        errors: list[BaseException] = []

        def disconnect() -> None:
            try:
                self._stream.disconnect()
            except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                errors.append(exc)
            finally:
                done.set()

        threading.Thread(target=disconnect, name="rrd-disconnect", daemon=True).start()
        if not done.wait(FLUSH_TIMEOUT_S):
            # Rerun's exit handler would wait on the same stream forever: drop it, and keep the
            # stream referenced so that no destructor runs (and waits) before the process ends.
            rr.unregister_shutdown()
            _ABANDONED_STREAMS.append(self._stream)
            raise RuntimeError(f"Rerun did not close the file within {FLUSH_TIMEOUT_S:g} s")
        if errors:
            raise errors[0]
