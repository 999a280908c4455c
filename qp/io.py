"""Load and save QPs as .npz files in three layouts (quadmpc, qpsolvers, lava), read by one
`load_qp` that validates every part and never unpickles anything (`qp.npz_archive`). The layouts,
what is refused and the PSD test: docs/qp-files.md.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from qp.exceptions import QPFormatError
from qp.legacy_pickles import decode_pickled_member
from qp.npz_archive import DEFAULT_MAX_FILE_BYTES, read_npz
from qp.problem import OBJECTIVE_CONSTANT_KEY, QP, VARIABLE_SCALE_KEY, make_qp
from qp.residuals import BOUND_GROUPS_KEY

QPSOLVERS_KEYS = ("P", "q", "G", "h", "A", "b", "lb", "ub")
LAYOUTS = ("auto", "qpsolvers", "lava", "quadmpc")
_MATRICES = ("P", "A", "G")
_VECTORS = ("q", "b", "h", "lb", "ub")
LAVA_KEYS = {"A": "P", "B": "A", "C": "q", "D": "b"}  # lava key -> qpsolvers name
DENSE_EXPORT_LIMIT_BYTES = 256 << 20
_DENSE_PSD_LIMIT = 1000
PSD_TOLERANCE = 1e-9
# The largest finite entry a QP file may hold: Ruiz and OSQP's scaling square entries and sum
# them into row norms, which overflow float64 (1.8e308) past about 1.3e154; 1e150 leaves margin.
# (A solver then reports inf norms as "non convex" or a zero row, not the overflow.)
MAX_ABS_ENTRY = 1e150


def _numeric(arr: np.ndarray, key: str, path: Path, what: str) -> None:
    if np.iscomplexobj(arr):
        raise QPFormatError(f"{path}: key {key!r} is complex (dtype {arr.dtype}); a QP's {what} "
                            f"must be real")
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number)
                                   or arr.dtype == np.bool_):
        raise QPFormatError(f"{path}: key {key!r} is not a numeric {what} (dtype {arr.dtype})")


def _as_matrix(value: Any, key: str, path: Path) -> sp.csc_matrix | None:
    if value is None:
        return None
    if sp.issparse(value):
        _numeric(value.data, key, path, "matrix")
        m = sp.csc_matrix(value, dtype=float)
    else:
        arr = np.asarray(value)
        _numeric(arr, key, path, "matrix")
        if arr.ndim == 1:
            arr = arr.reshape(1, -1)  # qpsolvers allows a single row as a vector
        if arr.ndim != 2:
            raise QPFormatError(f"{path}: key {key!r} must be 2-D, got shape {arr.shape}")
        m = sp.csc_matrix(arr.astype(float))
    if not np.all(np.isfinite(m.data)):
        raise QPFormatError(f"{path}: key {key!r} has NaN or inf entries")
    _check_magnitude(m.data, key, path)
    return m


def _check_magnitude(values: np.ndarray, key: str, path: Path) -> None:
    """Refuse finite entries so large that the solvers' scaling overflows (see MAX_ABS_ENTRY)."""
    finite = np.abs(values[np.isfinite(values)])
    if finite.size and float(finite.max()) > MAX_ABS_ENTRY:
        raise QPFormatError(f"{path}: key {key!r} has an entry of magnitude {float(finite.max()):.3g}, "
                            f"beyond {MAX_ABS_ENTRY:.0e}: the squares and row norms the solvers' "
                            f"scaling takes overflow float64 (inf); rescale the problem's units")


def _as_vector(value: Any, key: str, path: Path, allow_inf: int = 0) -> np.ndarray | None:
    """allow_inf: 0 none, +1 only +inf, -1 only -inf."""
    if value is None:
        return None
    arr = np.asarray(value)
    _numeric(arr, key, path, "vector")
    arr = arr.astype(float)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.ndim != 1:
        raise QPFormatError(f"{path}: key {key!r} must be a vector, got shape {arr.shape}")
    if np.any(np.isnan(arr)):
        raise QPFormatError(f"{path}: key {key!r} has NaN entries (index "
                            f"{int(np.flatnonzero(np.isnan(arr))[0])})")
    bad = np.isinf(arr) if allow_inf == 0 else (arr == -allow_inf * np.inf)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        what = "inf" if allow_inf == 0 else f"{arr[i]} (infeasible)"
        raise QPFormatError(f"{path}: key {key!r} has {what} at index {i}")
    _check_magnitude(arr, key, path)
    return arr


