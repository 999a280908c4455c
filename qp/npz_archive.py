"""Reading .npz archives without unpickling anything and without inflating more than a stated
limit: the zip directory's declared sizes and each .npy header are checked before a byte is
inflated; the only object member accepted is a pickled None (qpsolvers' mark of an absent part).
Why and how: docs/qp-files.md.
"""

from __future__ import annotations

import math
import pickletools
import struct
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from qp.exceptions import QPFormatError

DEFAULT_MAX_FILE_BYTES = 1 << 30  # 1 GiB inflated: a dense qpsolvers QP at N = 175 is 0.6 GB
MAX_MEMBERS = 256
_HEADER_LIMIT_BYTES = 10_000  # NumPy's own default bound on an .npy header
_PLAIN_KINDS = "biufcU"  # bool, int, uint, float, complex, unicode text (the quadmpc "meta")
_NONE_OPCODES = {"PROTO", "FRAME", "NONE", "STOP"}

CONVERT_HINT = "convert it with `quadmpc convert FILE.npz --out NEW.npz`"


def pickled_global_names(payload: bytes) -> list[str]:
    """The module.name globals a pickle refers to, found by parsing its opcodes (nothing runs).

    STACK_GLOBAL takes its two names from the stack: literal strings or memo lookups, which are
    followed here (other values are placeholders)."""
    names: list[str] = []
    pushed: list[str | None] = []
    memo: dict[int, str | None] = {}
    try:
        for op, arg, _pos in pickletools.genops(payload):
            if op.name in ("GLOBAL", "INST"):
                names.append(str(arg).replace(" ", "."))
            elif op.name == "STACK_GLOBAL":
                names.append(f"{pushed[-2] if len(pushed) > 1 else '?'}."
                             f"{pushed[-1] if pushed else '?'}")
            elif op.name == "MEMOIZE":
                memo[len(memo)] = pushed[-1] if pushed else None
            elif op.name in ("PUT", "BINPUT", "LONG_BINPUT"):
                memo[int(arg)] = pushed[-1] if pushed else None
            elif op.name in ("GET", "BINGET", "LONG_BINGET"):
                pushed.append(memo.get(int(arg)))
            else:
                pushed.append(arg if isinstance(arg, str) else None)
    except Exception:  # a malformed pickle: what it names so far is all we can say
        pass
    return names


_ARRAY_GLOBALS = {f"{m}.{n}" for m in ("numpy.core.multiarray", "numpy._core.multiarray")
                  for n in ("_reconstruct", "scalar")} | {"numpy.ndarray", "numpy.dtype"}
_NONE_PICKLE_LIMIT_BYTES = 1024


def is_pickled_none(payload: bytes) -> bool:
    """True when the pickle is None, or a 0-d object array holding None (qpsolvers' mark of an
    absent part). The opcodes are parsed first (nothing runs): a pickle over 1 kB, or one naming
    any global but NumPy's array and dtype constructors, is not None; what passes is decoded by
    `qp.legacy_pickles`, which calls nothing the file names."""
    if len(payload) > _NONE_PICKLE_LIMIT_BYTES:
        return False
    try:
        ops = [op.name for op, _arg, _pos in pickletools.genops(payload)]
    except Exception:
        return False
    if set(ops) <= _NONE_OPCODES:
        return "NONE" in ops
    if not set(pickled_global_names(payload)) <= _ARRAY_GLOBALS:
        return False
    from qp.legacy_pickles import decode_pickled_member

    try:
        return decode_pickled_member(payload) is None
    except ValueError:
        return False


def _header(raw, key: str, path: Path) -> tuple[tuple[int, ...], bool, np.dtype]:
    try:
        version = np.lib.format.read_magic(raw)
        if version == (1, 0):
            return np.lib.format.read_array_header_1_0(raw, max_header_size=_HEADER_LIMIT_BYTES)
        if version == (2, 0):
            return np.lib.format.read_array_header_2_0(raw, max_header_size=_HEADER_LIMIT_BYTES)
        raise ValueError(f".npy format version {version} is not read here (1.0 and 2.0 are)")
    except Exception as exc:
        raise QPFormatError(f"{path}: key {key!r} is not a valid .npy member: {exc}") from exc


