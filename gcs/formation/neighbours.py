"""Which masses each mass is bonded to (SPEC §5, thesis §4.1): the neighbour rules, pure.

Arrays are one formation's, batch-first: positions ``(n, 2)`` world ENU m, ``active`` ``(n,)``
bool; results index the rows, -1 where there is no neighbour.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["KDTREE_MIN_N", "angular_neighbours", "close_pairs", "nearest_neighbours"]

#: Above this many active masses the neighbour search uses a k-d tree
#: (scipy.spatial.cKDTree); at or below it a vectorised brute force over the
#: (n, n) distance matrix is faster.
KDTREE_MIN_N = 48


def nearest_neighbours(pos_xy_m: np.ndarray, active: np.ndarray, k: int = 2) -> np.ndarray:
    """Indices of the ``k`` nearest other active masses of every mass, (n, k) int.

    Slots without a neighbour (fewer than ``k + 1`` active masses, or an inactive
    mass's row) hold -1. Ordered nearest first. Brute force up to
    :data:`KDTREE_MIN_N` active masses, ``scipy.spatial.cKDTree`` above.
    """
    pos = np.asarray(pos_xy_m, float)
    active = np.asarray(active, bool)
    n = pos.shape[0]
    out = np.full((n, k), -1, dtype=np.intp)
    idx_active = np.flatnonzero(active)
    m = idx_active.size
    kk = min(k, m - 1)
    if kk <= 0:
        return out
    p = pos[idx_active]
    if m <= KDTREE_MIN_N:
        diff = p[None, :, :] - p[:, None, :]
        d2 = np.einsum("ijk,ijk->ij", diff, diff)
        np.fill_diagonal(d2, np.inf)
        local = np.argsort(d2, axis=1, kind="stable")[:, :kk]
    else:
        tree = cKDTree(p)
        _, q = tree.query(p, k=kk + 1)
        q = np.asarray(q).reshape(m, kk + 1)
        not_self = q != np.arange(m)[:, None]
        # Keep the first kk entries that are not the point itself (self is usually
        # first, but coincident points can tie with it).
        pick = np.argsort(~not_self, axis=1, kind="stable")[:, :kk]
        local = np.take_along_axis(q, pick, axis=1)
    out[idx_active, :kk] = idx_active[local]
    return out


def angular_neighbours(pos_xy_m: np.ndarray, active: np.ndarray, target_xy_m) -> np.ndarray:
    """Previous and next active masses in bearing about the target, (n, 2) int, -1 for none.

    One neighbour with two active masses, none with one. Ordered: the one
    clockwise first (lower bearing), then counter-clockwise.
    """
    pos = np.asarray(pos_xy_m, float)
    active = np.asarray(active, bool)
    n = pos.shape[0]
    out = np.full((n, 2), -1, dtype=np.intp)
    idx_active = np.flatnonzero(active)
    m = idx_active.size
    if m <= 1:
        return out
    rel = pos[idx_active] - np.asarray(target_xy_m, float).reshape(1, 2)
    order = idx_active[np.argsort(np.arctan2(rel[:, 1], rel[:, 0]), kind="stable")]
    if m == 2:
        out[order[0], 0] = order[1]
        out[order[1], 0] = order[0]
        return out
    out[order, 0] = np.roll(order, 1)
    out[order, 1] = np.roll(order, -1)
    return out


def close_pairs(pos_xy_m: np.ndarray, active: np.ndarray, radius_m: float) -> np.ndarray:
    """(m, 2) index pairs ``(i, j)``, ``i < j``, of active masses closer than ``radius_m``.

    Brute force up to :data:`KDTREE_MIN_N` active masses, ``cKDTree.query_pairs`` above.
    """
    pos = np.asarray(pos_xy_m, float)
    idx_active = np.flatnonzero(np.asarray(active, bool))
    if idx_active.size < 2 or not radius_m > 0:
        return np.empty((0, 2), dtype=np.intp)
    p = pos[idx_active]
    if idx_active.size <= KDTREE_MIN_N:
        iu = np.triu_indices(idx_active.size, 1)
        d = np.hypot(p[iu[1], 0] - p[iu[0], 0], p[iu[1], 1] - p[iu[0], 1])
        keep = d < radius_m
        local = np.column_stack([iu[0][keep], iu[1][keep]])
    else:
        local = cKDTree(p).query_pairs(radius_m, output_type="ndarray").reshape(-1, 2)
        local = np.sort(local, axis=1)
        d = np.hypot(*(p[local[:, 1]] - p[local[:, 0]]).T)
        local = local[d < radius_m]
    return idx_active[local].astype(np.intp).reshape(-1, 2)
