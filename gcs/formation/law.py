"""The virtual-structure formation law (SPEC §5, thesis §4), compiled: one step of ``S`` formations.

This is the one implementation of the law: the ground station's :class:`gcs.formation.coordinator.Coordinator`
steps its formation here as a batch of one, and ``gcs simulate`` (:mod:`formation_mc`) steps one
formation per seed in the same call. Pure: no I/O, no clocks; the caller passes the step ``dt_s``.

Each vehicle ``i`` owns a virtual point mass in the horizontal plane of the world ENU frame. The
masses are pulled towards a circle of radius ``d_targ`` around the target ``T`` and held apart by
springs and dampers to their two bonded neighbours (:mod:`gcs.formation.neighbours`, re-chosen
every step). The spring law gives an acceleration (SPEC §5, thesis eqs. 4.1-4.5 with SPEC's
corrections): ``m_v Xddot_i = F_coord_i + F_targ_i`` with

* ``F_targ_i = k_targ (d_iT - d_targ) n_iT`` plus the target damper, ``-c_targ (Xdot_i - Xdot_T)``
  (``TargetDamper.FULL``) or its radial part only (``RADIAL``, the thesis eq. 4.2 form with its
  sign fixed);
* ``F_coord_i = sum_j [k_coord (d_ij - d_c) + c_coord (Xdot_j - Xdot_i) . n_ij] n_ij`` over the two
  neighbours, ``n_ij`` from i to j, where the stage sigmoid of eq. 4.5,
  ``s_i = 1 / (1 + exp(alpha (d_break - d_iT + gamma)))`` (1 far, 0 near), moves ``k_coord``
  between ``k_near`` and ``k_far`` and the rest length ``d_c`` between ``d_near`` (eq. 4.4, from
  the active count) and ``d_coord``;
* optionally (``d_repel_m > 0``, not in the thesis) a short-range repulsion between every pair of
  active masses, a spring that only pushes inside ``d_repel`` and a brake on pairs closing faster
  than a braking curve (see :class:`gcs.formation.params.CoordinatorParams`):
  ``F_i = -[k_repel max(d_repel - d_ij, 0) + c_repel max(w_eff - v_allow(d_ij), 0)] n_ij``,
  ``v_allow = sqrt(2 a_b max(d_ij - REPEL_STOP_FRACTION d_repel, 0))``,
  ``a_b = REPEL_BRAKE_DECEL_FRACTION a_max``, within :func:`gcs.formation.params.repulsion_watch_radius_m`;
  ``w_eff`` is the closing speed plus, while closing, the closing acceleration times ``a_max / j_max``.

The masses do not follow that acceleration instantly but through a jerk-limited triple
integrator whose speed and acceleration are bounded (SPEC §5 "References must be flyable"):

1. the law's acceleration is scaled into the ``a_max`` disc (with the repulsion first and the rest
   of the law in the room it leaves, when it is on);
2. a smooth speed governor limits the component along the velocity to
   ``min(sqrt(2 j_g m), m / tau_v)``, ``m = v_cruise - |v|``, ``j_g = j_max / 2``,
   ``tau_v = max(0.25 s, 5 dt)``, so the speed levels off at the cruise speed
   ``v_cruise = sqrt(v_max^2 - (a_max^2 / (2 j_max) + a_max dt / 2)^2)``, below ``v_max`` by just
   enough that a mass cruising there may still turn with the full ``a_max``;
3. the tracking jerk ``(a_cmd - a) / max(tau, dt)`` is clipped to ``j_max``, then a speed safety
   filter keeps ``|v|`` and the stop velocity ``v + a (|a| / (2 j_max) + dt / 2)`` within
   ``v_max``: a jerk whose step would leave that set is moved towards the braking jerk
   ``-j_max a / |a|`` (or ``-a / dt``) by bisection;
4. the step integrates exactly with constant jerk:
   ``x += v dt + a dt^2/2 + J dt^3/6; v += a dt + J dt^2/2; a += J dt``.

So what is sent to a vehicle is smooth and self-consistent (the velocity sent is the derivative
of the position sent), ``|v| <= v_max``, ``|a| <= a_max`` and ``|jerk| <= j_max`` at every step, and
the law's equilibria are unchanged (zero velocity, acceleration and jerk is a fixed point).
Inactive masses (lost vehicles) feel nothing, pull on nothing and keep their state with zero
jerk; coincident points (closer than :data:`EPS_DIST_M`) use a fixed unit vector (+x towards T; +x
towards a higher-index neighbour and -x towards a lower one, so they separate).

Known properties of the law, measured (see docs/coordinator.md): with the two-nearest-neighbour
bonds, n >= 5 masses from random starts often settle in a stable arc with a gap; the law has no
separation guarantee. ``NeighbourRule.ANGULAR`` with the repulsion makes the uniform circle the only
zero-energy state.

Arrays are batch-first, ``(S, m, 2)`` for ``S`` formations of ``m`` masses: positions world ENU m
(x east, y north), velocities m/s, accelerations m/s^2. ``tests/gcs/formation/oracle.py``
restates the law in NumPy, array by array; the tests hold this kernel to it on every formation.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from gcs.formation.neighbours import active_indices, angular_into, nearest_into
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
    "EPS_DIST_M",
    "GroupedState",
    "GroupedStep",
    "Stage",
    "StageInfo",
    "clip_xy",
    "grouped_law",
    "grouped_rollout",
    "grouped_step",
]

#: Distances below this are treated as coincident points (unit vector undefined), m.
EPS_DIST_M = 1e-9


class Stage(enum.IntEnum):
    """Coordinated-motion stage of one vehicle (thesis §4.1), from the sigmoid ``s_i``."""

    FAR = 1
    """Stage i, approaching T: ``s_i >= 0.5`` (coordination springs dominate)."""
    NEAR = 2
    """Stage ii, forming the circle: ``s_i < 0.5`` (target spring dominates)."""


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
    """(n, 2) part of the coordination acceleration that is repulsion, m/s^2 (zeros when it is off)."""

    @classmethod
    def of(
        cls,
        active: np.ndarray,
        s: np.ndarray,
        k_coord: np.ndarray,
        d_c: np.ndarray,
        d_t: np.ndarray,
        neighbours: np.ndarray,
        d_near: float,
        acc_repel: np.ndarray,
    ) -> StageInfo:
        """The info of the law's per-mass quantities ``(n,)`` (``acc_repel`` ``(n, 2)``): NaN (stage 0)
        for inactive masses, the stage from ``s`` (FAR where ``s >= 0.5``)."""
        nan = np.where(active, 0.0, np.nan)
        stage = np.where(active, np.where(s >= 0.5, int(Stage.FAR), int(Stage.NEAR)), 0).astype(np.int8)
        return cls(
            s=s + nan,
            k_coord=k_coord + nan,
            d_c_m=d_c + nan,
            stage=stage,
            d_target_m=d_t + nan,
            neighbours=neighbours,
            d_near_m=d_near,
            acc_repel_xy_mps2=np.where(active[:, None], acc_repel, 0.0),
        )


@dataclass
class GroupedState:
    """Virtual masses of ``S`` formations, world ENU horizontal: ``(S, m, 2)`` arrays, ``(S, m)`` active."""

    pos_xy_m: np.ndarray
    vel_xy_mps: np.ndarray
    acc_xy_mps2: np.ndarray
    active: np.ndarray | None = None
    """(S, m) bool: the mass takes part in its formation (None: every mass does)."""

    @classmethod
    def at_rest(cls, pos_xy_m: np.ndarray, active: np.ndarray | None = None) -> GroupedState:
        """Masses at rest at ``pos_xy_m`` (S, m, 2) (or (S, m, 3), z ignored)."""
        pos = np.array(pos_xy_m, dtype=float)[..., :2]
        return cls(
            pos.copy(), np.zeros_like(pos), np.zeros_like(pos), None if active is None else np.array(active, dtype=bool)
        )


class GroupedStep(NamedTuple):
    """One evaluation of the law on ``S`` formations of ``m`` masses (:func:`grouped_step`, :func:`grouped_law`)."""

    state: GroupedState
    """The state after the step (:func:`grouped_law`: the state the law was evaluated on)."""
    neighbours: np.ndarray
    """(S, m, 2) bonded neighbours (indices within each formation, -1 none) at the step's start."""
    jerk_xy_mps3: np.ndarray
    """(S, m, 2) constant jerk over the step, m/s^3 (0 for inactive masses and frozen formations)."""
    law: np.ndarray
    """(S, m, 6) the law's stage quantities at the step's start: ``s``, ``k_coord`` N/m, ``d_c`` m,
    ``d_iT`` m, and the repulsion's acceleration x, y m/s^2 (NaN for inactive masses and frozen
    formations); :meth:`stage_info` gives them as a :class:`StageInfo`."""
    d_targ_m: float

    def stage_info(self, k: int = 0) -> StageInfo:
        """The :class:`StageInfo` of formation ``k`` at the step's start."""
        act = np.ones(self.law.shape[1], bool) if self.state.active is None else np.asarray(self.state.active[k], bool)
        q = self.law[k]
        acc_repel = np.where(act[:, None], q[:, 4:6], 0.0)
        return StageInfo.of(
            act,
            q[:, 0],
            q[:, 1],
            q[:, 2],
            q[:, 3],
            self.neighbours[k],
            d_near_m(self.d_targ_m, int(act.sum())),
            acc_repel,
        )


