"""Integral-backstepping attitude and position laws (SPEC §3.1-3.2, thesis §3.2).

Each law is a scalar numba kernel for one vehicle, called by the batch
kernels of :mod:`vehicle_sim.control.kernels` in a loop over the vehicle
axis. Gains arrive pre-packed per axis (:func:`attitude_gain_rows`,
:func:`position_gain_rows`), so every vehicle has its own gains.

Attitude (SPEC §3.1, thesis eqs. 3.21-3.31), per axis with gains c1, c2, lam::

    e1   = eta_d - eta                         (yaw error wrapped)
    chi  = integral of e1 dt
    e2   = c1 e1 + eta_d_dot + lam chi - eta_dot
    v    = (1 - c1^2 + lam) e1 + (c1 + c2) e2 - c1 lam chi + eta_d_ddot

``v`` is the desired Euler-angle acceleration. The thesis then writes
``U2 = Ixx (v - a1 theta_dot psi_dot - a_gyro)``, using ``p_dot ~ phi_ddot``
near hover. Here the law uses the **exact** ZYX kinematics instead:
``eta_dot = E^-1 omega`` from the plant's body rates, and the torque from
:func:`~vehicle_sim.control.common.body_torque_one` (``omega_dot = E v +
E_dot eta_dot``, rigid-body and gyroscopic terms of SPEC §2 cancelled with
the plant's sign). The closed-loop error dynamics are then exactly those of
SPEC §3.1 at any attitude, not only near hover. ``eta_d, eta_d_dot,
eta_d_ddot`` are the flat attitude references of SPEC §3.4
(:mod:`vehicle_sim.control.flatness`): roll and pitch and their derivatives in
closed form from the reference's acceleration, jerk and snap, plus the
position loop's feedback part through a second-order command filter; yaw from
the command filter. With ``IB_FLAT_FF`` 0 the whole desired attitude goes
through the filter (SPEC §3.1 allows a filtered differentiator or a command
filter).

Position (SPEC §3.2, thesis eqs. 3.35-3.42), per axis with gains c7..c9,
c10..c12, lambda4..6::

    e7  = x_d - x,   chi4 = integral of e7 dt
    e10 = c7 e7 + x_d_dot + lam4 chi4 - x_dot
    mu  = x_d_ddot + (1 - c7^2 + lam4) e7 + (c7 + c10) e10 - c7 lam4 chi4

``mu`` is the desired acceleration without gravity (the thesis's "-g" in eq.
3.39 is a slip, SPEC §3.2), inverted exactly by
:func:`~vehicle_sim.control.common.invert_thrust_one`.

Anti-windup: the caller says per vehicle whether integrating is allowed
(armed, airborne, mixer not saturated); the position integrators also hold
while a tilt/thrust limit is active; every integrator is clamped so its share
of the command stays within a budget (:data:`INTEGRAL_TORQUE_SHARE` of the
axis's torque authority, :data:`INTEGRAL_ACC_MPS2` of acceleration).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from geoframes.frames import wrap_pi_one
from vehicle_sim.control.common import body_torque_one
from vehicle_sim.control.gains import IBGains

INTEGRAL_TORQUE_SHARE = 0.3
"""Largest share of an axis's torque authority the attitude integrators may command."""
INTEGRAL_ACC_MPS2 = 2.0
"""Largest acceleration the position integrators may command, m/s^2."""

# Columns of a packed IB gain row (one row per axis).
G_C1, G_LAM, G_KE1, G_KE2, G_KCHI, G_CHI_MAX = range(6)
GAIN_COLUMNS = 6


def _rows(loops, chi_max: np.ndarray) -> np.ndarray:
    out = np.empty((3, GAIN_COLUMNS))
    for a, loop in enumerate(loops):
        c1, c2, lam = loop.c1, loop.c2, loop.lam
        out[a, G_C1] = c1
        out[a, G_LAM] = lam
        out[a, G_KE1] = 1.0 - c1 * c1 + lam  # SPEC §3.1, thesis eq. 3.29 / 3.37
        out[a, G_KE2] = c1 + c2
        out[a, G_KCHI] = -c1 * lam
        out[a, G_CHI_MAX] = chi_max[a] / (lam * c2)  # integral share, PID form, is lam c2 chi
    return out


