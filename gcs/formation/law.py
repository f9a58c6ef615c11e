"""The virtual-structure law (SPEC §5), compiled, stepped for many formations at once.

A Monte-Carlo batch flies ``S`` independent copies of one mission (one per
seed), each with its own ``m`` virtual masses; the ground station flies one.
:func:`grouped_step` advances arrays with a leading formation axis
``(S, m, ...)`` in one compiled call (:func:`_step_kernel`, ~40 us for one
5-vehicle formation): the SPEC §5 spring law (thesis eqs. 4.1-4.5) with the
optional short-range repulsion and its closing-speed brake (not in the
thesis), limiter with the repulsion's priority and speed governor, jerk clip,
speed safety filter and constant-jerk integration. It restates
:func:`gcs.formation.coordinator.coordinator_step` operation by operation
(sums in its order) so the results are the same to the last bit;
``tests/gcs/formation/test_law.py`` checks every formation's step against it.

Every formation has all its masses active; neighbours and close pairs are
found by brute force at any size (the NumPy step switches to a k-d tree above
48 masses; only exact distance ties could differ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from gcs.formation.params import (
    REPEL_BRAKE_DECEL_FRACTION,
    REPEL_STOP_FRACTION,
    CoordinatorParams,
    NeighbourRule,
    TargetDamper,
    d_near_m,
    repulsion_watch_radius_m,
)

#: Distances below this are treated as coincident points (unit vector undefined), m.
EPS_DIST_M = 1e-9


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


def grouped_step(state: GroupedState, p: CoordinatorParams, dt_s: float, target_xy_m,
                 frozen: np.ndarray | None = None) -> tuple[GroupedState, np.ndarray]:
    """Advance every formation by ``dt_s`` as :func:`gcs.formation.coordinator.coordinator_step` would alone.

    ``frozen`` (S,) bool: formations that keep their state (separation guard
    holding, or no longer flying). Returns the new state and the (S, m, 2)
    bonded neighbours (indices within each formation, -1 none) the law used.
    """
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s: must be a finite number > 0, got {dt_s!r}")
    return compiled_step(state, p, dt_s, target_xy_m, frozen)


# ---------------------------------------------------------------------------
# Compiled path: the same step formation by formation in one numba call.

@njit(cache=True)
def _clip2(x, y, limit):
    norm = math.hypot(x, y)
    if norm > limit:
        scale = limit / (norm if norm > 0 else 1.0)
        return x * scale, y * scale
    return x, y


@njit(cache=True)
def _speed_safe1(vx, vy, ax, ay, v_max, j_brake, dt):
    a_norm = math.hypot(ax, ay)
    f = a_norm / (2.0 * j_brake) + 0.5 * dt
    sx, sy = vx + ax * f, vy + ay * f
    lim = v_max * (1.0 + 1e-12)
    return math.hypot(vx, vy) <= lim and math.hypot(sx, sy) <= lim


@njit(cache=True)
def _two_smallest(d):
    """Indices of the two smallest values of ``d`` as ``argsort(d, kind="stable")[:2]`` gives them
    (NaN sorts last; the second is -1 for a single value)."""
    b0 = -1
    b1 = -1
    for j in range(d.shape[0]):
        v = d[j]
        if b0 < 0 or v < d[b0] or (d[b0] != d[b0] and v == v):
            b1 = b0
            b0 = j
        elif b1 < 0 or v < d[b1] or (d[b1] != d[b1] and v == v):
            b1 = j
    return b0, b1


@njit(cache=True)
def _step_kernel(pos, vel, acc, frozen, tx, ty, nearest, full_damper, c, rc):
    """Every formation's coordinator step in place (see :func:`grouped_step`); ``c`` the packed constants.

    Mirrors gcs.formation.coordinator.coordinator_step operation by operation (so the results agree to the
    last bit in practice): spring law, limiter and governor, jerk clip, speed safety filter, exact
    constant-jerk integration. Returns the (S, m, 2) neighbour indices.
    """
    (m_v, c_coord, d_coord, k_targ, c_targ, d_targ, k_far, k_near, alpha, gamma, d_break, a_max, j_max,
     v_max, dt, tau, d_near, v_cruise, j_gov, tau_v, dt2_2, dt3_6, eps) = (
        c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9], c[10], c[11], c[12], c[13], c[14],
        c[15], c[16], c[17], c[18], c[19], c[20], c[21], c[22])
    # Repulsion (gcs.formation.coordinator.repulsion_force): on, forces on, d_repel, k, c, watch radius,
    # a_max / j_max, braking deceleration, stop distance.
    use_repel, repel_force_on = rc[0] > 0.0, rc[1] > 0.0
    d_repel, k_repel, c_repel, d_watch, a_over_j, a_brake, stop_d = rc[2], rc[3], rc[4], rc[5], rc[6], rc[7], rc[8]
    S, m = pos.shape[0], pos.shape[1]
    frep = np.zeros((m, 2))
    fpair = np.empty(2)
    nbrs = np.full((S, m, 2), -1, np.int64)
    d2 = np.empty(m)
    ang = np.empty(m)
    jerk = np.empty((m, 2))
    for s in range(S):
        if frozen[s]:
            continue
        # Neighbours (gcs.formation.coordinator.nearest_neighbours / angular_neighbours, all active).
        if m >= 2:
            if nearest:
                for i in range(m):
                    for j in range(m):
                        dx = pos[s, j, 0] - pos[s, i, 0]
                        dy = pos[s, j, 1] - pos[s, i, 1]
                        d2[j] = dx * dx + dy * dy if j != i else np.inf
                    # The first two of a stable sort (ties: lower index first), without sorting.
                    b0, b1 = _two_smallest(d2)
                    nbrs[s, i, 0] = b0
                    if m >= 3:
                        nbrs[s, i, 1] = b1
            else:
                for i in range(m):
                    ang[i] = math.atan2(pos[s, i, 1] - ty, pos[s, i, 0] - tx)
                order = np.argsort(ang, kind="mergesort")
                if m == 2:
                    nbrs[s, order[0], 0] = order[1]
                    nbrs[s, order[1], 0] = order[0]
                else:
                    for k in range(m):
                        nbrs[s, order[k], 0] = order[(k - 1) % m]
                        nbrs[s, order[k], 1] = order[(k + 1) % m]
        frep[:, :] = 0.0
        if use_repel and repel_force_on:
            # Pairs (i < j) within the watch radius, in gcs's order; summed as its np.add.at does:
            # every pair's i first, then every pair's j.
            for pass_j in range(2):
                for i in range(m):
                    for j in range(i + 1, m):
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
                        fpair[0], fpair[1] = -mag * nx, -mag * ny
                        if pass_j == 0:
                            frep[i, 0] += fpair[0]
                            frep[i, 1] += fpair[1]
                        else:
                            frep[j, 0] += -fpair[0]
                            frep[j, 1] += -fpair[1]
        for i in range(m):
            px, py = pos[s, i, 0], pos[s, i, 1]
            vx, vy = vel[s, i, 0], vel[s, i, 1]
            # Target geometry; SPEC §5, thesis eq. 4.5 stage sigmoid (scipy's expit).
            to_x, to_y = tx - px, ty - py
            d_t = math.hypot(to_x, to_y)
            if d_t > eps:
                ntx, nty = to_x / d_t, to_y / d_t
            else:
                ntx, nty = 1.0, 0.0
            sg = 1.0 / (1.0 + math.exp(-(-alpha * (d_break - d_t + gamma))))
            k_c = k_near + (k_far - k_near) * sg
            d_c = d_near + (d_coord - d_near) * sg
            # F_targ (SPEC §5).
            ftm = k_targ * (d_t - d_targ)
            ftx, fty = ftm * ntx, ftm * nty
            if full_damper:
                ftx -= c_targ * vx
                fty -= c_targ * vy
            else:
                rv = c_targ * (vx * ntx + vy * nty)
                ftx -= rv * ntx
                fty -= rv * nty
            # F_coord (SPEC §5, thesis eq. 4.1), two bonded neighbours.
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
            # Limiter and governor (gcs.formation.coordinator._limit_acceleration).
            fcx += frep[i, 0]
            fcy += frep[i, 1]
            if use_repel:  # repulsion first, the rest of the law in the room it leaves (_prioritised_sum)
                f0, f1 = _clip2(frep[i, 0] / m_v, frep[i, 1] / m_v, a_max)
                g0 = fcx / m_v - frep[i, 0] / m_v + ftx / m_v
                g1 = fcy / m_v - frep[i, 1] / m_v + fty / m_v
                acx, acy = f0 + g0, f1 + g1
                if math.hypot(acx, acy) > a_max:
                    fg = f0 * g0 + f1 * g1
                    gg = g0 * g0 + g1 * g1
                    ff = f0 * f0 + f1 * f1
                    disc = max(fg * fg - gg * (ff - a_max * a_max), 0.0)
                    lam = min(max((-fg + math.sqrt(disc)) / (gg if gg > 0 else 1.0), 0.0), 1.0)
                    acx, acy = f0 + lam * g0, f1 + lam * g1
            else:
                acx, acy = _clip2(fcx / m_v + ftx / m_v, fcy / m_v + fty / m_v, a_max)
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
            # Tracking jerk, clipped, then the speed safety filter (gcs.formation.coordinator._speed_safety_filter).
            ax, ay = acc[s, i, 0], acc[s, i, 1]
            jx, jy = _clip2((cmx - ax) / tau, (cmy - ay) / tau, j_max)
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
                    if _speed_safe1(vx + ax * dt + jmx * dt2_2, vy + ay * dt + jmy * dt2_2,
                                    ax + jmx * dt, ay + jmy * dt, v_max, j_max, dt):
                        lo = mid
                    else:
                        hi = mid
                jx, jy = jbx + lo * (jx - jbx), jby + lo * (jy - jby)
            jerk[i, 0], jerk[i, 1] = jx, jy
        for i in range(m):  # exact constant-jerk integration over the step
            for k in range(2):
                x, v, a, j = pos[s, i, k], vel[s, i, k], acc[s, i, k], jerk[i, k]
                pos[s, i, k] = x + v * dt + a * dt2_2 + j * dt3_6
                vel[s, i, k] = v + a * dt + j * dt2_2
                acc[s, i, k] = a + j * dt
    return nbrs


def compiled_step(state: GroupedState, p: CoordinatorParams, dt_s: float, target_xy_m,
                  frozen: np.ndarray | None = None) -> tuple[GroupedState, np.ndarray]:
    """:func:`grouped_step` in one compiled call; returns the new state and the (S, m, 2)
    neighbours. Same results as gcs's step per formation (tests)."""
    S, m, _ = state.pos_xy_m.shape
    consts, repel = _constants(p, dt_s, m)
    new = GroupedState(state.pos_xy_m.copy(), state.vel_xy_mps.copy(), state.acc_xy_mps2.copy())
    target = np.asarray(target_xy_m, float).reshape(2)
    fz = np.zeros(S, np.bool_) if frozen is None else np.asarray(frozen, np.bool_)
    nbrs = _step_kernel(new.pos_xy_m, new.vel_xy_mps, new.acc_xy_mps2, fz, float(target[0]), float(target[1]),
                        p.neighbour_rule is NeighbourRule.NEAREST, p.damper is TargetDamper.FULL, consts, repel)
    return new, nbrs


