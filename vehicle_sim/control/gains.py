"""Controller gains: pole placement, frozen gain sets and their parameter names.

Integral backstepping (SPEC §3.1-3.2, thesis eqs. 3.21-3.42)
-------------------------------------------------------------
Every IB loop (roll, pitch, yaw, x, y, z) has three gains ``c1, c2, lambda``
and the closed-loop error dynamics (SPEC §3.1)::

    chi' = e1,   e1' = -c1 e1 - lambda chi + e2,   e2' = -e1 - c2 e2

with characteristic polynomial

    s^3 + (c1 + c2) s^2 + (1 + lambda + c1 c2) s + lambda c2.

:func:`ib_gains_from_poles` places its three roots: with the desired
polynomial ``s^3 + a2 s^2 + a1 s + a0``, ``c1 = a2 - c2`` and
``lambda = a0 / c2`` reduce the middle coefficient to the cubic

    c2^3 - a2 c2^2 + (a1 - 1) c2 - a0 = 0,

whose real roots in ``(0, a2)`` all give the same poles; we take the one
with ``c1`` closest to ``c2`` (for a triple pole there is only one). The
thesis publishes no gains; ours, and why, are in ``docs/gains.md``. The PID
baseline's defaults have the same nominal poles (:func:`pid_gains_from_ib`).

Parameter names
---------------
The MAVLink parameter protocol (<= 16 characters, upper case) addresses
gains by name. IB names follow the thesis's own numbering of the gains
(eqs. 3.29-3.31, 3.37-3.39): roll ``IB_ROLL_C1 / IB_ROLL_C2 / IB_ROLL_LAM1``,
pitch ``IB_PITCH_C3 / _C4 / _LAM2``, yaw ``IB_YAW_C5 / _C6 / _LAM3``,
x ``IB_X_C7 / _C10 / _LAM4``, y ``IB_Y_C8 / _C11 / _LAM5``,
z ``IB_Z_C9 / _C12 / _LAM6``; the command filter of the desired angles
``IB_CMDF_OMEGA`` (rad/s) and ``IB_CMDF_ZETA``; the flat attitude references
(SPEC §3.4) ``IB_FLAT_FF`` (1 on, 0 off). PID names are
``PID_<AXIS>_P / _I / _D`` with AXIS in ROLL, PITCH, YAW, X, Y, Z, and
``PID_FLAT_FF`` (the same flat references for the PID, 0 by default). Limits are
``CTL_TILT_MAX`` (rad) and ``CTL_THR_MIN`` / ``CTL_THR_MAX`` (fractions of the
weight and of the maximum rotor thrust); ``CTL_MOT_FF`` (1 on, 0 off) has both
controllers anticipate the first-order motor lag (SPEC §3.4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

ATTITUDE_AXES: tuple[str, ...] = ("ROLL", "PITCH", "YAW")
POSITION_AXES: tuple[str, ...] = ("X", "Y", "Z")

# Thesis numbering of (c_first, c_second, lambda) per loop, eqs. 3.29-3.39.
_IB_THESIS_INDEX: dict[str, tuple[int, int, int]] = {
    "ROLL": (1, 2, 1),
    "PITCH": (3, 4, 2),
    "YAW": (5, 6, 3),
    "X": (7, 10, 4),
    "Y": (8, 11, 5),
    "Z": (9, 12, 6),
}


@dataclass(frozen=True)
class IBLoopGains:
    """Gains of one integral-backstepping loop (SPEC §3.1).

    ``c1`` (1/s) shapes the tracking error, ``c2`` (1/s) the rate error and
    ``lam`` (1/s^2) the integral; any positive values are stable.
    """

    c1: float
    c2: float
    lam: float

    def poles(self) -> np.ndarray:
        """Closed-loop poles: roots of s^3 + (c1+c2) s^2 + (1+lam+c1 c2) s + lam c2."""
        return np.roots([1.0, self.c1 + self.c2, 1.0 + self.lam + self.c1 * self.c2, self.lam * self.c2])


def ib_gains_from_poles(poles: tuple[complex, complex, complex] | list[complex]) -> IBLoopGains:
    """Solve ``c1, c2, lambda`` that put the IB error dynamics' poles at ``poles``.

    ``poles`` are three values in the open left half plane, complex ones in
    conjugate pairs. Raises ValueError if no positive gains realise them.
    """
    p = np.asarray(poles, dtype=complex)
    if p.shape != (3,) or np.any(p.real >= 0.0):
        raise ValueError(f"need three poles with negative real part, got {poles!r}")
    coeffs = np.poly(p)
    if np.max(np.abs(coeffs.imag)) > 1e-9 * np.max(np.abs(coeffs)):
        raise ValueError(f"poles {poles!r} are not closed under conjugation")
    _, a2, a1, a0 = coeffs.real
    roots = np.roots([1.0, -a2, a1 - 1.0, -a0])
    candidates = [r.real for r in roots if abs(r.imag) < 1e-9 * (1.0 + abs(r)) and 0.0 < r.real < a2]
    if not candidates:
        raise ValueError(f"poles {poles!r} cannot be placed with positive IB gains")
    c2 = min(candidates, key=lambda c: abs((a2 - c) - c))
    return IBLoopGains(c1=float(a2 - c2), c2=float(c2), lam=float(a0 / c2))


@dataclass(frozen=True)
class PIDLoopGains:
    """Gains of one PID loop: output = kp e + ki integral(e) + kd (derivative term).

    Attitude loops: e in rad, output angular acceleration in rad/s^2 (the
    controller multiplies by the inertia), derivative on the measured Euler
    rate. Position loops: e in m, output acceleration in m/s^2, derivative on
    the velocity error.
    """

    kp: float
    ki: float
    kd: float


def pid_gains_from_ib(loop: IBLoopGains) -> PIDLoopGains:
    """PID gains with the same nominal closed-loop poles as an IB loop.

    Expanding the IB law with ``e2 = c1 e1 + e1_dot + lam chi`` gives
    ``v = (1 + lam + c1 c2) e1 + (c1 + c2) e1_dot + lam c2 chi + eta_d_ddot``:
    a PID with ``kp = 1 + lam + c1 c2``, ``kd = c1 + c2``, ``ki = lam c2`` plus
    feed-forward. On a double integrator both have the characteristic
    polynomial of SPEC §3.1; what the PID lacks is the feed-forward of the
    desired angles' derivatives and the cancellation of the coupling terms.
    """
    return PIDLoopGains(kp=1.0 + loop.lam + loop.c1 * loop.c2, ki=loop.lam * loop.c2, kd=loop.c1 + loop.c2)


@dataclass(frozen=True)
class ControlLimits:
    """Safety limits shared by both controllers (SPEC §3.2)."""

    tilt_max_rad: float = math.radians(35.0)
    """Largest tilt of the thrust vector from vertical the position loop asks for."""
    thrust_min_frac: float = 0.2
    """Least collective thrust commanded in flight, as a fraction of the weight."""
    thrust_max_frac: float = 0.9
    """Largest collective thrust, as a fraction of the rotors' maximum (the rest is torque headroom)."""
    motor_lag_ff: bool = True
    """Anticipate the airframe's first-order motor lag in the rotor commands (SPEC §3.4)."""


