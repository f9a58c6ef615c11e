"""Virtual-structure formation coordinator (SPEC §5, thesis §4).

Pure numerical core: no I/O, no clocks, no logging. The caller passes the
step length ``dt_s`` and, for the altitude profile, the time ``t_s``.

Each vehicle ``i`` owns a virtual point mass in the horizontal plane of the
world ENU frame. The masses are pulled towards a circle of radius ``d_targ``
around the target ``T`` and held apart by springs and dampers to their two
nearest neighbours (re-chosen every step). The spring law gives an
acceleration; the virtual masses do not follow it instantly but through a
jerk-limited triple integrator whose speed and acceleration are bounded
(SPEC §5 "References must be flyable"), so what is sent to a vehicle is
smooth and self-consistent:

* position, velocity and acceleration of one mass are the exact cubic,
  quadratic and linear pieces of one constant-jerk segment per step, so the
  velocity sent is the derivative of the position sent and the acceleration
  the derivative of the velocity;
* ``|v| <= v_max_mps``, ``|a| <= a_max_mps2``, ``|jerk| <= j_max_mps3``
  (Euclidean norms of the horizontal vectors) at every step: the law's
  acceleration is scaled into the ``a_max`` disc, a smooth governor levels
  the speed off at a cruise speed a little below ``v_max`` (so a mass can
  still turn), and a hard filter on the jerk keeps the speed within
  ``v_max`` (see :func:`coordinator_step`);
* the equilibria of the printed law are unchanged (at an equilibrium the law
  asks for zero acceleration, and zero velocity/acceleration/jerk is a fixed
  point of the limiter).

Arrays are batch-first with a leading vehicle axis: positions ``(n, 2)``
world ENU metres (x east, y north), velocities ``(n, 2)`` m/s, accelerations
``(n, 2)`` m/s^2. The altitude profile (:func:`quintic_profile`) is separate
from the horizontal law; whether climb and formation overlap is the
mission's choice (step the coordinator during the climb, or hold it).

Known properties of the SPEC §5 law, measured here (see the tests and
docs/coordinator.md):

* with the default two-nearest-neighbour bonds, n >= 5 masses from random
  starts often settle in a stable *arc with a gap* (the end masses bond to
  the same side) instead of the uniform circle;
* the law has no separation guarantee: far from T it pulls neighbours to
  ``d_coord`` = 1 m, and with the acceleration limit the masses overshoot;
  from random starts >= 2 m apart the closest approach measured was ~0.4 m.

For arbitrary starts the coordinator offers (neither is in the thesis):
``NeighbourRule.ANGULAR`` (bonds to the previous and next mass in bearing
about T, a ring whatever the positions) and a short-range repulsion with a
closing-speed brake (``d_repel_m > 0``, :func:`repulsion_force`). Together
the uniform circle is the only zero-energy state and is locally asymptotically
stable (docs/coordinator.md gives the argument); global convergence and the
0.5 m safety distance are measured (bench/coordinator_random_starts.py).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from gcs.formation.law import EPS_DIST_M as _EPS_DIST_M
from gcs.formation.law import GroupedState, compiled_step, grouped_rollout
from gcs.formation.neighbours import angular_neighbours, close_pairs, nearest_neighbours
from gcs.formation.params import (
    REPEL_BRAKE_DECEL_FRACTION,
    REPEL_STOP_FRACTION,
    CoordinatorParams,
    NeighbourRule,
    TargetDamper,
    d_near_m,
    repulsion_watch_radius_m,
)

__all__ = [
    "CoordinatorState",
    "Coordinator",
    "FormationReference",
    "Stage",
    "StageInfo",
    "StepResult",
    "coordinator_step",
    "formation_reference",
    "repulsion_force",
    "spring_law",
    "stage_info",
    "warm_up_compiled",
]


class Stage(enum.IntEnum):
    """Coordinated-motion stage of one vehicle (thesis §4.1), from the sigmoid ``s_i``."""

    FAR = 1
    """Stage i, approaching T: ``s_i >= 0.5`` (coordination springs dominate)."""
    NEAR = 2
    """Stage ii, forming the circle: ``s_i < 0.5`` (target spring dominates)."""


def repulsion_force(pos_xy_m: np.ndarray, vel_xy_mps: np.ndarray, active: np.ndarray,
                    params: CoordinatorParams, acc_xy_mps2: np.ndarray | None = None) -> np.ndarray:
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
        closing_mps = np.where(closing_mps > 0.0,
                               closing_mps + np.maximum(closing_acc, 0.0) * (p.a_max_mps2 / p.j_max_mps3), 0.0)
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


@dataclass(frozen=True)
class StageInfo:
    """Per-vehicle stage quantities of one step (for logging), all shape (n,).

    Inactive vehicles hold NaN in the float arrays and 0 in ``stage``.
    """

    s: np.ndarray
    """Sigmoid of eq. 4.5, 1 far from T, 0 near."""
    k_coord: np.ndarray
    """Coordination spring coefficient in use, N/m."""
    d_c_m: np.ndarray
    """Coordination spring rest length in use, m."""
    stage: np.ndarray
    """:class:`Stage` values as int8 (FAR 1, NEAR 2; 0 inactive)."""
    d_target_m: np.ndarray
    """Distance from T, m."""
    neighbours: np.ndarray
    """(n, 2) indices of the two bonded active neighbours (per ``neighbour_rule``), -1 for none."""
    d_near_m: float
    """Circle chord for the current number of active vehicles, m (eq. 4.4)."""
    acc_repel_xy_mps2: np.ndarray | None = None
    """(n, 2) part of the coordination acceleration that is repulsion, m/s^2
    (:func:`repulsion_force` / m_v; zeros when it is off)."""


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


def _stage_info(active: np.ndarray, s: np.ndarray, k_coord: np.ndarray, d_c: np.ndarray, d_t: np.ndarray,
                nbrs: np.ndarray, d_near: float, acc_repel: np.ndarray) -> StageInfo:
    """:class:`StageInfo` of the law's quantities: NaN (stage 0) for inactive masses."""
    nan = np.where(active, 0.0, np.nan)
    stage = np.where(active, np.where(s >= 0.5, int(Stage.FAR), int(Stage.NEAR)), 0).astype(np.int8)
    return StageInfo(s=s + nan, k_coord=k_coord + nan, d_c_m=d_c + nan, stage=stage, d_target_m=d_t + nan,
                     neighbours=nbrs, d_near_m=d_near, acc_repel_xy_mps2=np.where(active[:, None], acc_repel, 0.0))


