"""Batch controller kernels: the per-vehicle IB/PID laws looped over n vehicles.

:class:`ControllerBank` holds every per-vehicle controller array (packed
gains, integrators, command-filter state, limits, mixer constants) for a
batch; :func:`position_kernel` and :func:`attitude_kernel` run one step of
the position loop, or of the attitude loop plus mixer, for all vehicles in
one compiled call. Each vehicle runs its own kind (IB or PID), so a mixed
batch costs no more than a uniform one. Their bodies are the per-vehicle
functions :func:`position_one` and :func:`attitude_one`, which the fused
step (:mod:`vehicle_sim.fused`) inlines too, so both paths compute the same
numbers. All are compiled without numba's reference counting
(``_nrt=False``, nothing allocates): with some twenty array arguments per
vehicle the atomic increments and decrements cost more than the control law.

Anti-windup (SPEC §3.2): integrators advance only for a vehicle that is
armed, airborne and whose mixer was not saturated at the last attitude step;
position integrators additionally hold while the inversion hit a tilt or
thrust limit; all are clamped (see :mod:`vehicle_sim.control.ib`).

Between the loops (SPEC §3.4): the position loop's raw thrust and desired
attitude (what ATTITUDE_TARGET reports) are split into the flat part of the
reference and the feedback part (``fb``); each attitude step rebuilds the
thrust and, in flat mode, the desired roll and pitch and their derivatives
from the reference at its own time ``tau`` after the position step
(:mod:`vehicle_sim.control.flatness`). The rotor commands anticipate the
first-order motor lag: ``w_cmd = w_d + tau_m (w_d - w_d_prev) / dt`` with
``w_d`` the mixer's rotor speeds (the motor ``w' = (w_cmd - w) / tau_m``
then follows ``w_d`` to within the zero-order hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from geoframes.frames import euler_from_quat_one
from vehicle_sim.control import ib, pid
from vehicle_sim.control.common import (
    command_filter_coeffs,
    euler_rates_one,
    invert_thrust_one,
    mix_one,
)
from vehicle_sim.control.flatness import (
    THRUST_Z_MIN_MPS2,
    attitude_reference_one,
    filtered_reference_one,
    flat_tilt_one,
)
from vehicle_sim.control.gains import ControlLimits, IBGains, PIDGains


@dataclass
class ControllerBank:
    """Per-vehicle controller arrays of a batch (all with a leading vehicle axis n)."""

    use_pid: np.ndarray  # (n,) bool: PID instead of IB
    ib_att: np.ndarray  # (n, 3, 6) packed IB attitude gains (ib.G_*)
    ib_pos: np.ndarray  # (n, 3, 6) packed IB position gains
    pid_att: np.ndarray  # (n, 3, 4) packed PID attitude gains (pid.P_*)
    pid_pos: np.ndarray  # (n, 3, 4) packed PID position gains
    fcoef: np.ndarray  # (n, 8) command-filter coefficients
    filt: np.ndarray  # (n, 3, 3) command-filter state per axis: value, rate, acc
    flat_ff: np.ndarray  # (n,) bool: flat attitude references (IB_FLAT_FF / PID_FLAT_FF)
    fb: np.ndarray  # (n, 3) feedback part of the position loop's output: roll rad, pitch rad, thrust N
    att_ref: np.ndarray  # (n, 3, 3) what the attitude loop tracks: angle, rate, acc per axis
    motor_tau_s: np.ndarray  # (n,) motor time constant the rotor commands anticipate (0: none)
    rotor_prev: np.ndarray  # (n, 4) last rotor speeds the mixer asked for, rad/s (NaN after a reset)
    ib_att_chi: np.ndarray  # (n, 3) rad s
    ib_pos_chi: np.ndarray  # (n, 3) m s
    pid_att_chi: np.ndarray  # (n, 3) rad s
    pid_pos_chi: np.ndarray  # (n, 3) m s
    limits: np.ndarray  # (n, 3) tilt_max rad, thrust_min N, thrust_max N
    mass_kg: np.ndarray  # (n,)
    inertia_jr: np.ndarray  # (n, 4) Ixx, Iyy, Izz, J_r
    mixer: np.ndarray  # (n, 5) k, l, d, w_min, w_max
    torque_max_nm: np.ndarray  # (n, 3) torque authority per axis (integrator budget)
    rotor_thrust_max_n: np.ndarray  # (n,) 4 k w_max^2
    airframe_motor_tau_s: np.ndarray  # (n,) the airframe's motor time constant, s (0: ideal motors)
    gravity_mps2: float
    attitude_dt_s: float
    position_dt_s: float

    @classmethod
    def create(
        cls, params, use_pid: np.ndarray, ib_gains, pid_gains, attitude_dt_s: float, position_dt_s: float
    ) -> ControllerBank:
        """Bank for the vehicles of ``params`` (a :class:`vehicle_sim.dynamics.PlantParams`)."""
        n = params.n
        w_max_sq = params.rotor_speed_max_radps**2
        w_min_sq = params.rotor_speed_min_radps**2
        kl = params.thrust_coeff * params.arm_length_m
        torque_max = np.stack(
            [kl * (w_max_sq - w_min_sq), kl * (w_max_sq - w_min_sq), params.drag_coeff * (w_max_sq - w_min_sq)], axis=1
        )
        bank = cls(
            use_pid=np.asarray(use_pid, dtype=bool).copy(),
            ib_att=np.zeros((n, 3, ib.GAIN_COLUMNS)),
            ib_pos=np.zeros((n, 3, ib.GAIN_COLUMNS)),
            pid_att=np.zeros((n, 3, pid.GAIN_COLUMNS)),
            pid_pos=np.zeros((n, 3, pid.GAIN_COLUMNS)),
            fcoef=np.zeros((n, 8)),
            filt=np.zeros((n, 3, 3)),
            flat_ff=np.zeros(n, dtype=bool),
            fb=np.zeros((n, 3)),
            att_ref=np.zeros((n, 3, 3)),
            motor_tau_s=np.zeros(n),
            rotor_prev=np.full((n, 4), np.nan),
            ib_att_chi=np.zeros((n, 3)),
            ib_pos_chi=np.zeros((n, 3)),
            pid_att_chi=np.zeros((n, 3)),
            pid_pos_chi=np.zeros((n, 3)),
            limits=np.zeros((n, 3)),
            mass_kg=params.mass_kg.copy(),
            inertia_jr=np.column_stack([params.inertia_kgm2, params.rotor_inertia_kgm2]),
            mixer=np.column_stack(
                [
                    params.thrust_coeff,
                    params.arm_length_m,
                    params.drag_coeff,
                    params.rotor_speed_min_radps,
                    params.rotor_speed_max_radps,
                ]
            ),
            torque_max_nm=torque_max,
            rotor_thrust_max_n=4.0 * params.thrust_coeff * w_max_sq,
            airframe_motor_tau_s=params.motor_time_constant_s.copy(),
            gravity_mps2=float(params.gravity_mps2),
            attitude_dt_s=float(attitude_dt_s),
            position_dt_s=float(position_dt_s),
        )
        for i in range(n):
            bank.set_ib_gains(i, ib_gains[i])
            bank.set_pid_gains(i, pid_gains[i])
        return bank

    def set_ib_gains(self, i: int, gains: IBGains) -> None:
        """Install vehicle ``i``'s IB gains (and its limits if it flies IB)."""
        self.ib_att[i] = ib.attitude_gain_rows(gains, self.inertia_jr[i, :3], self.torque_max_nm[i])
        self.ib_pos[i] = ib.position_gain_rows(gains)
        self.fcoef[i] = command_filter_coeffs(gains.cmd_filter_omega_radps, gains.cmd_filter_zeta, self.attitude_dt_s)
        if not self.use_pid[i]:
            self.flat_ff[i] = gains.flat_ff
            self._set_limits(i, gains.limits)

    def set_pid_gains(self, i: int, gains: PIDGains) -> None:
        """Install vehicle ``i``'s PID gains (and its limits if it flies PID)."""
        self.pid_att[i] = pid.attitude_gain_rows(gains, self.inertia_jr[i, :3], self.torque_max_nm[i])
        self.pid_pos[i] = pid.position_gain_rows(gains)
        if self.use_pid[i]:
            self.flat_ff[i] = gains.flat_ff
            self._set_limits(i, gains.limits)

    def _set_limits(self, i: int, limits: ControlLimits) -> None:
        self.limits[i, 0] = limits.tilt_max_rad
        self.limits[i, 1] = limits.thrust_min_frac * self.mass_kg[i] * self.gravity_mps2
        self.limits[i, 2] = limits.thrust_max_frac * self.rotor_thrust_max_n[i]
        self.motor_tau_s[i] = self.airframe_motor_tau_s[i] if limits.motor_lag_ff else 0.0

    def reset(self, index: np.ndarray, euler_rad: np.ndarray) -> None:
        """Clear the integrators of vehicles ``index``; restart their command filter at rest on ``euler_rad``
        (in flat mode its roll and pitch rows hold the feedback part, which is the attitude itself for a
        vehicle at rest: the flat part of a reference at rest is level) and the motor-lag anticipation."""
        for chi in (self.ib_att_chi, self.ib_pos_chi, self.pid_att_chi, self.pid_pos_chi):
            chi[index] = 0.0
        self.filt[index] = 0.0
        self.filt[index, :, 0] = euler_rad
        self.fb[index] = 0.0
        self.fb[index, :2] = np.asarray(euler_rad)[..., :2]
        self.att_ref[index] = 0.0
        self.att_ref[index, :, 0] = euler_rad
        self.rotor_prev[index] = np.nan


