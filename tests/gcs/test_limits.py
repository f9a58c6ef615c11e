"""A plan every vehicle can fly (gcs.limits, the adapters' limit parameters)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.autopilots.ardupilot import ArduPilotAdapter
from gcs.autopilots.base import KinematicLimits, fleet_limits
from gcs.autopilots.px4 import Px4Adapter
from gcs.formation.params import CoordinatorParams
from gcs.formation.profile import quintic_profile
from gcs.limits import climb_time_for, plan_needs, plan_within

ARDUCOPTER_DEFAULTS = KinematicLimits(
    speed_xy_mps=10.0,
    accel_xy_mps2=2.5,
    jerk_xy_mps3=5.0,
    speed_up_mps=2.5,
    speed_down_mps=1.5,
    accel_z_mps2=1.0,
    jerk_z_mps3=5.0,
    sources=(
        ("speed_xy_mps", "WPNAV_SPEED"),
        ("accel_xy_mps2", "WPNAV_ACCEL"),
        ("jerk_xy_mps3", "PSC_JERK_XY"),
        ("accel_z_mps2", "WPNAV_ACCEL_Z"),
    ),
)


def test_the_plan_is_lowered_to_the_slowest_vehicle_and_says_by_whom():
    px4 = KinematicLimits(speed_xy_mps=12.0, accel_xy_mps2=9.8, speed_up_mps=3.0)
    fleet, who = fleet_limits([(1, px4), (2, ARDUCOPTER_DEFAULTS)])
    assert fleet.accel_xy_mps2 == 2.5 and who["accel_xy_mps2"] == 2 and fleet.source("accel_xy_mps2") == "WPNAV_ACCEL"
    plan = plan_within(CoordinatorParams(), 5.0, 5.0, fleet, who)
    assert (plan.params.v_max_mps, plan.params.a_max_mps2, plan.params.j_max_mps3) == (2.0, 2.5, 5.0)
    assert any("acceleration 3 -> 2.5 m/s^2 (vehicle 2's WPNAV_ACCEL)" in c for c in plan.changes)
    # 5 m in 5 s peaks at 1.15 m/s^2: WPNAV_ACCEL_Z's 1 m/s^2 makes the climb longer
    assert plan.climb_time_s == pytest.approx(math.sqrt(10.0 / math.sqrt(3.0) * 5.0 / 1.0))
    t = np.linspace(0.0, plan.climb_time_s, 2001)
    _, zd, zdd = quintic_profile(t, 0.0, 5.0, plan.climb_time_s)
    assert np.max(np.abs(zdd)) <= 1.0 + 1e-9 and np.max(zd) <= 2.5


def test_a_fleet_that_allows_the_plan_changes_nothing():
    plan = plan_within(CoordinatorParams(), 5.0, 5.0, KinematicLimits(speed_xy_mps=12.0, accel_xy_mps2=9.8))
    assert plan.params == CoordinatorParams() and plan.climb_time_s == 5.0 and plan.changes == ()


def test_what_the_plan_needs_is_what_its_climb_and_masses_peak_at():
    needs = plan_needs(CoordinatorParams(), 5.0, 5.0)
    t = np.linspace(0.0, 5.0, 20001)
    _, zd, zdd = quintic_profile(t, 0.0, 5.0, 5.0)
    assert needs.speed_up_mps == pytest.approx(np.max(zd), rel=1e-6)
    assert needs.accel_z_mps2 == pytest.approx(np.max(np.abs(zdd)), rel=1e-5)
    assert needs.accel_xy_mps2 == 3.0 and needs.jerk_xy_mps3 == 10.0
    assert climb_time_for(5.0, needs.speed_up_mps, needs.accel_z_mps2, needs.jerk_z_mps3) == pytest.approx(5.0)
    assert plan_needs(CoordinatorParams(), -2.0, 4.0).speed_down_mps > 0.0


def test_the_adapters_name_the_firmwares_parameters_in_their_units():
    ap = {p.name: p for p in ArduPilotAdapter().limit_params()}
    assert ap["WPNAV_ACCEL"].to_si(250.0) == 2.5 and ap["WPNAV_ACCEL"].from_si(3.0) == 300.0
    assert ap["PSC_JERK_XY"].to_si(5.0) == 5.0 and ap["WPNAV_SPEED_DN"].limit == "speed_down_mps"
    px4 = {p.name: p for p in Px4Adapter().limit_params()}
    assert px4["MPC_TILTMAX_AIR"].to_si(45.0) == pytest.approx(9.80665)
    assert px4["MPC_TILTMAX_AIR"].from_si(px4["MPC_TILTMAX_AIR"].to_si(30.0)) == pytest.approx(30.0)
