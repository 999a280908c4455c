"""Output files written safely: folders checked before a run starts, files written under a temporary
name (`.<name>.<pid>.partial<suffix>`) and renamed into place when complete, so a failed or killed
run never truncates the previous run's files (docs/run-lifecycle.md).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from experiments.exceptions import ConfigError, OutputError


def partial_path(path: Path) -> Path:
    """The temporary name `atomic_path` writes `path` under."""
    return path.with_name(f".{path.name}.{os.getpid()}.partial{path.suffix}")


def _probe_writable(folder: Path, option: str) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".quadmpc-write-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"{option} {folder}: cannot write there ({exc.strerror or exc})") from exc


def prepare_output_dir(path: str | Path, option: str = "--out", files: tuple[str, ...] = ()) -> Path:
    """Create the folder if needed and check that files can be written in it, and that none of
    the `files` the run will write there is a folder (found now, not after the run).

    Raises:
        ConfigError: naming `option`: the path is or lies under a file, is not writable, or one
            of `files` is a folder.
    """
    path = Path(path)
    for parent in (path, *path.parents):
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"{option} {path}: " + ("is a file, not a folder" if parent == path
                                                           else f"{parent} is a file, not a folder"))
            break
    for name in files:
        if (path / name).is_dir():
            raise ConfigError(f"{option} {path}: {path / name} is a folder; the run writes a file there")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot create the folder ({exc.strerror or exc})") from exc
    _probe_writable(path, option)
    return path


def prepare_output_file(path: str | Path, option: str = "--out") -> Path:
    """Check that `path` can be written as a file (its folder is created if needed); ConfigError,
    naming `option`, when the path is a folder or its folder is not writable."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{option} {path}: is a folder, not a file")
    prepare_output_dir(path.parent, option=f"{option} {path}: folder")
    return path


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces `path`, on any error (or
    interrupt) it is removed and `path` is left as it was.

    Raises:
        OutputError: the write or the rename failed (disk full, read-only), naming `path`.
    """
    path = Path(path)
    tmp = partial_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(f"{path}: cannot write it ({exc.strerror or exc})") from exc
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text(path: str | Path, text: str) -> Path:
    """Write a text file atomically (see `atomic_path`)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def write_json(path: str | Path, obj: Any, indent: int | None = 2) -> Path:
    """Write JSON atomically (see `atomic_path`)."""
    return write_text(path, json.dumps(obj, indent=indent))


def save_figure(fig: Any, path: str | Path, **savefig_kwargs: Any) -> Path:
    """Save a matplotlib figure atomically (see `atomic_path`; the temporary name keeps the
    suffix, so the format follows `path`)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **savefig_kwargs)
    return path