# ---------------------------------------------------------------------------
# The kernel: numba, one formation after another.


@njit(cache=True)
def clip_xy(x, y, limit):
    """``(x, y)`` scaled down to Euclidean norm ``<= limit`` (unchanged within it)."""
    norm = math.hypot(x, y)
    if norm > limit:
        scale = limit / (norm if norm > 0 else 1.0)
        return x * scale, y * scale
    return x, y


@njit(cache=True)
def _speed_safe1(vx, vy, ax, ay, v_max, j_brake, dt):
    """``|v| <= v_max`` and the stop velocity ``v + a (|a| / (2 j_b) + dt/2)`` (reached by ramping
    ``a`` to zero along itself at ``j_b``) within ``v_max``."""
    a_norm = math.hypot(ax, ay)
    f = a_norm / (2.0 * j_brake) + 0.5 * dt
    sx, sy = vx + ax * f, vy + ay * f
    lim = v_max * (1.0 + 1e-12)
    return math.hypot(vx, vy) <= lim and math.hypot(sx, sy) <= lim


@njit(cache=True)
def _law_one(
    s, pos, vel, acc, active, tx, ty, tvx, tvy, nearest, full_damper, c, rc, dn, nbrs, jerk, law, idx, best, dist, frep
):
    """The law of formation ``s`` at its state: its neighbours into ``nbrs[s]``, the jerk of its step
    into ``jerk[s]`` and its stage quantities into ``law[s]`` (see :class:`GroupedStep`). ``c`` and
    ``rc`` are the packed constants (:func:`_kernel_constants`), ``dn`` ``d_near`` by active count;
    ``idx`` (m,), ``best`` (2, m), ``dist`` (5, m) and ``frep`` (m, 2) scratch."""
    (
        m_v,
        c_coord,
        d_coord,
        k_targ,
        c_targ,
        d_targ,
        k_far,
        k_near,
        alpha,
        gamma,
        d_break,
        a_max,
        j_max,
        v_max,
        dt,
        tau,
        v_cruise,
        j_gov,
        tau_v,
        dt2_2,
        eps,
    ) = (
        c[0],
        c[1],
        c[2],
        c[3],
        c[4],
        c[5],
        c[6],
        c[7],
        c[8],
        c[9],
        c[10],
        c[11],
        c[12],
        c[13],
        c[14],
        c[15],
        c[16],
        c[17],
        c[18],
        c[19],
        c[21],
    )
    # Repulsion: on, forces on, d_repel, k, c, watch radius, a_max / j_max, braking deceleration,
    # stop distance.
    use_repel, repel_force_on = rc[0] > 0.0, rc[1] > 0.0
    d_repel, k_repel, c_repel, d_watch, a_over_j, a_brake, stop_d = rc[2], rc[3], rc[4], rc[5], rc[6], rc[7], rc[8]
    m = pos.shape[1]
    for i in range(m):
        nbrs[s, i, 0] = -1
        nbrs[s, i, 1] = -1
        jerk[s, i, 0] = 0.0
        jerk[s, i, 1] = 0.0
        for q in range(6):
            law[s, i, q] = np.nan
    n_act = active_indices(active, s, idx)
    d_near = dn[n_act]
    if nearest:
        nearest_into(pos, s, idx, n_act, best, dist, nbrs)
    else:
        angular_into(pos, s, idx, n_act, tx, ty, dist[0], nbrs)
    frep[:, :] = 0.0
    if use_repel and repel_force_on:
        # Pairs (i < j) within the watch radius, in row-major order; summed every pair's i first,
        # then every pair's j (the oracle's np.add.at order).
        for pass_j in range(2):
            for a in range(n_act):
                i = idx[a]
                for b in range(a + 1, n_act):
                    j = idx[b]
                    dvx = pos[s, j, 0] - pos[s, i, 0]
                    dvy = pos[s, j, 1] - pos[s, i, 1]
                    dist = math.hypot(dvx, dvy)
                    if not dist < d_watch:
                        continue
                    if dist > eps:
                        nx, ny = dvx / dist, dvy / dist
                    else:
                        nx, ny = 1.0, 0.0
                    closing = max(0.0, -((vel[s, j, 0] - vel[s, i, 0]) * nx + (vel[s, j, 1] - vel[s, i, 1]) * ny))
                    closing_acc = -((acc[s, j, 0] - acc[s, i, 0]) * nx + (acc[s, j, 1] - acc[s, i, 1]) * ny)
                    closing = closing + max(closing_acc, 0.0) * a_over_j if closing > 0.0 else 0.0
                    v_allow = math.sqrt(2.0 * a_brake * max(dist - stop_d, 0.0))
                    mag = k_repel * max(d_repel - dist, 0.0) + c_repel * max(closing - v_allow, 0.0)
                    fx, fy = -mag * nx, -mag * ny
                    if pass_j == 0:
                        frep[i, 0] += fx
                        frep[i, 1] += fy
                    else:
                        frep[j, 0] += -fx
                        frep[j, 1] += -fy
    for a in range(n_act):
        i = idx[a]
        px, py = pos[s, i, 0], pos[s, i, 1]
        vx, vy = vel[s, i, 0], vel[s, i, 1]
        # Target geometry and stage: SPEC §5, thesis eq. 4.5 (the logistic sigmoid).
        to_x, to_y = tx - px, ty - py
        d_t = math.hypot(to_x, to_y)
        if d_t > eps:
            ntx, nty = to_x / d_t, to_y / d_t
        else:
            ntx, nty = 1.0, 0.0
        sg = 1.0 / (1.0 + math.exp(-(-alpha * (d_break - d_t + gamma))))
        k_c = k_near + (k_far - k_near) * sg
        d_c = d_near + (d_coord - d_near) * sg
        # F_targ (SPEC §5): spring towards the circle, damper on the velocity relative to T.
        ftm = k_targ * (d_t - d_targ)
        ftx, fty = ftm * ntx, ftm * nty
        rvx, rvy = vx - tvx, vy - tvy
        if full_damper:
            ftx -= c_targ * rvx
            fty -= c_targ * rvy
        else:
            rv = c_targ * (rvx * ntx + rvy * nty)
            ftx -= rv * ntx
            fty -= rv * nty
        # F_coord (SPEC §5, thesis eq. 4.1), the two bonded neighbours.
        fcx, fcy = 0.0, 0.0
        for slot in range(2):
            j = nbrs[s, i, slot]
            has = j >= 0
            jj = j if has else i
            dvx = pos[s, jj, 0] - px
            dvy = pos[s, jj, 1] - py
            dist = math.hypot(dvx, dvy)
            if dist > eps:
                nx, ny = dvx / dist, dvy / dist
            else:
                nx, ny = (1.0 if jj > i else -1.0), 0.0
            rel_v = (vel[s, jj, 0] - vx) * nx + (vel[s, jj, 1] - vy) * ny
            mag = k_c * (dist - d_c) + c_coord * rel_v if has else 0.0
            fcx += mag * nx
            fcy += mag * ny
        law[s, i, 0] = sg
        law[s, i, 1] = k_c
        law[s, i, 2] = d_c
        law[s, i, 3] = d_t
        law[s, i, 4] = frep[i, 0] / m_v
        law[s, i, 5] = frep[i, 1] / m_v
        # 1. The acceleration limit (the repulsion first, when on).
        fcx += frep[i, 0]
        fcy += frep[i, 1]
        if use_repel:
            f0, f1 = clip_xy(frep[i, 0] / m_v, frep[i, 1] / m_v, a_max)
            g0 = fcx / m_v - frep[i, 0] / m_v + ftx / m_v
            g1 = fcy / m_v - frep[i, 1] / m_v + fty / m_v
            acx, acy = f0 + g0, f1 + g1
            if math.hypot(acx, acy) > a_max:
                # f + lam g with the largest lam in [0, 1] inside the disc
                fg = f0 * g0 + f1 * g1
                gg = g0 * g0 + g1 * g1
                ff = f0 * f0 + f1 * f1
                disc = max(fg * fg - gg * (ff - a_max * a_max), 0.0)
                lam = min(max((-fg + math.sqrt(disc)) / (gg if gg > 0 else 1.0), 0.0), 1.0)
                acx, acy = f0 + lam * g0, f1 + lam * g1
        else:
            acx, acy = clip_xy(fcx / m_v + ftx / m_v, fcy / m_v + fty / m_v, a_max)
        # 2. The speed governor: the parallel part limited, the perpendicular part fitted into a_max.
        speed = math.hypot(vx, vy)
        moving = speed > 1e-9
        if moving:
            hx, hy = vx / speed, vy / speed
        else:
            hx, hy = 0.0, 0.0
        margin = v_cruise - speed
        sgn = 1.0 if margin > 0 else (-1.0 if margin < 0 else 0.0)
        a_par_max = sgn * min(math.sqrt(2.0 * j_gov * abs(margin)), abs(margin) / tau_v)
        a_par_max = max(a_par_max, -a_max)
        a_par = acx * hx + acy * hy
        pex, pey = acx - a_par * hx, acy - a_par * hy
        if moving:
            a_par = min(a_par, a_par_max)
        perp_norm = math.hypot(pex, pey)
        perp_room = math.sqrt(max(a_max * a_max - a_par * a_par, 0.0))
        sc = perp_room / (perp_norm if perp_norm > 0 else 1.0) if perp_norm > perp_room else 1.0
        cmx, cmy = a_par * hx + pex * sc, a_par * hy + pey * sc
        # 3. The tracking jerk, clipped, then the speed safety filter.
        ax, ay = acc[s, i, 0], acc[s, i, 1]
        jx, jy = clip_xy((cmx - ax) / tau, (cmy - ay) / tau, j_max)
        ex_v = vx + ax * dt + jx * dt2_2
        ey_v = vy + ay * dt + jy * dt2_2
        if not _speed_safe1(ex_v, ey_v, ax + jx * dt, ay + jy * dt, v_max, j_max, dt):
            a_norm = math.hypot(ax, ay)
            gain = min(j_max / (a_norm if a_norm > 0 else 1.0), 1.0 / dt)
            jbx, jby = -ax * gain, -ay * gain
            lo, hi = 0.0, 1.0
            for _ in range(24):
                mid = 0.5 * (lo + hi)
                jmx = jbx + mid * (jx - jbx)
                jmy = jby + mid * (jy - jby)
                if _speed_safe1(
                    vx + ax * dt + jmx * dt2_2,
                    vy + ay * dt + jmy * dt2_2,
                    ax + jmx * dt,
                    ay + jmy * dt,
                    v_max,
                    j_max,
                    dt,
                ):
                    lo = mid
                else:
                    hi = mid
            jx, jy = jbx + lo * (jx - jbx), jby + lo * (jy - jby)
        jerk[s, i, 0] = jx
        jerk[s, i, 1] = jy