def smallest_eigenvalue_bound(P: sp.csc_matrix) -> tuple[float, float]:
    """(lambda_min estimate, lambda_max estimate) of a symmetric matrix (see module docstring)."""
    n = P.shape[0]
    if n == 0:
        return 0.0, 0.0
    if n <= _DENSE_PSD_LIMIT:
        ev = np.linalg.eigvalsh(P.toarray())
        return float(ev[0]), float(ev[-1])
    v0 = np.ones(n) / np.sqrt(n)
    lam = float(spla.eigsh(P, k=1, which="LA", tol=1e-6, v0=v0, return_eigenvectors=False)[0])
    shift = max(lam, 0.0) + 1e-12
    op = spla.LinearOperator((n, n), matvec=lambda v: shift * v - P @ v, dtype=float)
    top = float(spla.eigsh(op, k=1, which="LA", tol=1e-6, v0=v0, return_eigenvectors=False)[0])
    return shift - top, lam


def validate_parts(parts: dict[str, Any], path: Path, require_ruiz_compatible: bool) -> QP:
    """Check and assemble qpsolvers-named parts into a QP; errors name the file and key."""
    for key in ("P", "q"):
        if parts.get(key) is None:
            raise QPFormatError(f"{path}: key {key!r} is missing")
    P = _as_matrix(parts["P"], "P", path)
    q = _as_vector(parts["q"], "q", path)
    assert P is not None and q is not None  # checked just above
    n = q.shape[0]
    if P.shape[0] != P.shape[1]:
        raise QPFormatError(f"{path}: key 'P' is not square, shape {P.shape}")
    if P.shape != (n, n):
        raise QPFormatError(f"{path}: key 'P' has shape {P.shape} but 'q' has length {n}")
    asym = abs(P - P.T)
    scale = max(1.0, float(np.max(np.abs(P.data), initial=0.0)))
    if asym.nnz and float(asym.max()) > 1e-9 * scale:
        raise QPFormatError(f"{path}: key 'P' is not symmetric (max |P - P'| = {asym.max():.3g})")
    mats = {}
    for mkey, vkey, allow in (("A", "b", 0), ("G", "h", 1)):
        M = _as_matrix(parts.get(mkey), mkey, path)
        v = _as_vector(parts.get(vkey), vkey, path, allow_inf=allow)
        if (M is None) != (v is None):
            missing = vkey if v is None else mkey
            raise QPFormatError(f"{path}: key {missing!r} is missing while "
                                f"{(mkey if v is None else vkey)!r} is present")
        if M is not None and v is not None:
            if M.shape[1] != n:
                raise QPFormatError(f"{path}: key {mkey!r} has {M.shape[1]} columns, expected {n}")
            if M.shape[0] != v.shape[0]:
                raise QPFormatError(f"{path}: key {vkey!r} has length {v.shape[0]} but "
                                    f"{mkey!r} has {M.shape[0]} rows")
        mats[mkey], mats[vkey] = M, v
    bounds = {}
    for key, allow in (("lb", -1), ("ub", 1)):
        v = _as_vector(parts.get(key), key, path, allow_inf=allow)
        if v is not None and v.shape[0] != n:
            raise QPFormatError(f"{path}: key {key!r} has length {v.shape[0]}, expected {n}")
        bounds[key] = v
    lmin, lmax = smallest_eigenvalue_bound(P)
    if lmin < -PSD_TOLERANCE * max(1.0, abs(lmax)):
        raise QPFormatError(f"{path}: key 'P' is not positive semidefinite "
                            f"(smallest eigenvalue about {lmin:.3g})")
    if require_ruiz_compatible:
        for key in ("P", "A", "G"):
            M = P if key == "P" else mats[key]
            if M is None or M.shape[0] == 0:
                continue
            row_nnz = np.diff(sp.csr_matrix(M).indptr)
            nz = np.abs(sp.csr_matrix(M)).sum(axis=1).A1
            zero = np.flatnonzero((row_nnz == 0) | (nz == 0))
            if zero.size:
                raise QPFormatError(f"{path}: key {key!r} has zero row {int(zero[0])}, which "
                                    f"breaks Ruiz equilibration (1/sqrt(0)); "
                                    f"pass require_ruiz_compatible=False to allow it")
    try:
        return make_qp(P, q, mats["A"], mats["b"], mats["G"], mats["h"], bounds["lb"],
                       bounds["ub"], name=path.stem)
    except QPFormatError as exc:
        raise QPFormatError(f"{path}: {exc}") from exc


def _detect_layout(raw: dict[str, Any]) -> str:
    if "meta" in raw and "P_data" in raw:
        return "quadmpc"
    return "lava" if set(LAVA_KEYS) <= set(raw) and "q" not in raw else "qpsolvers"


