"""Pieces shared by the IB and PID controllers.

* :func:`invert_thrust_one` — exact inversion of a desired acceleration into
  collective thrust and desired roll/pitch (SPEC §3.2, thesis eqs. 3.40-3.42
  without the small-angle approximation), with the tilt and thrust limits.
* :func:`filter_step_one` — second-order command filter that turns the
  piecewise-constant desired angles from the position loop into smooth
  ``eta_d, eta_d_dot, eta_d_ddot`` (SPEC §3.1); :func:`command_filter_coeffs`
  discretises it.
* :func:`euler_rates_one`, :func:`body_torque_one`
  — the exact ZYX kinematics between the plant's body rates and the
  controllers' Euler-angle rates, and the rigid-body inversion from a desired
  Euler acceleration to body torques.
* :func:`mix_one` — the SPEC §2 mixer (``U1..U4 -> w_i^2``, clipped), the
  same law as :func:`vehicle_sim.dynamics.mix`, callable inside a kernel.

The ``*_one`` functions are scalar numba kernels for one vehicle; the
controllers loop over the vehicle axis inside compiled code, so a step costs
the same few microseconds of call overhead for 1 or 1000 vehicles. Batch
(n, ...) wrappers without the suffix are provided for callers and tests.

Conventions: world ENU, body FLU, ``R = Rz(psi) Ry(theta) Rx(phi)`` maps
body to world (SPEC §1), quaternions scalar first (``wxyz``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit
from scipy.linalg import expm


@njit(cache=True)
def euler_rates_one(phi: float, theta: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """Exact ZYX Euler-angle rates from body rates: ``eta_dot = E(phi, theta)^-1 omega``.

    ``E`` is thesis eq. 3.6 (``omega = E eta_dot``); its inverse is
    ``phi_dot = p + tan(theta) (sin(phi) q + cos(phi) r)``,
    ``theta_dot = cos(phi) q - sin(phi) r``,
    ``psi_dot = (sin(phi) q + cos(phi) r) / cos(theta)`` (singular at
    |theta| = pi/2, which the tilt limit keeps far away).
    """
    sphi = math.sin(phi)
    cphi = math.cos(phi)
    a = sphi * q + cphi * r
    ctheta = math.cos(theta)
    return p + math.sin(theta) / ctheta * a, cphi * q - sphi * r, a / ctheta


@njit(cache=True)
def euler_rates(euler_rad: np.ndarray, omega_flu_radps: np.ndarray) -> np.ndarray:
    """(n, 3) ZYX angles and (n, 3) body rates -> (n, 3) Euler-angle rates (see :func:`euler_rates_one`)."""
    n = euler_rad.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        a, b, c = euler_rates_one(
            euler_rad[i, 0], euler_rad[i, 1], omega_flu_radps[i, 0], omega_flu_radps[i, 1], omega_flu_radps[i, 2]
        )
        out[i, 0] = a
        out[i, 1] = b
        out[i, 2] = c
    return out


@njit(cache=True)
def body_torque_one(
    phi: float,
    theta: float,
    phid: float,
    thd: float,
    psid: float,
    v0: float,
    v1: float,
    v2: float,
    p: float,
    q: float,
    r: float,
    ix: float,
    iy: float,
    iz: float,
    jr_wr: float,
) -> tuple[float, float, float]:
    """Body torques (U2, U3, U4), N m, that give the Euler-angle acceleration ``v``.

    Exact inversion of the 6-DOF plant of SPEC §2:
    ``omega_dot = E v + E_dot eta_dot`` (thesis eq. 3.5 differentiated, ``E``
    of eq. 3.6), ``M = I omega_dot + omega x (I omega) - M_gyro`` with
    ``M_gyro = (-J_r q W_r, +J_r p W_r, 0)`` (``jr_wr = J_r W_r``). Near hover
    this is the thesis's ``U2 = Ixx (v_phi - a1 theta_dot psi_dot - a_gyro)``
    (eq. 3.29). The aerodynamic damping ``-C_M omega`` is not cancelled (the
    controller does not know the air); the integrators absorb it.
    """
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    pd = v0 - sth * v2 - cth * thd * psid
    qd = cphi * v1 + sphi * cth * v2 - sphi * phid * thd + (cphi * cth * phid - sphi * sth * thd) * psid
    rd = -sphi * v1 + cphi * cth * v2 - cphi * phid * thd - (sphi * cth * phid + cphi * sth * thd) * psid
    return (
        ix * pd + (iz - iy) * q * r + jr_wr * q,
        iy * qd + (ix - iz) * r * p - jr_wr * p,
        iz * rd + (iy - ix) * p * q,
    )


@njit(cache=True)
def invert_thrust_one(
    ax: float,
    ay: float,
    az_nog: float,
    yaw: float,
    mass: float,
    g: float,
    tilt_max: float,
    thrust_min: float,
    thrust_max: float,
) -> tuple[float, float, float, bool]:
    """Exact inversion of ``m a = R (0, 0, U1) - m g e3``: ``(U1 N, phi_d, theta_d, limited)``.

    ``(ax, ay, az_nog)`` is ``mu``, the desired acceleration without gravity
    (SPEC §3.2); with ``a = mu + g e3``:

        U1      = m |a|                                          (thesis 3.40)
        phi_d   = asin( m (a_x sin psi - a_y cos psi) / U1 )      (thesis 3.41)
        theta_d = atan2( a_x cos psi + a_y sin psi , a_z )        (thesis 3.42)

    Limits, in order: ``a_z >= thrust_min / m`` (never less than the minimum
    thrust, never a thrust pointing down), the horizontal part scaled so the
    tilt stays within ``tilt_max``, then ``|a|`` scaled to at most
    ``thrust_max / m`` keeping the direction. ``limited`` says whether any
    limit changed the demand (position integrators hold then).
    """
    az_raw = az_nog + g
    az = max(az_raw, thrust_min / mass)
    limited = az != az_raw
    horiz = math.sqrt(ax * ax + ay * ay)
    horiz_max = az * math.tan(tilt_max)
    if horiz > horiz_max:
        s = horiz_max / horiz
        ax *= s
        ay *= s
        limited = True
    thrust = mass * math.sqrt(ax * ax + ay * ay + az * az)
    if thrust > thrust_max:
        s = thrust_max / thrust
        ax *= s
        ay *= s
        az *= s
        thrust = thrust_max
        limited = True
    spsi, cpsi = math.sin(yaw), math.cos(yaw)
    sr = (ax * spsi - ay * cpsi) * mass / thrust
    sr = min(1.0, max(-1.0, sr))
    return thrust, math.asin(sr), math.atan2(ax * cpsi + ay * spsi, az), limited


@dataclass
class InversionResult:
    """Output of :func:`invert_thrust`; all (n,) arrays."""

    thrust_n: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    limited: np.ndarray


def invert_thrust(
    acc_cmd_enu_mps2: np.ndarray,
    yaw_rad: np.ndarray,
    mass_kg: np.ndarray,
    gravity_mps2: float,
    tilt_max_rad: np.ndarray,
    thrust_min_n: np.ndarray,
    thrust_max_n: np.ndarray,
) -> InversionResult:
    """Batch form of :func:`invert_thrust_one`: (n, 3) ``mu`` and (n,) arrays in."""
    acc = np.asarray(acc_cmd_enu_mps2, dtype=float).reshape(-1, 3)
    n = acc.shape[0]
    out = np.empty((n, 3))
    limited = np.empty(n, dtype=bool)
    b = [
        np.broadcast_to(np.asarray(a, dtype=float), (n,))
        for a in (yaw_rad, mass_kg, tilt_max_rad, thrust_min_n, thrust_max_n)
    ]
    _invert_batch(acc, b[0], b[1], float(gravity_mps2), b[2], b[3], b[4], out, limited)
    return InversionResult(out[:, 0].copy(), out[:, 1].copy(), out[:, 2].copy(), limited)


@njit(cache=True)
def _invert_batch(acc, yaw, mass, g, tilt, tmin, tmax, out, limited):
    for i in range(acc.shape[0]):
        t, r, p, lim = invert_thrust_one(acc[i, 0], acc[i, 1], acc[i, 2], yaw[i], mass[i], g, tilt[i], tmin[i], tmax[i])
        out[i, 0] = t
        out[i, 1] = r
        out[i, 2] = p
        limited[i] = lim


@njit(cache=True)
def mix_one(
    u1: float,
    u2: float,
    u3: float,
    u4: float,
    kf: float,
    arm: float,
    kd: float,
    w_min: float,
    w_max: float,
    cmd_out: np.ndarray,
) -> bool:
    """SPEC §2 mixer for one vehicle: writes the 4 rotor speed commands, returns ``saturated``.

    Inverts ``U1 = k sum w^2``, ``U2 = k l (w2^2 - w4^2)``, ``U3 = k l (w3^2 -
    w1^2)``, ``U4 = d (w1^2 - w2^2 + w3^2 - w4^2)`` as
    :func:`vehicle_sim.dynamics.mix` does. When a rotor would leave
    ``[w_min^2, w_max^2]``, the torques keep priority over the collective
    thrust, as flight controllers' mixers do: first the yaw torque is scaled
    down until the roll/pitch/yaw spread fits the rotor range, then roll and
    pitch (same factor for both), then all four ``w^2`` are shifted together
    (collective thrust given up) into the range, and finally clipped. Without
    saturation the result equals :func:`vehicle_sim.dynamics.mix`.
    ``saturated`` is True whenever the demand was not met exactly.
    """
    a = u1 / (4.0 * kf)
    b = u2 / (2.0 * kf * arm)
    c = u3 / (2.0 * kf * arm)
    e = u4 / (4.0 * kd)
    lo = w_min * w_min
    hi = w_max * w_max
    span = hi - lo
    scaled = False
    if _spread(b, c, e) > span:
        scaled = True
        if _spread(b, c, 0.0) > span:
            # Not even roll/pitch fit: no yaw, roll and pitch scaled together (spread is 1-homogeneous).
            scale = span / _spread(b, c, 0.0)
            b *= scale
            c *= scale
            e = 0.0
        else:
            # Largest share of the yaw torque that fits (spread is convex in it): bisection.
            s_lo, s_hi = 0.0, 1.0
            for _ in range(40):
                s_mid = 0.5 * (s_lo + s_hi)
                if _spread(b, c, s_mid * e) > span:
                    s_hi = s_mid
                else:
                    s_lo = s_mid
            e *= s_lo
    w0 = a - c + e  # rotor 1, +x, clockwise
    w1 = a + b - e  # rotor 2, +y, counter-clockwise
    w2 = a + c + e  # rotor 3, -x, clockwise
    w3 = a - b - e  # rotor 4, -y, counter-clockwise
    top = max(max(w0, w1), max(w2, w3))
    bottom = min(min(w0, w1), min(w2, w3))
    shift = 0.0
    if top > hi:
        shift = hi - top  # give up collective thrust, keep the torques
    elif bottom < lo:
        shift = lo - bottom
    saturated = scaled or shift != 0.0
    cmd_out[0] = math.sqrt(min(hi, max(lo, w0 + shift)))
    cmd_out[1] = math.sqrt(min(hi, max(lo, w1 + shift)))
    cmd_out[2] = math.sqrt(min(hi, max(lo, w2 + shift)))
    cmd_out[3] = math.sqrt(min(hi, max(lo, w3 + shift)))
    return saturated


@njit(cache=True)
def _spread(b: float, c: float, e: float) -> float:
    """max - min of the rotors' differential w^2 terms (-c + e, b - e, c + e, -b - e)."""
    d0 = -c + e
    d1 = b - e
    d2 = c + e
    d3 = -b - e
    return max(max(d0, d1), max(d2, d3)) - min(min(d0, d1), min(d2, d3))