@njit(cache=True)
def _law_kernel(
    pos, vel, acc, active, frozen, tx, ty, tvx, tvy, nearest, full_damper, c, rc, dn, nbrs, jerk, law, advance
):
    """The law of every formation not ``frozen`` (:func:`_law_one`); with ``advance``, then its step
    (4., the exact constant-jerk integration) in place."""
    S, m = pos.shape[0], pos.shape[1]
    dt, dt2_2, dt3_6 = c[14], c[19], c[20]
    idx = np.empty(m, np.int64)
    best = np.empty((2, m), np.int64)
    dist = np.empty((5, m))
    frep = np.empty((m, 2))
    for s in range(S):
        if frozen[s]:
            nbrs[s] = -1
            jerk[s] = 0.0
            law[s] = np.nan
            continue
        _law_one(
            s,
            pos,
            vel,
            acc,
            active,
            tx,
            ty,
            tvx,
            tvy,
            nearest,
            full_damper,
            c,
            rc,
            dn,
            nbrs,
            jerk,
            law,
            idx,
            best,
            dist,
            frep,
        )
        if advance:
            for i in range(m):
                for k in range(2):
                    x, v, a, j = pos[s, i, k], vel[s, i, k], acc[s, i, k], jerk[s, i, k]
                    pos[s, i, k] = x + v * dt + a * dt2_2 + j * dt3_6
                    vel[s, i, k] = v + a * dt + j * dt2_2
                    acc[s, i, k] = a + j * dt