@njit(cache=True, inline="always", _nrt=False)
def position_one(
    i,
    use_pid,
    armed,
    on_ground,
    saturated,
    x,
    ref_pos,
    ref_vel,
    ref_acc,
    ref_yaw,
    ib_gains,
    ib_chi,
    pid_gains,
    pid_chi,
    mass,
    limits,
    g,
    dt,
    thrust_out,
    att_out,
    fb_out,
):
    """:func:`position_kernel` for vehicle ``i`` only (the fused step calls it per vehicle)."""
    pos = x[i, 0:3]
    vel = x[i, 3:6]
    if use_pid[i]:
        mu = pid.pid_position_one(pos, vel, ref_pos[i], ref_vel[i], ref_acc[i], pid_gains[i], pid_chi[i])
    else:
        mu = ib.ib_position_one(pos, vel, ref_pos[i], ref_vel[i], ref_acc[i], ib_gains[i], ib_chi[i])
    thrust, roll, pitch, limited = invert_thrust_one(
        mu[0], mu[1], mu[2], ref_yaw[i], mass[i], g, limits[i, 0], limits[i, 1], limits[i, 2]
    )
    if armed[i] and not on_ground[i] and not saturated[i] and not limited:
        for a in range(3):
            if use_pid[i]:
                lim = pid_gains[i, a, pid.P_CHI_MAX]
                c = pid_chi[i, a] + dt * (ref_pos[i, a] - pos[a])
                pid_chi[i, a] = min(lim, max(-lim, c))
            else:
                lim = ib_gains[i, a, ib.G_CHI_MAX]
                c = ib_chi[i, a] + dt * (ref_pos[i, a] - pos[a])
                ib_chi[i, a] = min(lim, max(-lim, c))
    thrust = thrust if armed[i] else 0.0
    thrust_out[i] = thrust
    att_out[i, 0] = roll
    att_out[i, 1] = pitch
    att_out[i, 2] = ref_yaw[i]
    # SPEC §3.4: the feedback part, raw minus the flat part of the same reference.
    r0, p0, f0 = flat_tilt_one(ref_acc[i, 0], ref_acc[i, 1], ref_acc[i, 2], ref_yaw[i], g)
    fb_out[i, 0] = roll - r0
    fb_out[i, 1] = pitch - p0
    fb_out[i, 2] = thrust - mass[i] * f0


