"""What a vehicle flies in its autonomous modes: take-off, land, return, hold (pure, batched).

Each behaviour is a function from the state of ``n`` vehicles to the command their reference
smoother follows that position step: a :class:`BehaviourSetpoint` of ``(n, 3)`` position,
velocity and acceleration targets in local NED (NaN: that axis is not commanded) and the
``(n, 3)`` speed limits (horizontal, up, down) the smoother saturates at. The heading is not
commanded: every behaviour holds the heading the vehicle has. A single vehicle is a batch of one
(:class:`vehicle_sim.node.VehicleNode` calls them with one row); ``formation_mc`` calls
:func:`land_setpoint` for all the vehicles of a batch at once.

The speed limits come from the personality (:meth:`vehicle_sim.autopilots.base.Personality.motion_limits`),
gathered into :class:`LimitArrays`; nothing here knows which autopilot it flies for.

Frames and units: local NED (m, m/s, m/s^2), z down, heights above home ``home_z - z``.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from vehicle_sim.autopilots.base import MotionLimits

LAND_FAST_ABOVE_M = 10.0
"""LAND descends at the fast speed (``MotionLimits.down_mps``) above this height over home and at
the landing speed (``MotionLimits.land_down_mps``) below it, m."""
RTL_HOME_RADIUS_M = 1.0
"""RTL: within this horizontal distance of home when the mode starts it lands at once; the return
leg ends within 0.3 times it, m."""
RTL_RETURN_ALTITUDE_MARGIN_M = 0.3
"""RTL: the climb is done within this of the return altitude, m."""


class RtlPhase(IntEnum):
    """Where a vehicle is in its return (an int, so a batch keeps its phases in one array)."""

    CLIMB = 0
    RETURN = 1
    LAND = 2


class LimitArrays(NamedTuple):
    """The :class:`~vehicle_sim.autopilots.base.MotionLimits` of ``n`` vehicles, one ``(n,)`` array per field."""

    horizontal_mps: np.ndarray
    cruise_mps: np.ndarray
    up_mps: np.ndarray
    down_mps: np.ndarray
    takeoff_up_mps: np.ndarray
    land_down_mps: np.ndarray
    rtl_alt_m: np.ndarray

    @classmethod
    def of(cls, limits: Sequence[MotionLimits]) -> LimitArrays:
        """The limits of each vehicle in ``limits`` (one per vehicle, in batch order)."""
        return cls(*(np.array([getattr(x, name) for x in limits], dtype=float) for name in cls._fields))

    def take(self, rows: np.ndarray) -> LimitArrays:
        """The limits of the vehicles ``rows`` (indices or a boolean mask), in that order."""
        return LimitArrays(*(field[rows] for field in self))


class BehaviourSetpoint(NamedTuple):
    """What the reference smoother of ``n`` vehicles follows (local NED; NaN: not commanded)."""

    pos_ned_m: np.ndarray
    """(n, 3) position target, m."""
    vel_ned_mps: np.ndarray
    """(n, 3) velocity target (feed-forward where a position is given), m/s."""
    acc_ned_mps2: np.ndarray
    """(n, 3) acceleration feed-forward, m/s^2."""
    limits_mps: np.ndarray
    """(n, 3) speed limits of the smoother: horizontal, up, down, m/s."""


def _limits(horizontal: np.ndarray, up: np.ndarray, down: np.ndarray) -> np.ndarray:
    h, u, d = np.broadcast_arrays(horizontal, up, down)
    out = np.empty(h.shape + (3,))
    out[..., 0], out[..., 1], out[..., 2] = h, u, d
    return out


def takeoff_setpoint(target_ned_m: np.ndarray, lim: LimitArrays) -> BehaviourSetpoint:
    """Climb to ``target_ned_m`` ((n, 3), the point above where the take-off began) at the take-off speed."""
    target = np.array(target_ned_m, dtype=float)
    zeros = np.zeros_like(target)
    return BehaviourSetpoint(target, zeros, zeros.copy(), _limits(lim.horizontal_mps, lim.takeoff_up_mps, lim.down_mps))


def hold_setpoint(
    hold_ned_m: np.ndarray, pos_ned_m: np.ndarray, landed: np.ndarray, lim: LimitArrays
) -> BehaviourSetpoint:
    """Hold ``hold_ned_m`` ((n, 3), where the mode began) at cruise speed; a landed vehicle (``landed``
    (n,) bool) holds where it is (``pos_ned_m`` (n, 3)) instead."""
    landed = np.asarray(landed, dtype=bool)
    target = np.where(landed[:, None], pos_ned_m, hold_ned_m).astype(float)
    zeros = np.zeros_like(target)
    horizontal = np.where(landed, lim.horizontal_mps, lim.cruise_mps)
    return BehaviourSetpoint(target, zeros, zeros.copy(), _limits(horizontal, lim.up_mps, lim.down_mps))


def land_setpoint(
    xy_ned_m: np.ndarray, pos_ned_m: np.ndarray, home_ned_m: np.ndarray, landed: np.ndarray, lim: LimitArrays
) -> BehaviourSetpoint:
    """Descend over ``xy_ned_m`` ((n, >=2): the horizontal position held, where the mode began or home).

    The descent speed is ``lim.down_mps`` more than :data:`LAND_FAST_ABOVE_M` over home
    (``home_ned_m`` (n, 3)) and ``lim.land_down_mps`` below. A vehicle that touched down (``landed``
    (n,) bool) keeps asking for the descent where it is, with no climb allowed, as PX4's land
    detector spools the motors down once it sees ground contact: holding the ground height instead
    leaves the thrust near the weight, and in turbulence every downward gust lifts the vehicle off
    again, so it never stays landed long enough to disarm.
    """
    pos = np.asarray(pos_ned_m, dtype=float)
    landed = np.asarray(landed, dtype=bool)
    height_m = home_ned_m[:, 2] - pos[:, 2]
    speed = np.where(height_m > LAND_FAST_ABOVE_M, lim.down_mps, lim.land_down_mps)
    n = pos.shape[0]
    target = np.empty((n, 3))
    target[:, :2] = np.where(landed[:, None], pos[:, :2], xy_ned_m[:, :2])
    target[:, 2] = np.nan
    vel = np.zeros((n, 3))
    vel[:, 2] = speed
    up = np.where(landed, 0.0, lim.up_mps)
    return BehaviourSetpoint(target, vel, np.zeros((n, 3)), _limits(lim.cruise_mps, up, speed))


def rtl_climb_z_m(hold_ned_m: np.ndarray, home_ned_m: np.ndarray, lim: LimitArrays) -> np.ndarray:
    """(n,) NED z of the return leg: the return altitude over home, or higher where the mode began."""
    return np.minimum(hold_ned_m[:, 2], home_ned_m[:, 2] - lim.rtl_alt_m)


def rtl_setpoint(
    phase: np.ndarray,
    pos_ned_m: np.ndarray,
    hold_ned_m: np.ndarray,
    home_ned_m: np.ndarray,
    landed: np.ndarray,
    lim: LimitArrays,
) -> tuple[np.ndarray, BehaviourSetpoint]:
    """Return to home: climb over where the mode began (``hold_ned_m`` (n, 3)), fly home at the return
    altitude, land there (:func:`land_setpoint` over ``home_ned_m``).

    ``phase`` ((n,) :class:`RtlPhase` values) is where each vehicle is; returns its phase after this
    step and the setpoint. A phase only moves on: CLIMB -> RETURN once within
    :data:`RTL_RETURN_ALTITUDE_MARGIN_M` of the return altitude (straight to LAND when already within
    :data:`RTL_HOME_RADIUS_M` of home, or landed), RETURN -> LAND within 0.3 x that radius of home.
    """
    pos = np.asarray(pos_ned_m, dtype=float)
    landed = np.asarray(landed, dtype=bool)
    phase = np.array(phase, dtype=np.int64)
    horiz_dist_m = np.hypot(pos[:, 0] - home_ned_m[:, 0], pos[:, 1] - home_ned_m[:, 1])
    climb_z = rtl_climb_z_m(hold_ned_m, home_ned_m, lim)
    climbing = phase == RtlPhase.CLIMB
    to_land = climbing & ((horiz_dist_m < RTL_HOME_RADIUS_M) | landed)
    to_return = climbing & ~to_land & (pos[:, 2] <= climb_z + RTL_RETURN_ALTITUDE_MARGIN_M)
    phase[to_land] = RtlPhase.LAND
    phase[to_return] = RtlPhase.RETURN
    phase[(phase == RtlPhase.RETURN) & (horiz_dist_m < RTL_HOME_RADIUS_M * 0.3)] = RtlPhase.LAND
    out = land_setpoint(home_ned_m, pos, home_ned_m, landed, lim)
    flying = phase != RtlPhase.LAND
    if flying.any():
        target, vel, acc, limits = out
        xy = np.where((phase == RtlPhase.CLIMB)[:, None], hold_ned_m[:, :2], home_ned_m[:, :2])
        target[flying, :2] = xy[flying]
        target[flying, 2] = climb_z[flying]
        vel[flying] = 0.0
        limits[flying] = _limits(lim.cruise_mps, lim.up_mps, lim.down_mps)[flying]
    return phase, out