@njit(cache=True)
def _rollout_kernel(pos, vel, acc, active, frozen, tx, ty, tvx, tvy, nearest, full_damper, c, rc, dn, path):
    S, m = pos.shape[0], pos.shape[1]
    nbrs = np.empty((S, m, 2), np.int64)
    jerk = np.empty((S, m, 2))
    law = np.empty((S, m, 6))
    path[0] = pos
    for k in range(1, path.shape[0]):
        _law_kernel(
            pos, vel, acc, active, frozen, tx, ty, tvx, tvy, nearest, full_damper, c, rc, dn, nbrs, jerk, law, True
        )
        path[k] = pos


# ---------------------------------------------------------------------------
# Python entry points


def _check_dt(dt_s) -> float:
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float)) or not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s: must be a finite number > 0, got {dt_s!r}")
    return float(dt_s)


_ALL_ACTIVE: dict[tuple[int, int], np.ndarray] = {}


def _arguments(state: GroupedState, p: CoordinatorParams, dt_s: float, target_xy_m, target_vel_xy_mps, frozen):
    """The kernel's arguments after the state's arrays: active, frozen, target, rule, constants."""
    S, m = state.pos_xy_m.shape[0], state.pos_xy_m.shape[1]
    if state.active is None:
        active = _ALL_ACTIVE.get((S, m))
        if active is None:
            if len(_ALL_ACTIVE) >= 64:
                _ALL_ACTIVE.clear()
            active = _ALL_ACTIVE[(S, m)] = np.ones((S, m), np.bool_)  # never exposed: the kernel only reads it
    else:
        active = np.asarray(state.active, np.bool_)
    fz = np.zeros(S, np.bool_) if frozen is None else np.asarray(frozen, np.bool_)
    if type(target_xy_m) is tuple and len(target_xy_m) == 2:
        tx, ty = float(target_xy_m[0]), float(target_xy_m[1])
    else:
        t = np.asarray(target_xy_m, float).reshape(2)
        tx, ty = float(t[0]), float(t[1])
    if target_vel_xy_mps is None:
        tvx = tvy = 0.0
    else:
        tv = np.asarray(target_vel_xy_mps, float).reshape(2)
        tvx, tvy = float(tv[0]), float(tv[1])
    consts, repel, dn = _constants(p, dt_s, m)
    return (
        active,
        fz,
        tx,
        ty,
        tvx,
        tvy,
        p.neighbour_rule is NeighbourRule.NEAREST,
        p.damper is TargetDamper.FULL,
        consts,
        repel,
        dn,
    )