def grouped_rollout(state: GroupedState, p: CoordinatorParams, dt_s: float, target_xy_m, steps: int,
                    frozen: np.ndarray | None = None) -> np.ndarray:
    """Positions along ``steps`` successive :func:`grouped_step` calls, in one compiled call.

    Returns ``(steps + 1, S, m, 2)``: the positions of ``state`` (not modified)
    and after each step, the same numbers as calling :func:`grouped_step`
    ``steps`` times with the same ``frozen`` (frozen formations stay put).
    """
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s: must be a finite number > 0, got {dt_s!r}")
    S, m, _ = state.pos_xy_m.shape
    consts, repel = _constants(p, dt_s, m)
    target = np.asarray(target_xy_m, float).reshape(2)
    fz = np.zeros(S, np.bool_) if frozen is None else np.asarray(frozen, np.bool_)
    path = np.empty((int(steps) + 1, S, m, 2))
    _rollout_kernel(state.pos_xy_m.copy(), state.vel_xy_mps.copy(), state.acc_xy_mps2.copy(), fz,
                    float(target[0]), float(target[1]), p.neighbour_rule is NeighbourRule.NEAREST,
                    p.damper is TargetDamper.FULL, consts, repel, path)
    return path


@njit(cache=True)
def _rollout_kernel(pos, vel, acc, frozen, tx, ty, nearest, full_damper, c, rc, path):
    path[0] = pos
    for k in range(1, path.shape[0]):
        _step_kernel(pos, vel, acc, frozen, tx, ty, nearest, full_damper, c, rc)
        path[k] = pos