# What zipfile raises on a malformed archive besides BadZipFile: a version or compression it does
# not implement, a deflate stream zlib rejects, a record struct cannot unpack, a truncated file
# (found by fuzzing the reader: tests/test_hostile_inputs.py).
_ZIP_ERRORS = (zipfile.BadZipFile, OSError, EOFError, NotImplementedError, ValueError, zlib.error,
               struct.error, UnicodeDecodeError)


def _member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path,
            decode_object: Callable[[bytes], Any] | None) -> Any:
    key = info.filename[:-4]
    with zf.open(info) as raw:
        shape, fortran, dtype = _header(raw, key, path)
        payload_bytes = info.file_size - raw.tell()
        if dtype.hasobject and decode_object is not None:
            try:
                return decode_object(raw.read(payload_bytes))
            except ValueError as exc:
                raise QPFormatError(f"{path}: key {key!r}: {exc}") from exc
        if dtype.hasobject:
            if payload_bytes > _NONE_PICKLE_LIMIT_BYTES:  # never read a large pickle whole
                names = pickled_global_names(raw.read(4096))
            else:
                payload = raw.read(payload_bytes)
                if shape == () and is_pickled_none(payload):
                    return None
                names = pickled_global_names(payload)
            what = f" (it names {', '.join(names[:3])})" if names else ""
            raise QPFormatError(f"{path}: key {key!r} holds a pickled Python object{what}; quadmpc "
                                f"never unpickles data files: if this is an older quadmpc or "
                                f"qpsolvers file with sparse matrices, {CONVERT_HINT}")
        if dtype.kind not in _PLAIN_KINDS or dtype.fields is not None or dtype.subdtype is not None:
            raise QPFormatError(f"{path}: key {key!r} has dtype {dtype}, not a plain numeric array")
        expected = math.prod(shape) * dtype.itemsize
        if expected != payload_bytes:
            raise QPFormatError(f"{path}: key {key!r} declares shape {shape} of {dtype} "
                                f"({expected} bytes) but its member holds {payload_bytes} bytes")
        buffer = bytearray(expected)
        try:
            got = raw.readinto(buffer)
        except _ZIP_ERRORS as exc:
            raise QPFormatError(f"{path}: key {key!r} is corrupt ({exc})") from exc
        if got != expected:
            raise QPFormatError(f"{path}: key {key!r} is truncated ({got} of {expected} bytes)")
    array = np.frombuffer(buffer, dtype=dtype)
    return array.reshape(shape, order="F" if fortran else "C")


def read_npz(path: str | Path, max_bytes: int = DEFAULT_MAX_FILE_BYTES,
             decode_object: Callable[[bytes], Any] | None = None) -> dict[str, Any]:
    """The .npy members of an .npz file by key (None for a member that is a pickled None).

    `max_bytes` bounds what the members may inflate to together (checked before any is read);
    `decode_object` turns an object member's pickle bytes into a value (raising ValueError): only
    `quadmpc convert` passes one (`qp.legacy_pickles`), by default they are refused.

    Raises:
        QPFormatError: naming the file (and the key) for a missing or non-zip file, more inflated
            bytes than `max_bytes`, more than 256 members, an object member other than None, a
            header that does not match its payload, or a corrupt member.
    """
    path = Path(path)
    try:
        zf = zipfile.ZipFile(path)
    except _ZIP_ERRORS as exc:
        raise QPFormatError(f"{path}: not a readable .npz file ({exc})") from exc
    with zf:
        infos = [info for info in zf.infolist() if info.filename.endswith(".npy")]
        if len(infos) > MAX_MEMBERS:
            raise QPFormatError(f"{path}: {len(infos)} members, more than the {MAX_MEMBERS} a QP "
                                f"file may hold")
        total = sum(info.file_size for info in infos)
        if total > max_bytes:
            raise QPFormatError(f"{path}: its members inflate to {total / 2**20:.1f} MiB, more "
                                f"than the limit of {max_bytes / 2**20:.1f} MiB (--max-file-mb "
                                f"raises it)")
        try:
            return {info.filename[:-4]: _member(zf, info, path, decode_object) for info in infos}
        except _ZIP_ERRORS as exc:
            raise QPFormatError(f"{path}: corrupt archive ({exc})") from exc
