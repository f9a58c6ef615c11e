"""ArduPilot personality, in process (pymavlink ground station on an in-memory link, simulated time)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.vehicle_sim.mavlink.harness import Harness
from tests.vehicle_sim.mavlink.procs import POS_ONLY

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
STABILIZE, GUIDED, LOITER, RTL, LAND = 0, 4, 5, 6, 9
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


# ---------------------------------------------------------------- GUIDED target shaping (SPEC §7.2)

PVA_NO_YAW = 0b110000000000  # position + velocity + acceleration, yaw and yaw rate ignored (3072)


def read_param(h: Harness, name: str) -> float:
    h.clear()
    h.send(h.dialect.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    h.run(0.05)
    values = [v for v in h.of_type("PARAM_VALUE") if v.param_id == name]
    assert len(values) == 1, values
    return values[0].param_value


def set_param(h: Harness, name: str, value: float) -> float:
    h.clear()
    h.send(h.dialect.MAVLink_param_set_message(1, 1, name.encode(), value, 9))  # MAV_PARAM_TYPE_REAL32
    h.run(0.05)
    return [v for v in h.of_type("PARAM_VALUE") if v.param_id == name][-1].param_value


def reference_accel_during_step(h: Harness, north_m: float, seconds: float) -> np.ndarray:
    """(k, 3) ENU accelerations of the reference the controllers track while GUIDED flies a position step."""
    start = h.pos_ned().copy()
    h.setpoint_local(POS_ONLY, pos=(start[0] + north_m, start[1], start[2]))
    acc = []
    for _ in range(int(round(seconds / 0.01))):
        h.run(0.01)
        acc.append(h.batch.reference.acc_enu_mps2[0].copy())
    return np.array(acc)


def test_shaping_parameters_read_with_arducopter_defaults():
    """WPNAV_ACCEL, WPNAV_ACCEL_Z, PSC_JERK_XY and PSC_JERK_Z exist with ArduCopter's defaults and units."""
    h = Harness("ardupilot")
    hello(h)
    assert read_param(h, "WPNAV_ACCEL") == 250.0  # cm/s/s
    assert read_param(h, "WPNAV_ACCEL_Z") == 100.0  # cm/s/s
    assert read_param(h, "PSC_JERK_XY") == 5.0  # m/s/s/s
    assert read_param(h, "PSC_JERK_Z") == 5.0
    assert read_param(h, "WPNAV_SPEED") == 1000.0 and read_param(h, "WPNAV_SPEED_DN") == 150.0
    assert set_param(h, "PSC_JERK_Z", 2.0) == 5.0  # below PSC_JERK_Z's range (5-50): refused, unchanged


def test_guided_position_steps_are_shaped_with_the_acceleration_and_jerk_set_by_param_set():
    """A GUIDED position step's reference keeps WPNAV_ACCEL and PSC_JERK_XY, and follows a PARAM_SET of them live."""
    h = Harness("ardupilot")
    hello(h)
    guided_takeoff(h, 3.0)
    acc = reference_accel_during_step(h, 8.0, 8.0)
    horiz = np.hypot(acc[:, 0], acc[:, 1])
    assert 2.4 < horiz.max() <= 2.5 + 1e-6  # WPNAV_ACCEL 250 cm/s/s binds
    assert np.abs(np.diff(acc[:, 1])).max() <= 5.0 * 0.01 + 1e-6  # PSC_JERK_XY 5 m/s^3 per 10 ms step
    assert set_param(h, "WPNAV_ACCEL", 100.0) == 100.0
    assert set_param(h, "PSC_JERK_XY", 2.0) == 2.0
    acc = reference_accel_during_step(h, 8.0, 10.0)
    horiz = np.hypot(acc[:, 0], acc[:, 1])
    assert 0.9 < horiz.max() <= 1.0 + 1e-6
    assert np.abs(np.diff(acc[:, 1])).max() <= 2.0 * 0.01 + 1e-6
    h.run(8.0)
    assert h.pos_ned()[0] == pytest.approx(16.0, abs=0.1)  # and the steps are reached


def test_position_target_local_ned_reports_the_target_as_received_not_the_shaped_reference():
    """POSITION_TARGET_LOCAL_NED carries the GUIDED target moved on by its velocity, yaw ignored, while the
    shaped reference trails a target that jumps ahead (as ArduCopter reports its GUIDED target)."""
    h = Harness("ardupilot")
    hello(h)
    guided_takeoff(h, 3.0)
    assert h.command(511, 85, 20_000) == ACCEPTED  # POSITION_TARGET_LOCAL_NED at 50 Hz
    t0 = h.node.t_s
    h.setpoint_local(PVA_NO_YAW, pos=(3.0, 0.0, -3.0), vel=(1.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0))  # once
    h.run(1.0)
    reported = h.last("POSITION_TARGET_LOCAL_NED")
    age_s = h.node.t_s - t0
    assert reported.type_mask == PVA_NO_YAW and reported.yaw == 0.0
    assert reported.x == pytest.approx(3.0 + 1.0 * age_s, abs=0.03)  # moved on by its own velocity
    assert reported.vx == pytest.approx(1.0) and reported.z == pytest.approx(-3.0)
    ref_north_m = h.batch.reference.pos_enu_m[0][1] - h.batch.start_pos_enu_m[0][1]
    assert reported.x - ref_north_m > 1.5  # the reference is still on its way there
    h.run(4.0)  # past GUID_TIMEOUT (3 s) the target stops where its velocity carried it
    assert h.last("POSITION_TARGET_LOCAL_NED").x == pytest.approx(3.0 + 3.0, abs=0.03)
    assert h.last("POSITION_TARGET_LOCAL_NED").vx == 0.0
