"""Cascaded PID baseline (SPEC §3.3): the thesis's comparison controller.

Position PID -> desired acceleration -> the same exact inversion as IB
(:func:`~vehicle_sim.control.common.invert_thrust_one`, same tilt and thrust
limits) -> attitude PID -> torques. Scalar numba kernels per vehicle, called
by :mod:`vehicle_sim.control.kernels`, with per-vehicle gains.

What makes it a PID and not IB (SPEC §3.1: "dropping them degrades IB to
PID"):

* the attitude loop acts on the raw desired angles with the derivative on
  the measured Euler rates: no ``eta_d_dot`` / ``eta_d_ddot`` feed-forward,
  no cancellation of the rigid-body and gyroscopic coupling (``PID_FLAT_FF``
  1 gives it IB's flat references and their feed-forward, SPEC §3.4, so the
  two then differ only in the cancellation and the law's structure);
* its default gains are not detuned: they give the same nominal closed-loop
  poles as IB's pole placement
  (:func:`~vehicle_sim.control.gains.pid_gains_from_ib`), so a comparison
  isolates what IB's structure adds.

The position PID uses the reference velocity (derivative of the error) and
acceleration feed-forward, as any reasonable autopilot does: with the default
gains it is algebraically the IB position law, so the two controllers differ
only in the attitude loop. A fair baseline, not a handicapped one.

Attitude, per axis::

    U = I (kp e + ki integral(e) - kd eta_dot),   e = eta_d - eta (yaw wrapped)

or, with ``PID_FLAT_FF``, ``U = I (kp e + ki integral(e) + kd e_dot + eta_d_ddot)`` against
the flat references.

Position, per axis::

    mu = x_d_ddot + kp e + ki integral(e) + kd (x_d_dot - x_dot),   e = x_d - x

Anti-windup as for IB: integrators hold where the caller forbids it
(saturated mixer, on the ground, disarmed) and, for position, while a tilt or
thrust limit is active; both are clamped.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from geoframes.frames import wrap_pi_one
from vehicle_sim.control.gains import PIDGains
from vehicle_sim.control.ib import INTEGRAL_ACC_MPS2, INTEGRAL_TORQUE_SHARE

# Columns of a packed PID gain row (one row per axis).
P_KP, P_KI, P_KD, P_CHI_MAX = range(4)
GAIN_COLUMNS = 4


def _rows(loops, budget: np.ndarray) -> np.ndarray:
    out = np.empty((3, GAIN_COLUMNS))
    for a, loop in enumerate(loops):
        out[a, P_KP] = loop.kp
        out[a, P_KI] = loop.ki
        out[a, P_KD] = loop.kd
        out[a, P_CHI_MAX] = budget[a] / loop.ki if loop.ki > 0.0 else 0.0
    return out


def attitude_gain_rows(gains: PIDGains, inertia_kgm2: np.ndarray, torque_max_nm: np.ndarray) -> np.ndarray:
    """(3, 4) packed attitude gains (roll, pitch, yaw) of one vehicle."""
    budget = INTEGRAL_TORQUE_SHARE * np.asarray(torque_max_nm) / np.asarray(inertia_kgm2)
    return _rows((gains.roll, gains.pitch, gains.yaw), budget)


def position_gain_rows(gains: PIDGains) -> np.ndarray:
    """(3, 4) packed position gains (x, y, z) of one vehicle."""
    return _rows((gains.x, gains.y, gains.z), np.full(3, INTEGRAL_ACC_MPS2))


@njit(cache=True)
def pid_attitude_one(
    setpoint: np.ndarray,
    ref: np.ndarray,
    use_ref: bool,
    euler: tuple[float, float, float],
    eta_dot: tuple[float, float, float],
    gains: np.ndarray,
    chi: np.ndarray,
    integrate: bool,
    dt: float,
    inertia_jr: np.ndarray,
) -> tuple[float, float, float]:
    """Attitude PID for one vehicle; returns torques (U2, U3, U4), N m (``chi`` updated in place).

    ``setpoint`` (3,) the raw desired roll, pitch, yaw (rad). With ``use_ref`` (``PID_FLAT_FF``)
    the loop tracks ``ref`` (3, 3) instead, the flat references of SPEC §3.4 (angle, rate,
    acceleration per axis): ``U = I (kp e + ki integral(e) + kd e_dot + eta_d_ddot)``.
    """
    t0 = 0.0
    t1 = 0.0
    t2 = 0.0
    for a in range(3):
        if use_ref:
            e = ref[a, 0] - euler[a]
        else:
            e = setpoint[a] - euler[a]
        if a == 2:
            e = wrap_pi_one(e)
        g = gains[a]
        c = chi[a]
        if use_ref:
            t = inertia_jr[a] * (g[P_KP] * e + g[P_KI] * c + g[P_KD] * (ref[a, 1] - eta_dot[a]) + ref[a, 2])
        else:
            t = inertia_jr[a] * (g[P_KP] * e + g[P_KI] * c - g[P_KD] * eta_dot[a])
        if a == 0:
            t0 = t
        elif a == 1:
            t1 = t
        else:
            t2 = t
        if integrate:
            c += dt * e
            lim = g[P_CHI_MAX]
            chi[a] = min(lim, max(-lim, c))
    return t0, t1, t2


@njit(cache=True)
def pid_position_one(
    pos: np.ndarray,
    vel: np.ndarray,
    ref_pos: np.ndarray,
    ref_vel: np.ndarray,
    ref_acc: np.ndarray,
    gains: np.ndarray,
    chi: np.ndarray,
) -> tuple[float, float, float]:
    """Position PID for one vehicle: ``mu`` (desired acceleration without gravity), m/s^2."""
    mu0 = 0.0
    mu1 = 0.0
    mu2 = 0.0
    for a in range(3):
        g = gains[a]
        mu = ref_acc[a] + g[P_KP] * (ref_pos[a] - pos[a]) + g[P_KI] * chi[a] + g[P_KD] * (ref_vel[a] - vel[a])
        if a == 0:
            mu0 = mu
        elif a == 1:
            mu1 = mu
        else:
            mu2 = mu
    return mu0, mu1, mu2