def stage_info(pos_xy_m: np.ndarray, vel_xy_mps: np.ndarray, active: np.ndarray, params: CoordinatorParams,
               target_xy_m, neighbours: np.ndarray, acc_xy_mps2: np.ndarray | None = None) -> StageInfo:
    """The :class:`StageInfo` :func:`spring_law` gives for this state, given its ``neighbours``.

    The same numbers without the forces (the compiled step finds the neighbours itself and returns
    them): :meth:`Coordinator.info` after a compiled step, at 10 Hz in the log.
    """
    p = params
    pos = np.asarray(pos_xy_m, float)
    active = np.asarray(active, bool)
    d_near = d_near_m(p.d_targ, int(active.sum()))
    _, d_t, s, k_coord, d_c = _stage_geometry(pos, np.asarray(target_xy_m, float).reshape(2), p, d_near)
    f_rep = repulsion_force(pos, vel_xy_mps, active, p, acc_xy_mps2)
    return _stage_info(active, s, k_coord, d_c, d_t, np.asarray(neighbours), d_near, f_rep / p.m_v)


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

    return acc_coord, acc_targ, _stage_info(active, s, k_coord, d_c, d_t, nbrs, d_near, f_rep / p.m_v)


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
    acc_coord: np.ndarray, acc_targ: np.ndarray, vel: np.ndarray, params: CoordinatorParams, dt_s: float,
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


