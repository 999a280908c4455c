"""Read a recording written by `recording.writer.RunRecorder` back with Rerun's own chunk reader."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from experiments.exceptions import RecordingFileError, RecordingInputError
from experiments.recording.blueprint import METRICS_ROOT
from experiments.recording.writer import SIM_TIME_TIMELINE, TICK_TIMELINE

_SCALARS_COMPONENT = "Scalars:scalars"


def _open_recording(path: str | Path) -> Any:
    import warnings

    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise RecordingFileError(f"{path}: recording not found")
    if path.suffix != ".rrd":
        raise RecordingFileError(f"{path}: not a Rerun recording (expected a .rrd file)")
    try:
        with warnings.catch_warnings():  # a missing footer is the caller's to report
            warnings.simplefilter("ignore")
            reader = RrdReader(path)
            recordings = reader.recordings()
    except Exception as exc:  # the Rust reader raises plain ValueError/OSError/IOError
        raise RecordingFileError(f"{path}: Rerun cannot read it: {' '.join(str(exc).split())}") from exc
    if not recordings:
        raise RecordingFileError(f"{path}: holds no recording store")
    return reader, recordings[0]


def check_recording(path: str | Path) -> dict[str, Any]:
    """Check that `path` is a readable recording before a viewer is started on it: the RRD
    header, a recording store, and a footer or, without one (a run killed by SIGKILL), at
    least one chunk. `rerun rrd verify` alone is not enough: it passes an empty or a text file
    ("0 files verified").

    Returns:
        {"recordings": stores, "footer": bool, "chunks": chunks read without a footer, else None}.

    Raises:
        RecordingFileError: missing, not `.rrd`, no RRD header, no recording, or no data.
    """
    import warnings

    reader, store = _open_recording(path)
    try:
        reader.store(store=store)
        return {"recordings": len(reader.recordings()), "footer": True, "chunks": None}
    except Exception:  # no footer/manifest: read the chunks one by one instead
        pass
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            chunks = len(reader.stream(store=store).to_chunks())
    except Exception as exc:  # the Rust reader raises plain RuntimeError/ValueError
        raise RecordingFileError(f"{path}: Rerun cannot read its data: {exc}") from exc
    if chunks == 0:
        raise RecordingFileError(f"{path}: has no footer and no data (an unfinished recording)")
    return {"recordings": len(reader.recordings()), "footer": False, "chunks": chunks}


def read_recording_scalars(
    path: str | Path, *, index: str = TICK_TIMELINE
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read every `metrics/<key>` series back with Rerun's own chunk reader.

    Args:
        path: an `.rrd` written by `RunRecorder`.
        index: "tick" (int64 ticks) or "sim_time" (float64 seconds, from integer ns).

    Returns:
        key (as passed to `log_tick`, e.g. "tracking/vx_mps") -> (index values, float64
        values), sorted by index.

    Raises:
        RecordingFileError: the file is missing, not `.rrd`, or unreadable.
        RecordingInputError: unknown index.
    """
    if index not in (TICK_TIMELINE, SIM_TIME_TIMELINE):
        raise RecordingInputError(f"index {index!r}: use {TICK_TIMELINE!r} or "
                                  f"{SIM_TIME_TIMELINE!r}")
    reader, store = _open_recording(path)
    chunks = reader.store(store=store).stream().filter(content=f"/{METRICS_ROOT}/**").to_chunks()
    parts: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
    prefix = f"/{METRICS_ROOT}/"
    for chunk in chunks:
        if chunk.is_static or chunk.is_empty:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if _SCALARS_COMPONENT not in names or index not in names:
            continue
        scalars = batch.column(_SCALARS_COMPONENT)
        lengths = np.diff(np.asarray(scalars.offsets))
        if np.any(lengths != 1):
            raise RecordingFileError(
                f"{path}: {chunk.entity_path} has rows with {sorted(set(lengths))} scalars; "
                "expected exactly one per row")
        values = np.asarray(scalars.flatten().to_numpy(zero_copy_only=False), dtype=np.float64)
        raw_index = batch.column(index).to_numpy(zero_copy_only=False)
        if index == SIM_TIME_TIMELINE:
            index_values = raw_index.astype("timedelta64[ns]").astype(np.int64) / 1e9
        else:
            index_values = raw_index.astype(np.int64)
        key = chunk.entity_path.removeprefix(prefix)
        bucket = parts.setdefault(key, ([], []))
        bucket[0].append(index_values)
        bucket[1].append(values)
    result: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for key, (index_parts, value_parts) in parts.items():
        index_values = np.concatenate(index_parts)
        values = np.concatenate(value_parts)
        order = np.argsort(index_values, kind="stable")
        result[key] = (index_values[order], values[order])
    return result


