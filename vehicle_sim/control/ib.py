"""Integral-backstepping attitude and position controllers (SPEC §3.1-3.2, thesis §3.2).

Both are batch-first over n vehicles, each vehicle with its own gains (rows
of ``(n, 3)`` arrays: columns roll/pitch/yaw or x/y/z), and keep their own
state (integrators, command filter). They are pure numerics: the caller
(:class:`vehicle_sim.sim.VehicleBatch`) decides when they run, feeds them the
measured state and applies their outputs.

Attitude (SPEC §3.1, thesis eqs. 3.21-3.31), per axis with gains c1, c2, lam::

    e1   = eta_d - eta                         (yaw error wrapped to (-pi, pi])
    chi  = integral of e1 dt
    e2   = c1 e1 + eta_d_dot + lam chi - eta_dot
    v    = (1 - c1^2 + lam) e1 + (c1 + c2) e2 - c1 lam chi + eta_d_ddot

``v`` is the desired Euler-angle acceleration. The thesis then writes
``U2 = Ixx (v - a1 theta_dot psi_dot - a_gyro)`` using ``p_dot ~ phi_ddot``
near hover; here the controller works with the **exact** ZYX kinematics:
``eta_dot = E^-1 omega`` from the plant's body rates and the torque from
:func:`~vehicle_sim.control.common.body_torque` (``omega_dot = E v + E_dot
eta_dot``, rigid-body and gyroscopic terms of SPEC §2 cancelled). The error
dynamics are then exactly those of SPEC §3.1 at any attitude.
``eta_d, eta_d_dot, eta_d_ddot`` come from a second-order command filter on
the position loop's desired angles.

Position (SPEC §3.2, thesis eqs. 3.35-3.42), per axis with gains c1 (c7..c9),
c2 (c10..c12), lam (lambda4..6)::

    e7  = x_d - x,   chi4 = integral of e7 dt
    e10 = c7 e7 + x_d_dot + lam4 chi4 - x_dot
    mu  = x_d_ddot + (1 - c7^2 + lam4) e7 + (c7 + c10) e10 - c7 lam4 chi4

``mu`` is the desired acceleration without gravity, inverted exactly by
:func:`~vehicle_sim.control.common.invert_thrust`.

Anti-windup: the caller says per vehicle whether integrating is allowed
(not saturated at the mixer, airborne, armed); additionally the position
integrators hold while a tilt/thrust limit is active, and every integrator
is clamped so its share of the command stays within a fixed budget
(:data:`INTEGRAL_TORQUE_SHARE` of the axis's torque authority,
:data:`INTEGRAL_ACC_MPS2` of acceleration).
"""

from __future__ import annotations

import numpy as np

from vehicle_sim.control.common import CommandFilter, body_torque, euler_rates, invert_thrust, wrap_pi
from vehicle_sim.control.gains import IBGains

INTEGRAL_TORQUE_SHARE = 0.3
"""Largest share of an axis's torque authority the attitude integrators may command."""
INTEGRAL_ACC_MPS2 = 2.0
"""Largest acceleration the position integrators may command, m/s^2."""


