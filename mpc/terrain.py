"""What the controller knows of the ground: a `HeightQuery` (height and normal at horizontal points;
the simulator casts rays into the scene, as an elevation map is built from a depth sensor;
`FlatGround` by default), and what it derives from it: steppable footholds, a swing's path
clearance, the ground height and pitch under the base reference (docs/suites.md, "what the
controller perceives").
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from mpc import terrain_loops
from mpc.exceptions import MpcError


@runtime_checkable
class HeightQuery(Protocol):
    """Ground height and unit surface normal at world (x, y) points."""

    def heights(self, xy_world_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 2) points -> (heights (...,) [m], unit normals (..., 3))."""
        ...


@dataclass(frozen=True)
class FlatGround:
    """The plane z = height_m everywhere."""

    height_m: float = 0.0

    def heights(self, xy_world_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = np.asarray(xy_world_m).shape[:-1]
        normals = np.zeros(shape + (3,))
        normals[..., 2] = 1.0
        return np.full(shape, float(self.height_m)), normals


@dataclass(frozen=True)
class TerrainPerception:
    """How the controller reads the height query: the ground within `foot_reach_m` of a foothold
    must be one plane to `max_plane_residual_m`, or the foothold moves up to `search_radius_m`;
    `path_samples` points along a swing path are checked for clearance; the base reference reads
    the ground every `reference_stride` stages (linear in between), each nominal foot point's
    height averaged over +-`reference_smoothing_m` along the heading."""

    foot_reach_m: float = 0.045
    max_plane_residual_m: float = 0.005
    search_radius_m: float = 0.12
    path_samples: int = 8
    reference_stride: int = 5
    reference_smoothing_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("foot_reach_m", "max_plane_residual_m", "search_radius_m",
                     "reference_smoothing_m"):
            if not getattr(self, name) >= 0:
                raise MpcError(f"TerrainPerception.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("path_samples", "reference_stride"):
            if getattr(self, name) < 1:
                raise MpcError(f"TerrainPerception.{name} must be >= 1, got {getattr(self, name)}")


_RING = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], axis=1)