@njit(cache=True, _nrt=False)
def position_kernel(
    use_pid,
    armed,
    on_ground,
    saturated,
    x,
    ref_pos,
    ref_vel,
    ref_acc,
    ref_yaw,
    ib_gains,
    ib_chi,
    pid_gains,
    pid_chi,
    mass,
    limits,
    g,
    dt,
    thrust_out,
    att_out,
    fb_out,
):
    """One position-loop step for every vehicle (SPEC §3.2-3.3).

    ``x`` (n, 17) packed plant state (dynamics layout: pos 0:3, vel 3:6);
    references (n, 3) world ENU and (n,) yaw. Writes ``thrust_out`` (n,) N
    (0 when disarmed), ``att_out`` (n, 3) desired roll, pitch, yaw and
    ``fb_out`` (n, 3) their feedback part (SPEC §3.4: roll, pitch minus the
    flat part of the reference, rad; thrust minus its flat part, N);
    integrates the position integrators in place.
    """
    for i in range(x.shape[0]):
        position_one(
            i,
            use_pid,
            armed,
            on_ground,
            saturated,
            x,
            ref_pos,
            ref_vel,
            ref_acc,
            ref_yaw,
            ib_gains,
            ib_chi,
            pid_gains,
            pid_chi,
            mass,
            limits,
            g,
            dt,
            thrust_out,
            att_out,
            fb_out,
        )


