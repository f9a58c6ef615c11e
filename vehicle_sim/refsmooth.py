"""The onboard reference smoother, compiled (pure; see ``vehicle_sim.node``, "Reference generation").

One position-controller period (``dt_s``) of a vehicle's reference toward a
setpoint, in local NED. It runs for every vehicle at the position rate
(100 Hz), so at hundreds of vehicles per process it is compiled: the same
arithmetic as the NumPy version it replaces, a few microseconds a call.

Per axis (NaN in the command = not commanded):

* position given: desired velocity ``v_ff + sign(e) min(K |e|, sqrt(a_lim |e|))``
  (stops without overshoot under the acceleration limit), never stepping
  past the target when no velocity feed-forward is given;
* velocity only: the commanded velocity, the position kept within
  ``leash_m`` of the true position;
* acceleration only: position and velocity follow the true state;
* none: zero velocity.

The desired velocity is saturated at the speed limits (horizontal norm;
vertical in [-up, +down], NED z down), and the reference velocity changes by
at most ``acc_lim * dt`` per step (horizontal norm, vertical alone), so the
reference is always flyable. While ``hold_xy`` (on the ground) the horizontal
reference stays at the true position.

:func:`shape_translation` is the other reference generator, a jerk-limited
kinematic shaping of a target trajectory (SPEC §7.2), which a personality
chooses for its external targets (ArduPilot: ArduCopter's GUIDED shaping).

:func:`smooth_flat` is the second stage every reference passes through (SPEC §3.4): a chain of
five integrators (position to snap) that tracks the first stage's position, velocity and
acceleration, so that the reference the controllers fly has continuous, bounded jerk and snap
and position, velocity and acceleration that are exactly the derivatives of one another (the
flat attitude references of :mod:`vehicle_sim.control.flatness` come from its acceleration,
jerk and snap).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from geoframes.frames import wrap_pi_one

SMOOTHER_GAIN_PER_S = 1.5
"""K of the position smoother, 1/s."""
YAW_GAIN_PER_S = 2.0
"""Yaw reference gain, 1/s."""
ACCEL_LIMIT_XY_MPS2 = 3.0
"""Largest horizontal acceleration of the reference, m/s^2 (keeps it flyable for every airframe)."""
ACCEL_LIMIT_Z_MPS2 = 2.0
"""Largest vertical acceleration of the reference, m/s^2."""
VELOCITY_LEASH_M = 2.0
"""Velocity-only axes: the integrated position reference stays within this of the true position."""
TARGET_MOVE_ON_MAX_S = 0.1
"""An external target without its own shaping (PX4) is moved on by its velocity and acceleration
between its samples, for at most this long after it was received, s (SPEC §3.4: five periods of
the ground station's 50 Hz stream; an older target stays where that carried it)."""
FLAT_SMOOTHER_OMEGA_RADPS = 15.0
"""Bandwidth of the jerk/snap stage (:func:`smooth_flat`): its five closed-loop poles sit at
``exp(-omega dt)``, rad/s (docs/gains.md, "The reference's jerk and snap")."""
FLAT_ORDER = 5
"""States of the jerk/snap stage per axis: position, velocity, acceleration, jerk, snap."""


@njit(cache=True, inline="always", _nrt=False)
def _first_stage(
    ref_pos,
    ref_vel,
    cmd_pos,
    cmd_vel,
    cmd_acc,
    actual_pos,
    actual_vel,
    hold_xy,
    h_max_mps,
    plus_z_max_mps,
    minus_z_max_mps,
    acc_xy_mps2,
    acc_z_mps2,
    gain_per_s,
    leash_m,
    dt_s,
    out_pos,
    out_vel,
    out_acc,
    v_des,
):
    """The first stage of one vehicle (module docstring), in any right-handed frame whose z axis is
    the vertical: the vertical speed is clipped to ``[-minus_z_max, +plus_z_max]`` (NED: down, up
    speeds; ENU: up, down). Each vector (3,); ``v_des`` (3,) scratch; nothing allocates."""
    acc_lim = (acc_xy_mps2, acc_xy_mps2, acc_z_mps2)
    for i in range(3):
        pos_given = math.isfinite(cmd_pos[i])
        vel_given = math.isfinite(cmd_vel[i])
        ff_vel = cmd_vel[i] if vel_given else 0.0
        v_des[i] = 0.0
        if pos_given:
            e = cmd_pos[i] - ref_pos[i]
            mag = min(gain_per_s * abs(e), math.sqrt(acc_lim[i] * abs(e)))
            v_des[i] = ff_vel + (mag if e > 0.0 else (-mag if e < 0.0 else 0.0))
        elif vel_given:
            v_des[i] = ff_vel
    if hold_xy:
        v_des[0] = 0.0
        v_des[1] = 0.0
        ref_pos[0] = actual_pos[0]
        ref_pos[1] = actual_pos[1]
        ref_vel[0] = 0.0
        ref_vel[1] = 0.0
    hn = math.hypot(v_des[0], v_des[1])
    if hn > h_max_mps and h_max_mps > 0.0:
        v_des[0] *= h_max_mps / hn
        v_des[1] *= h_max_mps / hn
    v_des[2] = min(max(v_des[2], -minus_z_max_mps), plus_z_max_mps)
    dv0 = v_des[0] - ref_vel[0]
    dv1 = v_des[1] - ref_vel[1]
    dv2 = v_des[2] - ref_vel[2]
    dvn = math.hypot(dv0, dv1)
    if dvn > acc_xy_mps2 * dt_s:
        dv0 *= acc_xy_mps2 * dt_s / dvn
        dv1 *= acc_xy_mps2 * dt_s / dvn
    dv2 = min(max(dv2, -acc_z_mps2 * dt_s), acc_z_mps2 * dt_s)
    dv = (dv0, dv1, dv2)
    for i in range(3):
        vel = ref_vel[i] + dv[i]
        new_pos = ref_pos[i] + vel * dt_s
        pos_given = math.isfinite(cmd_pos[i])
        vel_given = math.isfinite(cmd_vel[i])
        acc_given = math.isfinite(cmd_acc[i])
        out_acc[i] = cmd_acc[i] if acc_given else dv[i] / dt_s
        if pos_given and not vel_given:
            target = cmd_pos[i]
            if (target - ref_pos[i]) * (target - new_pos) < 0.0:  # never step past the target
                new_pos = target
                vel = 0.0
        if not pos_given and vel_given:  # keep the integrated reference on a leash around the true position
            new_pos = min(max(new_pos, actual_pos[i] - leash_m), actual_pos[i] + leash_m)
        if not pos_given and not vel_given and acc_given:
            new_pos = actual_pos[i]
            vel = actual_vel[i]
        out_pos[i] = new_pos
        out_vel[i] = vel


@njit(cache=True)
def smooth_translation(
    ref_pos,
    ref_vel,
    cmd_pos,
    cmd_vel,
    cmd_acc,
    actual_pos,
    actual_vel,
    hold_xy,
    h_max_mps,
    up_max_mps,
    down_max_mps,
    acc_xy_mps2,
    acc_z_mps2,
    gain_per_s,
    leash_m,
    dt_s,
    out_pos,
    out_vel,
    out_acc,
):
    """Write the next first-stage reference position/velocity/acceleration (each (3,) NED) into ``out_*``.

    ``ref_pos``/``ref_vel`` are read only (except their horizontal part is
    set to the true position / zero while ``hold_xy``, as the caller's state).
    The first stage of :func:`smooth_rows` for one vehicle, without the jerk/snap stage and yaw.
    """
    _first_stage(
        ref_pos,
        ref_vel,
        cmd_pos,
        cmd_vel,
        cmd_acc,
        actual_pos,
        actual_vel,
        hold_xy,
        h_max_mps,
        down_max_mps,
        up_max_mps,
        acc_xy_mps2,
        acc_z_mps2,
        gain_per_s,
        leash_m,
        dt_s,
        out_pos,
        out_vel,
        out_acc,
        np.empty(3),
    )


@njit(cache=True)
def sqrt_controller(error: float, gain_per_s: float, second_order_limit: float, dt_s: float) -> float:
    """Rate that closes ``error`` (SPEC §7.2, eq. S1): linear near zero, square-root beyond.

    ``gain * error`` within ``d = limit / gain^2`` of zero, ``sign(e) sqrt(2 limit (|e| - d/2))``
    beyond (the rate from which a constant second derivative ``limit`` brings the error to zero
    exactly; the two branches meet with equal value and slope at ``|e| = d``), and never more than
    ``|error| / dt_s`` (the error is not overshot in one step). Units: the error's, per second.
    """
    mag = abs(error)
    if mag == 0.0:
        return 0.0
    linear_dist = second_order_limit / (gain_per_s * gain_per_s)
    if mag > linear_dist:
        rate = math.sqrt(2.0 * second_order_limit * (mag - 0.5 * linear_dist))
    else:
        rate = gain_per_s * mag
    rate = min(rate, mag / dt_s)
    return rate if error > 0.0 else -rate


@njit(cache=True)
def propagate_target(tgt_pos, tgt_vel, tgt_acc, age_s, timeout_s, out_pos, out_vel, out_acc):
    """The target ``age_s`` after it was received, moved on by its own velocity and acceleration (SPEC §7.2).

    Each (3,) local NED, NaN = not commanded (stays NaN; an axis without velocity or acceleration
    moves on with zero). Past ``timeout_s`` the target's velocity and acceleration are dropped
    (zero) and its position stays where they had carried it by then, as ArduCopter drops a
    GUIDED velocity/acceleration target after ``GUID_TIMEOUT`` (ArduCopter/mode_guided.cpp
    ``ModeGuided::posvelaccel_control_run``). Writes ``out_*``.
    """
    expired = age_s > timeout_s
    h = timeout_s if expired else age_s
    for i in range(3):
        v = tgt_vel[i]
        a = tgt_acc[i]
        v_given = math.isfinite(v)
        a_given = math.isfinite(a)
        vv = v if v_given else 0.0
        aa = a if a_given else 0.0
        out_pos[i] = tgt_pos[i] + (vv + 0.5 * aa * h) * h  # NaN stays NaN
        if v_given:
            out_vel[i] = 0.0 if expired else v + aa * h
        else:
            out_vel[i] = math.nan
        if a_given:
            out_acc[i] = 0.0 if expired else a
        else:
            out_acc[i] = math.nan


@njit(cache=True)
def shape_translation(
    ref_pos,
    ref_vel,
    ref_acc,
    tgt_pos,
    tgt_vel,
    tgt_acc,
    tgt_age_s,
    tgt_timeout_s,
    actual_pos,
    actual_vel,
    hold_xy,
    speed_xy_mps,
    speed_up_mps,
    speed_down_mps,
    accel_xy_mps2,
    accel_z_mps2,
    jerk_xy_mps3,
    jerk_z_mps3,
    leash_m,
    dt_s,
    out_pos,
    out_vel,
    out_acc,
):
    """Advance the shaped reference ``(ref_pos, ref_vel, ref_acc)`` one step toward the target (SPEC §7.2, S1-S5).

    All vectors (3,) local NED (z down), SI units; ``tgt_*`` the target as received, NaN = not
    commanded, ``tgt_age_s`` since it was received (it is moved on by :func:`propagate_target`
    first). The errors are taken at the step's end, from the state moved on by its acceleration
    (``p + v dt + a dt^2 / 2``, ``v + a dt``); then per group -- horizontal (north and east
    together: vector norms), vertical -- with ``k_v = jerk / accel`` and ``k_p = k_v / 2``:

    * position given: ``v_d = v_t + sat_speed(sqrt_controller(p_t - p, k_p, accel / 2))``;
      velocity only: ``v_d = v_t``; neither: ``v_d = 0``;
    * ``a_d = a_t + sat_accel(sqrt_controller(v_d - v, k_v, jerk))`` (``a_t`` 0 if not given):
      the speed and acceleration limits bound the *corrections*, the target's own velocity and
      acceleration pass on top (ArduCopter GUIDED shapes without limiting the total);
    * the new acceleration is ``a_d``, moved from the old one by at most ``jerk * dt_s`` (norm): the
      jerk limit holds for the whole acceleration, feed-forward included;
    * the acceleration changes linearly over the step (a constant jerk) and the state is integrated
      exactly for it: ``v += (a_old + a_new) dt / 2``, ``p += v_old dt + (2 a_old + a_new) dt^2 / 6``,
      so a target within the limits, once joined, comes out as it went in.

    Speeds: horizontal norm ``speed_xy_mps``; vertical correction in ``[-speed_up, +speed_down]``.
    A velocity-only group keeps the integrated position within ``leash_m`` of ``actual_pos``; an
    acceleration-only group follows the true state with the acceleration jerk-limited toward the
    target's. While ``hold_xy`` (on the ground) the horizontal reference is the true position at
    rest. Reads the ``ref_*``, writes ``out_*``.
    """
    tp = np.empty(3)
    tv = np.empty(3)
    ta = np.empty(3)
    propagate_target(tgt_pos, tgt_vel, tgt_acc, tgt_age_s, tgt_timeout_s, tp, tv, ta)
    # The state at the step's end if its acceleration stayed: what the errors are measured from.
    p0 = ref_pos[0] + (ref_vel[0] + 0.5 * ref_acc[0] * dt_s) * dt_s
    p1 = ref_pos[1] + (ref_vel[1] + 0.5 * ref_acc[1] * dt_s) * dt_s
    p2 = ref_pos[2] + (ref_vel[2] + 0.5 * ref_acc[2] * dt_s) * dt_s
    v0 = ref_vel[0] + ref_acc[0] * dt_s
    v1 = ref_vel[1] + ref_acc[1] * dt_s
    v2 = ref_vel[2] + ref_acc[2] * dt_s
    # Horizontal: one 2-D group (ArduPilot uses or ignores north and east together).
    pos_xy = math.isfinite(tp[0]) and math.isfinite(tp[1])
    vel_xy = math.isfinite(tv[0]) and math.isfinite(tv[1])
    acc_xy = math.isfinite(ta[0]) and math.isfinite(ta[1])
    ad0 = ta[0] if acc_xy else 0.0
    ad1 = ta[1] if acc_xy else 0.0
    if pos_xy or vel_xy or not acc_xy:
        vd0 = tv[0] if vel_xy else 0.0
        vd1 = tv[1] if vel_xy else 0.0
        k_v = jerk_xy_mps3 / accel_xy_mps2
        if pos_xy:
            e0 = tp[0] - p0
            e1 = tp[1] - p1
            en = math.hypot(e0, e1)
            if en > 0.0:
                vc = min(sqrt_controller(en, 0.5 * k_v, 0.5 * accel_xy_mps2, dt_s), speed_xy_mps)
                vd0 += vc * e0 / en
                vd1 += vc * e1 / en
        ev0 = vd0 - v0
        ev1 = vd1 - v1
        evn = math.hypot(ev0, ev1)
        if evn > 0.0:
            ac = min(sqrt_controller(evn, k_v, jerk_xy_mps3, dt_s), accel_xy_mps2)
            ad0 += ac * ev0 / evn
            ad1 += ac * ev1 / evn
    da0 = ad0 - ref_acc[0]
    da1 = ad1 - ref_acc[1]
    dan = math.hypot(da0, da1)
    step = jerk_xy_mps3 * dt_s
    if dan > step:
        da0 *= step / dan
        da1 *= step / dan
    out_acc[0] = ref_acc[0] + da0
    out_acc[1] = ref_acc[1] + da1
    # Vertical (NED: down positive; climbing is a negative velocity).
    pos_z = math.isfinite(tp[2])
    vel_z = math.isfinite(tv[2])
    acc_z = math.isfinite(ta[2])
    ad2 = ta[2] if acc_z else 0.0
    if pos_z or vel_z or not acc_z:
        vd2 = tv[2] if vel_z else 0.0
        k_v = jerk_z_mps3 / accel_z_mps2
        if pos_z:
            vc = sqrt_controller(tp[2] - p2, 0.5 * k_v, 0.5 * accel_z_mps2, dt_s)
            vd2 += min(max(vc, -speed_up_mps), speed_down_mps)
        ac = sqrt_controller(vd2 - v2, k_v, jerk_z_mps3, dt_s)
        ad2 += min(max(ac, -accel_z_mps2), accel_z_mps2)
    step = jerk_z_mps3 * dt_s
    out_acc[2] = ref_acc[2] + min(max(ad2 - ref_acc[2], -step), step)
    for i in range(3):
        a_old = ref_acc[i]
        a_new = out_acc[i]
        out_vel[i] = ref_vel[i] + 0.5 * (a_old + a_new) * dt_s
        out_pos[i] = ref_pos[i] + (ref_vel[i] + (2.0 * a_old + a_new) * dt_s / 6.0) * dt_s
    # Groups without a position: a leash, or the true state.
    for i, pos_given, vel_given, acc_given in (
        (0, pos_xy, vel_xy, acc_xy),
        (1, pos_xy, vel_xy, acc_xy),
        (2, pos_z, vel_z, acc_z),
    ):
        if not pos_given and vel_given:  # the integrated reference stays on a leash around the true position
            out_pos[i] = min(max(out_pos[i], actual_pos[i] - leash_m), actual_pos[i] + leash_m)
        elif not pos_given and not vel_given and acc_given:
            out_pos[i] = actual_pos[i]
            out_vel[i] = actual_vel[i]
    if hold_xy:
        for i in range(2):
            out_pos[i] = actual_pos[i]
            out_vel[i] = 0.0
            out_acc[i] = 0.0


def flat_smoother_gains(omega_radps: float, dt_s: float) -> np.ndarray:
    """(5,) state-feedback gains of the jerk/snap stage (SPEC §3.4, docs/gains.md eq. R2).

    The stage is the exact discretisation (step ``dt_s``, crackle held over the step) of the
    chain ``p' = v, v' = a, a' = j, j' = s, s' = c``; the gains put all five closed-loop poles at
    ``z = exp(-omega dt)`` (Ackermann's formula). Cached per ``(omega, dt)``.
    """
    return np.array(_flat_gains(float(omega_radps), float(dt_s)))


@lru_cache(maxsize=64)
def _flat_gains(omega: float, h: float) -> tuple[float, ...]:
    n = FLAT_ORDER
    phi, gam = _flat_transition(h)
    ctrb = np.column_stack([np.linalg.matrix_power(phi, i) @ gam for i in range(n)])
    coeffs = np.poly(np.full(n, math.exp(-omega * h)))
    char = sum(c * np.linalg.matrix_power(phi, n - i) for i, c in enumerate(coeffs))
    k = np.linalg.solve(ctrb.T, np.eye(n)[n - 1]) @ char
    return tuple(float(v) for v in k)


def _flat_transition(h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact one-step transition of the five-integrator chain (eq. R1): ``x+ = Phi x + Gamma c``."""
    n = FLAT_ORDER
    phi = np.array([[h ** (k - i) / math.factorial(k - i) if k >= i else 0.0 for k in range(n)] for i in range(n)])
    gam = np.array([h ** (n - i) / math.factorial(n - i) for i in range(n)])
    return phi, gam


@njit(cache=True)
def smooth_flat(state, tgt_pos, tgt_vel, tgt_acc, pin, gains, dt_s, out):
    """One step of the jerk/snap stage (SPEC §3.4, docs/gains.md eqs. R1-R3) for one vehicle.

    ``state`` (5, 3): rows position, velocity, acceleration, jerk, snap (one column per axis, any
    frame: the stage is the same on every axis), the reference at this step. ``tgt_*`` (3,) the
    first stage's output at this step; ``pin`` (3,) bool: axes whose reference is the target
    itself (a vehicle on the ground, an axis that follows the true state), set to it at rest.
    Writes the reference of this step into ``out`` (5, 3), then advances ``state`` to the next
    step with the crackle ``c = K (x_t - x)``, ``x_t = (p_t, v_t, a_t, 0, 0)``, held over the step
    and integrated exactly: a target whose jerk is zero is reproduced without lag.
    """
    h = dt_s
    h2 = h * h / 2.0
    h3 = h2 * h / 3.0
    h4 = h3 * h / 4.0
    h5 = h4 * h / 5.0
    for i in range(3):
        if pin[i]:
            state[0, i] = tgt_pos[i]
            state[1, i] = tgt_vel[i]
            state[2, i] = tgt_acc[i]
            state[3, i] = 0.0
            state[4, i] = 0.0
        p, v, a, j, s = state[0, i], state[1, i], state[2, i], state[3, i], state[4, i]
        out[0, i] = p
        out[1, i] = v
        out[2, i] = a
        out[3, i] = j
        out[4, i] = s
        c = (
            gains[0] * (tgt_pos[i] - p)
            + gains[1] * (tgt_vel[i] - v)
            + gains[2] * (tgt_acc[i] - a)
            - gains[3] * j
            - gains[4] * s
        )
        state[0, i] = p + v * h + a * h2 + j * h3 + s * h4 + c * h5
        state[1, i] = v + a * h + j * h2 + s * h3 + c * h4
        state[2, i] = a + j * h + s * h2 + c * h3
        state[3, i] = j + s * h + c * h2
        state[4, i] = s + c * h


SCRATCH_ROWS = 10
"""Rows of the (10, 3) float scratch :func:`smooth_rows` takes."""


@njit(cache=True, _nrt=False)  # no reference counting (nothing allocates): ~2x faster per vehicle
def smooth_rows(
    rows,
    cmd_pos,
    cmd_vel,
    cmd_acc,
    cmd_age_s,
    cmd_yaw,
    cmd_yaw_rate,
    limits,
    yaw_rate_max,
    actual_pos,
    actual_vel,
    hold_xy,
    shaped,
    dt_s,
    flat_gains,
    stage_pos,
    stage_vel,
    stage_acc,
    first_out,
    flat,
    yaw,
    yaw_rate,
    out_pos,
    out_vel,
    out_acc,
    out_jerk,
    out_snap,
    scratch,
    pin,
):
    """The reference smoother, both stages and yaw, for the vehicles ``rows`` (one definition: the
    vehicle node calls it with one row, ``formation_mc``'s batch with many).

    Any right-handed frame whose z axis is the vertical (the node: local NED; the batch: ENU); all
    arrays are indexed by vehicle. ``cmd_*`` (n, 3), NaN = axis not commanded; ``cmd_age_s`` (n,)
    the command's age when it is an external target to move on between samples (at most
    ``TARGET_MOVE_ON_MAX_S``, :func:`propagate_target`), NaN when it is not; ``cmd_yaw``,
    ``cmd_yaw_rate`` (n,) NaN = not commanded (yaw first, then the rate, else hold); ``limits``
    (n, 3): horizontal speed, largest speed along +z, along -z (m/s, >= 0); ``yaw_rate_max`` (n,);
    ``actual_*`` (n, 3) the true state; ``hold_xy`` (n,) bool (on the ground); ``shaped`` (n,)
    bool: the caller advanced the first stage itself (a personality's shaping) and wrote its output
    (position, velocity, acceleration) into ``first_out`` (n, 3, 3), which is then the reference
    as it is (jerk from its acceleration's change, no snap: the shaping is jerk-limited already),
    else this kernel advances the first stage (writing it there) and the jerk/snap stage. State,
    updated in place: the first stage ``stage_*`` (n, 3), the jerk/snap stage ``flat`` (n, 5, 3)
    (:func:`smooth_flat`, gains ``flat_gains``), ``yaw``, ``yaw_rate`` (n,). Writes the reference of
    this step (the jerk/snap stage's output) into ``out_*`` (n, 3). ``scratch`` (``SCRATCH_ROWS``,
    3) float and ``pin`` (3,) bool are work arrays.
    """
    moved_pos = scratch[0]
    moved_vel = scratch[1]
    moved_acc = scratch[2]
    v_des = scratch[3]
    acc_in = scratch[4]
    fo = scratch[5:10]
    for r in rows:
        c_pos, c_vel, c_acc = cmd_pos[r], cmd_vel[r], cmd_acc[r]
        for ax in range(3):  # an axis given an acceleration only follows the true state
            pin[ax] = not math.isfinite(c_pos[ax]) and not math.isfinite(c_vel[ax]) and math.isfinite(c_acc[ax])
        if hold_xy[r]:
            pin[0] = True
            pin[1] = True
        nxt = first_out[r]
        if not shaped[r]:
            if math.isfinite(cmd_age_s[r]):
                age = min(max(cmd_age_s[r], 0.0), TARGET_MOVE_ON_MAX_S)
                propagate_target(c_pos, c_vel, c_acc, age, TARGET_MOVE_ON_MAX_S, moved_pos, moved_vel, moved_acc)
                c_pos, c_vel, c_acc = moved_pos, moved_vel, moved_acc
            _first_stage(
                stage_pos[r],
                stage_vel[r],
                c_pos,
                c_vel,
                c_acc,
                actual_pos[r],
                actual_vel[r],
                hold_xy[r],
                limits[r, 0],
                limits[r, 1],
                limits[r, 2],
                ACCEL_LIMIT_XY_MPS2,
                ACCEL_LIMIT_Z_MPS2,
                SMOOTHER_GAIN_PER_S,
                VELOCITY_LEASH_M,
                dt_s,
                nxt[0],
                nxt[1],
                nxt[2],
                v_des,
            )
        if shaped[r]:
            # A personality's shaping is already jerk-limited (SPEC §7.2) and its limits are what the
            # vehicle reports: it is the reference as it is, its jerk the step's constant one, no snap
            # (the jerk/snap stage's state follows it, for a seamless hand-over).
            for ax in range(3):
                fo[0, ax] = nxt[0, ax]
                fo[1, ax] = nxt[1, ax]
                fo[2, ax] = nxt[2, ax]
                fo[3, ax] = (nxt[2, ax] - stage_acc[r, ax]) / dt_s
                fo[4, ax] = 0.0
                for k in range(FLAT_ORDER):
                    flat[r, k, ax] = fo[k, ax]
                stage_pos[r, ax] = nxt[0, ax]
                stage_vel[r, ax] = nxt[1, ax]
                stage_acc[r, ax] = nxt[2, ax]
        else:
            # The jerk/snap stage tracks the first stage's position, velocity and the acceleration it
            # realised over the step (a pinned axis: the first stage's own acceleration).
            for ax in range(3):
                acc_in[ax] = nxt[2, ax] if pin[ax] else (nxt[1, ax] - stage_vel[r, ax]) / dt_s
                stage_pos[r, ax] = nxt[0, ax]
                stage_vel[r, ax] = nxt[1, ax]
                stage_acc[r, ax] = nxt[2, ax]
            smooth_flat(flat[r], nxt[0], nxt[1], acc_in, pin, flat_gains, dt_s, fo)
        for ax in range(3):
            out_pos[r, ax] = fo[0, ax]
            out_vel[r, ax] = fo[1, ax]
            out_acc[r, ax] = fo[2, ax]
            out_jerk[r, ax] = fo[3, ax]
            out_snap[r, ax] = fo[4, ax]
        # Yaw: toward the commanded yaw at YAW_GAIN, never overshooting, or the commanded rate.
        y = yaw[r]
        ym = yaw_rate_max[r]
        if math.isfinite(cmd_yaw[r]):
            e = wrap_pi_one(cmd_yaw[r] - y)
            rate = min(max(YAW_GAIN_PER_S * e, -ym), ym)
            if abs(rate * dt_s) > abs(e):
                rate = e / dt_s
        elif math.isfinite(cmd_yaw_rate[r]):
            rate = min(max(cmd_yaw_rate[r], -ym), ym)
        else:
            rate = 0.0
        yaw[r] = wrap_pi_one(y + rate * dt_s)
        yaw_rate[r] = rate


def ensure_compiled() -> None:
    """Compile (or load from numba's cache) :func:`smooth_translation`, :func:`shape_translation`,
    :func:`propagate_target`, :func:`smooth_flat` and :func:`smooth_rows` now.

    They first run on a vehicle's first armed tick (the propagation on its first report of a
    target); compiling them there stalls the simulator for a second or two (a fresh checkout has
    no cache), long enough for a ground station's take-off command to time out. Vehicle nodes call
    this when they are built, before the loop starts.
    """
    z = np.zeros(3)
    smooth_translation(
        z.copy(),
        z.copy(),
        z,
        z,
        z,
        z,
        z,
        False,
        1.0,
        1.0,
        1.0,
        1.0,
        1.0,
        1.0,
        1.0,
        0.01,
        np.empty(3),
        np.empty(3),
        np.empty(3),
    )
    shape_translation(
        z.copy(),
        z.copy(),
        z.copy(),
        z,
        z,
        z,
        0.0,
        1.0,
        z,
        z,
        False,
        1.0,
        1.0,
        1.0,
        1.0,
        1.0,
        1.0,
        1.0,
        1.0,
        0.01,
        np.empty(3),
        np.empty(3),
        np.empty(3),
    )
    propagate_target(z, z, z, 0.0, 1.0, np.empty(3), np.empty(3), np.empty(3))
    smooth_flat(
        np.zeros((FLAT_ORDER, 3)),
        z,
        z,
        z,
        np.zeros(3, dtype=np.bool_),
        np.zeros(FLAT_ORDER),
        0.01,
        np.empty((FLAT_ORDER, 3)),
    )
    r3 = np.zeros((1, 3))
    r1 = np.zeros(1)
    b1 = np.zeros(1, dtype=np.bool_)
    smooth_rows(
        np.zeros(1, dtype=np.int64),
        r3,
        r3,
        r3,
        r1,
        r1,
        r1,
        np.ones((1, 3)),
        r1,
        r3,
        r3,
        b1,
        b1,
        0.01,
        np.zeros(FLAT_ORDER),
        r3.copy(),
        r3.copy(),
        r3.copy(),
        np.zeros((1, 3, 3)),
        np.zeros((1, FLAT_ORDER, 3)),
        r1.copy(),
        r1.copy(),
        r3.copy(),
        r3.copy(),
        r3.copy(),
        r3.copy(),
        r3.copy(),
        np.zeros((SCRATCH_ROWS, 3)),
        np.zeros(3, dtype=np.bool_),
    )
