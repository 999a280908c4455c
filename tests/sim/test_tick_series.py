"""TickSeries: per-tick columns that grow past their first allocation, some set on few ticks."""

import numpy as np

from sim.metrics import TickSeries


def test_a_key_set_on_some_ticks_only_reads_nan_elsewhere_past_the_first_allocation():
    series = TickSeries()
    ticks = 700  # past the first 256-row block and its first doubling
    for t in range(ticks):
        row = {"time_s": 0.02 * t}
        if t % 25 == 0:  # like the shadow reference's cost gap
            row["extras/gap"] = float(t)
        if t in (3, 300):
            row["vec"] = (t, -t)
        series.append_row(row, status="solved")
    assert len(series) == ticks and series.status_counts == {"solved": ticks}
    np.testing.assert_array_equal(series.column("time_s"), 0.02 * np.arange(ticks))
    gap = series.column("extras/gap")
    expected = np.full(ticks, np.nan)
    expected[::25] = np.arange(0, ticks, 25)
    np.testing.assert_array_equal(gap, expected)
    vec = series.column("vec")
    assert vec.shape == (ticks, 2)
    np.testing.assert_array_equal(vec[[3, 300]], [[3, -3], [300, -300]])
    assert np.isnan(np.delete(vec, [3, 300], axis=0)).all()
    # a key last set at tick 3 (still in its first block) reads the full length too
    late = TickSeries()
    for t in range(400):
        late.append_row({"a": t, **({"early": 1.0} if t == 3 else {})})
    early = late.column("early")
    assert early.shape == (400,) and early[3] == 1.0 and np.isnan(early).sum() == 399
    assert np.isnan(late.column("never", shape=(2,))).all() and late.column("never", (2,)).shape == (400, 2)
