"""The virtual-structure coordinator of :mod:`gcs.coordinator`, stepped for many formations at once.

A Monte-Carlo batch flies ``S`` independent copies of one mission (one per
seed), each with its own ``m`` virtual masses. :func:`gcs.coordinator.coordinator_step`
couples every mass it is given (neighbours, ``d_near`` from the active
count, one target), so stepping ``S`` formations means ``S`` calls of ~0.7 ms
each. :func:`grouped_step` computes the same step for arrays with a leading
formation axis ``(S, m, ...)`` in one vectorised pass:

* the spring law (SPEC §5, thesis eqs. 4.1-4.5) is restated here group-wise
  (target geometry, stage sigmoid, two bonded neighbours per mass within its
  own formation), because its neighbour search and ``d_near`` must not mix
  formations;
* the limiter, the jerk clip and the speed safety filter are row-wise, so
  gcs's own functions are called on the flattened ``(S * m, 2)`` rows.

``tests/formation_mc/test_coordination.py`` checks that every formation's
step equals :func:`gcs.coordinator.coordinator_step` on it alone (to 1e-12),
so a change of the law in gcs that is not mirrored here fails a test.
Missions with the optional short-range repulsion (``d_repel_m > 0``, not in
the thesis) are stepped formation by formation with gcs's own
:func:`~gcs.coordinator.coordinator_step` (exact, slower).
Every formation has all its masses active (``gcs simulate`` has no link
losses); the brute-force neighbour search is used at any size (gcs switches
to a k-d tree above 48 masses; only exact distance ties could differ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from gcs import coordinator as gc
from gcs.coordinator import CoordinatorParams, NeighbourRule, TargetDamper, Stage

_EPS_DIST_M = 1e-9  # as gcs.coordinator: coincident points


@dataclass
class GroupedState:
    """Virtual masses of ``S`` formations, world ENU horizontal: ``(S, m, 2)`` arrays."""

    pos_xy_m: np.ndarray
    vel_xy_mps: np.ndarray
    acc_xy_mps2: np.ndarray

    @classmethod
    def at_rest(cls, pos_xy_m: np.ndarray) -> GroupedState:
        """Masses at rest at ``pos_xy_m`` (S, m, 2) (or (S, m, 3), z ignored)."""
        pos = np.array(pos_xy_m, dtype=float)[..., :2]
        return cls(pos.copy(), np.zeros_like(pos), np.zeros_like(pos))


@dataclass(frozen=True)
class GroupedInfo:
    """Stage quantities of one step, ``(S, m)`` (neighbours ``(S, m, 2)``, -1 none)."""

    s: np.ndarray
    k_coord: np.ndarray
    d_c_m: np.ndarray
    stage: np.ndarray
    neighbours: np.ndarray


def _nearest_two(pos: np.ndarray) -> np.ndarray:
    """(S, m, 2) indices (within each formation) of every mass's two nearest others, -1 for none."""
    S, m, _ = pos.shape
    out = np.full((S, m, 2), -1, dtype=np.intp)
    kk = min(2, m - 1)
    if kk <= 0:
        return out
    diff = pos[:, None, :, :] - pos[:, :, None, :]
    d2 = np.einsum("sijk,sijk->sij", diff, diff)
    d2[:, np.arange(m), np.arange(m)] = np.inf
    out[:, :, :kk] = np.argsort(d2, axis=2, kind="stable")[:, :, :kk]
    return out


