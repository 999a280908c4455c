"""A tick's linearisation point from the previous plan, compiled (numba).

The previous plan re-sampled at this tick's stage times (states linearly interpolated, inputs held:
a one-stage shift when the MPC period equals the stage dt), then kept inside the model's domain
(states within a range of the measurement, pitch and roll off the ZYX singularity, forces within
the normal-force bound). In NumPy that is a dozen operations on (N + 1, 24) arrays whose call
overhead is most of the time. The compiled loops do the same operations in the same order (NumPy's
rounding to even for the held input's stage, clipping as np.clip clips, a NaN included), so they
give the NumPy versions' values bit for bit; those (`*_numpy`) stay as the tested reference.
"""

from __future__ import annotations

import numba
import numpy as np

from mpc.numba_rules import clip


def resampled_plan_numpy(prev_time_s: float, prev_stage_dt_s: float, prev_xs: np.ndarray,
                         prev_us: np.ndarray, time_s: float, n_stages: int, stage_dt_s: float
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(xs (N + 1, 24), us (N, 24)): the plan (prev_xs, prev_us) made at prev_time_s re-sampled
    at time_s + k stage_dt_s (fresh arrays)."""
    rel = ((time_s - prev_time_s) / prev_stage_dt_s
           + np.arange(n_stages + 1) * stage_dt_s / prev_stage_dt_s)
    rel = np.clip(rel, 0.0, len(prev_us))
    k = np.minimum(np.floor(rel).astype(int), len(prev_us) - 1)
    frac = (rel - k)[:, None]
    xs = (1.0 - frac) * prev_xs[k] + frac * prev_xs[k + 1]
    us = prev_us[np.minimum(np.round(rel[:-1]).astype(int), len(prev_us) - 1)]
    return xs, us


@numba.njit(cache=True, error_model="numpy")  # x / 0 is inf, as in NumPy
def _resampled_plan(prev_time_s, prev_stage_dt_s, prev_xs, prev_us, time_s, stage_dt_s, xs, us):
    n_prev = prev_us.shape[0]
    offset = (time_s - prev_time_s) / prev_stage_dt_s
    for i in range(xs.shape[0]):
        rel = offset + i * stage_dt_s / prev_stage_dt_s
        rel = clip(rel, 0.0, float(n_prev))
        k = min(int(np.floor(rel)), n_prev - 1)
        frac = rel - k
        for j in range(xs.shape[1]):
            xs[i, j] = (1.0 - frac) * prev_xs[k, j] + frac * prev_xs[k + 1, j]
        if i < us.shape[0]:
            held = min(int(np.rint(rel)), n_prev - 1)
            for j in range(us.shape[1]):
                us[i, j] = prev_us[held, j]


def resampled_plan(prev_time_s: float, prev_stage_dt_s: float, prev_xs: np.ndarray,
                   prev_us: np.ndarray, time_s: float, n_stages: int, stage_dt_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """`resampled_plan_numpy`, compiled."""
    prev_xs = np.ascontiguousarray(prev_xs, dtype=float)
    prev_us = np.ascontiguousarray(prev_us, dtype=float)
    xs = np.empty((n_stages + 1, prev_xs.shape[1]))
    us = np.empty((n_stages, prev_us.shape[1]))
    _resampled_plan(float(prev_time_s), float(prev_stage_dt_s), prev_xs, prev_us, float(time_s),
                    float(stage_dt_s), xs, us)
    return xs, us


def clip_to_domain_numpy(xs: np.ndarray, us: np.ndarray, x_measured: np.ndarray,
                         state_range: np.ndarray, tilt_columns: list[int], max_tilt_rad: float,
                         force_columns: slice, max_force_n: float) -> None:
    """In place: states within x_measured +- state_range, the tilt columns within
    +-max_tilt_rad, the force columns within +-max_force_n."""
    xs[:] = np.clip(xs, x_measured - state_range, x_measured + state_range)
    xs[:, tilt_columns] = np.clip(xs[:, tilt_columns], -max_tilt_rad, max_tilt_rad)
    us[:, force_columns] = np.clip(us[:, force_columns], -max_force_n, max_force_n)


@numba.njit(cache=True)
def _clip_to_domain(xs, us, x_measured, state_range, tilt_columns, max_tilt_rad, force_start,
                    force_stop, max_force_n):
    for i in range(xs.shape[0]):
        for j in range(xs.shape[1]):
            xs[i, j] = clip(xs[i, j], x_measured[j] - state_range[j],
                             x_measured[j] + state_range[j])
        for j in tilt_columns:
            xs[i, j] = clip(xs[i, j], -max_tilt_rad, max_tilt_rad)
    for i in range(us.shape[0]):
        for j in range(force_start, force_stop):
            us[i, j] = clip(us[i, j], -max_force_n, max_force_n)


def clip_to_domain(xs: np.ndarray, us: np.ndarray, x_measured: np.ndarray,
                   state_range: np.ndarray, tilt_columns: list[int], max_tilt_rad: float,
                   force_columns: slice, max_force_n: float) -> None:
    """`clip_to_domain_numpy`, compiled (xs and us C-contiguous float arrays, as
    `resampled_plan` makes them)."""
    if not (xs.flags.c_contiguous and us.flags.c_contiguous):
        raise ValueError("clip_to_domain needs C-contiguous xs and us")
    start, stop, step = force_columns.indices(us.shape[1])
    if step != 1:
        raise ValueError("clip_to_domain needs a contiguous slice of force columns")
    _clip_to_domain(xs, us, np.ascontiguousarray(x_measured, dtype=float),
                    np.ascontiguousarray(state_range, dtype=float),
                    np.asarray(tilt_columns, dtype=np.int64), float(max_tilt_rad), start, stop,
                    float(max_force_n))
