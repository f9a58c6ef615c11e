"""ArduPilot personality, in process (pymavlink ground station on an in-memory link, simulated time)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.vehicle_sim.mavlink.harness import Harness

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
STABILIZE, GUIDED, LOITER, RTL, LAND = 0, 4, 5, 6, 9
POS_ONLY = 0b110111111000
VEL_ONLY = 0b110111000111


def hello(h: Harness) -> None:
    """The ground station speaks first (ArduPilot streams only after hearing a packet)."""
    h.send(h.dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    h.run(0.05)


def guided_takeoff(h: Harness, alt_m: float = 3.0) -> None:
    assert h.set_mode_apm(GUIDED) == ACCEPTED
    assert h.command(400, 1) == ACCEPTED
    assert h.command(22, 0, 0, 0, 0, 0, 0, alt_m) == ACCEPTED
    assert h.run_until(lambda: h.pos_ned()[2] < -(alt_m - 0.1), 15.0)
    h.run(1.0)


def test_heartbeat_and_streams_only_after_a_packet_arrives():
    h = Harness("ardupilot")
    h.run(2.1)
    assert {m.get_type() for m in h.received} == {"HEARTBEAT"}
    hb = h.last("HEARTBEAT")
    assert hb.autopilot == 3 and hb.custom_mode == STABILIZE and hb.type == 2
    hello(h)
    h.run(2.0)
    names = {m.get_type() for m in h.received}
    assert {"ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE"} <= names
    assert len(h.of_type("ATTITUDE")) == pytest.approx(8, abs=1)  # SR default 4 Hz


def test_prearm_refusal_and_position_modes_before_origin():
    h = Harness("ardupilot", origin_delay_s=1.0, ready_delay_s=2.0)
    hello(h)
    assert h.command(400, 1) == FAILED
    assert "PreArm: Need Position Estimate" in h.texts()
    # disarmed, ArduCopter allows every mode (the arming checks guard the take-off), position or not
    assert h.set_mode_apm(GUIDED) == ACCEPTED
    assert h.node.mode.name == "GUIDED"
    assert not any("requires position" in t for t in h.texts())
    h.run(0.5)
    assert not h.of_type("LOCAL_POSITION_NED")
    assert h.last("GLOBAL_POSITION_INT").lat == 0
    h.run(0.7)
    assert h.set_mode_apm(GUIDED) == ACCEPTED
    assert h.command(400, 1) == FAILED
    h.run(1.0)
    assert h.command(400, 1) == ACCEPTED
    h.run(1.0)
    assert h.of_type("LOCAL_POSITION_NED")


def test_takeoff_only_when_armed_landed_and_guided():
    h = Harness("ardupilot")
    hello(h)
    assert h.command(22, 0, 0, 0, 0, 0, 0, 3.0) == FAILED  # disarmed, STABILIZE
    assert h.command(400, 1) == ACCEPTED
    assert h.command(22, 0, 0, 0, 0, 0, 0, 3.0) == FAILED  # armed but STABILIZE
    assert h.set_mode_apm(GUIDED) == ACCEPTED
    assert h.command(22, 0, 0, 0, 0, 0, 0, 3.0) == ACCEPTED
    assert h.run_until(lambda: h.pos_ned()[2] < -2.9, 15.0)
    assert h.node.mode.name == "GUIDED"
    assert h.command(22, 0, 0, 0, 0, 0, 0, 5.0) == FAILED  # not landed


def test_guided_arm_takeoff_position_target_sequence():
    h = Harness("ardupilot")
    hello(h)
    guided_takeoff(h, 3.0)
    np.testing.assert_allclose(h.pos_ned(), [0.0, 0.0, -3.0], atol=0.1)
    h.setpoint_local(POS_ONLY, pos=(2.0, -1.0, -4.0))  # once: position targets persist
    h.run(10.0)
    np.testing.assert_allclose(h.pos_ned(), [2.0, -1.0, -4.0], atol=0.1)
    assert h.node.mode.name == "GUIDED"
    assert h.last("HEARTBEAT").custom_mode == GUIDED
    assert h.last("EXTENDED_SYS_STATE").landed_state == 2


def test_position_target_ignored_on_ground_until_takeoff():
    h = Harness("ardupilot")
    hello(h)
    assert h.set_mode_apm(GUIDED) == ACCEPTED
    assert h.command(400, 1) == ACCEPTED
    for _ in range(20):
        h.setpoint_local(POS_ONLY, pos=(0.0, 0.0, -3.0))
        h.run(0.1)
    assert abs(h.pos_ned()[2]) < 0.05


def test_velocity_target_times_out_and_vehicle_stops():
    h = Harness("ardupilot")
    hello(h)
    guided_takeoff(h, 3.0)
    h.setpoint_local(VEL_ONLY, vel=(1.0, 0.0, 0.0))  # once; GUID_TIMEOUT is 3 s
    h.run(2.5)
    assert h.node.vel_ned()[0] == pytest.approx(1.0, abs=0.1)
    h.run(3.0)
    assert abs(h.node.vel_ned()[0]) < 0.05
    stop_x = h.pos_ned()[0]
    assert 2.5 < stop_x < 4.5
    h.run(2.0)
    assert h.pos_ned()[0] == pytest.approx(stop_x, abs=0.05)


def test_group_semantics_of_type_mask():
    h = Harness("ardupilot")
    hello(h)
    guided_takeoff(h, 3.0)
    # Only X_IGNORE set: ArduPilot still uses the whole position (a group is ignored only as a whole).
    h.setpoint_local(POS_ONLY | 0, pos=(1.0, 1.0, -3.0))
    h.setpoint_local(0b110111111001, pos=(1.5, 1.0, -3.0))
    h.run(6.0)
    np.testing.assert_allclose(h.pos_ned(), [1.5, 1.0, -3.0], atol=0.1)
    # Position + acceleration without velocity is not a valid combination: the vehicle stops.
    h.setpoint_local(0b110000111000, pos=(5.0, 5.0, -3.0), acc=(0.0, 0.0, 0.0))
    h.run(4.0)
    np.testing.assert_allclose(h.pos_ned(), [1.5, 1.0, -3.0], atol=0.15)


def test_body_ned_is_an_offset_and_targets_ignored_outside_guided():
    h = Harness("ardupilot")
    hello(h)
    guided_takeoff(h, 3.0)
    h.setpoint_local(POS_ONLY, frame=8, pos=(1.0, 0.0, 0.0))  # BODY_NED: 1 m ahead (facing north)
    h.run(5.0)
    np.testing.assert_allclose(h.pos_ned(), [1.0, 0.0, -3.0], atol=0.1)
    assert h.set_mode_apm(LOITER) == ACCEPTED
    h.setpoint_local(POS_ONLY, pos=(5.0, 0.0, -3.0))
    h.run(3.0)
    np.testing.assert_allclose(h.pos_ned(), [1.0, 0.0, -3.0], atol=0.1)


def test_mode_numbers_set_mode_message_and_unknown_modes():
    h = Harness("ardupilot")
    hello(h)
    assert h.set_mode_apm(1) == FAILED  # ACRO is not simulated
    h.send(h.dialect.MAVLink_set_mode_message(1, 1, GUIDED))  # what MAVProxy / pymavlink set_mode send
    h.run(1.1)
    assert h.last("HEARTBEAT").custom_mode == GUIDED
    assert h.set_mode_apm(3) == FAILED  # AUTO without a mission
    assert h.set_mode_apm(17) == ACCEPTED  # BRAKE
    assert h.node.mode.name == "BRAKE"


def test_land_and_rtl():
    h = Harness("ardupilot")
    hello(h)
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"RTL_ALT", 400.0, 9))
    guided_takeoff(h, 3.0)
    h.setpoint_local(POS_ONLY, pos=(4.0, 0.0, -3.0))
    h.run(6.0)
    assert h.set_mode_apm(RTL) == ACCEPTED
    assert h.run_until(lambda: not h.node.armed, 40.0)
    assert np.hypot(*h.pos_ned()[:2]) < 0.3
    assert h.node.mode.name == "RTL"  # ArduPilot stays in the mode after the auto-disarm
    assert h.command(400, 1) == FAILED  # RTL is not an armable mode


def test_params_c_cast_sysid_alias_and_data_streams():
    h = Harness("ardupilot")
    hello(h)
    h.send(h.dialect.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1))
    h.run(0.05)
    v = h.last("PARAM_VALUE")
    assert v.param_id == "SYSID_THISMAV" and v.param_value == 1.0 and v.param_type == 6
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"SYSID_THISMAV", 7.0, 6))
    h.send(h.dialect.MAVLink_param_request_read_message(1, 1, b"MAV_SYSID", -1))
    h.run(0.05)
    assert h.last("PARAM_VALUE").param_id == "MAV_SYSID" and h.last("PARAM_VALUE").param_value == 7.0
    h.send(h.dialect.MAVLink_request_data_stream_message(1, 1, 10, 10, 1))  # EXTRA1 (ATTITUDE) at 10 Hz
    h.run(0.05)
    h.clear()
    h.run(2.0)
    assert len(h.of_type("ATTITUDE")) == pytest.approx(20, abs=2)
    h.send(h.dialect.MAVLink_request_data_stream_message(1, 1, 0, 0, 0))  # stop all
    h.run(0.05)
    h.clear()
    h.run(1.0)
    assert not h.of_type("ATTITUDE") and not h.of_type("GLOBAL_POSITION_INT")
    assert h.of_type("HEARTBEAT")
