"""A suite's output folder belongs to one suite and is run by one process at a time.

`suite.json` records the fingerprint of the suite that owns the folder (every cell's folder and
configuration hash, `suite.suite_fingerprint`); another suite is refused there unless the user
adopts the folder explicitly (`--reuse DIR` naming the folder itself). `.suite.lock` is held with
an advisory `flock` while a suite runs and names the holder's PID and host: the kernel releases it
when the holder dies, so a lock file left by a killed run is stale and is taken over (and said
so). Why and what is compared: docs/suites.md.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from experiments.exceptions import ConfigError

SUITE_FILE = "suite.json"
LOCK_FILE = ".suite.lock"
CELLS_DIR = "cells"


def _stored_suite(out_dir: Path) -> dict[str, Any] | None:
    path = out_dir / SUITE_FILE
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"--out {out_dir}: its {SUITE_FILE} is unreadable ({exc.__class__.__name__}); "
                          f"it does not say which suite owns the folder: use another --out") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"--out {out_dir}: its {SUITE_FILE} is not a suite description")
    return data


def check_owner(out_dir: Path, suite: Any, adopt: bool = False) -> str | None:
    """Refuse an output folder that holds another suite's cells (ConfigError naming both), unless
    `adopt`; returns a note when a folder of another suite is adopted, else None."""
    stored = _stored_suite(out_dir)
    if stored is None:
        if (out_dir / CELLS_DIR).is_dir() and any((out_dir / CELLS_DIR).iterdir()) and not adopt:
            raise ConfigError(f"--out {out_dir}: holds cells but no {SUITE_FILE}, so no suite owns "
                              f"it; use another --out, or --reuse {out_dir} to adopt it")
        return None
    theirs = stored.get("fingerprint")
    if theirs == suite.fingerprint:
        return None
    name, source = stored.get("name", "?"), stored.get("source", "?")
    if adopt:
        return (f"--out {out_dir}: adopted from suite {name!r} ({source}); its cells of another "
                "configuration are re-run")
    if theirs is None:
        raise ConfigError(f"--out {out_dir}: holds suite {name!r} ({source}) written by an older "
                          f"quadmpc, without a fingerprint to compare with suite {suite.name!r}; "
                          f"--reuse {out_dir} adopts the folder (its cells are checked and re-run "
                          f"where they differ)")
    raise ConfigError(
        f"--out {out_dir}: holds suite {name!r} ({source}), whose cells differ from suite "
        f"{suite.name!r} ({suite.source}); use another --out (with --reuse {out_dir} to copy its "
        f"finished cells), or --reuse {out_dir} to adopt the folder and re-run what differs")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _describe(holder: dict[str, Any]) -> str:
    since = holder.get("started")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(since)) if isinstance(since, (int, float)) else "?"
    return (f"PID {holder.get('pid', '?')} on {holder.get('host', '?')} (suite "
            f"{holder.get('suite', '?')!r}, since {when})")


@contextlib.contextmanager
def suite_lock(out_dir: Path, suite_name: str) -> Iterator[str | None]:
    """Hold the folder's lock for the block; yields a note when a stale lock was taken over.

    Raises:
        ConfigError: another live process holds it (naming its PID and host).
    """
    path = out_dir / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot create its lock file ({exc.strerror or exc})") from exc
    try:
        previous: dict[str, Any] = {}
        with contextlib.suppress(OSError, ValueError, UnicodeDecodeError):
            previous = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"--out {out_dir}: another suite is running there: "
                              f"{_describe(previous)} holds {LOCK_FILE}; wait for it, or use "
                              f"another --out") from None
        note = None
        if previous.get("pid"):
            same_host = previous.get("host") == socket.gethostname()
            alive = same_host and _pid_alive(int(previous["pid"]))
            note = (f"--out {out_dir}: took over a stale lock of {_describe(previous)}"
                    + ("" if not same_host else " (not running)" if not alive
                       else " (that PID now belongs to another process)"))
        holder = {"pid": os.getpid(), "host": socket.gethostname(), "suite": suite_name,
                  "started": time.time()}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(holder).encode(), 0)
        try:
            yield note
        finally:
            os.ftruncate(fd, 0)  # an empty lock file: nobody holds it
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
