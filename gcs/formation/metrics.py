"""How far a formation is from the uniform circle, and how close its vehicles come (pure).

:func:`formation_metrics` measures one formation (its active members); :func:`grouped_metrics` and
:func:`grouped_min_distance` measure ``S`` formations of ``m`` vehicles at once (all active), for
``gcs simulate``. The circle is SPEC §5's: radius ``d_targ`` about T, neighbours ``d_near`` apart
(thesis eq. 4.4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from gcs.formation.neighbours import nearest_into
from gcs.formation.params import d_near_m

__all__ = ["FormationMetrics", "formation_metrics", "grouped_metrics", "grouped_min_distance"]


@dataclass(frozen=True)
class FormationMetrics:
    """How far active masses are from the uniform circle. Metres (and m/s)."""

    radius_error_m: float
    """max_i |d_iT - d_targ|."""
    spacing_error_m: float
    """max over i and its (up to) two nearest neighbours of |d_ij - d_near|."""
    min_separation_m: float
    """Minimum pairwise distance (inf with fewer than two active)."""
    max_speed_mps: float
    """Maximum speed (NaN if no velocities were given)."""
    d_near_m: float
    """d_near used for the spacing error (eq. 4.4 with the active count)."""
    n_active: int


def formation_metrics(
    pos_xy_m,
    target_xy_m,
    d_targ_m: float,
    *,
    active=None,
    vel_xy_mps=None,
) -> FormationMetrics:
    """Formation errors of (n, 2) ENU positions, m (only the active ones count; velocities (n, 2)
    m/s, None: the speed is NaN): :func:`grouped_metrics` of the active vehicles as one formation."""
    pos = np.asarray(pos_xy_m, float)[:, :2]
    n = pos.shape[0]
    act = np.ones(n, bool) if active is None else np.asarray(active, bool)
    p = pos[act]
    m = p.shape[0]
    dn = d_near_m(d_targ_m, m)
    if m == 0:
        return FormationMetrics(0.0, 0.0, math.inf, math.nan, dn, 0)
    v = None if vel_xy_mps is None else np.asarray(vel_xy_mps, float)[act][:, :2][None]
    radius, spacing, min_sep, speed = grouped_metrics(p[None], v, target_xy_m, d_targ_m)
    return FormationMetrics(float(radius[0]), float(spacing[0]), float(min_sep[0]), float(speed[0]), dn, m)


def grouped_metrics(pos_xy_m: np.ndarray, vel_xy_mps: np.ndarray | None, target_xy_m, d_targ_m: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per formation ``(radius_error_m, spacing_error_m, min_separation_m, max_speed_mps)``, each
    (S,), of ``S`` formations of ``m >= 1`` vehicles (all active): positions ``(S, m, 2)`` world ENU
    m, velocities ``(S, m, 2)`` m/s (None: the speed is NaN), T ``(2,)``.

    ``max_i |d_iT - d_targ|``, ``max |d_ij - d_near|`` over each vehicle's two nearest neighbours
    (:func:`gcs.formation.neighbours.nearest_into`, the nearest rule; 0 below two vehicles), the
    smallest nearest-neighbour distance (the minimum separation; inf below two) and the largest
    horizontal speed: the fields of :class:`FormationMetrics`.
    """
    pos = np.ascontiguousarray(np.asarray(pos_xy_m, float)[..., :2])
    S, m, _ = pos.shape
    target = np.asarray(target_xy_m, float).reshape(-1)[:2]
    out = np.empty((4, S))
    vel = _NO_VEL if vel_xy_mps is None else np.ascontiguousarray(np.asarray(vel_xy_mps, float)[..., :2])
    _metrics_kernel(
        pos, vel, vel_xy_mps is not None, float(target[0]), float(target[1]), d_targ_m, d_near_m(d_targ_m, m), out
    )
    return out[0], out[1], out[2], out[3]


_NO_VEL = np.zeros((0, 0, 2))


@njit(cache=True)
def _metrics_kernel(pos, vel, has_vel, tx, ty, d_targ, d_near, out):
    """:func:`grouped_metrics` into ``out`` (4, S): radius, spacing, separation, speed rows. Each
    formation's distances are the NumPy definitions' operations (``hypot`` to T and for speeds,
    ``sqrt(dx^2 + dy^2)`` between neighbours), so the numbers do not depend on the batch."""
    S, m = pos.shape[0], pos.shape[1]
    idx = np.arange(m)
    best = np.empty((2, m), np.int64)
    dist = np.empty((5, m))
    nb = np.empty((S, m, 2), np.int64)
    for s in range(S):
        radius = 0.0
        for i in range(m):
            e = abs(math.hypot(pos[s, i, 0] - tx, pos[s, i, 1] - ty) - d_targ)
            if i == 0 or e > radius or e != e:
                radius = e
        spacing, min_sep = 0.0, np.inf
        if m >= 2:
            nearest_into(pos, s, idx, m, best, dist, nb)
            spacing = -np.inf
            for i in range(m):
                for k in range(2):
                    j = nb[s, i, k]
                    if j < 0:
                        continue
                    dx = pos[s, j, 0] - pos[s, i, 0]
                    dy = pos[s, j, 1] - pos[s, i, 1]
                    d = math.sqrt(dx * dx + dy * dy)
                    e = abs(d - d_near)
                    if e > spacing or e != e:
                        spacing = e
                    if k == 0 and (d < min_sep or d != d):
                        min_sep = d
        speed = np.nan
        if has_vel:
            for i in range(m):
                v = math.hypot(vel[s, i, 0], vel[s, i, 1])
                if i == 0 or v > speed or v != v:
                    speed = v
        out[0, s], out[1, s], out[2, s], out[3, s] = radius, spacing, min_sep, speed


def grouped_min_distance(pos_enu_m: np.ndarray) -> np.ndarray:
    """(S,) smallest 3-D distance between two vehicles of each formation (inf below two)."""
    p = np.ascontiguousarray(pos_enu_m, dtype=float)
    out = np.empty(p.shape[0])
    _min_distance_kernel(p, out)
    return out


@njit(cache=True)
def _min_distance_kernel(p, out):
    S, m = p.shape[0], p.shape[1]
    for s in range(S):
        best = np.inf
        for i in range(m):
            for j in range(i + 1, m):
                d = math.sqrt((p[s, i, 0] - p[s, j, 0]) ** 2 + (p[s, i, 1] - p[s, j, 1]) ** 2
                              + (p[s, i, 2] - p[s, j, 2]) ** 2)
                if d < best:
                    best = d
        out[s] = best


