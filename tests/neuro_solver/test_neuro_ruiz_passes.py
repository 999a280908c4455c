"""The compiled KKT Ruiz passes against the NumPy ones (which use np.maximum.at over the
entries), bit for bit: random patterns with empty rows and columns, zero and NaN entries."""

import numpy as np
import scipy.sparse as sp

from neuro_solver.preconditioning import CsrPattern, kkt_ruiz_factors, kkt_ruiz_factors_numpy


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
