"""Pieces shared by the IB and PID controllers, batch-first over n vehicles.

* :func:`invert_thrust` — exact inversion of a desired acceleration into
  collective thrust and desired roll/pitch (SPEC §3.2, thesis eqs. 3.40-3.42
  without the small-angle approximation), with the tilt and thrust limits.
* :class:`CommandFilter` — second-order command filter that turns the
  piecewise-constant desired angles from the position loop into smooth
  ``eta_d, eta_d_dot, eta_d_ddot`` (SPEC §3.1).
* :func:`euler_from_quat`, :func:`euler_rates` and :func:`body_torque` — the
  exact ZYX kinematics between the plant's body rates and the controllers'
  Euler-angle rates, and the rigid-body inversion from a desired Euler
  acceleration to body torques.

Conventions: world ENU, body FLU, ``R = Rz(psi) Ry(theta) Rx(phi)`` maps
body to world (SPEC §1), quaternions scalar first (``wxyz``). All functions
are pure apart from the filter's own state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

TWO_PI = 2.0 * np.pi


def wrap_pi(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi) (array in, array out; cheap, for the hot loop)."""
    return (angle_rad + np.pi) % TWO_PI - np.pi


def euler_from_quat(quat_wxyz: np.ndarray) -> np.ndarray:
    """(n, 4) scalar-first body->world quaternions -> (n, 3) ZYX (roll, pitch, yaw), rad."""
    w, x, y, z = quat_wxyz.T
    out = np.empty((quat_wxyz.shape[0], 3))
    out[:, 0] = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[:, 1] = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    out[:, 2] = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return out


def euler_rates(euler_rad: np.ndarray, omega_flu_radps: np.ndarray) -> np.ndarray:
    """Exact ZYX Euler-angle rates from body rates: ``eta_dot = E(phi, theta)^-1 omega``.

    ``E`` is thesis eq. 3.6 (``omega = E eta_dot``); its inverse is
    ``phi_dot = p + tan(theta) (sin(phi) q + cos(phi) r)``,
    ``theta_dot = cos(phi) q - sin(phi) r``,
    ``psi_dot = (sin(phi) q + cos(phi) r) / cos(theta)`` (singular at |theta| = pi/2,
    which the tilt limit keeps far away). Shapes (n, 3) -> (n, 3).
    """
    phi = euler_rad[:, 0]
    theta = euler_rad[:, 1]
    sphi, cphi = np.sin(phi), np.cos(phi)
    p, q, r = omega_flu_radps.T
    a = sphi * q + cphi * r
    out = np.empty_like(omega_flu_radps)
    ctheta = np.cos(theta)
    out[:, 0] = p + np.sin(theta) / ctheta * a
    out[:, 1] = cphi * q - sphi * r
    out[:, 2] = a / ctheta
    return out


def body_torque(
    euler_rad: np.ndarray,
    euler_rate_radps: np.ndarray,
    euler_acc_cmd_radps2: np.ndarray,
    omega_flu_radps: np.ndarray,
    inertia_kgm2: np.ndarray,
    jr_wr: np.ndarray,
) -> np.ndarray:
    """Body torques (U2, U3, U4) that give the Euler-angle acceleration ``euler_acc_cmd``.

    Exact inversion of the 6-DOF plant of SPEC §2:
    ``omega_dot = E eta_ddot + E_dot eta_dot`` (thesis eq. 3.5 differentiated),
    ``M = I omega_dot + omega x (I omega) - M_gyro`` with
    ``M_gyro = (-J_r q W_r, +J_r p W_r, 0)``. Near hover this is the thesis's
    ``U2 = Ixx (v_phi - a1 theta_dot psi_dot - a_gyro)`` (eq. 3.29). The
    aerodynamic damping ``-C_M omega`` is not cancelled (the controller does
    not know the air); the integrators absorb it.

    Shapes: euler, rates, acc, omega, inertia (n, 3); ``jr_wr`` (n,) = J_r W_r.
    Returns (n, 3) N m.
    """
    sphi, cphi = np.sin(euler_rad[:, 0]), np.cos(euler_rad[:, 0])
    sth, cth = np.sin(euler_rad[:, 1]), np.cos(euler_rad[:, 1])
    phid, thd, psid = euler_rate_radps.T
    v0, v1, v2 = euler_acc_cmd_radps2.T
    p, q, r = omega_flu_radps.T
    ix, iy, iz = inertia_kgm2.T
    # omega_dot = E v + E_dot eta_dot, E from thesis eq. 3.6.
    pd = v0 - sth * v2 - cth * thd * psid
    qd = cphi * v1 + sphi * cth * v2 - sphi * phid * thd + (cphi * cth * phid - sphi * sth * thd) * psid
    rd = -sphi * v1 + cphi * cth * v2 - cphi * phid * thd - (sphi * cth * phid + cphi * sth * thd) * psid
    out = np.empty_like(euler_acc_cmd_radps2)
    out[:, 0] = ix * pd + (iz - iy) * q * r + jr_wr * q
    out[:, 1] = iy * qd + (ix - iz) * r * p - jr_wr * p
    out[:, 2] = iz * rd + (iy - ix) * p * q
    return out


@dataclass
class InversionResult:
    """Output of :func:`invert_thrust`; all (n,) arrays."""

    thrust_n: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    limited: np.ndarray
    """bool: a tilt or thrust limit changed the demand (position integrators must hold)."""