def _evaluate(
    state: GroupedState, p: CoordinatorParams, dt_s, target_xy_m, target_vel_xy_mps, frozen, advance: bool
) -> GroupedStep:
    dt = _check_dt(dt_s)
    S, m = state.pos_xy_m.shape[0], state.pos_xy_m.shape[1]
    new = GroupedState(state.pos_xy_m.copy(), state.vel_xy_mps.copy(), state.acc_xy_mps2.copy(), state.active)
    nbrs = np.empty((S, m, 2), np.int64)
    jerk = np.empty((S, m, 2))
    law = np.empty((S, m, 6))
    _law_kernel(
        new.pos_xy_m,
        new.vel_xy_mps,
        new.acc_xy_mps2,
        *_arguments(state, p, dt, target_xy_m, target_vel_xy_mps, frozen),
        nbrs,
        jerk,
        law,
        advance,
    )
    return GroupedStep(new if advance else state, nbrs, jerk, law, p.d_targ)


def grouped_step(
    state: GroupedState,
    p: CoordinatorParams,
    dt_s: float,
    target_xy_m,
    target_vel_xy_mps=None,
    frozen: np.ndarray | None = None,
) -> GroupedStep:
    """Advance every formation by ``dt_s`` s towards the target ``target_xy_m`` (world ENU m; moving
    at ``target_vel_xy_mps`` m/s, None: at rest), in one compiled call. Does not block.

    ``state`` is not modified. ``frozen`` (S,) bool: formations that keep their state (separation
    guard holding, or no longer flying). Returns the new state with the neighbours, jerk and stage
    quantities of the step (:class:`GroupedStep`). ``dt_s`` must be a finite number > 0
    (``ValueError``).
    """
    return _evaluate(state, p, dt_s, target_xy_m, target_vel_xy_mps, frozen, True)