def attitude_gain_rows(gains: IBGains, inertia_kgm2: np.ndarray, torque_max_nm: np.ndarray) -> np.ndarray:
    """(3, 6) packed attitude gains (roll, pitch, yaw) of one vehicle."""
    budget = INTEGRAL_TORQUE_SHARE * np.asarray(torque_max_nm) / np.asarray(inertia_kgm2)
    return _rows((gains.roll, gains.pitch, gains.yaw), budget)


def position_gain_rows(gains: IBGains) -> np.ndarray:
    """(3, 6) packed position gains (x, y, z) of one vehicle."""
    return _rows((gains.x, gains.y, gains.z), np.full(3, INTEGRAL_ACC_MPS2))


@njit(cache=True)
def ib_attitude_one(
    ref: np.ndarray,
    euler: tuple[float, float, float],
    eta_dot: tuple[float, float, float],
    omega: np.ndarray,
    gains: np.ndarray,
    chi: np.ndarray,
    integrate: bool,
    dt: float,
    inertia_jr: np.ndarray,
    jr_wr: float,
) -> tuple[float, float, float]:
    """IB attitude law for one vehicle; returns torques (U2, U3, U4), N m.

    ``ref`` (3, 3) what the loop tracks: per axis (roll, pitch, yaw) the desired angle (rad), its
    rate and its acceleration (:mod:`vehicle_sim.control.flatness`); ``euler`` measured ZYX
    angles, ``eta_dot`` their exact rates, ``omega`` (3,) body rates; ``gains`` (3, 6) from
    :func:`attitude_gain_rows`; ``chi`` (3,) integrators (updated in place); ``inertia_jr`` (4,)
    Ixx, Iyy, Izz, J_r; ``jr_wr`` = J_r W_r.
    """
    v0 = 0.0
    v1 = 0.0
    v2 = 0.0
    for a in range(3):
        e1 = ref[a, 0] - euler[a]  # thesis eq. 3.21
        if a == 2:
            e1 = wrap_pi_one(e1)
        c = chi[a]
        g = gains[a]
        e2 = g[G_C1] * e1 + ref[a, 1] + g[G_LAM] * c - eta_dot[a]  # thesis eqs. 3.22, 3.24
        v = g[G_KE1] * e1 + g[G_KE2] * e2 + g[G_KCHI] * c + ref[a, 2]  # thesis eq. 3.29
        if a == 0:
            v0 = v
        elif a == 1:
            v1 = v
        else:
            v2 = v
        if integrate:
            c += dt * e1
            lim = g[G_CHI_MAX]
            chi[a] = min(lim, max(-lim, c))
    return body_torque_one(
        euler[0],
        euler[1],
        eta_dot[0],
        eta_dot[1],
        eta_dot[2],
        v0,
        v1,
        v2,
        omega[0],
        omega[1],
        omega[2],
        inertia_jr[0],
        inertia_jr[1],
        inertia_jr[2],
        jr_wr,
    )


@njit(cache=True)
def ib_position_one(
    pos: np.ndarray,
    vel: np.ndarray,
    ref_pos: np.ndarray,
    ref_vel: np.ndarray,
    ref_acc: np.ndarray,
    gains: np.ndarray,
    chi: np.ndarray,
) -> tuple[float, float, float]:
    """IB position law for one vehicle: ``mu`` (desired acceleration without gravity), m/s^2.

    ``gains`` (3, 6) from :func:`position_gain_rows`; ``chi`` (3,) integrators,
    read only here: the caller integrates them once it knows whether a limit
    was hit (:func:`vehicle_sim.control.kernels.position_kernel`).
    """
    mu0 = 0.0
    mu1 = 0.0
    mu2 = 0.0
    for a in range(3):
        g = gains[a]
        e7 = ref_pos[a] - pos[a]  # thesis eq. 3.35
        c = chi[a]
        e10 = g[G_C1] * e7 + ref_vel[a] + g[G_LAM] * c - vel[a]  # thesis eq. 3.36
        mu = ref_acc[a] + g[G_KE1] * e7 + g[G_KE2] * e10 + g[G_KCHI] * c  # thesis eqs. 3.37-3.39
        if a == 0:
            mu0 = mu
        elif a == 1:
            mu1 = mu
        else:
            mu2 = mu
    return mu0, mu1, mu2
