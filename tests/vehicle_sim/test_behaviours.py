"""The autonomous modes' behaviours: the setpoints they give, one vehicle or a batch at once."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_sim.autopilots import make_personality
from vehicle_sim.behaviours import (
    LAND_FAST_ABOVE_M,
    RTL_HOME_RADIUS_M,
    LimitArrays,
    RtlPhase,
    hold_setpoint,
    land_setpoint,
    rtl_setpoint,
    takeoff_setpoint,
)


@pytest.fixture(params=["px4", "ardupilot"])
def limits(request):
    return make_personality(request.param, 1).motion_limits()


def _lim(limits, n: int) -> LimitArrays:
    return LimitArrays.of([limits] * n)


def test_limit_arrays_gather_each_vehicle_s_limits(limits):
    """LimitArrays.of: one (n,) array per field, in vehicle order."""
    px4 = make_personality("px4", 1).motion_limits()
    lim = LimitArrays.of([limits, px4])
    assert lim.land_down_mps.tolist() == [limits.land_down_mps, px4.land_down_mps]
    assert lim.rtl_alt_m.shape == (2,)


def test_land_descends_fast_high_slow_low_and_keeps_descending_once_landed(limits):
    """LAND: the fast speed more than LAND_FAST_ABOVE_M over home, the landing speed below; over the
    position held; landed, it asks for the descent where it is, with no climb allowed."""
    home = np.zeros((3, 3))
    pos = np.array([[1.0, 2.0, -(LAND_FAST_ABOVE_M + 5.0)], [1.0, 2.0, -3.0], [0.4, -0.2, 0.0]])
    hold_xy = np.array([[5.0, 6.0, 0.0], [5.0, 6.0, 0.0], [5.0, 6.0, 0.0]])
    landed = np.array([False, False, True])
    sp = land_setpoint(hold_xy, pos, home, landed, _lim(limits, 3))
    assert sp.vel_ned_mps[:, 2].tolist() == [limits.down_mps, limits.land_down_mps, limits.land_down_mps]
    assert np.isnan(sp.pos_ned_m[:, 2]).all()
    assert sp.pos_ned_m[:2, :2].tolist() == [[5.0, 6.0], [5.0, 6.0]]
    assert sp.pos_ned_m[2, :2].tolist() == [0.4, -0.2]  # landed: where it is
    assert sp.limits_mps.tolist() == [
        [limits.cruise_mps, limits.up_mps, limits.down_mps],
        [limits.cruise_mps, limits.up_mps, limits.land_down_mps],
        [limits.cruise_mps, 0.0, limits.land_down_mps],
    ]
    assert (sp.acc_ned_mps2 == 0.0).all() and (sp.vel_ned_mps[:, :2] == 0.0).all()


def test_a_batch_is_its_vehicles_one_by_one(limits):
    """Every behaviour gives a batch what it gives each of its vehicles alone (batch of one)."""
    rng = np.random.default_rng(3)
    n = 6
    pos = rng.normal(0.0, 8.0, (n, 3))
    hold = rng.normal(0.0, 8.0, (n, 3))
    home = rng.normal(0.0, 1.0, (n, 3))
    landed = rng.random(n) < 0.4
    phase = rng.integers(0, 3, n)
    lim = _lim(limits, n)
    one = _lim(limits, 1)
    batched = {
        "takeoff": takeoff_setpoint(hold, lim),
        "hold": hold_setpoint(hold, pos, landed, lim),
        "land": land_setpoint(hold, pos, home, landed, lim),
        "rtl": rtl_setpoint(phase, pos, hold, home, landed, lim),
    }
    for i in range(n):
        r = slice(i, i + 1)
        alone = {
            "takeoff": takeoff_setpoint(hold[r], one),
            "hold": hold_setpoint(hold[r], pos[r], landed[r], one),
            "land": land_setpoint(hold[r], pos[r], home[r], landed[r], one),
            "rtl": rtl_setpoint(phase[r], pos[r], hold[r], home[r], landed[r], one),
        }
        for name, got in batched.items():
            want = alone[name]
            if name == "rtl":
                assert got[0][i] == want[0][0]
                got, want = got[1], want[1]
            for a, b in zip(got, want):
                np.testing.assert_array_equal(a[i], b[0], err_msg=name)


def test_hold_holds_where_the_mode_began_unless_landed(limits):
    """HOLD: the held point at cruise speed in the air; landed, where the vehicle is at the smoother's limit."""
    hold = np.array([[1.0, 1.0, -5.0], [1.0, 1.0, -5.0]])
    pos = np.array([[0.0, 0.0, -4.0], [0.3, 0.2, 0.0]])
    sp = hold_setpoint(hold, pos, np.array([False, True]), _lim(limits, 2))
    assert sp.pos_ned_m.tolist() == [[1.0, 1.0, -5.0], [0.3, 0.2, 0.0]]
    assert sp.limits_mps[:, 0].tolist() == [limits.cruise_mps, limits.horizontal_mps]
    assert (sp.vel_ned_mps == 0.0).all()