def grouped_law(
    state: GroupedState, p: CoordinatorParams, dt_s: float, target_xy_m, target_vel_xy_mps=None
) -> GroupedStep:
    """The law at ``state`` without stepping it: what :func:`grouped_step` would use (its ``state``
    is ``state`` itself). The stage quantities and neighbours do not depend on ``dt_s``."""
    return _evaluate(state, p, dt_s, target_xy_m, target_vel_xy_mps, None, False)


def grouped_rollout(
    state: GroupedState, p: CoordinatorParams, dt_s: float, target_xy_m, steps: int, frozen: np.ndarray | None = None
) -> np.ndarray:
    """Positions along ``steps`` successive :func:`grouped_step` calls (target at rest), in one
    compiled call.

    Returns ``(steps + 1, S, m, 2)`` world ENU m: the positions of ``state`` (not modified) and
    after each step, the same numbers as calling :func:`grouped_step` ``steps`` times with the same
    ``frozen`` (frozen formations stay put).
    """
    dt = _check_dt(dt_s)
    S, m = state.pos_xy_m.shape[0], state.pos_xy_m.shape[1]
    path = np.empty((int(steps) + 1, S, m, 2))
    _rollout_kernel(
        state.pos_xy_m.copy(),
        state.vel_xy_mps.copy(),
        state.acc_xy_mps2.copy(),
        *_arguments(state, p, dt, target_xy_m, None, frozen),
        path,
    )
    return path