def load_qp_with_extras(path: str | Path, layout: str = "auto",
                        require_ruiz_compatible: bool = False,
                        max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> tuple[QP, dict[str, np.ndarray]]:
    """A QP and the file's other arrays (empty except for the quadmpc layout). `layout` "auto"
    reads quadmpc when the file has `meta` and `P_data`, lava when A, B, C, D are present and q is
    not, else qpsolvers; `require_ruiz_compatible` also rejects zero rows of P, A, G (1/sqrt(0)
    in Ruiz); `max_bytes` bounds what the members may inflate to.

    Raises:
        QPFormatError: naming the file and the key, for every malformed input.
    """
    path = Path(path)
    if layout not in LAYOUTS:
        raise QPFormatError(f"{path}: unknown layout {layout!r} (one of {', '.join(LAYOUTS)})")
    return _qp_from_members(read_npz(path, max_bytes), path, layout, require_ruiz_compatible)


def _qp_from_members(raw: dict[str, Any], path: Path, layout: str, require_ruiz_compatible: bool
                     ) -> tuple[QP, dict[str, np.ndarray]]:
    if layout == "auto":
        layout = _detect_layout(raw)
    extras: dict[str, np.ndarray] = {}
    if layout == "quadmpc":
        return _quadmpc_qp(raw, path, require_ruiz_compatible)
    if layout == "lava":
        missing = [k for k in LAVA_KEYS if k not in raw]
        if missing:
            raise QPFormatError(f"{path}: lava layout needs keys A, B, C, D; missing {missing}")
        parts = {LAVA_KEYS[k]: raw[k] for k in LAVA_KEYS}
    else:
        unknown = sorted(set(raw) - set(QPSOLVERS_KEYS))
        if unknown:
            raise QPFormatError(f"{path}: unknown keys {unknown} for the qpsolvers layout "
                                f"(expected a subset of {list(QPSOLVERS_KEYS)})")
        parts = dict(raw)
    return validate_parts(parts, path, require_ruiz_compatible), extras


def load_qp(path: str | Path, layout: str = "auto", require_ruiz_compatible: bool = False,
            max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> QP:
    """Load a QP from an .npz file in any of the three layouts (see `load_qp_with_extras`)."""
    return load_qp_with_extras(path, layout, require_ruiz_compatible, max_bytes)[0]


def convert_legacy_file(source: str | Path, target: str | Path,
                        max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> QP:
    """Rewrite a file whose members are pickled (None, arrays, sparse matrices) in the quadmpc
    layout, decoded by `qp.legacy_pickles` and validated as any file is before it is written.

    Raises:
        QPFormatError: an unreadable file, a pickle of anything else, or a malformed QP.
    """
    source = Path(source)
    raw = read_npz(source, max_bytes, decode_object=decode_pickled_member)
    qp, extras = _qp_from_members(raw, source, "auto", False)
    save_qp(qp, target, layout="quadmpc", extras=extras or None)
    return qp


def _quadmpc_qp(raw: dict[str, Any], path: Path, require_ruiz_compatible: bool
                ) -> tuple[QP, dict[str, np.ndarray]]:
    try:
        meta = json.loads(str(raw["meta"]))
        parts: dict[str, Any] = {
            name: sp.csc_matrix((raw[f"{name}_data"], raw[f"{name}_indices"], raw[f"{name}_indptr"]),
                                shape=tuple(int(v) for v in raw[f"{name}_shape"]))
            for name in _MATRICES}
        parts.update({name: raw[name] for name in _VECTORS})
    except KeyError as exc:
        raise QPFormatError(f"{path}: key {exc.args[0]!r} is missing (quadmpc layout)") from exc
    except (ValueError, TypeError) as exc:
        raise QPFormatError(f"{path}: malformed quadmpc QP ({exc})") from exc
    if parts["A"].shape[0] == 0:
        parts["A"] = parts["b"] = None
    if parts["G"].shape[0] == 0:
        parts["G"] = parts["h"] = None
    qp = validate_parts(parts, path, require_ruiz_compatible)
    metadata: dict[str, Any] = {**meta.get("metadata", {})}
    metadata[OBJECTIVE_CONSTANT_KEY] = float(meta.get("objective_constant", 0.0))
    metadata[BOUND_GROUPS_KEY] = {k: np.asarray(v, dtype=np.int64)
                                  for k, v in meta.get("bound_groups", {}).items()}
    if "variable_scale" in raw:
        metadata[VARIABLE_SCALE_KEY] = np.asarray(raw["variable_scale"], dtype=float)
    try:
        qp = QP(P=qp.P, q=qp.q, A=qp.A, b=qp.b, G=qp.G, h=qp.h, lb=qp.lb, ub=qp.ub,
                eq_blocks=tuple((str(n), int(a), int(b)) for n, a, b in meta.get("eq_blocks", [])),
                ineq_blocks=tuple((str(n), int(a), int(b))
                                  for n, a, b in meta.get("ineq_blocks", [])),
                name=str(meta.get("name", path.stem)), metadata=metadata)
        qp.variable_scale()  # validates its shape and values
    except (QPFormatError, ValueError, TypeError) as exc:
        raise QPFormatError(f"{path}: {exc}") from exc
    reserved = {"meta", "variable_scale", *_VECTORS,
                *(f"{m}_{part}" for m in _MATRICES for part in ("data", "indices", "indptr", "shape"))}
    return qp, {k: np.asarray(v) for k, v in raw.items() if k not in reserved}


def save_qp(qp: QP, path: str | Path, layout: str = "qpsolvers",
            extras: dict[str, np.ndarray] | None = None, metadata: dict[str, Any] | None = None
            ) -> None:
    """Save a QP as .npz at `path` in one of the layouts (docs/qp-files.md); `extras` (arrays) and
    `metadata` (JSON-able) are stored beside the QP in the quadmpc layout only.

    Raises:
        QPFormatError: unknown layout, extras outside the quadmpc layout, a QP with inequality
            rows or bounds in the lava layout, a matrix too large to store dense in the qpsolvers
            layout, or an extra array named like a QP part.
    """
    if layout not in LAYOUTS[1:]:
        raise QPFormatError(f"{path}: unknown layout {layout!r} (qpsolvers, lava or quadmpc)")
    if (extras or metadata) and layout != "quadmpc":
        raise QPFormatError(f"{path}: extras and metadata need the quadmpc layout, not {layout!r}")
    if layout == "quadmpc":
        _save_quadmpc(qp, Path(path), extras or {}, metadata or {})
        return
    if layout == "lava":
        if qp.n_ineq or np.any(np.isfinite(qp.lb)) or np.any(np.isfinite(qp.ub)):
            raise QPFormatError(f"{path}: the lava layout holds equality-only QPs; QP {qp.name!r} "
                                f"has {qp.n_ineq} inequality rows and "
                                f"{int(np.sum(np.isfinite(qp.lb) | np.isfinite(qp.ub)))} bounds")
        np.savez(Path(path), A=qp.P.toarray(), B=qp.A.toarray(), C=qp.q.reshape(-1, 1),
                 D=qp.b.reshape(-1, 1))
        return
    for name in _MATRICES:
        dense_bytes = 8 * int(np.prod(getattr(qp, name).shape))
        if dense_bytes > DENSE_EXPORT_LIMIT_BYTES:
            raise QPFormatError(f"{path}: the qpsolvers layout stores matrices dense, and {name} of "
                                f"QP {qp.name!r} would take {dense_bytes / 2**20:.0f} MiB; use the "
                                f"quadmpc layout for large QPs")
    absent = np.array(None, dtype=object)  # qpsolvers' mark of an absent part, never unpickled
    lb = None if np.all(np.isneginf(qp.lb)) else qp.lb
    ub = None if np.all(np.isposinf(qp.ub)) else qp.ub
    np.savez_compressed(
        Path(path), P=qp.P.toarray(), q=qp.q,
        A=qp.A.toarray() if qp.n_eq else absent, b=qp.b if qp.n_eq else absent,
        G=qp.G.toarray() if qp.n_ineq else absent, h=qp.h if qp.n_ineq else absent,
        lb=absent if lb is None else lb, ub=absent if ub is None else ub,
    )


def _save_quadmpc(qp: QP, path: Path, extras: dict[str, np.ndarray],
                  metadata: dict[str, Any]) -> None:
    arrays: dict[str, np.ndarray] = {}
    for name in _MATRICES:
        M = sp.csc_matrix(getattr(qp, name))
        arrays.update({f"{name}_data": M.data, f"{name}_indices": M.indices,
                       f"{name}_indptr": M.indptr, f"{name}_shape": np.array(M.shape, np.int64)})
    for name in _VECTORS:
        arrays[name] = getattr(qp, name)
    scale = qp.variable_scale()
    if scale is not None:
        arrays["variable_scale"] = scale
    clash = sorted(set(extras) & (set(arrays) | {"meta", "variable_scale"}))
    if clash:
        raise QPFormatError(f"{path}: extra arrays {clash} would overwrite the QP's own parts")
    meta = {"name": qp.name, "eq_blocks": [list(b) for b in qp.eq_blocks],
            "ineq_blocks": [list(b) for b in qp.ineq_blocks],
            "objective_constant": qp.objective_constant(),
            "bound_groups": {k: np.asarray(v).tolist()
                             for k, v in (qp.metadata.get(BOUND_GROUPS_KEY) or {}).items()},
            "metadata": {**{k: v for k, v in (qp.metadata or {}).items()
                             if isinstance(v, (str, int, float, bool))}, **metadata}}
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays,
                        **{k: np.asarray(v) for k, v in extras.items()})