@dataclass
class CoordinatorState:
    """State of the virtual masses, world ENU horizontal. Shapes (n, 2) and (n,)."""

    pos_xy_m: np.ndarray
    """(n, 2) virtual-mass positions, m."""
    vel_xy_mps: np.ndarray
    """(n, 2) virtual-mass velocities, m/s."""
    acc_xy_mps2: np.ndarray
    """(n, 2) virtual-mass accelerations, m/s^2."""
    active: np.ndarray
    """(n,) bool: mass takes part in the formation (False: dropped; frozen, zero velocity)."""

    @classmethod
    def at_rest(cls, pos_enu_m, active=None) -> CoordinatorState:
        """Masses at rest at measured positions ((n, 2) or (n, 3) ENU; z ignored)."""
        pos = np.array(pos_enu_m, dtype=float, ndmin=2)
        if pos.ndim != 2 or pos.shape[1] not in (2, 3):
            raise ValueError(f"pos_enu_m: expected shape (n, 2) or (n, 3), got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ValueError("pos_enu_m: must be finite")
        n = pos.shape[0]
        act = np.ones(n, bool) if active is None else np.array(active, dtype=bool).reshape(n)
        return cls(pos[:, :2].copy(), np.zeros((n, 2)), np.zeros((n, 2)), act)

    @property
    def n(self) -> int:
        return self.pos_xy_m.shape[0]

    def copy(self) -> CoordinatorState:
        return CoordinatorState(self.pos_xy_m.copy(), self.vel_xy_mps.copy(), self.acc_xy_mps2.copy(), self.active.copy())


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
    a_cmd = _limit_acceleration(acc_coord, acc_targ, state.vel_xy_mps, p, dt_s,
                                acc_repel=info.acc_repel_xy_mps2 if p.d_repel_m > 0 else None)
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



@dataclass(frozen=True)
class FormationReference:
    """Reference for every vehicle at one instant, world ENU. Shapes (n, 3) / (n,)."""

    pos_enu_m: np.ndarray
    """(n, 3) position, m: virtual mass x, y and the altitude profile z."""
    vel_enu_mps: np.ndarray
    """(n, 3) velocity, m/s."""
    acc_enu_mps2: np.ndarray
    """(n, 3) acceleration, m/s^2."""
    yaw_enu_rad: np.ndarray
    """(n,) yaw, rad (ENU: from east, counter-clockwise)."""
    yaw_rate_enu_radps: np.ndarray
    """(n,) yaw rate, rad/s (0: yaw is held constant, SPEC §5)."""
    active: np.ndarray
    """(n,) bool: vehicle is in the formation."""
    s: np.ndarray | None
    """(n,) sigmoid s_i (1 far, 0 near; NaN if inactive), for logging (None from :meth:`Coordinator.setpoints`)."""
    k_coord: np.ndarray | None
    """(n,) coordination spring coefficient, N/m, for logging (None: see ``s``)."""
    d_c_m: np.ndarray | None
    """(n,) coordination rest length, m, for logging (None: see ``s``)."""
    stage: np.ndarray | None
    """(n,) int8 :class:`Stage` values (0 inactive), for logging (None: see ``s``)."""
    neighbours: np.ndarray | None
    """(n, 2) neighbour indices (-1 none), for drawing springs (None: see ``s``)."""


def formation_reference(
    state: CoordinatorState,
    info: StageInfo | None,
    altitude: tuple,
    yaw_enu_rad,
) -> FormationReference:
    """Combine the horizontal state with an altitude triple ``(z, zdot, zddot)``
    (each broadcastable to (n,), e.g. from :func:`quintic_profile`) and a yaw
    (scalar or (n,), held constant). ``info`` None: the stage fields are None."""
    n = state.n
    out = []
    for xy, c in zip((state.pos_xy_m, state.vel_xy_mps, state.acc_xy_mps2), altitude):
        a = np.empty((n, 3))  # filled in place: a third of the cost of column_stack at 50 Hz
        a[:, :2] = xy
        a[:, 2] = c  # broadcasts a scalar or (n,)
        out.append(a)
    pos, vel, acc = out
    yaw = np.empty(n)
    yaw[:] = yaw_enu_rad
    return FormationReference(
        pos_enu_m=pos,
        vel_enu_mps=vel,
        acc_enu_mps2=acc,
        yaw_enu_rad=yaw,
        yaw_rate_enu_radps=np.zeros(n),
        active=state.active.copy(),
        s=None if info is None else info.s,
        k_coord=None if info is None else info.k_coord,
        d_c_m=None if info is None else info.d_c_m,
        stage=None if info is None else info.stage,
        neighbours=None if info is None else info.neighbours,
    )


# ---------------------------------------------------------------------------
# Stateful convenience wrapper


def warm_up_compiled(params: CoordinatorParams) -> None:
    """Compile (or load from numba's cache) the kernels :meth:`Coordinator.step` and
    :meth:`Coordinator.rollout` use, now.

    Seconds on a fresh checkout: a ground station calls it before it flies, so the first
    formation step (or separation check) does not stall the setpoint stream.
    """
    c = Coordinator(params, np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]]))
    c.step(0.02, (10.0, 10.0))
    c.rollout(0.1, (10.0, 10.0), 2)