@njit(cache=True, inline="always", _nrt=False)
def attitude_one(
    i,
    use_pid,
    flat_ff,
    armed,
    on_ground,
    saturated,
    x,
    setpoint,
    fb,
    ref_acc,
    ref_jerk,
    ref_snap,
    tau,
    g,
    mass,
    ib_gains,
    fcoef,
    filt,
    att_ref,
    ib_chi,
    pid_gains,
    pid_chi,
    inertia_jr,
    mixer,
    motor_tau,
    rotor_prev,
    dt,
    torque_out,
    cmd_out,
):
    """:func:`attitude_kernel` for vehicle ``i`` only (the fused step calls it per vehicle)."""
    integrate = armed[i] and not on_ground[i] and not saturated[i]
    euler = euler_from_quat_one(x[i, 6], x[i, 7], x[i, 8], x[i, 9])
    omega = x[i, 10:13]
    eta_dot = euler_rates_one(euler[0], euler[1], omega[0], omega[1], omega[2])
    ref = att_ref[i]
    if flat_ff[i]:
        u1 = attitude_reference_one(
            setpoint[i], fb[i], fcoef[i], filt[i], ref_acc[i], ref_jerk[i], ref_snap[i], tau, g, mass[i], ref
        )
    else:
        if not use_pid[i]:
            filtered_reference_one(setpoint[i], fcoef[i], filt[i], ref)
        else:
            for a in range(3):
                ref[a, 0] = setpoint[i, a]
                ref[a, 1] = 0.0
                ref[a, 2] = 0.0
        u1 = mass[i] * _specific_thrust(ref_acc[i], ref_jerk[i], ref_snap[i], tau, g) + fb[i, 2]
    if use_pid[i]:
        t = pid.pid_attitude_one(
            setpoint[i], ref, flat_ff[i], euler, eta_dot, pid_gains[i], pid_chi[i], integrate, dt, inertia_jr[i]
        )
    else:
        w_r = -x[i, 13] + x[i, 14] - x[i, 15] + x[i, 16]  # SPEC §2 net rotor speed
        t = ib.ib_attitude_one(
            ref, euler, eta_dot, omega, ib_gains[i], ib_chi[i], integrate, dt, inertia_jr[i], inertia_jr[i, 3] * w_r
        )
    torque_out[i, 0] = t[0]
    torque_out[i, 1] = t[1]
    torque_out[i, 2] = t[2]
    if armed[i]:
        m = mixer[i]
        saturated[i] = mix_one(max(u1, 0.0), t[0], t[1], t[2], m[0], m[1], m[2], m[3], m[4], cmd_out[i])
        # Only in flight and within the mixer's range: on the ground (attitude held level) and in
        # saturation the mixer's output jumps between its limits, and a lead on those jumps chatters.
        lead = motor_tau[i] / dt if not on_ground[i] and not saturated[i] else 0.0
        for j in range(4):
            w_d = cmd_out[i, j]
            prev = rotor_prev[i, j]
            rotor_prev[i, j] = w_d
            if lead > 0.0 and math.isfinite(prev):  # SPEC §3.4: anticipate w' = (w_cmd - w) / tau_m
                cmd_out[i, j] = min(m[4], max(m[3], w_d + lead * (w_d - prev)))
    else:
        saturated[i] = False
        for j in range(4):
            cmd_out[i, j] = 0.0
            rotor_prev[i, j] = math.nan


