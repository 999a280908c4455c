"""Compile CasADi functions to a shared object once (gcc -O3: ~20x faster than the SX virtual
machine, but tens of seconds to build) and cache it on disk under a key of everything that shapes
the generated code: the model data, the CasADi version, the compiler command, the CPU it compiles
for and the modules' sources. Concurrent processes serialise on a lock file and publish the
library with an atomic rename, so nobody loads a half-written file.
"""

from __future__ import annotations

import fcntl
import hashlib
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

from mpc.centroidal_kinematics import CentroidalModelError

DEFAULT_CACHE_DIR = Path("~/.cache/quadmpc")
COMPILER = "gcc"
# -march=native: this CPU's instruction set (FMA, AVX2 here) evaluates the model at N = 100 in
# 0.51 ms against 0.77 ms for the generic x86-64 build (docs/throughput.md); the cache key holds the
# CPU's identity, so a cache folder shared with another CPU model gets a library of its own.
COMPILER_FLAGS: tuple[str, ...] = ("-O3", "-march=native", "-fPIC", "-shared")
CPUINFO_PATH = Path("/proc/cpuinfo")


def compiler_available() -> bool:
    """True if the C compiler used for code generation is on the PATH."""
    return shutil.which(COMPILER) is not None


def cpu_identity() -> bytes:
    """What -march=native compiles for: the first processor's model name and feature flags from
    /proc/cpuinfo (Linux), else the platform's processor and machine names."""
    try:
        lines = CPUINFO_PATH.read_text().splitlines()
    except OSError:
        lines = []
    wanted = ("model name", "flags")
    found = {}
    for line in lines:
        key = line.split(":", 1)[0].strip()
        if key in wanted and key not in found:
            found[key] = line
    if found:
        return "\n".join(found[k] for k in wanted if k in found).encode()
    return f"{platform.processor()} {platform.machine()}".encode()


def cache_key(model_bytes: bytes, source_files: Sequence[Path]) -> str:
    """Hex digest over the model data, CasADi version, compiler command, CPU and source files."""
    digest = hashlib.sha256()
    digest.update(model_bytes)
    digest.update(ca.__version__.encode())
    digest.update(" ".join((COMPILER, *COMPILER_FLAGS)).encode())
    digest.update(cpu_identity())
    for path in source_files:
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:24]


def compiled_library(
    functions: Sequence[ca.Function], stem: str, key: str, cache_dir: Path | None
) -> Path:
    """Path of a shared object `<stem>_<key>.so` in `cache_dir` (None: `~/.cache/quadmpc`)
    holding `functions` (looked up later by name), compiling it if it is not cached.

    Raises:
        CentroidalModelError: the compiler failed (its stderr is in the message).
    """
    directory = (cache_dir if cache_dir is not None else DEFAULT_CACHE_DIR).expanduser()
    directory.mkdir(parents=True, exist_ok=True)
    target = directory / f"{stem}_{key}.so"
    if target.is_file():
        return target
    with open(directory / f"{stem}_{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be compiling the same key
        if target.is_file():
            return target
        with tempfile.TemporaryDirectory(dir=directory, prefix=f".{stem}_build_") as build:
            c_name = f"{stem}_{key}.c"
            gen = ca.CodeGenerator(c_name)
            for fn in functions:
                gen.add(fn)
            gen.generate(build + "/")
            tmp_so = Path(build) / f"{stem}_{key}.so"
            cmd = [COMPILER, *COMPILER_FLAGS, "-o", str(tmp_so), str(Path(build) / c_name)]
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                raise CentroidalModelError(
                    f"compiling {c_name} failed ({' '.join(cmd)}): {proc.stderr[-2000:]}"
                )
            tmp_so.replace(target)  # atomic within one file system
    return target