# Default poles, rad/s (see docs/gains.md for the reasoning).
ATTITUDE_POLES_RADPS: tuple[float, float, float] = (-12.0, -12.0, -12.0)
YAW_POLES_RADPS: tuple[float, float, float] = (-6.0, -6.0, -6.0)
POSITION_POLES_RADPS: tuple[float, float, float] = (-3.0, -3.0, -3.0)


@dataclass(frozen=True)
class IBGains:
    """Integral-backstepping gain set of one vehicle (SPEC §3.1-3.2)."""

    roll: IBLoopGains = ib_gains_from_poles(ATTITUDE_POLES_RADPS)
    pitch: IBLoopGains = ib_gains_from_poles(ATTITUDE_POLES_RADPS)
    yaw: IBLoopGains = ib_gains_from_poles(YAW_POLES_RADPS)
    x: IBLoopGains = ib_gains_from_poles(POSITION_POLES_RADPS)
    y: IBLoopGains = ib_gains_from_poles(POSITION_POLES_RADPS)
    z: IBLoopGains = ib_gains_from_poles(POSITION_POLES_RADPS)
    cmd_filter_omega_radps: float = 60.0
    """Natural frequency of the 2nd-order command filter that yields phi_d, phi_d_dot, phi_d_ddot
    (docs/gains.md: 60 rad/s critically damped lags 33 ms instead of 50 ms at 40 rad/s)."""
    cmd_filter_zeta: float = 1.0
    """Damping of that filter (1: critically damped, no overshoot)."""
    flat_ff: bool = True
    """Flat attitude references (SPEC §3.4): roll and pitch and their derivatives from the
    reference's acceleration, jerk and snap, the command filter on the position loop's feedback
    part only. False: the whole desired attitude through the command filter (SPEC §3.1)."""
    limits: ControlLimits = ControlLimits()


# PID baseline defaults: the PID with IB's nominal poles (docs/gains.md), so the
# comparison isolates what IB adds (feed-forward and exact cancellation).
_PID_ATT = pid_gains_from_ib(ib_gains_from_poles(ATTITUDE_POLES_RADPS))
_PID_YAW = pid_gains_from_ib(ib_gains_from_poles(YAW_POLES_RADPS))
_PID_POS = pid_gains_from_ib(ib_gains_from_poles(POSITION_POLES_RADPS))


@dataclass(frozen=True)
class PIDGains:
    """Cascaded PID gain set of one vehicle (SPEC §3.3)."""

    roll: PIDLoopGains = _PID_ATT
    pitch: PIDLoopGains = _PID_ATT
    yaw: PIDLoopGains = _PID_YAW
    x: PIDLoopGains = _PID_POS
    y: PIDLoopGains = _PID_POS
    z: PIDLoopGains = _PID_POS
    flat_ff: bool = False
    """Give the attitude PID the same flat references as IB (SPEC §3.4): the error against them,
    the derivative term on the error's rate and their second derivative as feed-forward. False
    (the thesis's baseline): P and I on the raw desired angles, D on the measured rates."""
    limits: ControlLimits = ControlLimits()


