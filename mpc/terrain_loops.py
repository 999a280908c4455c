"""Terrain perception's per-tick loops over the horizon's swings (`mpc.terrain` calls them),
compiled: which ground points the swings need, once per distinct swing, and what their heights
make of the swings. In NumPy, finding the distinct swings of an (N, 4) table cost more than all
the planner's ray casts.
"""

from __future__ import annotations

import numpy as np

from compiled import loop
from compiled.rules import maximum

# a swing's key: lift-off (x, y), touchdown (x, y), cycles after the current swing
_KEY = 5


@loop("Tuple((f8[:, ::1], intp[:, ::1], intp[::1]))(b1[:, :], f8[:, :], f8[:, :, :], "
      "f8[:, :, :], f8[:])")
def swing_query_points(swinging, later, p_lo, p_td, path_s):
    """(points (Q, 2), swing (N, 4), first (U + 1,)): the ground points the swinging stages
    need, queried once per distinct swing (equal ends and `later`, the cycles after the current
    swing). Swing u's points start at first[u]: its path from lift-off a to touchdown b at the
    fractions path_s (S,), a + (b - a) s, then its touchdown if later > 0, then its lift-off if
    later > 1. swing[k, f]: stage k's distinct swing of foot f, -1 off swing."""
    n_stages, n_feet = swinging.shape
    n_samples = path_s.shape[0]
    swing = np.full((n_stages, n_feet), -1, dtype=np.intp)
    keys = np.empty((n_stages * n_feet, _KEY))
    key = np.empty(_KEY)
    n_swings = 0
    n_points = 0
    for k in range(n_stages):
        for f in range(n_feet):
            if not swinging[k, f]:
                continue
            key[0], key[1] = p_lo[k, f, 0], p_lo[k, f, 1]
            key[2], key[3] = p_td[k, f, 0], p_td[k, f, 1]
            key[4] = later[k, f]
            found = -1
            for u in range(n_swings - 1, -1, -1):  # newest first: a swing spans stages
                same = True
                for c in range(_KEY):
                    if keys[u, c] != key[c]:
                        same = False
                        break
                if same:
                    found = u
                    break
            if found < 0:
                found = n_swings
                keys[found] = key
                n_swings += 1
                n_points += n_samples + (1 if key[4] > 0 else 0) + (1 if key[4] > 1 else 0)
            swing[k, f] = found
    points = np.empty((n_points, 2))
    first = np.empty(n_swings + 1, dtype=np.intp)
    q = 0
    for u in range(n_swings):
        first[u] = q
        for j in range(n_samples):
            for a in range(2):
                points[q, a] = keys[u, a] + (keys[u, 2 + a] - keys[u, a]) * path_s[j]
            q += 1
        if keys[u, 4] > 0:
            points[q, 0], points[q, 1] = keys[u, 2], keys[u, 3]
            q += 1
        if keys[u, 4] > 1:
            points[q, 0], points[q, 1] = keys[u, 0], keys[u, 1]
            q += 1
    first[n_swings] = q
    return points, swing, first


@loop("f8[:, ::1](intp[:, :], intp[:], f8[:], f8[:, :], f8[:, :], f8[:, :, :], f8[:, :, :], "
      "intp, f8)")
def swing_ground(swing, first, heights_m, normals, later, p_lo, p_td, n_samples, foot_radius_m):
    """The clearance (N, 4) each swinging stage's apex must reach, the highest ground along its
    path plus the foot radius r (-inf off swing), from the heights (Q,) and normals (Q, 3) at
    `swing_query_points`' points; sets the height of p_td (later > 0) and p_lo (later > 1) to
    the foot-sphere centre on the ground there, h + r / max(n_z, 1e-3)."""
    n_stages, n_feet = swing.shape
    n_swings = first.shape[0] - 1
    top = np.empty(n_swings)
    for u in range(n_swings):
        t = heights_m[first[u]]
        for j in range(1, n_samples):
            t = maximum(t, heights_m[first[u] + j])
        top[u] = t + foot_radius_m
    clearance = np.full((n_stages, n_feet), -np.inf)
    for k in range(n_stages):
        for f in range(n_feet):
            u = swing[k, f]
            if u < 0:
                continue
            clearance[k, f] = top[u]
            q = first[u] + n_samples
            if later[k, f] > 0:
                p_td[k, f, 2] = heights_m[q] + foot_radius_m / maximum(normals[q, 2], 1e-3)
                q += 1
            if later[k, f] > 1:
                p_lo[k, f, 2] = heights_m[q] + foot_radius_m / maximum(normals[q, 2], 1e-3)
    return clearance


@loop("f8[:, :, :, ::1](f8[:, :], f8[:], f8[:], f8[:, :, :])")
def base_sample_points(base_xy_m, cos_yaw, sin_yaw, local_m):
    """(K, F, 3, 2) world (x, y) of the heading-frame points local_m (F, 3, 2) under each base
    pose k at base_xy_m[k] (K, 2) turned by its yaw (cos, sin (K,)): x + c lx - s ly,
    y + s lx + c ly."""
    n_poses = base_xy_m.shape[0]
    n_feet, n_along = local_m.shape[0], local_m.shape[1]
    out = np.empty((n_poses, n_feet, n_along, 2))
    for k in range(n_poses):
        c, s = cos_yaw[k], sin_yaw[k]
        for f in range(n_feet):
            for j in range(n_along):
                lx, ly = local_m[f, j, 0], local_m[f, j, 1]
                out[k, f, j, 0] = base_xy_m[k, 0] + c * lx - s * ly
                out[k, f, j, 1] = base_xy_m[k, 1] + s * lx + c * ly
    return out


@loop("Tuple((f8[:, ::1], f8[::1]))(f8[:, :, :])")
def mean_heights(heights_m):
    """(each foot's mean height (K, F), their mean (K,)) of heights (K, F, S), summed in order
    and divided by the count, as NumPy's mean of so few values."""
    n_poses, n_feet, n_samples = heights_m.shape
    per_foot = np.empty((n_poses, n_feet))
    overall = np.empty(n_poses)
    for k in range(n_poses):
        total = 0.0
        for f in range(n_feet):
            t = heights_m[k, f, 0]
            for j in range(1, n_samples):
                t += heights_m[k, f, j]
            per_foot[k, f] = t / n_samples
            total = per_foot[k, f] if f == 0 else total + per_foot[k, f]
        overall[k] = total / n_feet
    return per_foot, overall
