"""The SPEC §5 law in NumPy, array by array: the test oracle of the compiled kernel.

:mod:`gcs.formation.law` is the one implementation the ground station and ``gcs simulate`` fly;
this module restates it with whole-array NumPy operations (neighbours by a vectorised brute force,
or a k-d tree above :data:`KDTREE_MIN_N` masses) so that the tests can hold the kernel to an
independent form of every equation, formation by formation, to the last bit where the operations
are the same (tests/gcs/formation/test_law.py). No production code imports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import expit

from gcs.formation.coordinator import CoordinatorState
from gcs.formation.law import EPS_DIST_M as _EPS_DIST_M
from gcs.formation.law import StageInfo
from gcs.formation.params import (
    REPEL_BRAKE_DECEL_FRACTION,
    REPEL_STOP_FRACTION,
    CoordinatorParams,
    NeighbourRule,
    TargetDamper,
    d_near_m,
    repulsion_watch_radius_m,
)

# ---------------------------------------------------------------------------
# Neighbours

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


# ---------------------------------------------------------------------------
# Repulsion


def repulsion_force(
    pos_xy_m: np.ndarray,
    vel_xy_mps: np.ndarray,
    active: np.ndarray,
    params: CoordinatorParams,
    acc_xy_mps2: np.ndarray | None = None,
) -> np.ndarray:
    """Short-range repulsion between every pair of active masses, (n, 2) N (not in the thesis).

    For a pair with ``n_ij`` from i to j, distance ``d_ij`` and closing speed
    ``w = -(Xdot_j - Xdot_i) . n_ij``:
    ``F_i = -[k_repel max(d_repel - d_ij, 0) + c_repel max(w_eff - v_allow(d_ij), 0)] n_ij``
    and ``F_j = -F_i``:

    * a spring that only pushes, inside ``d_repel_m``: the gradient of
      ``k_repel/2 max(d_repel - d_ij, 0)^2``;
    * a brake on pairs closing faster than the braking curve
      ``v_allow = sqrt(2 a_b max(d_ij - REPEL_STOP_FRACTION d_repel, 0))``,
      ``a_b = REPEL_BRAKE_DECEL_FRACTION a_max``, within
      :func:`repulsion_watch_radius_m`. ``w_eff`` is ``w`` plus, given the
      accelerations ``acc_xy_mps2``, the closing acceleration times
      ``a_max / j_max`` (what the jerk limit lets happen before braking bites);
      it is 0 unless the pair is closing (``w > 0``), so the brake only ever
      opposes closing and does negative work.

    Both vanish on the uniform circle at rest when ``d_repel_m <= d_near``.
    Coincident masses separate along +x (the higher index) / -x.
    """
    p = params
    pos = np.asarray(pos_xy_m, float)
    vel = np.asarray(vel_xy_mps, float)
    force = np.zeros_like(pos)
    if not (p.d_repel_m > 0.0 and (p.k_repel > 0.0 or p.c_repel > 0.0)):
        return force
    d_watch = repulsion_watch_radius_m(p)
    pairs = close_pairs(pos, active, d_watch)
    if pairs.size == 0:
        return force
    i, j = pairs[:, 0], pairs[:, 1]
    d_vec = pos[j] - pos[i]
    dist = np.hypot(d_vec[:, 0], d_vec[:, 1])
    safe = dist > _EPS_DIST_M
    n_ij = np.where(safe[:, None], d_vec / np.where(safe, dist, 1.0)[:, None], np.array([1.0, 0.0]))
    closing_mps = np.maximum(0.0, -np.einsum("ij,ij->i", vel[j] - vel[i], n_ij))
    if acc_xy_mps2 is not None:
        # The jerk limit needs a_max / j_max to swing an acceleration round:
        # govern the closing speed the pair will have by then (only while it is
        # closing, so the brake never pushes a separating pair: it stays dissipative).
        acc = np.asarray(acc_xy_mps2, float)
        closing_acc = -np.einsum("ij,ij->i", acc[j] - acc[i], n_ij)
        closing_mps = np.where(
            closing_mps > 0.0, closing_mps + np.maximum(closing_acc, 0.0) * (p.a_max_mps2 / p.j_max_mps3), 0.0
        )
    # Braking curve: the closing speed from which the pair can still stop, with a
    # relative deceleration a_b, before REPEL_STOP_FRACTION of the zone.
    a_brake = REPEL_BRAKE_DECEL_FRACTION * p.a_max_mps2
    v_allow_mps = np.sqrt(2.0 * a_brake * np.maximum(dist - REPEL_STOP_FRACTION * p.d_repel_m, 0.0))
    mag = p.k_repel * np.maximum(p.d_repel_m - dist, 0.0) + p.c_repel * np.maximum(closing_mps - v_allow_mps, 0.0)
    f_i = -mag[:, None] * n_ij
    np.add.at(force, i, f_i)
    np.add.at(force, j, -f_i)
    return force


# ---------------------------------------------------------------------------
# Spring law


def _unit(vec: np.ndarray, dist: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """vec / dist row-wise, ``fallback`` rows where dist is ~0."""
    safe = dist > _EPS_DIST_M
    out = np.where(safe[:, None], vec / np.where(safe, dist, 1.0)[:, None], fallback)
    return out


def _stage_geometry(pos: np.ndarray, target: np.ndarray, p: CoordinatorParams, d_near: float):
    """Target geometry and stage of each mass: ``(to_t, d_t, s, k_coord, d_c)`` (SPEC §5).

    ``to_t`` (n, 2) from each mass to T, ``d_t`` its length; stage switching on each vehicle's own
    target distance, thesis eq. 4.5: ``s_i = 1 / (1 + exp(alpha (d_break - d_iT + gamma)))``, 1 far,
    0 near; ``k_coord`` and ``d_c`` move between their near and far values with it.
    """
    to_t = target[None, :] - pos
    d_t = np.hypot(to_t[:, 0], to_t[:, 1])
    s = expit(-p.alpha * (p.d_break_m - d_t + p.gamma))
    k_coord = p.k_near + (p.k_far - p.k_near) * s
    d_c = d_near + (p.d_coord - d_near) * s
    return to_t, d_t, s, k_coord, d_c


def spring_law(
    pos_xy_m: np.ndarray,
    vel_xy_mps: np.ndarray,
    active: np.ndarray,
    params: CoordinatorParams,
    target_xy_m,
    target_vel_xy_mps=(0.0, 0.0),
    acc_xy_mps2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, StageInfo]:
    """Unlimited acceleration asked by the spring/damper law and stage info.

    SPEC §5 (thesis eqs. 4.1-4.5 with SPEC's corrections):
    ``m_v Xddot_i = F_coord_i + F_targ_i``. Returns ``(F_coord / m_v,
    F_targ / m_v, info)``, each acceleration (n, 2) m/s^2; the law's
    acceleration is their sum. Inactive masses get zero. ``F_coord`` includes
    the optional short-range repulsion (:func:`repulsion_force`, off by default).
    Coincident points (distance < 1e-9 m) use a fixed unit vector: towards
    +x for a higher-index neighbour and -x for a lower one (so they separate),
    and +x towards the target.
    """
    p = params
    pos = np.asarray(pos_xy_m, float)
    vel = np.asarray(vel_xy_mps, float)
    active = np.asarray(active, bool)
    target = np.asarray(target_xy_m, float).reshape(2)
    target_vel = np.asarray(target_vel_xy_mps, float).reshape(2)
    n = pos.shape[0]
    n_active = int(active.sum())
    d_near = d_near_m(p.d_targ, n_active)

    # Target geometry (n_iT from i to T) and stage: SPEC §5, thesis eq. 4.5.
    to_t, d_t, s, k_coord, d_c = _stage_geometry(pos, target, p, d_near)
    ex = np.zeros((n, 2))
    ex[:, 0] = 1.0
    n_t = _unit(to_t, d_t, ex)

    # F_targ: SPEC §5. Spring k_targ (d_iT - d_targ) n_iT plus damper.
    f_t = (p.k_targ * (d_t - p.d_targ))[:, None] * n_t
    rel_vel_t = vel - target_vel[None, :]  # Xdot_i - Xdot_T
    if p.damper is TargetDamper.FULL:
        f_t -= p.c_targ * rel_vel_t
    else:  # RADIAL, thesis eq. 4.2 with the sign fixed (opposes radial relative speed)
        f_t -= (p.c_targ * np.einsum("ij,ij->i", rel_vel_t, n_t))[:, None] * n_t

    # F_coord: SPEC §5, thesis eq. 4.1 with n_ij from i to j, summed over two nearest.
    if p.neighbour_rule is NeighbourRule.NEAREST:
        nbrs = nearest_neighbours(pos, active, k=2)
    else:
        nbrs = angular_neighbours(pos, active, target)
    j = np.where(nbrs >= 0, nbrs, np.arange(n)[:, None])  # (n, 2); self where none
    has = nbrs >= 0
    d_vec = pos[j] - pos[:, None, :]  # (n, 2 slots, 2 xy)
    dist = np.hypot(d_vec[..., 0], d_vec[..., 1])
    coincident_dir = np.where((j > np.arange(n)[:, None])[..., None], 1.0, -1.0) * np.array([1.0, 0.0])
    safe = dist > _EPS_DIST_M
    n_ij = np.where(safe[..., None], d_vec / np.where(safe, dist, 1.0)[..., None], coincident_dir)
    rel_v = np.einsum("isk,isk->is", vel[j] - vel[:, None, :], n_ij)  # (Xdot_j - Xdot_i) . n_ij
    mag = k_coord[:, None] * (dist - d_c[:, None]) + p.c_coord * rel_v
    f_c = np.einsum("is,isk->ik", np.where(has, mag, 0.0), n_ij)
    f_rep = repulsion_force(pos, vel, active, p, acc_xy_mps2)
    f_c += f_rep

    acc_coord = f_c / p.m_v
    acc_targ = f_t / p.m_v
    acc_coord[~active] = 0.0
    acc_targ[~active] = 0.0

    return acc_coord, acc_targ, StageInfo.of(active, s, k_coord, d_c, d_t, nbrs, d_near, f_rep / p.m_v)


# ---------------------------------------------------------------------------
# Flyable references: jerk-limited triple integrator


def _clip_norm(vec: np.ndarray, limit: float) -> np.ndarray:
    """Scale rows of (n, 2) ``vec`` down to Euclidean norm <= limit."""
    norm = np.hypot(vec[:, 0], vec[:, 1])
    scale = np.where(norm > limit, limit / np.where(norm > 0, norm, 1.0), 1.0)
    return vec * scale[:, None]


def _prioritised_sum(first: np.ndarray, second: np.ndarray, limit: float) -> np.ndarray:
    """``first + lam second`` with the largest ``lam`` in [0, 1] keeping the norm
    ``<= limit`` (rows; ``|first| <= limit`` assumed): ``second`` only gets the
    room ``first`` leaves."""
    total = first + second
    over = np.hypot(total[:, 0], total[:, 1]) > limit
    if not np.any(over):
        return total
    f, g = first[over], second[over]
    # |f + lam g|^2 = limit^2: lam = (-f.g + sqrt((f.g)^2 - |g|^2 (|f|^2 - limit^2))) / |g|^2
    fg = np.einsum("ij,ij->i", f, g)
    gg = np.einsum("ij,ij->i", g, g)
    ff = np.einsum("ij,ij->i", f, f)
    disc = np.maximum(fg * fg - gg * (ff - limit * limit), 0.0)
    lam = np.clip((-fg + np.sqrt(disc)) / np.where(gg > 0, gg, 1.0), 0.0, 1.0)
    out = total.copy()
    out[over] = f + lam[:, None] * g
    return out


def _limit_acceleration(
    acc_coord: np.ndarray,
    acc_targ: np.ndarray,
    vel: np.ndarray,
    params: CoordinatorParams,
    dt_s: float,
    acc_repel: np.ndarray | None = None,
) -> np.ndarray:
    """Acceleration command: the law's acceleration scaled to norm ``<= a_max``,
    then a smooth speed governor.

    With ``acc_repel`` (the repulsion part of ``acc_coord``) the repulsion has
    priority: it is clipped to ``a_max`` on its own and the rest of the law gets
    only the room it leaves (:func:`_prioritised_sum`), so a pair about to
    collide is never out-voted by the springs pulling it together.

    The governor limits the component along the velocity to
    ``min(sqrt(2 j_g m), m / tau_v)`` with ``m = v_cruise - |v|``,
    ``j_g = j_max / 2``, ``tau_v = max(0.25 s, 5 dt)`` (ramping it to zero then
    needs at most ``j_max`` of jerk), so the speed levels off at the cruise speed
    ``v_cruise = sqrt(v_max^2 - (a_max^2 / (2 j_max) + a_max dt / 2)^2)``, below
    ``v_max`` by just enough that a mass cruising there may still turn with the
    full ``a_max`` inside the hard speed-safe set of :func:`_speed_safe`
    (otherwise it would fly straight at ``v_max``, unable to swerve).
    """
    p = params
    if acc_repel is None:
        a_cmd = _clip_norm(acc_coord + acc_targ, p.a_max_mps2)
    else:
        a_cmd = _prioritised_sum(_clip_norm(acc_repel, p.a_max_mps2), acc_coord - acc_repel + acc_targ, p.a_max_mps2)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    moving = speed > 1e-9
    v_hat = np.where(moving[:, None], vel / np.where(moving, speed, 1.0)[:, None], 0.0)
    turn_reserve = p.a_max_mps2**2 / (2.0 * p.j_max_mps3) + 0.5 * p.a_max_mps2 * dt_s
    v_cruise = math.sqrt(max(p.v_max_mps**2 - turn_reserve**2, (0.5 * p.v_max_mps) ** 2))
    margin = v_cruise - speed
    j_gov = 0.5 * p.j_max_mps3
    tau_v = max(0.25, 5.0 * dt_s)
    a_par_max = np.sign(margin) * np.minimum(np.sqrt(2.0 * j_gov * np.abs(margin)), np.abs(margin) / tau_v)
    a_par_max = np.maximum(a_par_max, -p.a_max_mps2)
    a_par = np.einsum("ij,ij->i", a_cmd, v_hat)
    a_perp = a_cmd - a_par[:, None] * v_hat
    a_par = np.where(moving, np.minimum(a_par, a_par_max), a_par)
    # Keep the (possibly braking) parallel part; shrink the perpendicular part to fit a_max.
    perp_norm = np.hypot(a_perp[:, 0], a_perp[:, 1])
    perp_room = np.sqrt(np.maximum(p.a_max_mps2**2 - a_par**2, 0.0))
    scale = np.where(perp_norm > perp_room, perp_room / np.where(perp_norm > 0, perp_norm, 1.0), 1.0)
    return a_par[:, None] * v_hat + a_perp * scale[:, None]


def _speed_safe(vel: np.ndarray, acc: np.ndarray, v_max: float, j_brake: float, dt_s: float) -> np.ndarray:
    """(n,) bool: ``|v| <= v_max`` and the stop velocity ``v + a (|a| / (2 j_b) + dt/2)``
    (reached by ramping ``a`` to zero along itself at ``j_b``) is within ``v_max``."""
    a_norm = np.hypot(acc[:, 0], acc[:, 1])
    v_stop = vel + acc * (a_norm / (2.0 * j_brake) + 0.5 * dt_s)[:, None]
    lim = v_max * (1.0 + 1e-12)
    return (np.hypot(vel[:, 0], vel[:, 1]) <= lim) & (np.hypot(v_stop[:, 0], v_stop[:, 1]) <= lim)


def _speed_safety_filter(
    vel: np.ndarray, acc: np.ndarray, jerk: np.ndarray, params: CoordinatorParams, dt_s: float
) -> np.ndarray:
    """Jerk closest (along a line) to ``jerk`` whose step ends in the speed-safe set.

    From a safe state the braking jerk ``-j_b a/|a|`` (or ``-a/dt`` for a last,
    short ramp) keeps both the velocity and the stop velocity on the segment
    from ``v`` to the old stop velocity, inside the disc, so it is always safe;
    rows where the tracking jerk is not safe get ``J_b + lam (J - J_b)`` with
    the largest verified-safe ``lam`` found by bisection. ``|J| <= j_max`` and
    ``|a| <= a_max`` are preserved (convex combinations)."""
    p = params
    j_b = p.j_max_mps3

    def end_state(j):
        return vel + acc * dt_s + j * (dt_s**2 / 2.0), acc + j * dt_s

    ok = _speed_safe(*end_state(jerk), p.v_max_mps, j_b, dt_s)
    if np.all(ok):
        return jerk
    bad = ~ok
    v_b, a_b, j_d = vel[bad], acc[bad], jerk[bad]
    a_norm = np.hypot(a_b[:, 0], a_b[:, 1])
    gain = np.minimum(j_b / np.where(a_norm > 0, a_norm, 1.0), 1.0 / dt_s)
    j_brake = -a_b * gain[:, None]
    lo = np.zeros(v_b.shape[0])
    hi = np.ones(v_b.shape[0])
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        j_mid = j_brake + mid[:, None] * (j_d - j_brake)
        safe = _speed_safe(v_b + a_b * dt_s + j_mid * (dt_s**2 / 2.0), a_b + j_mid * dt_s, p.v_max_mps, j_b, dt_s)
        lo = np.where(safe, mid, lo)
        hi = np.where(safe, hi, mid)
    out = jerk.copy()
    out[bad] = j_brake + lo[:, None] * (j_d - j_brake)
    return out


@dataclass(frozen=True)
class StepResult:
    """Result of one coordinator step."""

    state: CoordinatorState
    """New state at t + dt."""
    jerk_xy_mps3: np.ndarray
    """(n, 2) constant jerk applied over the step, m/s^3."""
    acc_law_xy_mps2: np.ndarray
    """(n, 2) acceleration the unlimited spring law asked for at t, m/s^2."""
    info: StageInfo
    """Stage quantities evaluated at t (the state the law was evaluated on)."""


def coordinator_step(
    state: CoordinatorState,
    params: CoordinatorParams,
    dt_s: float,
    target_xy_m,
    target_vel_xy_mps=(0.0, 0.0),
) -> StepResult:
    """Advance the virtual masses by ``dt_s`` seconds. Pure: returns a new state.

    1. Spring law at the current state (SPEC §5): ``a_law``.
    2. Limit it: norm ``<= a_max`` with the coordination part first, speed
       governor towards ``v_max``.
    3. Jerk ``J = clip((a_cmd - a) / max(tau, dt), j_max)``, then the speed
       safety filter (:func:`_speed_safety_filter`, braking jerk ``j_max``).
    4. Integrate exactly with constant J over the step:
       ``x += v dt + a dt^2/2 + J dt^3/6; v += a dt + J dt^2/2; a += J dt``.
    Because ``a_cmd`` and ``a`` lie in the disc of radius ``a_max`` and the jerk
    only scales the step between them, ``|a| <= a_max`` holds after the step.
    """
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s: must be a finite number > 0, got {dt_s!r}")
    p = params
    acc_coord, acc_targ, info = spring_law(
        state.pos_xy_m, state.vel_xy_mps, state.active, p, target_xy_m, target_vel_xy_mps, state.acc_xy_mps2
    )
    acc_law = acc_coord + acc_targ
    a_cmd = _limit_acceleration(
        acc_coord, acc_targ, state.vel_xy_mps, p, dt_s, acc_repel=info.acc_repel_xy_mps2 if p.d_repel_m > 0 else None
    )
    tau = max(p.accel_time_constant_s, dt_s)
    jerk = _clip_norm((a_cmd - state.acc_xy_mps2) / tau, p.j_max_mps3)
    jerk = _speed_safety_filter(state.vel_xy_mps, state.acc_xy_mps2, jerk, p, dt_s)
    jerk[~state.active] = 0.0
    x, v, a = state.pos_xy_m, state.vel_xy_mps, state.acc_xy_mps2
    new = CoordinatorState(
        pos_xy_m=x + v * dt_s + a * (dt_s**2 / 2.0) + jerk * (dt_s**3 / 6.0),
        vel_xy_mps=v + a * dt_s + jerk * (dt_s**2 / 2.0),
        acc_xy_mps2=a + jerk * dt_s,
        active=state.active.copy(),
    )
    return StepResult(state=new, jerk_xy_mps3=jerk, acc_law_xy_mps2=acc_law, info=info)