_CONSTANTS: dict[tuple[int, float, int], tuple] = {}


def _constants(p: CoordinatorParams, dt_s: float, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_kernel_constants`, cached by the parameters' identity (hashing them costs more)."""
    key = (id(p), dt_s, m)
    hit = _CONSTANTS.get(key)
    if hit is None or hit[0] is not p:
        if len(_CONSTANTS) >= 64:
            _CONSTANTS.clear()
        hit = _CONSTANTS[key] = (p, *_kernel_constants(p, dt_s, m))
    return hit[1], hit[2], hit[3]


def _kernel_constants(p: CoordinatorParams, dt_s: float, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The packed constants of :func:`_law_one` for ``p``, ``dt_s`` and ``m`` masses (read-only arrays):
    the law's, the repulsion's and ``d_near`` for 0..m active masses (eq. 4.4)."""
    turn_reserve = p.a_max_mps2**2 / (2.0 * p.j_max_mps3) + 0.5 * p.a_max_mps2 * dt_s
    v_cruise = math.sqrt(max(p.v_max_mps**2 - turn_reserve**2, (0.5 * p.v_max_mps) ** 2))
    consts = np.array(
        [
            p.m_v,
            p.c_coord,
            p.d_coord,
            p.k_targ,
            p.c_targ,
            p.d_targ,
            p.k_far,
            p.k_near,
            p.alpha,
            p.gamma,
            p.d_break_m,
            p.a_max_mps2,
            p.j_max_mps3,
            p.v_max_mps,
            dt_s,
            max(p.accel_time_constant_s, dt_s),
            v_cruise,
            0.5 * p.j_max_mps3,
            max(0.25, 5.0 * dt_s),
            dt_s**2 / 2.0,
            dt_s**3 / 6.0,
            EPS_DIST_M,
        ]
    )
    d_repel = float(p.d_repel_m)
    repel = np.array(
        [
            1.0 if d_repel > 0.0 else 0.0,
            1.0 if d_repel > 0.0 and (p.k_repel > 0.0 or p.c_repel > 0.0) else 0.0,
            d_repel,
            p.k_repel,
            p.c_repel,
            repulsion_watch_radius_m(p),
            p.a_max_mps2 / p.j_max_mps3,
            REPEL_BRAKE_DECEL_FRACTION * p.a_max_mps2,
            REPEL_STOP_FRACTION * d_repel,
        ]
    )
    d_near = np.array([d_near_m(p.d_targ, n) for n in range(m + 1)])
    for a in (consts, repel, d_near):
        a.setflags(write=False)
    return consts, repel, d_near