_CONSTANTS: dict[tuple[int, float, int], tuple] = {}


def _constants(p: CoordinatorParams, dt_s: float, m: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_kernel_constants`, cached by the parameters' identity (hashing them costs more)."""
    key = (id(p), float(dt_s), m)
    hit = _CONSTANTS.get(key)
    if hit is None or hit[0] is not p:
        if len(_CONSTANTS) >= 64:
            _CONSTANTS.clear()
        hit = _CONSTANTS[key] = (p, *_kernel_constants(p, float(dt_s), m))
    return hit[1], hit[2]


def _kernel_constants(p: CoordinatorParams, dt_s: float, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The packed constants of :func:`_step_kernel` for ``p``, ``dt_s`` and ``m`` masses (read-only arrays)."""
    turn_reserve = p.a_max_mps2**2 / (2.0 * p.j_max_mps3) + 0.5 * p.a_max_mps2 * dt_s
    v_cruise = math.sqrt(max(p.v_max_mps**2 - turn_reserve**2, (0.5 * p.v_max_mps) ** 2))
    consts = np.array([
        p.m_v, p.c_coord, p.d_coord, p.k_targ, p.c_targ, p.d_targ, p.k_far, p.k_near, p.alpha, p.gamma,
        p.d_break_m, p.a_max_mps2, p.j_max_mps3, p.v_max_mps, dt_s, max(p.accel_time_constant_s, dt_s),
        d_near_m(p.d_targ, m), v_cruise, 0.5 * p.j_max_mps3, max(0.25, 5.0 * dt_s), dt_s**2 / 2.0,
        dt_s**3 / 6.0, EPS_DIST_M])
    d_repel = float(p.d_repel_m)
    repel = np.array([
        1.0 if d_repel > 0.0 else 0.0, 1.0 if d_repel > 0.0 and (p.k_repel > 0.0 or p.c_repel > 0.0) else 0.0,
        d_repel, p.k_repel, p.c_repel, repulsion_watch_radius_m(p), p.a_max_mps2 / p.j_max_mps3,
        REPEL_BRAKE_DECEL_FRACTION * p.a_max_mps2, REPEL_STOP_FRACTION * d_repel])
    consts.setflags(write=False)
    repel.setflags(write=False)
    return consts, repel


__all__ = ["EPS_DIST_M", "GroupedState", "compiled_step", "grouped_rollout", "grouped_step"]
