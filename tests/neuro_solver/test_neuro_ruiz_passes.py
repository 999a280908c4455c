"""The compiled Ruiz passes against the NumPy ones, bit for bit: the KKT passes (NumPy uses
np.maximum.at over the entries) and lava's 2-norm passes (NumPy uses np.bincount), on random
patterns with empty rows and columns, zero, NaN and widely spread entries."""

import numpy as np
import pytest
import scipy.sparse as sp

from neuro_solver.exceptions import PreconditioningError
from neuro_solver.preconditioning import (
    CsrPattern,
    kkt_ruiz_factors,
    kkt_ruiz_factors_numpy,
    ruiz_left_factor,
    ruiz_left_factor_numpy,
)


def test_compiled_kkt_ruiz_passes_equal_the_numpy_passes():
    rng = np.random.default_rng(11)
    for trial in range(40):
        n, m = (int(v) for v in rng.integers(1, 30, size=2))
        Q = sp.random(n, n, density=0.3, random_state=trial, format="csc")
        Q = (Q + Q.T).tocsc()
        A = sp.random(m, n, density=0.2, random_state=100 + trial, format="csc")
        A.data *= rng.choice([-1.0, 1.0], size=A.nnz) * 10.0 ** rng.uniform(-4, 4, A.nnz)
        if trial % 5 == 0 and A.nnz:
            A.data[rng.integers(A.nnz)] = np.nan  # a NaN spreads through its row and column
        if trial % 7 == 0 and A.nnz:
            A.data[rng.integers(A.nnz)] = 0.0
        Qp, Ap = CsrPattern.of(Q), CsrPattern.of(A)
        q, a = Qp.data_of(Q, "Q"), Ap.data_of(A, "A")
        got = kkt_ruiz_factors(Qp, q, Ap, a, 10)
        with np.errstate(invalid="ignore"):  # NumPy warns where a NaN meets np.maximum
            want = kkt_ruiz_factors_numpy(Qp, np.abs(q), Ap, np.abs(a), 10)
        np.testing.assert_array_equal(got, want)
        assert np.isnan(got).any() == (trial % 5 == 0 and A.nnz > 0 and np.isnan(a).any())


def _outcome(function, pattern, data, iterations):
    try:
        return function(pattern, data, iterations, "M")
    except PreconditioningError as exc:
        return str(exc)


def test_compiled_lava_ruiz_passes_equal_the_numpy_passes():
    rng = np.random.default_rng(12)
    failures = 0
    for trial in range(120):
        m, n = (int(v) for v in rng.integers(1, 40, size=2))
        if trial % 3 == 0:
            n = m  # square: the right factor is the left one
        M = sp.random(m, n, density=float(rng.uniform(0.05, 0.6)), random_state=trial,
                      format="csc")
        M.data *= rng.choice([-1.0, 1.0], size=M.nnz) * 10.0 ** rng.uniform(-4, 4, M.nnz)
        if trial % 11 == 0 and M.nnz:
            M.data[rng.integers(M.nnz)] = np.nan
        pattern = CsrPattern.of(M)
        data = pattern.data_of(M, "M")
        iterations = int(rng.integers(0, 12))
        got = _outcome(ruiz_left_factor, pattern, data, iterations)
        want = _outcome(ruiz_left_factor_numpy, pattern, data, iterations)
        if isinstance(want, str):  # a zero or non-finite row: the same error, naming the row
            failures += 1
            assert got == want
        else:
            np.testing.assert_array_equal(got, want)
    assert 0 < failures < 120  # both outcomes were exercised


def test_lava_ruiz_names_the_zero_row():
    M = sp.csc_matrix(np.array([[1.0, 2.0], [0.0, 0.0], [3.0, 0.0]]))
    pattern = CsrPattern.of(M)
    with pytest.raises(PreconditioningError, match="row 1 is zero"):
        ruiz_left_factor(pattern, pattern.data_of(M, "M"), 3, "M")


def test_lava_ruiz_checks_its_inputs():
    """The compiled passes index the data by the pattern: a short array or a fractional pass
    count is refused, not read past or truncated."""
    M = sp.csc_matrix(np.array([[1.0, 2.0], [0.0, 3.0]]))
    pattern = CsrPattern.of(M)
    data = pattern.data_of(M, "M")
    with pytest.raises(PreconditioningError, match="2 values for 3 stored entries"):
        ruiz_left_factor(pattern, data[:2], 3, "M")
    with pytest.raises(TypeError):
        ruiz_left_factor(pattern, data, 2.5, "M")


def test_csr_pattern_of_a_csc_matrix_is_scipys_csr():
    """The compiled counting sort against scipy's own CSC -> CSR conversion: the same indptr and
    columns, and `data_of` lays the values out as scipy does."""
    rng = np.random.default_rng(13)
    for trial in range(60):
        m, n = (int(v) for v in rng.integers(1, 50, size=2))
        M = sp.random(m, n, density=float(rng.uniform(0.0, 0.5)), random_state=trial, format="csc")
        if trial % 2:
            M = sp.csc_matrix((M.data, M.indices.astype(np.int64), M.indptr.astype(np.int64)),
                              shape=M.shape)
        pattern = CsrPattern.of(M)
        want = M.tocsr()
        want.sort_indices()
        np.testing.assert_array_equal(pattern.indptr, want.indptr)
        np.testing.assert_array_equal(pattern.indices, want.indices)
        np.testing.assert_array_equal(pattern.rows, np.repeat(np.arange(m), np.diff(want.indptr)))
        np.testing.assert_array_equal(pattern.data_of(M, "M"), want.data)