def invert_thrust(
    acc_cmd_enu_mps2: np.ndarray,
    yaw_rad: np.ndarray,
    mass_kg: np.ndarray,
    gravity_mps2: float,
    tilt_max_rad: np.ndarray,
    thrust_min_n: np.ndarray,
    thrust_max_n: np.ndarray,
) -> InversionResult:
    """Exact inversion of ``m a = R (0, 0, U1) - m g e3`` for U1, phi_d, theta_d.

    ``acc_cmd_enu_mps2`` (n, 3) is ``mu``, the desired acceleration without
    gravity (SPEC §3.2); with ``a = mu + g e3``:

        U1      = m |a|                                          (thesis 3.40)
        phi_d   = asin( m (a_x sin psi - a_y cos psi) / U1 )      (thesis 3.41)
        theta_d = atan2( a_x cos psi + a_y sin psi , a_z )        (thesis 3.42)

    Limits, in order: ``a_z >= thrust_min_n / m`` (never command less than
    the minimum thrust, never a thrust pointing down), the horizontal part
    scaled so the tilt stays within ``tilt_max_rad``, then ``|a|`` scaled
    down to ``thrust_max_n / m`` keeping the direction. Shapes (n,) except
    ``acc_cmd`` (n, 3).
    """
    ax = acc_cmd_enu_mps2[:, 0]
    ay = acc_cmd_enu_mps2[:, 1]
    az_raw = acc_cmd_enu_mps2[:, 2] + gravity_mps2
    az = np.maximum(az_raw, thrust_min_n / mass_kg)
    horiz = np.hypot(ax, ay)
    horiz_max = az * np.tan(tilt_max_rad)
    scale_tilt = np.minimum(1.0, horiz_max / np.maximum(horiz, 1e-12))
    ax = ax * scale_tilt
    ay = ay * scale_tilt
    norm = np.sqrt(ax * ax + ay * ay + az * az)
    thrust = mass_kg * norm
    capped = np.minimum(thrust, thrust_max_n)
    scale_thr = capped / thrust
    limited = (az != az_raw) | (scale_tilt < 1.0) | (scale_thr < 1.0)
    ax = ax * scale_thr
    ay = ay * scale_thr
    az = az * scale_thr
    spsi, cpsi = np.sin(yaw_rad), np.cos(yaw_rad)
    roll = np.arcsin(np.clip((ax * spsi - ay * cpsi) * mass_kg / capped, -1.0, 1.0))
    pitch = np.arctan2(ax * cpsi + ay * spsi, az)
    return InversionResult(capped, roll, pitch, limited)


class CommandFilter:
    """Second-order command filter on (n, 3) desired angles (SPEC §3.1).

    Per channel ``x1' = x2``, ``x2' = w^2 (u - x1) - 2 zeta w x2``: ``x1`` is
    the filtered command, ``x2`` its exact derivative, ``x2'`` its second
    derivative. Discretised exactly for a zero-order-held input at step
    ``dt_s``. The yaw channel (index 2) is fed the input unwrapped next to
    the filter state, so a setpoint crossing +-pi does not make it spin.
    ``omega_radps`` and ``zeta`` are (n,) per vehicle.
    """

    def __init__(self, n: int, dt_s: float, omega_radps: np.ndarray, zeta: np.ndarray) -> None:
        self.dt_s = float(dt_s)
        self.value = np.zeros((n, 3))
        self.rate = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))
        self._coeffs = np.zeros((6, n, 1))
        self._w2 = np.zeros((n, 1))
        self._2zw = np.zeros((n, 1))
        self.set_params(np.arange(n), omega_radps, zeta)

    def set_params(self, index: np.ndarray, omega_radps: np.ndarray, zeta: np.ndarray) -> None:
        """Set the filter's natural frequency (rad/s) and damping for vehicles ``index``."""
        idx = np.atleast_1d(index)
        om = np.broadcast_to(np.asarray(omega_radps, dtype=float), idx.shape)
        ze = np.broadcast_to(np.asarray(zeta, dtype=float), idx.shape)
        for i, w, z in zip(idx, om, ze):
            a = np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
            b = np.array([[0.0], [w * w]])
            big = np.zeros((3, 3))
            big[:2, :2] = a * self.dt_s
            big[:2, 2:] = b * self.dt_s
            ed = expm(big)
            # (a11, a12, a21, a22, b1, b2) and the continuous coefficients for x2'.
            self._coeffs[:, i, 0] = (ed[0, 0], ed[0, 1], ed[1, 0], ed[1, 1], ed[0, 2], ed[1, 2])
        self._w2[idx, 0] = om * om
        self._2zw[idx, 0] = 2.0 * ze * om

    def reset(self, index: np.ndarray, value: np.ndarray) -> None:
        """Restart vehicles ``index`` at rest on ``value`` ((k, 3) or broadcastable)."""
        self.value[index] = value
        self.rate[index] = 0.0
        self.acc[index] = 0.0

    def update(self, command: np.ndarray) -> None:
        """Advance one step of ``dt_s`` holding the (n, 3) ``command``.

        Afterwards ``value``, ``rate`` and ``acc`` are the filter's output at
        the end of the step (``acc`` with the command still applied), the
        three mutually consistent.
        """
        u = command.copy()
        u[:, 2] = self.value[:, 2] + wrap_pi(command[:, 2] - self.value[:, 2])
        a11, a12, a21, a22, b1, b2 = self._coeffs
        x1, x2 = self.value, self.rate
        x1n = a11 * x1 + a12 * x2 + b1 * u
        x2n = a21 * x1 + a22 * x2 + b2 * u
        self.acc = self._w2 * (u - x1n) - self._2zw * x2n
        x1n[:, 2] = wrap_pi(x1n[:, 2])
        self.value = x1n
        self.rate = x2n
