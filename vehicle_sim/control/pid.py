"""Cascaded PID baseline (SPEC §3.3): the thesis's comparison controller.

Position PID -> desired acceleration -> the same exact inversion as IB
(:func:`~vehicle_sim.control.common.invert_thrust`, same tilt and thrust
limits) -> attitude PID -> torques. Batch-first over n vehicles with
per-vehicle gains, like :mod:`vehicle_sim.control.ib`.

What makes it a PID and not IB (and why IB beats it, SPEC §3.1: "dropping
them degrades IB to PID"):

* the attitude loop acts on the raw desired angles, with the derivative on
  the measured Euler rates (no ``eta_d_dot``, no ``eta_d_ddot`` feed-forward),
  and does not cancel the rigid-body and gyroscopic coupling;
* its gains are tuned the classical way (PD for a damping ratio, slow
  integral), see :func:`~vehicle_sim.control.gains.pid_gains_from_bandwidth`.

The position PID does use the reference velocity (derivative of the error)
and acceleration feed-forward, as any reasonable autopilot does; it is a fair
baseline, not a handicapped one.

Attitude::

    U = I (kp e + ki integral(e) - kd eta_dot),   e = eta_d - eta

Position::

    mu = x_d_ddot + kp e + ki integral(e) + kd (x_d_dot - x_dot),   e = x_d - x

Anti-windup as for IB: integrators hold where the caller forbids it
(saturated mixer, on the ground, disarmed) and, for position, while a tilt or
thrust limit is active; both are clamped.
"""

from __future__ import annotations

import numpy as np

from vehicle_sim.control.common import euler_rates, invert_thrust, wrap_pi
from vehicle_sim.control.gains import PIDGains
from vehicle_sim.control.ib import INTEGRAL_ACC_MPS2, INTEGRAL_TORQUE_SHARE


class PIDAttitudeController:
    """Attitude PID for n vehicles: (n, 3) setpoint -> (n, 3) torques, N m."""

    def __init__(self, gains: list[PIDGains], dt_s: float, inertia_kgm2: np.ndarray, torque_max_nm: np.ndarray) -> None:
        n = len(gains)
        self.n = n
        self.dt_s = float(dt_s)
        self.inertia = np.asarray(inertia_kgm2, dtype=float).reshape(n, 3)
        self.torque_max = np.asarray(torque_max_nm, dtype=float).reshape(n, 3)
        self.chi = np.zeros((n, 3))
        self.e1 = np.zeros((n, 3))
        self._kp = np.zeros((n, 3))
        self._ki = np.zeros((n, 3))
        self._kd = np.zeros((n, 3))
        self._chi_max = np.full((n, 3), np.inf)
        for i, g in enumerate(gains):
            self.set_gains(i, g)

    def set_gains(self, index: int, gains: PIDGains) -> None:
        kp, ki, kd = gains.attitude_array()
        self._kp[index] = kp
        self._ki[index] = ki
        self._kd[index] = kd
        with np.errstate(divide="ignore"):
            self._chi_max[index] = INTEGRAL_TORQUE_SHARE * self.torque_max[index] / (self.inertia[index] * ki)

    def reset(self, index: np.ndarray, euler_rad: np.ndarray | None = None) -> None:
        self.chi[index] = 0.0

    def update(
        self,
        setpoint_rad: np.ndarray,
        euler_rad: np.ndarray,
        omega_flu_radps: np.ndarray,
        rotor_radps: np.ndarray,
        integrate: np.ndarray,
    ) -> np.ndarray:
        """Same signature as :meth:`IBAttitudeController.update` (rotor speeds unused)."""
        e = setpoint_rad - euler_rad
        e[:, 2] = wrap_pi(e[:, 2])
        eta_dot = euler_rates(euler_rad, omega_flu_radps)
        chi = self.chi
        torque = self.inertia * (self._kp * e + self._ki * chi - self._kd * eta_dot)
        self.e1 = e
        self.chi = np.clip(chi + (self.dt_s * integrate)[:, None] * e, -self._chi_max, self._chi_max)
        return torque


class PIDPositionController:
    """Position PID with exact inversion for n vehicles (SPEC §3.3); same interface as IB's."""

    def __init__(
        self,
        gains: list[PIDGains],
        dt_s: float,
        mass_kg: np.ndarray,
        rotor_thrust_max_n: np.ndarray,
        gravity_mps2: float,
    ) -> None:
        n = len(gains)
        self.n = n
        self.dt_s = float(dt_s)
        self.mass = np.asarray(mass_kg, dtype=float).reshape(n)
        self.rotor_thrust_max = np.asarray(rotor_thrust_max_n, dtype=float).reshape(n)
        self.g = float(gravity_mps2)
        self.chi = np.zeros((n, 3))
        self._kp = np.zeros((n, 3))
        self._ki = np.zeros((n, 3))
        self._kd = np.zeros((n, 3))
        self._chi_max = np.full((n, 3), np.inf)
        self.tilt_max = np.zeros(n)
        self.thrust_min = np.zeros(n)
        self.thrust_max = np.zeros(n)
        for i, g in enumerate(gains):
            self.set_gains(i, g)

    def set_gains(self, index: int, gains: PIDGains) -> None:
        kp, ki, kd = gains.position_array()
        self._kp[index] = kp
        self._ki[index] = ki
        self._kd[index] = kd
        with np.errstate(divide="ignore"):
            self._chi_max[index] = INTEGRAL_ACC_MPS2 / ki
        lim = gains.limits
        self.tilt_max[index] = lim.tilt_max_rad
        self.thrust_min[index] = lim.thrust_min_frac * self.mass[index] * self.g
        self.thrust_max[index] = lim.thrust_max_frac * self.rotor_thrust_max[index]

    def reset(self, index: np.ndarray) -> None:
        self.chi[index] = 0.0

    def update(
        self,
        pos_enu_m: np.ndarray,
        vel_enu_mps: np.ndarray,
        ref_pos_enu_m: np.ndarray,
        ref_vel_enu_mps: np.ndarray,
        ref_acc_enu_mps2: np.ndarray,
        ref_yaw_rad: np.ndarray,
        integrate: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(thrust_n (n,), attitude_setpoint_rad (n, 3))``, as :meth:`IBPositionController.update`."""
        e = ref_pos_enu_m - pos_enu_m
        chi = self.chi
        mu = ref_acc_enu_mps2 + self._kp * e + self._ki * chi + self._kd * (ref_vel_enu_mps - vel_enu_mps)
        inv = invert_thrust(mu, ref_yaw_rad, self.mass, self.g, self.tilt_max, self.thrust_min, self.thrust_max)
        ok = integrate & ~inv.limited
        self.chi = np.clip(chi + (self.dt_s * ok)[:, None] * e, -self._chi_max, self._chi_max)
        att = np.empty((self.n, 3))
        att[:, 0] = inv.roll_rad
        att[:, 1] = inv.pitch_rad
        att[:, 2] = ref_yaw_rad
        return inv.thrust_n, att