@njit(cache=True, inline="always", _nrt=False)
def _specific_thrust(acc, jerk, snap, tau, g):
    """|a(tau) + g e3| of the reference ``tau`` after the position step, m/s^2 (flatness.flat_tilt_one's)."""
    h = 0.5 * tau * tau
    ax = acc[0] + jerk[0] * tau + snap[0] * h
    ay = acc[1] + jerk[1] * tau + snap[1] * h
    az = max(acc[2] + jerk[2] * tau + snap[2] * h + g, THRUST_Z_MIN_MPS2)
    return math.sqrt(ax * ax + ay * ay + az * az)


@njit(cache=True, _nrt=False)
def attitude_kernel(
    use_pid,
    flat_ff,
    armed,
    on_ground,
    saturated,
    x,
    setpoint,
    fb,
    ref_acc,
    ref_jerk,
    ref_snap,
    tau,
    g,
    mass,
    ib_gains,
    fcoef,
    filt,
    att_ref,
    ib_chi,
    pid_gains,
    pid_chi,
    inertia_jr,
    mixer,
    motor_tau,
    rotor_prev,
    dt,
    torque_out,
    cmd_out,
):
    """One attitude-loop step plus the SPEC §2 mixer for every vehicle.

    ``x`` (n, 17) packed plant state (quat 6:10, omega 10:13, rotors 13:17);
    ``setpoint`` (n, 3) the position loop's desired roll, pitch, yaw and
    ``fb`` (n, 3) its feedback part (:func:`position_kernel`); the reference's
    ``ref_acc``, ``ref_jerk``, ``ref_snap`` (n, 3) world ENU at the position
    step, ``tau`` s after it. Writes ``att_ref`` (n, 3, 3) (what the loop
    tracked: angle, rate, acceleration per axis), ``torque_out`` (n, 3) N m,
    ``cmd_out`` (n, 4) rotor commands (0 when disarmed) and ``saturated``
    (n,) in place; integrates the attitude integrators and command filters in
    place.
    """
    for i in range(x.shape[0]):
        attitude_one(
            i,
            use_pid,
            flat_ff,
            armed,
            on_ground,
            saturated,
            x,
            setpoint,
            fb,
            ref_acc,
            ref_jerk,
            ref_snap,
            tau,
            g,
            mass,
            ib_gains,
            fcoef,
            filt,
            att_ref,
            ib_chi,
            pid_gains,
            pid_chi,
            inertia_jr,
            mixer,
            motor_tau,
            rotor_prev,
            dt,
            torque_out,
            cmd_out,
        )