def _angular_two(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(S, m, 2) previous/next mass in bearing about the target (gcs.coordinator.angular_neighbours)."""
    S, m, _ = pos.shape
    out = np.full((S, m, 2), -1, dtype=np.intp)
    if m <= 1:
        return out
    rel = pos - target[None, None, :]
    order = np.argsort(np.arctan2(rel[..., 1], rel[..., 0]), axis=1, kind="stable")  # (S, m)
    rows = np.arange(S)[:, None]
    if m == 2:
        out[rows, order[:, :1], 0] = order[:, 1:2]
        out[rows, order[:, 1:2], 0] = order[:, :1]
        return out
    out[rows, order, 0] = np.roll(order, 1, axis=1)
    out[rows, order, 1] = np.roll(order, -1, axis=1)
    return out


def grouped_spring_law(pos: np.ndarray, vel: np.ndarray, p: CoordinatorParams,
                       target_xy_m) -> tuple[np.ndarray, np.ndarray, GroupedInfo]:
    """``(F_coord / m_v, F_targ / m_v, info)`` for every formation, (S, m, 2) m/s^2 each.

    Group-wise restatement of :func:`gcs.coordinator.spring_law` (all masses active,
    no repulsion: see :func:`grouped_step`).
    """
    S, m, _ = pos.shape
    target = np.asarray(target_xy_m, float).reshape(2)
    d_near = gc.d_near_m(p.d_targ, m)  # SPEC §5, thesis eq. 4.4

    to_t = target[None, None, :] - pos
    d_t = np.hypot(to_t[..., 0], to_t[..., 1])
    safe_t = d_t > _EPS_DIST_M
    n_t = np.where(safe_t[..., None], to_t / np.where(safe_t, d_t, 1.0)[..., None], np.array([1.0, 0.0]))

    # SPEC §5, thesis eq. 4.5: s_i = 1 / (1 + exp(alpha (d_break - d_iT + gamma))).
    s = expit(-p.alpha * (p.d_break_m - d_t + p.gamma))
    k_coord = p.k_near + (p.k_far - p.k_near) * s
    d_c = d_near + (p.d_coord - d_near) * s

    # F_targ: SPEC §5, spring k_targ (d_iT - d_targ) n_iT plus damper (target at rest).
    f_t = (p.k_targ * (d_t - p.d_targ))[..., None] * n_t
    if p.damper is TargetDamper.FULL:
        f_t -= p.c_targ * vel
    else:
        f_t -= (p.c_targ * np.einsum("sij,sij->si", vel, n_t))[..., None] * n_t

    # F_coord: SPEC §5, thesis eq. 4.1 over the two bonded neighbours, n_ij from i to j.
    nbrs = _nearest_two(pos) if p.neighbour_rule is NeighbourRule.NEAREST else _angular_two(pos, target)
    self_idx = np.arange(m)[None, :, None]
    jdx = np.where(nbrs >= 0, nbrs, self_idx)
    has = nbrs >= 0
    rows = np.arange(S)[:, None, None]
    pos_j = pos[rows, jdx]  # (S, m, 2 slots, 2)
    d_vec = pos_j - pos[:, :, None, :]
    dist = np.hypot(d_vec[..., 0], d_vec[..., 1])
    coincident = np.where((jdx > self_idx)[..., None], 1.0, -1.0) * np.array([1.0, 0.0])
    safe = dist > _EPS_DIST_M
    n_ij = np.where(safe[..., None], d_vec / np.where(safe, dist, 1.0)[..., None], coincident)
    rel_v = np.einsum("smtk,smtk->smt", vel[rows, jdx] - vel[:, :, None, :], n_ij)
    mag = k_coord[..., None] * (dist - d_c[..., None]) + p.c_coord * rel_v
    f_c = np.einsum("smt,smtk->smk", np.where(has, mag, 0.0), n_ij)

    stage = np.where(s >= 0.5, int(Stage.FAR), int(Stage.NEAR)).astype(np.int8)
    info = GroupedInfo(s=s, k_coord=k_coord, d_c_m=d_c, stage=stage, neighbours=nbrs)
    return f_c / p.m_v, f_t / p.m_v, info


def grouped_step(state: GroupedState, p: CoordinatorParams, dt_s: float, target_xy_m,
                 frozen: np.ndarray | None = None) -> tuple[GroupedState, GroupedInfo]:
    """Advance every formation by ``dt_s`` (as :func:`gcs.coordinator.coordinator_step`).

    ``frozen`` (S,) bool: formations that keep their state (separation guard
    holding, or no longer flying). Returns the new state and the stage info
    evaluated at the old one.
    """
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s: must be a finite number > 0, got {dt_s!r}")
    if float(getattr(p, "d_repel_m", 0.0)) > 0.0:
        return _step_each(state, p, dt_s, target_xy_m, frozen)
    S, m, _ = state.pos_xy_m.shape
    acc_coord, acc_targ, info = grouped_spring_law(state.pos_xy_m, state.vel_xy_mps, p, target_xy_m)
    flat = (S * m, 2)
    v = state.vel_xy_mps.reshape(flat)
    a = state.acc_xy_mps2.reshape(flat)
    a_cmd = gc._limit_acceleration(acc_coord.reshape(flat), acc_targ.reshape(flat), v, p, dt_s)
    tau = max(p.accel_time_constant_s, dt_s)
    jerk = gc._clip_norm((a_cmd - a) / tau, p.j_max_mps3)
    jerk = gc._speed_safety_filter(v, a, jerk, p, dt_s).reshape(S, m, 2)
    if frozen is not None:
        jerk[np.asarray(frozen, bool)] = 0.0
    x, v, a = state.pos_xy_m, state.vel_xy_mps, state.acc_xy_mps2
    new = GroupedState(
        pos_xy_m=x + v * dt_s + a * (dt_s**2 / 2.0) + jerk * (dt_s**3 / 6.0),
        vel_xy_mps=v + a * dt_s + jerk * (dt_s**2 / 2.0),
        acc_xy_mps2=a + jerk * dt_s,
    )
    if frozen is not None and np.any(frozen):
        f = np.asarray(frozen, bool)
        for name in ("pos_xy_m", "vel_xy_mps", "acc_xy_mps2"):
            getattr(new, name)[f] = getattr(state, name)[f]
    return new, info


def _step_each(state: GroupedState, p: CoordinatorParams, dt_s: float, target_xy_m,
               frozen: np.ndarray | None) -> tuple[GroupedState, GroupedInfo]:
    """One :func:`gcs.coordinator.coordinator_step` per formation (the exact fallback)."""
    S, m, _ = state.pos_xy_m.shape
    new = GroupedState(state.pos_xy_m.copy(), state.vel_xy_mps.copy(), state.acc_xy_mps2.copy())
    infos = []
    for k in range(S):
        one = gc.CoordinatorState(state.pos_xy_m[k], state.vel_xy_mps[k], state.acc_xy_mps2[k], np.ones(m, bool))
        r = gc.coordinator_step(one, p, dt_s, target_xy_m)
        infos.append(r.info)
        if frozen is None or not frozen[k]:
            new.pos_xy_m[k], new.vel_xy_mps[k], new.acc_xy_mps2[k] = r.state.pos_xy_m, r.state.vel_xy_mps, r.state.acc_xy_mps2
    info = GroupedInfo(s=np.stack([i.s for i in infos]), k_coord=np.stack([i.k_coord for i in infos]),
                       d_c_m=np.stack([i.d_c_m for i in infos]), stage=np.stack([i.stage for i in infos]),
                       neighbours=np.stack([i.neighbours for i in infos]))
    return new, info


def grouped_metrics(pos_xy_m: np.ndarray, vel_xy_mps: np.ndarray, target_xy_m, d_targ_m: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per formation ``(radius_error_m, spacing_error_m, max_speed_mps)``, each (S,).

    Group-wise :func:`gcs.coordinator.formation_metrics` (all vehicles active):
    ``max_i |d_iT - d_targ|``, ``max |d_ij - d_near|`` over each vehicle's two
    nearest neighbours, and the largest horizontal speed.
    """
    pos = np.asarray(pos_xy_m, float)[..., :2]
    S, m, _ = pos.shape
    target = np.asarray(target_xy_m, float).reshape(-1)[:2]
    d_t = np.hypot(pos[..., 0] - target[0], pos[..., 1] - target[1])
    radius = np.max(np.abs(d_t - d_targ_m), axis=1)
    if m >= 2:
        nb = _nearest_two(pos)
        valid = nb >= 0
        rows = np.arange(S)[:, None, None]
        d_nb = np.linalg.norm(pos[rows, np.where(valid, nb, 0)] - pos[:, :, None, :], axis=3)
        spacing = np.max(np.where(valid, np.abs(d_nb - gc.d_near_m(d_targ_m, m)), -np.inf), axis=(1, 2))
    else:
        spacing = np.zeros(S)
    v = np.asarray(vel_xy_mps, float)[..., :2]
    speed = np.max(np.hypot(v[..., 0], v[..., 1]), axis=1)
    return radius, spacing, speed


def grouped_predicted_separation(pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray, horizon_s: float) -> np.ndarray:
    """(S,) smallest horizontal pair distance over ``[0, horizon_s]`` at constant velocity
    (group-wise :func:`gcs.safety.predicted_min_separation`; inf below two vehicles)."""
    p = np.asarray(pos_enu_m, float)[..., :2]
    v = np.asarray(vel_enu_mps, float)[..., :2]
    S, m, _ = p.shape
    if m < 2:
        return np.full(S, np.inf)
    dp = p[:, :, None, :] - p[:, None, :, :]
    dv = v[:, :, None, :] - v[:, None, :, :]
    dv2 = np.einsum("sijk,sijk->sij", dv, dv)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dv2 > 0.0, -np.einsum("sijk,sijk->sij", dp, dv) / dv2, 0.0)
    t = np.clip(t, 0.0, max(horizon_s, 0.0))
    d = np.linalg.norm(dp + dv * t[..., None], axis=3)
    d[:, np.arange(m), np.arange(m)] = np.inf
    d = np.where(np.isfinite(d), d, np.inf)
    return d.min(axis=(1, 2))


def grouped_min_distance(pos_enu_m: np.ndarray) -> np.ndarray:
    """(S,) smallest 3-D distance between two vehicles of each formation (inf below two)."""
    p = np.asarray(pos_enu_m, float)
    S, m, _ = p.shape
    if m < 2:
        return np.full(S, np.inf)
    i, j = np.triu_indices(m, 1)
    return np.linalg.norm(p[:, i] - p[:, j], axis=2).min(axis=1)


__all__ = ["GroupedInfo", "GroupedState", "grouped_metrics", "grouped_min_distance",
           "grouped_predicted_separation", "grouped_spring_law", "grouped_step"]
