"""A plan every vehicle can fly: the coordinator's limits and the climb against the vehicles' own (pure).

An autopilot follows external setpoints within its own kinematic limits (its parameters, read by
:meth:`gcs.autopilots.base.AutopilotAdapter.read_limits`). ArduCopter shapes a GUIDED target that
asks more, and flies it late; the separation guard and the convergence rule then reason about a plan
the vehicles are not flying. So the ground station either plans within the slowest vehicle's limits
(:func:`plan_within`) or, with the mission's consent, raises the vehicles' limits to the plan's
needs (:func:`plan_needs`).

The horizontal plan is the coordinator's virtual masses (SPEC §5): their speed, acceleration and
jerk never exceed ``v_max_mps``, ``a_max_mps2``, ``j_max_mps3``. The vertical plan is the quintic
climb of height ``h`` over ``T`` (SPEC §5), whose peaks are a speed of ``15 h / (8 T)``, an
acceleration of ``10 h / (sqrt(3) T^2)`` and a jerk of ``60 h / T^3``; a climb too brisk for a
vehicle is made longer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from gcs.autopilots.base import KinematicLimits
from gcs.formation.params import CoordinatorParams
from gcs.formation.profile import QUINTIC_PEAK_ACCEL, QUINTIC_PEAK_JERK, QUINTIC_PEAK_SPEED


@dataclass(frozen=True)
class Plan:
    """The coordinator's parameters and the climb duration the ground station flies."""

    params: CoordinatorParams
    climb_time_s: float
    changes: tuple[str, ...] = ()
    """What was lowered or lengthened, and by which vehicle's parameter, in words."""


def climb_time_for(climb_m: float, speed_mps: float | None, accel_mps2: float | None, jerk_mps3: float | None) -> float:
    """The shortest quintic climb of ``climb_m`` (> 0) whose peaks respect the given limits, s."""
    t = 0.0
    if speed_mps:
        t = max(t, QUINTIC_PEAK_SPEED * climb_m / speed_mps)
    if accel_mps2:
        t = max(t, math.sqrt(QUINTIC_PEAK_ACCEL * climb_m / accel_mps2))
    if jerk_mps3:
        t = max(t, (QUINTIC_PEAK_JERK * climb_m / jerk_mps3) ** (1.0 / 3.0))
    return t


def plan_within(
    params: CoordinatorParams,
    climb_m: float,
    climb_time_s: float,
    limits: KinematicLimits,
    who: dict[str, int] | None = None,
) -> Plan:
    """The mission's plan lowered to ``limits`` (the fleet's tightest, :func:`gcs.autopilots.base.fleet_limits`);
    ``climb_m`` is the climb's height (negative: a descent), ``who`` which vehicle set each limit."""
    who = who or {}
    changes = []

    def tighter(name: str, mine: float, limit: str, unit: str) -> float:
        theirs = getattr(limits, limit)
        if theirs is None or theirs >= mine:
            return mine
        by = f"vehicle {who[limit]}'s {limits.source(limit)}" if limit in who else limits.source(limit)
        changes.append(f"{name} {mine:g} -> {theirs:g} {unit} ({by})")
        return theirs

    new = replace(
        params,
        v_max_mps=tighter("speed", params.v_max_mps, "speed_xy_mps", "m/s"),
        a_max_mps2=tighter("acceleration", params.a_max_mps2, "accel_xy_mps2", "m/s^2"),
        j_max_mps3=tighter("jerk", params.j_max_mps3, "jerk_xy_mps3", "m/s^3"),
    )
    t = climb_time_s
    if climb_m != 0.0:
        speed = limits.speed_up_mps if climb_m > 0.0 else limits.speed_down_mps
        needed = climb_time_for(abs(climb_m), speed, limits.accel_z_mps2, limits.jerk_z_mps3)
        if needed > t:
            binding = [
                f
                for f in ("speed_up_mps" if climb_m > 0 else "speed_down_mps", "accel_z_mps2", "jerk_z_mps3")
                if getattr(limits, f) is not None
            ]
            names = ", ".join(limits.source(f) for f in binding if limits.source(f))
            changes.append(f"climb {t:g} -> {needed:.2f} s ({names})")
            t = needed
    return Plan(new, t, tuple(changes))


def plan_needs(params: CoordinatorParams, climb_m: float, climb_time_s: float) -> KinematicLimits:
    """What the mission's plan asks of a vehicle: the limits a vehicle must allow to fly it as planned."""
    h, t = abs(climb_m), climb_time_s
    vertical = (
        {}
        if h == 0.0
        else {
            "speed_up_mps" if climb_m > 0 else "speed_down_mps": QUINTIC_PEAK_SPEED * h / t,
            "accel_z_mps2": QUINTIC_PEAK_ACCEL * h / t**2,
            "jerk_z_mps3": QUINTIC_PEAK_JERK * h / t**3,
        }
    )
    return KinematicLimits(
        speed_xy_mps=params.v_max_mps, accel_xy_mps2=params.a_max_mps2, jerk_xy_mps3=params.j_max_mps3, **vertical
    )


__all__ = ["Plan", "climb_time_for", "plan_needs", "plan_within"]
