"""Which masses each mass is bonded to (SPEC §5, thesis §4.1): the neighbour rules, compiled.

Two rules (:class:`gcs.formation.params.NeighbourRule`):

* **nearest** (SPEC §5, thesis §4.1): the two nearest other active masses, nearest first; ties go
  to the lower index (the head of a stable sort of the distances), NaN distances last;
* **angular** (not in the thesis): the previous and the next active mass in bearing about T, a
  ring (one neighbour with two active masses).

Both search by brute force over the active masses, ``O(n^2)`` for the nearest rule. The compiled
functions work on one formation ``s`` of ``(S, m, 2)`` world ENU positions in m and write its rows
of an ``(S, m, 2)`` index array (-1: no neighbour); the law's kernel
(:mod:`gcs.formation.law`) and the metrics (:mod:`gcs.formation.metrics`) call them, and
:func:`nearest_neighbours` / :func:`angular_neighbours` are the same rules for one ``(n, 2)``
formation from Python.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["angular_neighbours", "grouped_nearest_neighbours", "nearest_neighbours"]


@njit(cache=True, inline="always")
def offer(v, j, b0, d0, b1, d1):
    """The two smallest values seen so far, ``(b0, d0)`` and ``(b1, d1)`` (index -1: none yet), after
    value ``v`` at index ``j``, offered in ascending ``j``: the head of a stable sort (ties keep the
    earlier index, NaN sorts last). Returns the new ``(b0, d0, b1, d1)``."""
    if b0 < 0 or v < d0 or (d0 != d0 and v == v):
        return j, v, b0, d0
    if b1 < 0 or v < d1 or (d1 != d1 and v == v):
        return b0, d0, j, v
    return b0, d0, b1, d1


@njit(cache=True)
def two_smallest(d):
    """Indices of the two smallest values of ``d`` as ``argsort(d, kind="stable")[:2]`` gives them
    (NaN sorts last; the second is -1 for a single value)."""
    b0, d0, b1, d1 = -1, 0.0, -1, 0.0
    for j in range(d.shape[0]):
        b0, d0, b1, d1 = offer(d[j], j, b0, d0, b1, d1)
    return b0, b1


@njit(cache=True)
def active_indices(active, s, idx):
    """Writes the indices of formation ``s``'s active masses, ascending, to the head of ``idx``
    (``(m,)`` int); returns how many there are."""
    n = 0
    for i in range(active.shape[1]):
        if active[s, i]:
            idx[n] = i
            n += 1
    return n


@njit(cache=True)
def nearest_into(pos, s, idx, n_act, best, dist, out):
    """The nearest rule for formation ``s``: the two nearest of its ``n_act`` active masses
    ``idx[:n_act]`` into ``out[s]`` (rows of the inactive left as they are). ``best`` (2, m) int and
    ``dist`` (5, m) float are scratch.

    Every pair's squared distance is worked out once and offered to both rows; each row sees its
    candidates (itself at infinity included) in ascending index order, so it gets the head of the
    stable sort of its distances, as :func:`two_smallest` of the row would. A row's threshold
    (``dist[2]``: its second smallest, NaN while an offer may still change it) turns most offers
    away with one comparison.
    """
    xs, ys, thr = dist[3], dist[4], dist[2]
    for a in range(n_act):
        xs[a] = pos[s, idx[a], 0]
        ys[a] = pos[s, idx[a], 1]
        best[0, a] = -1
        best[1, a] = -1
        thr[a] = np.nan
    for a in range(n_act):
        # Row a's own two, kept in locals while it meets the later masses; itself first, at infinity.
        b0, d0, b1, d1 = offer(np.inf, a, best[0, a], dist[0, a], best[1, a], dist[1, a])
        t = d1 if b1 >= 0 and d1 == d1 else np.nan
        xa, ya = xs[a], ys[a]
        for b in range(a + 1, n_act):
            dx = xs[b] - xa
            dy = ys[b] - ya
            v = dx * dx + dy * dy
            if not v >= t:
                b0, d0, b1, d1 = offer(v, b, b0, d0, b1, d1)
                t = d1 if b1 >= 0 and d1 == d1 else np.nan
            if not v >= thr[b]:
                c0, e0, c1, e1 = offer(v, a, best[0, b], dist[0, b], best[1, b], dist[1, b])
                best[0, b], dist[0, b], best[1, b], dist[1, b] = c0, e0, c1, e1
                thr[b] = e1 if c1 >= 0 and e1 == e1 else np.nan
        best[0, a], dist[0, a], best[1, a], dist[1, a] = b0, d0, b1, d1
    for a in range(n_act):
        i = idx[a]
        out[s, i, 0] = idx[best[0, a]] if n_act >= 2 else -1
        out[s, i, 1] = idx[best[1, a]] if n_act >= 3 else -1


@njit(cache=True)
def angular_into(pos, s, idx, n_act, tx, ty, ang, out):
    """The angular rule for formation ``s`` about T ``(tx, ty)``: its ``n_act`` active masses
    ``idx[:n_act]`` ordered by bearing (ties: lower index first), each bonded to the one before
    (clockwise, slot 0) and after (slot 1) into ``out[s]`` (``ang`` (m,) scratch)."""
    for a in range(n_act):
        out[s, idx[a], 0] = -1
        out[s, idx[a], 1] = -1
    if n_act < 2:
        return
    for a in range(n_act):
        ang[a] = math.atan2(pos[s, idx[a], 1] - ty, pos[s, idx[a], 0] - tx)
    order = np.argsort(ang[:n_act], kind="mergesort")
    if n_act == 2:
        out[s, idx[order[0]], 0] = idx[order[1]]
        out[s, idx[order[1]], 0] = idx[order[0]]
        return
    for k in range(n_act):
        out[s, idx[order[k]], 0] = idx[order[(k - 1) % n_act]]
        out[s, idx[order[k]], 1] = idx[order[(k + 1) % n_act]]


@njit(cache=True)
def _neighbours_kernel(pos, active, nearest, tx, ty, out):
    S, m = pos.shape[0], pos.shape[1]
    idx = np.empty(m, np.int64)
    best = np.empty((2, m), np.int64)
    dist = np.empty((5, m))
    for s in range(S):
        out[s] = -1
        n_act = active_indices(active, s, idx)
        if nearest:
            nearest_into(pos, s, idx, n_act, best, dist, out)
        else:
            angular_into(pos, s, idx, n_act, tx, ty, dist[0], out)


def _run(pos_xy_m, active, nearest: bool, target_xy_m=(0.0, 0.0)) -> np.ndarray:
    pos = np.ascontiguousarray(np.asarray(pos_xy_m, float)[..., :2])
    act = np.ones(pos.shape[:-1], np.bool_) if active is None else np.asarray(active, np.bool_)
    grouped = pos.ndim == 3
    if not grouped:
        pos, act = pos[None], act[None]
    out = np.empty((pos.shape[0], pos.shape[1], 2), np.int64)
    t = np.asarray(target_xy_m, float).reshape(2)
    _neighbours_kernel(pos, np.ascontiguousarray(act), nearest, float(t[0]), float(t[1]), out)
    return out if grouped else out[0]


def nearest_neighbours(pos_xy_m: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
    """The two nearest other active masses of every mass of one formation, ``(n, 2)`` int.

    ``pos_xy_m`` ``(n, 2)`` world ENU m, ``active`` ``(n,)`` bool (None: all). Nearest first; -1 in
    a slot without a neighbour (fewer than three active masses, or an inactive mass's row).
    """
    return _run(pos_xy_m, active, True)


def grouped_nearest_neighbours(pos_xy_m: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
    """:func:`nearest_neighbours` of ``S`` formations at once: ``(S, m, 2)`` positions (and ``(S, m)``
    ``active``, None: all) in, ``(S, m, 2)`` indices within each formation out."""
    return _run(pos_xy_m, active, True)


def angular_neighbours(pos_xy_m: np.ndarray, active: np.ndarray | None, target_xy_m) -> np.ndarray:
    """Previous and next active masses in bearing about the target ``target_xy_m`` (world ENU m),
    ``(n, 2)`` int, -1 for none: one neighbour with two active masses, none with one. Ordered: the
    one clockwise first (lower bearing), then counter-clockwise."""
    return _run(pos_xy_m, active, False, target_xy_m)