COMPILED_MAX_N = 48
"""Largest formation :meth:`Coordinator.step` steps compiled (the compiled kernel finds neighbours by
brute force; above this the NumPy path's k-d tree is used, as before)."""


class Coordinator:
    """Holds a :class:`CoordinatorState` and advances it. No clock, no I/O.

    ``Coordinator(params, start_pos_enu_m)`` puts the masses at rest at the
    vehicles' measured positions ((n, 2) or (n, 3) ENU, z ignored).
    """

    def __init__(self, params: CoordinatorParams, start_pos_enu_m, *, active=None, target_xy_m=(0.0, 0.0),
                 compiled: bool = True) -> None:
        """``target_xy_m`` only sets the stage info reported before the first step.

        ``compiled``: step with the compiled kernel when it applies (see :meth:`step`).
        """
        if not isinstance(params, CoordinatorParams):
            raise TypeError("params: must be a CoordinatorParams")
        self.params = params
        self.state = CoordinatorState.at_rest(start_pos_enu_m, active)
        self.compiled = bool(compiled)
        self._info = spring_law(self.state.pos_xy_m, self.state.vel_xy_mps, self.state.active, params, target_xy_m)[2]
        self._last_jerk = np.zeros((self.state.n, 2))
        self._pending: tuple | None = None  # (start state, dt, target, neighbours) of the last compiled step

    @property
    def n(self) -> int:
        return self.state.n

    @property
    def n_active(self) -> int:
        return int(self.state.active.sum())

    @property
    def d_near_m(self) -> float:
        """Current neighbour chord for the active vehicles, m (eq. 4.4)."""
        return d_near_m(self.params.d_targ, self.n_active)

    @property
    def info(self) -> StageInfo:
        """Stage info of the most recent step (evaluated at its start)."""
        if self._info is None:  # after a compiled step: the law's stage at the step's start state
            state, _, target, nbrs = self._pending
            self._info = stage_info(state.pos_xy_m, state.vel_xy_mps, state.active, self.params, target, nbrs,
                                    state.acc_xy_mps2)
        return self._info

    @property
    def last_jerk_xy_mps3(self) -> np.ndarray:
        if self._last_jerk is None:  # after a compiled step: the step again, in NumPy
            state, dt_s, target, _ = self._pending
            self._last_jerk = coordinator_step(state, self.params, dt_s, target).jerk_xy_mps3
        return self._last_jerk

    def step(self, dt_s: float, target_xy_m, target_vel_xy_mps=(0.0, 0.0)) -> CoordinatorState:
        """Advance by ``dt_s`` s towards the target (ENU x, y in m; velocity m/s). Returns the new state.

        With every mass active, at most :data:`COMPILED_MAX_N` of them and a target at rest, the
        step is one compiled call (``gcs.formation.law.compiled_step``; ``bench/coordinator.py``:
        24 us a step at n = 5 instead of about 1 ms of NumPy calls, and at 20x real time a 50 Hz
        ground station has 1 ms per setpoint tick). It restates :func:`coordinator_step` operation by
        operation and gives the same numbers (``tests/gcs/formation/test_law.py``, and
        ``tests/gcs/formation/test_coordinator.py`` against ``compiled=False``). :attr:`info` and
        :attr:`last_jerk_xy_mps3` are then worked out from the step's start state when asked for.
        """
        st = self.state
        if self._compiled_applies(st, dt_s, target_vel_xy_mps):
            new, nbrs = compiled_step(GroupedState(st.pos_xy_m[None], st.vel_xy_mps[None], st.acc_xy_mps2[None]),
                                      self.params, float(dt_s), target_xy_m)
            self._pending = (st, float(dt_s), target_xy_m, nbrs[0])
            self._info = self._last_jerk = None
            self.state = CoordinatorState(pos_xy_m=new.pos_xy_m[0], vel_xy_mps=new.vel_xy_mps[0],
                                          acc_xy_mps2=new.acc_xy_mps2[0], active=st.active.copy())
            return self.state
        r = coordinator_step(st, self.params, dt_s, target_xy_m, target_vel_xy_mps)
        self._pending = None
        self.state, self._info, self._last_jerk = r.state, r.info, r.jerk_xy_mps3
        return self.state

    def _compiled_applies(self, st: CoordinatorState, dt_s, target_vel_xy_mps=(0.0, 0.0)) -> bool:
        """The compiled kernel steps ``st``: every mass active, at most :data:`COMPILED_MAX_N`, the
        target at rest, a finite positive step."""
        return (self.compiled and st.n <= COMPILED_MAX_N and not np.asarray(target_vel_xy_mps, float).any()
                and bool(st.active.all()) and isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0)

    def rollout(self, dt_s: float, target_xy_m, steps: int) -> np.ndarray:
        """Positions of the masses over ``steps`` further steps of ``dt_s`` from the current state,
        which stays as it is: ``(steps + 1, n, 2)`` ENU m, the current positions first.

        One compiled call when :meth:`step` would use the kernel
        (``gcs.formation.law.grouped_rollout``, the same numbers as the kernel step by
        step), else :func:`coordinator_step` in a loop. The separation guard rolls the plan out
        several times a second (ten NumPy steps take about 1 ms per check).
        """
        st = self.state
        if self._compiled_applies(st, dt_s):
            return grouped_rollout(GroupedState(st.pos_xy_m[None], st.vel_xy_mps[None], st.acc_xy_mps2[None]),
                                   self.params, float(dt_s), target_xy_m, int(steps))[:, 0]
        path = [st.pos_xy_m.copy()]
        for _ in range(int(steps)):
            st = coordinator_step(st, self.params, dt_s, target_xy_m).state
            path.append(st.pos_xy_m)
        return np.array(path)

    def _check_index(self, index: int) -> int:
        i = int(index)
        if not 0 <= i < self.n:
            raise ValueError(f"index: {index} out of range 0..{self.n - 1}")
        return i

    def drop(self, index: int) -> None:
        """Remove vehicle ``index`` (lost): its mass freezes with zero velocity and
        acceleration; the others re-space to the new ``d_near``."""
        i = self._check_index(index)
        self.state.active[i] = False
        self.state.vel_xy_mps[i] = 0.0
        self.state.acc_xy_mps2[i] = 0.0

    def add(self, index: int, pos_enu_m, vel_enu_mps=None) -> None:
        """(Re-)add vehicle ``index`` with its mass at its measured position (ENU, m;
        z ignored) and velocity (m/s, default 0; clipped to ``v_max_mps``), zero acceleration."""
        i = self._check_index(index)
        pos = np.asarray(pos_enu_m, float).reshape(-1)[:2]
        vel = np.zeros(2) if vel_enu_mps is None else np.asarray(vel_enu_mps, float).reshape(-1)[:2]
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            raise ValueError("pos_enu_m / vel_enu_mps: must be finite")
        self.state.pos_xy_m[i] = pos
        self.state.vel_xy_mps[i] = _clip_norm(vel[None, :], self.params.v_max_mps)[0]
        self.state.acc_xy_mps2[i] = 0.0
        self.state.active[i] = True

    def reference(self, altitude: tuple, yaw_enu_rad) -> FormationReference:
        """Reference at the current state with the given altitude triple and yaw."""
        return formation_reference(self.state, self.info, altitude, yaw_enu_rad)

    def setpoints(self, altitude: tuple, yaw_enu_rad) -> FormationReference:
        """:meth:`reference` without its stage info (``s``, ``k_coord``, ``d_c_m``, ``stage`` and
        ``neighbours`` are None): what the setpoint stream needs, without re-evaluating the law."""
        return formation_reference(self.state, None, altitude, yaw_enu_rad)
