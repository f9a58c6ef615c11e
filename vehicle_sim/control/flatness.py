"""Flat-output attitude references (SPEC §3.4, docs/gains.md "Flatness-based attitude references").

A quadrotor is differentially flat in position and yaw: the reference's acceleration ``a``, jerk
``j`` and snap ``s`` (world ENU, without gravity) and its yaw ``psi`` with its rates give the
thrust direction, the desired roll and pitch and their first and second derivatives in closed
form. :func:`flat_attitude_one` computes them; :func:`attitude_reference_one` assembles, per
attitude step, what the attitude loop tracks:

* roll and pitch: the flat part of the reference at the attitude step's own time plus the
  position loop's feedback part (its raw desired angle minus the flat part of the same
  reference at the position step), the feedback part alone through the command filter;
* yaw: the yaw reference through the command filter (as before: its rates come from there);
* the collective thrust: the reference's flat thrust at the attitude step plus the position
  loop's feedback part, held.

The reference within a position period is the reference's own Taylor expansion from the
position step, ``a(tau) = a + j tau + s tau^2 / 2``, ``j(tau) = j + s tau``, ``s(tau) = s``
(exact for the smoother's output to the crackle term). All functions are scalar numba kernels
for one vehicle.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from geoframes.frames import wrap_pi_one
from vehicle_sim.control.common import filter_step_one

THRUST_Z_MIN_MPS2 = 0.1
"""Least vertical specific thrust the flat inversion divides by, m/s^2 (a reference falling at
nearly g has no defined attitude; the controllers' thrust limit keeps them far above it)."""


@njit(cache=True)
def flat_attitude_one(ax, ay, az, jx, jy, jz, sx, sy, sz, psi, psi_d, psi_dd, g):
    """Roll, pitch and their derivatives of the flat output (SPEC §3.4, docs/gains.md eqs. F1-F7).

    ``a, j, s``: the reference's acceleration without gravity, jerk and snap, world ENU (m/s^2,
    m/s^3, m/s^4); ``psi, psi_d, psi_dd`` the yaw (ENU, rad) and its first and second derivatives;
    ``g`` gravity (m/s^2). Returns ``(phi, phi_dot, phi_ddot, theta, theta_dot, theta_ddot, f)``
    (rad, rad/s, rad/s^2; ``f = |a + g e3|``, the specific thrust, m/s^2) for
    ``R = Rz(psi) Ry(theta) Rx(phi)`` whose body z axis is along ``a + g e3`` (SPEC §1, §3.2:
    the same angles as the exact inversion of thesis eqs. 3.40-3.42 without limits).
    """
    tx, ty, tz = ax, ay, max(az + g, THRUST_Z_MIN_MPS2)
    c, s_ = math.cos(psi), math.sin(psi)
    # F1: the thrust vector and its derivatives in the heading frame (u forward, w = -left, z up).
    u = tx * c + ty * s_
    w = tx * s_ - ty * c
    ju = jx * c + jy * s_
    jw = jx * s_ - jy * c
    su = sx * c + sy * s_
    sw = sx * s_ - sy * c
    # F2: d/dt q_u = q'_u - psi' q_w, d/dt q_w = q'_w + psi' q_u.
    ud = ju - psi_d * w
    wd = jw + psi_d * u
    zd = jz
    udd = su - 2.0 * psi_d * jw - psi_dd * w - psi_d * psi_d * u
    wdd = sw + 2.0 * psi_d * ju + psi_dd * u - psi_d * psi_d * w
    zdd = sz
    # F3-F4: theta = atan2(u, z).
    rho2 = u * u + tz * tz
    num = tz * ud - u * zd
    theta = math.atan2(u, tz)
    theta_d = num / rho2
    theta_dd = (tz * udd - u * zdd) / rho2 - 2.0 * num * (u * ud + tz * zd) / (rho2 * rho2)
    # F5-F7: phi = atan2(w, rho), rho = sqrt(u^2 + z^2).
    rho = math.sqrt(rho2)
    rho_d = (u * ud + tz * zd) / rho
    rho_dd = (ud * ud + u * udd + zd * zd + tz * zdd - rho_d * rho_d) / rho
    f2 = w * w + rho2
    m = rho * wd - w * rho_d
    phi = math.atan2(w, rho)
    phi_d = m / f2
    phi_dd = (rho * wdd - w * rho_dd) / f2 - 2.0 * m * (w * wd + rho * rho_d) / (f2 * f2)
    return phi, phi_d, phi_dd, theta, theta_d, theta_dd, math.sqrt(f2)


@njit(cache=True)
def flat_tilt_one(ax, ay, az, psi, g):
    """Roll, pitch (rad) and specific thrust (m/s^2) of the flat output alone (:func:`flat_attitude_one`
    without derivatives): the flat part of the position loop's desired attitude at a position step."""
    tx, ty, tz = ax, ay, max(az + g, THRUST_Z_MIN_MPS2)
    c, s_ = math.cos(psi), math.sin(psi)
    u = tx * c + ty * s_
    w = tx * s_ - ty * c
    rho = math.sqrt(u * u + tz * tz)
    return math.atan2(w, rho), math.atan2(u, tz), math.sqrt(w * w + rho * rho)


@njit(cache=True)
def attitude_reference_one(setpoint, fb, fcoef, filt, acc, jerk, snap, tau, g, mass, out):
    """What the attitude loop tracks at one attitude step, flat mode (module docstring); returns the thrust, N.

    ``setpoint`` (3,) the position loop's raw desired roll, pitch, yaw (rad), ``fb`` (3,) its
    feedback part (roll, pitch rad, thrust N: raw minus flat part at the position step);
    ``fcoef`` (8,) command-filter coefficients, ``filt`` (3, 3) its state (rows roll, pitch:
    the filtered feedback part; yaw: the filtered yaw; updated in place); ``acc, jerk, snap``
    (3,) the reference at the position step, ``tau`` s since it; ``out`` (3, 3) written with
    value, rate and acceleration per axis (roll, pitch, yaw).
    """
    u = setpoint[2]
    u = filt[2, 0] + wrap_pi_one(u - filt[2, 0])  # unwrap next to the filter state
    y1, y2, y2d = filter_step_one(fcoef, filt[2, 0], filt[2, 1], u)
    y1 = wrap_pi_one(y1)
    filt[2, 0] = y1
    filt[2, 1] = y2
    filt[2, 2] = y2d
    h = 0.5 * tau * tau
    phi, phi_d, phi_dd, theta, theta_d, theta_dd, f = flat_attitude_one(
        acc[0] + jerk[0] * tau + snap[0] * h,
        acc[1] + jerk[1] * tau + snap[1] * h,
        acc[2] + jerk[2] * tau + snap[2] * h,
        jerk[0] + snap[0] * tau,
        jerk[1] + snap[1] * tau,
        jerk[2] + snap[2] * tau,
        snap[0],
        snap[1],
        snap[2],
        y1,
        y2,
        y2d,
        g,
    )
    for a in range(2):
        x1, x2, x2d = filter_step_one(fcoef, filt[a, 0], filt[a, 1], fb[a])
        filt[a, 0] = x1
        filt[a, 1] = x2
        filt[a, 2] = x2d
    out[0, 0] = phi + filt[0, 0]
    out[0, 1] = phi_d + filt[0, 1]
    out[0, 2] = phi_dd + filt[0, 2]
    out[1, 0] = theta + filt[1, 0]
    out[1, 1] = theta_d + filt[1, 1]
    out[1, 2] = theta_dd + filt[1, 2]
    out[2, 0] = y1
    out[2, 1] = y2
    out[2, 2] = y2d
    return mass * f + fb[2]


@njit(cache=True)
def filtered_reference_one(setpoint, fcoef, filt, out):
    """What the attitude loop tracks without the flat feed-forward: the whole desired attitude
    through the command filter (SPEC §3.1); ``out`` (3, 3) value, rate, acceleration per axis."""
    for a in range(3):
        u = setpoint[a]
        if a == 2:
            u = filt[2, 0] + wrap_pi_one(u - filt[2, 0])  # unwrap next to the filter state
        x1, x2, x2d = filter_step_one(fcoef, filt[a, 0], filt[a, 1], u)
        if a == 2:
            x1 = wrap_pi_one(x1)
        filt[a, 0] = x1
        filt[a, 1] = x2
        filt[a, 2] = x2d
        out[a, 0] = x1
        out[a, 1] = x2
        out[a, 2] = x2d


def flat_attitude(
    acc_enu_mps2: np.ndarray,
    jerk_enu_mps3: np.ndarray,
    snap_enu_mps4: np.ndarray,
    yaw_rad: np.ndarray,
    yaw_rate_radps: np.ndarray,
    yaw_acc_radps2: np.ndarray,
    gravity_mps2: float,
) -> np.ndarray:
    """Batch form of :func:`flat_attitude_one`: (n, 3) vectors and (n,) yaw in, (n, 7) out
    (phi, phi_dot, phi_ddot, theta, theta_dot, theta_ddot, specific thrust)."""
    a = np.asarray(acc_enu_mps2, float).reshape(-1, 3)
    j = np.asarray(jerk_enu_mps3, float).reshape(-1, 3)
    s = np.asarray(snap_enu_mps4, float).reshape(-1, 3)
    n = a.shape[0]
    psi, psid, psidd = (np.broadcast_to(np.asarray(v, float), (n,)) for v in (yaw_rad, yaw_rate_radps, yaw_acc_radps2))
    out = np.empty((n, 7))
    for i in range(n):
        out[i] = flat_attitude_one(
            a[i, 0],
            a[i, 1],
            a[i, 2],
            j[i, 0],
            j[i, 1],
            j[i, 2],
            s[i, 0],
            s[i, 1],
            s[i, 2],
            float(psi[i]),
            float(psid[i]),
            float(psidd[i]),
            float(gravity_mps2),
        )
    return out