def _residual_of_fit(design: np.ndarray, pinv_t: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """Max |residual| of the least-squares plane z = a + b x + c y of each sample set (the
    leading indices of heights (..., S)), from the design (S, 3) = [1, x, y] of its points and
    the design's pseudo-inverse transposed."""
    sol = heights @ pinv_t  # (..., 3): one pseudo-inverse for every sample set
    return np.max(np.abs(sol @ design.T - heights), axis=-1)


@functools.lru_cache(maxsize=8)
def _reach_fit(foot_reach_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(offsets (9, 2), plane design (9, 3), its pseudo-inverse transposed (3, 9)) of the
    steppability test: the same for every query of a run, computed once per reach. Read only."""
    offsets = np.concatenate([np.zeros((1, 2)), foot_reach_m * _RING])  # (9, 2) local
    design = np.concatenate([np.ones((offsets.shape[0], 1)), offsets], axis=1)
    pinv_t = np.linalg.pinv(design).T
    for arr in (offsets, design, pinv_t):
        arr.flags.writeable = False
    return offsets, design, pinv_t


def _steppable(query: HeightQuery, centres_xy: np.ndarray, cfg: TerrainPerception
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(..., 2) candidate footholds -> ((...,) True where the ground within reach is one plane,
    the height (...,) and normal (..., 3) at each centre, the first of its samples)."""
    offsets, design, pinv_t = _reach_fit(cfg.foot_reach_m)
    pts = centres_xy[..., None, :] + offsets
    h, n = query.heights(pts)
    return _residual_of_fit(design, pinv_t, h) <= cfg.max_plane_residual_m, h[..., 0], n[..., 0, :]


def _candidates(cfg: TerrainPerception) -> np.ndarray:
    """Offsets to try, nearest first: two rings out to search_radius_m."""
    rings = [0.5 * cfg.search_radius_m * _RING,
             cfg.search_radius_m * np.stack([np.cos(np.arange(12) * np.pi / 6),
                                             np.sin(np.arange(12) * np.pi / 6)], axis=1)]
    return np.concatenate(rings)


def place_footholds(footholds_xy_m: np.ndarray, query: HeightQuery, foot_radius_m: float,
                    cfg: TerrainPerception) -> np.ndarray:
    """(F, 2) heuristic footholds -> (F, 3) footholds on steppable ground, at the foot-sphere
    centre height h + r / n_z. A foothold with no steppable candidate keeps its (x, y)."""
    xy = np.array(footholds_xy_m, dtype=float)[:, :2]
    ok, h, n = _steppable(query, xy, cfg)  # the centres' heights: no query of their own
    if not np.all(ok):
        cand = _candidates(cfg)
        for i in np.flatnonzero(~ok):
            pts = xy[i] + cand
            good, h_cand, n_cand = _steppable(query, pts, cfg)
            first = np.flatnonzero(good)
            if first.size:
                j = first[0]
                xy[i], h[i], n[i] = pts[j], h_cand[j], n_cand[j]
    z = h + foot_radius_m / np.maximum(n[:, 2], 1e-3)
    return np.concatenate([xy, z[:, None]], axis=1)


@functools.lru_cache(maxsize=8)
def _path_fractions(samples: int) -> np.ndarray:
    """The fractions along a swing's path its clearance is read at, the ends included: fixed
    per setting, so computed once. Read only."""
    s = np.linspace(0.0, 1.0, samples + 2)
    s.flags.writeable = False
    return s


def swings_onto_ground(swinging: np.ndarray, later: np.ndarray, p_lo: np.ndarray,
                       p_td: np.ndarray, query: HeightQuery, foot_radius_m: float,
                       cfg: TerrainPerception) -> np.ndarray:
    """The swings of the horizon's stages on the ground, in one query of each distinct swing's
    points (`mpc.terrain_loops`): the clearance (N, 4) its apex must reach, the highest ground
    along its straight (x, y) path, ends included, plus the foot radius (-inf off swing); and
    the heights of the touchdowns (later > 0) and lift-offs (later > 1) of later swings in
    p_td, p_lo (N, 4, 3), set in place to the foot-sphere centre on the ground, h + r / n_z.
    swinging (N, 4), later (N, 4): the stages' swings and their cycles after the current one."""
    path_s = _path_fractions(cfg.path_samples).copy()  # the loop takes writeable arrays
    points, swing, first = terrain_loops.swing_query_points(swinging, later, p_lo, p_td, path_s)
    if points.shape[0]:
        h, normals = query.heights(points)
    else:  # nothing swings: no query
        h, normals = np.empty(0), np.empty((0, 3))
    return terrain_loops.swing_ground(swing, first, np.asarray(h, dtype=float),
                                      np.asarray(normals, dtype=float), later, p_lo, p_td,
                                      path_s.shape[0], float(foot_radius_m))


@functools.lru_cache(maxsize=8)
def _base_sampling(offsets_bytes: bytes, n_feet: int, smoothing_m: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """`ground_under_base`'s heading-frame sample points (F, 3, 2), each nominal foot point and
    two neighbours along x, and the row of its plane fit's pseudo-inverse that gives the slope
    along x (F,): fixed per robot and settings, so computed once (keyed by the offsets' bytes).
    Read only."""
    off = np.frombuffer(offsets_bytes, dtype=float).reshape(n_feet, 2)
    along = np.array([-smoothing_m, 0.0, smoothing_m])
    local = off[:, None, :] + np.stack([along, np.zeros(3)], axis=1)[None]
    design = np.concatenate([np.ones((n_feet, 1)), off], axis=1)
    slope_x = np.ascontiguousarray(np.linalg.pinv(design)[1])
    local.flags.writeable = False
    slope_x.flags.writeable = False
    return local, slope_x


def ground_under_base(base_xy_m: np.ndarray, yaw_rad: np.ndarray, foot_offsets_base_m: np.ndarray,
                      query: HeightQuery, cfg: TerrainPerception) -> tuple[np.ndarray, np.ndarray]:
    """(ground height (K,), pitch (K,) [rad]) under base poses (K, 2) with headings (K,): the
    mean height at the nominal foot points (F, 2, heading frame), and the pitch that aligns the
    base's x axis with the ground, -atan(slope along the heading) (ZYX pitch is nose-down
    positive)."""
    yaw = np.asarray(yaw_rad, dtype=float)
    off = np.ascontiguousarray(foot_offsets_base_m, dtype=float)
    local, slope_x = _base_sampling(off.tobytes(), off.shape[0], float(cfg.reference_smoothing_m))
    points = terrain_loops.base_sample_points(np.asarray(base_xy_m, dtype=float), np.cos(yaw),
                                              np.sin(yaw), local.copy())  # loops: writeable
    h, _ = query.heights(points)
    h_feet, ground = terrain_loops.mean_heights(np.asarray(h, dtype=float))  # (K, F), (K,)
    # the least-squares plane's slope along x, as lstsq would fit it (to rounding)
    return ground, -np.arctan(h_feet @ slope_x)
