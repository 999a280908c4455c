"""MuJoCo's C functions, callable from compiled (numba) code.

The Python bindings cost ~2 µs per call in argument conversion, more than a vertical ray into the
terrain costs in C; a loop that calls the C function itself from numba pays it once per loop. The
library the bindings use is loaded into LLVM's symbol table and the function is declared by name
(`numba.types.ExternalFunction`), so a compiled caller is cached like any other (no address is
baked into the cache) and runs the very same C code as the bindings, bit for bit.

Pointers are passed as integers (`MjModel._address`, `MjData._address`) or as `array.ctypes`.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
from llvmlite import binding as llvm
from numba import types


def _library_path() -> Path:
    """The libmujoco shared object shipped with (and loaded by) the Python bindings."""
    package = Path(mujoco.__file__).parent
    exact = package / f"libmujoco.so.{mujoco.__version__}"
    if exact.exists():
        return exact
    found = sorted(package.glob("libmujoco.so*"))
    if not found:
        raise ImportError(f"no libmujoco shared object next to the mujoco bindings in {package}")
    return found[0]


llvm.load_library_permanently(str(_library_path()))

# mjtNum mj_ray(const mjModel* m, const mjData* d, const mjtNum pnt[3], const mjtNum vec[3],
#               const mjtByte* geomgroup, mjtBool flg_static, int bodyexclude, int geomid[1],
#               mjtNum normal[3]);  (mujoco.h)
mj_ray = types.ExternalFunction("mj_ray", types.float64(
    types.intp, types.intp, types.CPointer(types.float64), types.CPointer(types.float64),
    types.CPointer(types.uint8), types.uint8, types.int32, types.CPointer(types.int32),
    types.CPointer(types.float64)))