class IBAttitudeController:
    """Integral-backstepping attitude loop for n vehicles (SPEC §3.1).

    ``inertia_kgm2`` (n, 3), ``rotor_inertia_kgm2`` (n,), ``torque_max_nm``
    (n, 3) (the axes' torque authority, used for the integrator clamp),
    ``dt_s`` the loop period.
    """

    def __init__(
        self,
        gains: list[IBGains],
        dt_s: float,
        inertia_kgm2: np.ndarray,
        rotor_inertia_kgm2: np.ndarray,
        torque_max_nm: np.ndarray,
    ) -> None:
        n = len(gains)
        self.n = n
        self.dt_s = float(dt_s)
        self.inertia = np.asarray(inertia_kgm2, dtype=float).reshape(n, 3)
        self.jr = np.asarray(rotor_inertia_kgm2, dtype=float).reshape(n)
        self.torque_max = np.asarray(torque_max_nm, dtype=float).reshape(n, 3)
        self.chi = np.zeros((n, 3))
        self.e1 = np.zeros((n, 3))
        self._k_e1 = np.zeros((n, 3))
        self._k_e2 = np.zeros((n, 3))
        self._k_chi = np.zeros((n, 3))
        self._c1 = np.zeros((n, 3))
        self._lam = np.zeros((n, 3))
        self._chi_max = np.zeros((n, 3))
        self.filter = CommandFilter(
            n,
            dt_s,
            np.array([g.cmd_filter_omega_radps for g in gains]),
            np.array([g.cmd_filter_zeta for g in gains]),
        )
        for i, g in enumerate(gains):
            self.set_gains(i, g)

    def set_gains(self, index: int, gains: IBGains) -> None:
        """Replace the gains of vehicle ``index`` (takes effect at the next update)."""
        c1, c2, lam = gains.attitude_array()
        self._c1[index] = c1
        self._lam[index] = lam
        self._k_e1[index] = 1.0 - c1 * c1 + lam  # SPEC §3.1, thesis eq. 3.29
        self._k_e2[index] = c1 + c2
        self._k_chi[index] = -c1 * lam
        # Integral share of the command in PID form is lam c2 chi (rad/s^2).
        self._chi_max[index] = INTEGRAL_TORQUE_SHARE * self.torque_max[index] / (self.inertia[index] * lam * c2)
        self.filter.set_params(np.array([index]), gains.cmd_filter_omega_radps, gains.cmd_filter_zeta)

    def reset(self, index: np.ndarray, euler_rad: np.ndarray) -> None:
        """Clear integrators of vehicles ``index`` and restart their filter at ``euler_rad``."""
        self.chi[index] = 0.0
        self.filter.reset(index, euler_rad)

    def update(
        self,
        setpoint_rad: np.ndarray,
        euler_rad: np.ndarray,
        omega_flu_radps: np.ndarray,
        rotor_radps: np.ndarray,
        integrate: np.ndarray,
    ) -> np.ndarray:
        """One control step: (n, 3) torques U2, U3, U4 in N m.

        ``setpoint_rad`` (n, 3) desired roll, pitch, yaw; ``euler_rad`` (n, 3)
        measured ZYX angles; ``omega_flu_radps`` (n, 3) body rates;
        ``rotor_radps`` (n, 4) rotor speeds (for the gyroscopic term);
        ``integrate`` (n,) bool, False holds the integrators (anti-windup).
        """
        f = self.filter
        f.update(setpoint_rad)
        e1 = f.value - euler_rad
        e1[:, 2] = wrap_pi(e1[:, 2])
        eta_dot = euler_rates(euler_rad, omega_flu_radps)
        chi = self.chi
        lam_chi = self._lam * chi
        e2 = self._c1 * e1 + f.rate + lam_chi - eta_dot  # thesis eqs. 3.22, 3.24
        v = self._k_e1 * e1 + self._k_e2 * e2 + self._k_chi * chi + f.acc  # thesis eq. 3.29
        # SPEC §2: W_r = -w1 + w2 - w3 + w4.
        w_r = rotor_radps[:, 1] + rotor_radps[:, 3] - rotor_radps[:, 0] - rotor_radps[:, 2]
        torque = body_torque(euler_rad, eta_dot, v, omega_flu_radps, self.inertia, self.jr * w_r)
        self.e1 = e1
        self.chi = np.clip(chi + (self.dt_s * integrate)[:, None] * e1, -self._chi_max, self._chi_max)
        return torque


class IBPositionController:
    """Integral-backstepping position loop with exact inversion for n vehicles (SPEC §3.2).

    ``mass_kg`` (n,), ``thrust_max_n`` (n,) the rotors' maximum collective
    thrust, ``gravity_mps2``, ``dt_s`` the loop period.
    """

    def __init__(
        self,
        gains: list[IBGains],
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
        self._c1 = np.zeros((n, 3))
        self._lam = np.zeros((n, 3))
        self._k_e1 = np.zeros((n, 3))
        self._k_e2 = np.zeros((n, 3))
        self._k_chi = np.zeros((n, 3))
        self._chi_max = np.zeros((n, 3))
        self.tilt_max = np.zeros(n)
        self.thrust_min = np.zeros(n)
        self.thrust_max = np.zeros(n)
        for i, g in enumerate(gains):
            self.set_gains(i, g)

    def set_gains(self, index: int, gains: IBGains) -> None:
        """Replace the gains and limits of vehicle ``index``."""
        c1, c2, lam = gains.position_array()
        self._c1[index] = c1
        self._lam[index] = lam
        self._k_e1[index] = 1.0 - c1 * c1 + lam  # SPEC §3.2, thesis eq. 3.37
        self._k_e2[index] = c1 + c2
        self._k_chi[index] = -c1 * lam
        self._chi_max[index] = INTEGRAL_ACC_MPS2 / (lam * c2)
        lim = gains.limits
        self.tilt_max[index] = lim.tilt_max_rad
        self.thrust_min[index] = lim.thrust_min_frac * self.mass[index] * self.g
        self.thrust_max[index] = lim.thrust_max_frac * self.rotor_thrust_max[index]

    def reset(self, index: np.ndarray) -> None:
        """Clear the integrators of vehicles ``index``."""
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
        """One control step: ``(thrust_n (n,), attitude_setpoint_rad (n, 3))``.

        Inputs are (n, 3) world ENU measured and reference position,
        velocity, acceleration (without gravity), (n,) reference yaw and
        ``integrate`` (n,) bool (False holds the integrators).
        """
        e7 = ref_pos_enu_m - pos_enu_m  # thesis eq. 3.35
        chi = self.chi
        e10 = self._c1 * e7 + ref_vel_enu_mps + self._lam * chi - vel_enu_mps  # thesis eq. 3.36
        mu = ref_acc_enu_mps2 + self._k_e1 * e7 + self._k_e2 * e10 + self._k_chi * chi  # eqs. 3.37-3.39
        inv = invert_thrust(mu, ref_yaw_rad, self.mass, self.g, self.tilt_max, self.thrust_min, self.thrust_max)
        ok = integrate & ~inv.limited
        self.chi = np.clip(chi + (self.dt_s * ok)[:, None] * e7, -self._chi_max, self._chi_max)
        att = np.empty((self.n, 3))
        att[:, 0] = inv.roll_rad
        att[:, 1] = inv.pitch_rad
        att[:, 2] = ref_yaw_rad
        return inv.thrust_n, att