def test_takeoff_climbs_to_its_target_at_the_takeoff_speed(limits):
    """TAKEOFF: the target point, at the personality's take-off climb speed."""
    sp = takeoff_setpoint(np.array([[0.0, 0.0, -2.5]]), _lim(limits, 1))
    assert sp.pos_ned_m.tolist() == [[0.0, 0.0, -2.5]]
    assert sp.limits_mps.tolist() == [[limits.horizontal_mps, limits.takeoff_up_mps, limits.down_mps]]


def test_rtl_climbs_returns_and_lands(limits):
    """RTL: climb over where it began to the return altitude, fly home at it, land over home; near
    home or landed it lands at once."""
    lim = _lim(limits, 1)
    home = np.zeros((1, 3))
    hold = np.array([[20.0, 0.0, -2.0]])
    climb_z = min(-2.0, -limits.rtl_alt_m)
    phase, sp = rtl_setpoint([RtlPhase.CLIMB], np.array([[20.0, 0.0, -2.0]]), hold, home, np.array([False]), lim)
    assert phase.tolist() == [RtlPhase.CLIMB]
    assert sp.pos_ned_m.tolist() == [[20.0, 0.0, climb_z]]
    phase, sp = rtl_setpoint(phase, np.array([[20.0, 0.0, climb_z]]), hold, home, np.array([False]), lim)
    assert phase.tolist() == [RtlPhase.RETURN]
    assert sp.pos_ned_m.tolist() == [[0.0, 0.0, climb_z]]
    assert sp.limits_mps.tolist() == [[limits.cruise_mps, limits.up_mps, limits.down_mps]]
    near = RTL_HOME_RADIUS_M * 0.2
    phase, sp = rtl_setpoint(phase, np.array([[near, 0.0, climb_z]]), hold, home, np.array([False]), lim)
    assert phase.tolist() == [RtlPhase.LAND]
    assert sp.pos_ned_m[0, :2].tolist() == [0.0, 0.0] and math.isnan(sp.pos_ned_m[0, 2])
    assert sp.vel_ned_mps[0, 2] > 0.0
    phase, _ = rtl_setpoint([RtlPhase.CLIMB], np.array([[0.5, 0.0, -2.0]]), hold, home, np.array([False]), lim)
    assert phase.tolist() == [RtlPhase.LAND]  # began within RTL_HOME_RADIUS_M of home
    phase, _ = rtl_setpoint([RtlPhase.CLIMB], np.array([[20.0, 0.0, 0.0]]), hold, home, np.array([True]), lim)
    assert phase.tolist() == [RtlPhase.LAND]  # on the ground


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_the_node_flies_its_autonomous_modes_through_the_behaviours(profile):
    """A VehicleNode in LAND, RTL and HOLD commands what the batched behaviours give its one row
    (formation_mc calls the same functions for its landing vehicles)."""
    from geoframes.geodesy import GeodeticPoint
    from vehicle_sim.airframe import load_airframe
    from vehicle_sim.autopilots.base import Behaviour
    from vehicle_sim.node import NodeConfig, VehicleNode
    from vehicle_sim.sim import VehicleBatch

    batch = VehicleBatch(
        load_airframe("os4"), 1, rng=np.random.default_rng(1), start_pos_enu_m=np.array([[0.0, 0.0, 3.0]])
    )
    node = VehicleNode(
        batch,
        0,
        make_personality(profile, 1),
        [],
        NodeConfig(sysid=1, home=GeodeticPoint(47.397742, 8.545594, 488.0), origin_delay_s=0.0, ready_delay_s=0.0),
    )
    assert node.arm() is None
    lim = LimitArrays.of([node.ap.motion_limits()])
    for behaviour in (Behaviour.LAND, Behaviour.RTL, Behaviour.HOLD):
        assert node.request_mode(node.ap.mode_for(behaviour)) is None
        assert node.effective_behaviour() is behaviour
        pos = node.pos_ned()[None]
        hold = node._hold_ned[None]
        home = node.home_ned[None]
        landed = np.array([node.landed])
        phase_before = node.rtl_phase
        cmd, limits = node._behaviour_command()
        if behaviour is Behaviour.LAND:
            want = land_setpoint(hold, pos, home, landed, lim)
        elif behaviour is Behaviour.RTL:
            phase, want = rtl_setpoint([phase_before], pos, hold, home, landed, lim)
            assert node.rtl_phase == phase[0]
        else:
            want = hold_setpoint(hold, pos, landed, lim)
        np.testing.assert_array_equal(cmd.pos_ned_m, want.pos_ned_m[0])
        np.testing.assert_array_equal(cmd.vel_ned_mps, want.vel_ned_mps[0])
        assert list(limits) == want.limits_mps[0].tolist()
        assert math.isnan(cmd.yaw_ned_rad) and math.isnan(cmd.yaw_rate_ned_radps)  # heading held