def command_filter_coeffs(omega_radps: float, zeta: float, dt_s: float) -> np.ndarray:
    """(8,) coefficients of the exact ZOH discretisation of the command filter.

    Filter ``x1' = x2``, ``x2' = w^2 (u - x1) - 2 zeta w x2`` (``x1`` the
    filtered command, ``x2`` its derivative, ``x2'`` its second derivative).
    Returns ``(a11, a12, a21, a22, b1, b2, w^2, 2 zeta w)`` with
    ``x[k+1] = Ad x[k] + Bd u[k]``. (Cached: a batch gives every vehicle the same filter.)
    """
    return np.array(_filter_coeffs(float(omega_radps), float(zeta), float(dt_s)))


@lru_cache(maxsize=256)
def _filter_coeffs(w: float, z: float, dt_s: float) -> tuple[float, ...]:
    big = np.zeros((3, 3))
    big[0, 1] = dt_s
    big[1, 0] = -w * w * dt_s
    big[1, 1] = -2.0 * z * w * dt_s
    big[1, 2] = w * w * dt_s
    ed = expm(big)
    return tuple(float(v) for v in (ed[0, 0], ed[0, 1], ed[1, 0], ed[1, 1], ed[0, 2], ed[1, 2], w * w, 2.0 * z * w))


@njit(cache=True)
def filter_step_one(coeffs: np.ndarray, x1: float, x2: float, u: float) -> tuple[float, float, float]:
    """Advance the command filter one step holding ``u``: ``(x1, x2, x2_dot)`` at the end of the step.

    The three outputs are mutually consistent (``x2_dot`` evaluated with the
    held command). ``coeffs`` from :func:`command_filter_coeffs`.
    """
    x1n = coeffs[0] * x1 + coeffs[1] * x2 + coeffs[4] * u
    x2n = coeffs[2] * x1 + coeffs[3] * x2 + coeffs[5] * u
    return x1n, x2n, coeffs[6] * (u - x1n) - coeffs[7] * x2n