# ---------------------------------------------------------------- parameter names

_LIMIT_PARAMS: dict[str, str] = {
    "CTL_TILT_MAX": "tilt_max_rad",
    "CTL_THR_MIN": "thrust_min_frac",
    "CTL_THR_MAX": "thrust_max_frac",
    "CTL_MOT_FF": "motor_lag_ff",
}
_SWITCHES = frozenset({"IB_FLAT_FF", "PID_FLAT_FF", "CTL_MOT_FF"})
"""Parameters that are switches: 1 on, 0 off."""


def _ib_param_map() -> dict[str, tuple[str, str]]:
    out: dict[str, tuple[str, str]] = {}
    for axis, (i1, i2, il) in _IB_THESIS_INDEX.items():
        loop = axis.lower()
        out[f"IB_{axis}_C{i1}"] = (loop, "c1")
        out[f"IB_{axis}_C{i2}"] = (loop, "c2")
        out[f"IB_{axis}_LAM{il}"] = (loop, "lam")
    out["IB_CMDF_OMEGA"] = ("", "cmd_filter_omega_radps")
    out["IB_CMDF_ZETA"] = ("", "cmd_filter_zeta")
    out["IB_FLAT_FF"] = ("", "flat_ff")
    return out


def _pid_param_map() -> dict[str, tuple[str, str]]:
    out: dict[str, tuple[str, str]] = {}
    for axis in ATTITUDE_AXES + POSITION_AXES:
        for letter, attr in (("P", "kp"), ("I", "ki"), ("D", "kd")):
            out[f"PID_{axis}_{letter}"] = (axis.lower(), attr)
    out["PID_FLAT_FF"] = ("", "flat_ff")
    return out


IB_PARAMS: dict[str, tuple[str, str]] = _ib_param_map()
"""IB parameter name -> (loop attribute or "" for the gain set itself, field)."""
PID_PARAMS: dict[str, tuple[str, str]] = _pid_param_map()
LIMIT_PARAMS: tuple[str, ...] = tuple(_LIMIT_PARAMS)


def gains_to_params(ib: IBGains, pid: PIDGains) -> dict[str, float]:
    """Flat ``{name: value}`` view of one vehicle's gains and limits (limits from ``ib``)."""
    out: dict[str, float] = {}
    for name, (loop, attr) in IB_PARAMS.items():
        out[name] = float(getattr(getattr(ib, loop) if loop else ib, attr))
    for name, (loop, attr) in PID_PARAMS.items():
        out[name] = float(getattr(getattr(pid, loop) if loop else pid, attr))
    for name, attr in _LIMIT_PARAMS.items():
        out[name] = float(getattr(ib.limits, attr))
    return out


def set_param(ib: IBGains, pid: PIDGains, name: str, value: float) -> tuple[IBGains, PIDGains]:
    """Return ``(ib, pid)`` with parameter ``name`` set to ``value``.

    Raises KeyError for an unknown name and ValueError for a value that is
    not finite or out of range (gains must be positive, ``ki`` and ``kd``
    non-negative, the tilt limit in (0, 80 deg], thrust fractions in (0, 1],
    switches 0 or 1). Limits are shared: they are written to both gain sets.
    """
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"parameter {name}: value {value} is not finite")
    if name in _SWITCHES:
        if value not in (0.0, 1.0):
            raise ValueError(f"parameter {name}: {value} out of range (a switch: 0 or 1)")
        on = value == 1.0
        if name == "IB_FLAT_FF":
            return replace(ib, flat_ff=on), pid
        if name == "PID_FLAT_FF":
            return ib, replace(pid, flat_ff=on)
        limits = replace(ib.limits, motor_lag_ff=on)
        return replace(ib, limits=limits), replace(pid, limits=limits)
    if name in IB_PARAMS:
        loop, attr = IB_PARAMS[name]
        if value <= 0.0 or (attr == "cmd_filter_zeta" and value > 5.0):
            raise ValueError(f"parameter {name}: {value} out of range (must be > 0)")
        if loop:
            return replace(ib, **{loop: replace(getattr(ib, loop), **{attr: value})}), pid
        return replace(ib, **{attr: value}), pid
    if name in PID_PARAMS:
        loop, attr = PID_PARAMS[name]
        if value < 0.0 or (attr == "kp" and value == 0.0):
            raise ValueError(f"parameter {name}: {value} out of range (P must be > 0, I and D >= 0)")
        return ib, replace(pid, **{loop: replace(getattr(pid, loop), **{attr: value})})
    if name in _LIMIT_PARAMS:
        attr = _LIMIT_PARAMS[name]
        if attr == "tilt_max_rad":
            ok = 0.0 < value <= math.radians(80.0)
        else:
            ok = 0.0 < value <= 1.0
        if not ok:
            raise ValueError(f"parameter {name}: {value} out of range")
        limits = replace(ib.limits, **{attr: value})
        return replace(ib, limits=limits), replace(pid, limits=limits)
    raise KeyError(f"unknown parameter {name!r}")
