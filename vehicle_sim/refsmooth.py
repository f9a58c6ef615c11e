"""The onboard reference smoother's translational step, compiled (pure; see ``vehicle_sim.node``, "Reference generation").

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
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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
    """Write the next reference position/velocity/acceleration (each (3,) NED) into ``out_*``.

    ``ref_pos``/``ref_vel`` are read only (except their horizontal part is
    set to the true position / zero while ``hold_xy``, as the caller's state).
    """
    acc_lim = (acc_xy_mps2, acc_xy_mps2, acc_z_mps2)
    v_des = np.zeros(3)
    for i in range(3):
        pos_given = math.isfinite(cmd_pos[i])
        vel_given = math.isfinite(cmd_vel[i])
        ff_vel = cmd_vel[i] if vel_given else 0.0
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
    v_des[2] = min(max(v_des[2], -up_max_mps), down_max_mps)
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


def ensure_compiled() -> None:
    """Compile (or load from numba's cache) :func:`smooth_translation`, :func:`shape_translation` and
    :func:`propagate_target` now.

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
