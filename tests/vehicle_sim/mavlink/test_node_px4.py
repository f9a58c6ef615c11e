"""PX4 personality, in process (pymavlink ground station on an in-memory link, simulated time)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.vehicle_sim.mavlink.harness import HOME, NAN, Harness
from tests.vehicle_sim.mavlink.procs import POS_ONLY
from vehicle_sim.mavlink.codec import int32_bits_as_float

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
VEL_ONLY = 0b110111000111  # 3527
ACC_ONLY = 0b110000111111  # 3135
POS_VEL_ACC = 0b110000000000  # 3072 (yaw and yaw rate ignored)
ALL_IGNORED = 0b110111111111


def loiter_custom() -> int:
    return (4 << 16) | (3 << 24)


def offboard(h: Harness, pos=(0.0, 0.0, -2.5), mask=POS_ONLY, **kw) -> None:
    """Stream setpoints for 0.5 s at 10 Hz, then switch to OFFBOARD (asserting it is accepted)."""
    for _ in range(5):
        h.setpoint_local(mask, pos=pos, **kw)
        h.run(0.1)
    assert h.set_mode_px4(6) == ACCEPTED


def stream(h: Harness, seconds: float, **kw) -> None:
    for _ in range(int(round(seconds * 10))):
        h.setpoint_local(**kw)
        h.run(0.1)


def test_heartbeat_encodes_px4_modes_and_arming():
    h = Harness()
    h.run(1.1)
    hb = h.last("HEARTBEAT")
    assert hb.autopilot == 12 and hb.type == 2
    assert hb.custom_mode == loiter_custom()
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert h.command(400, 1) == ACCEPTED
    h.run(1.0)
    assert h.last("HEARTBEAT").base_mode & 128
    assert h.last("HEARTBEAT").system_status == 4  # ACTIVE


def test_arming_refused_until_estimator_ready_and_no_position_before_origin():
    h = Harness(origin_delay_s=1.0, ready_delay_s=2.0)
    h.run(0.5)
    assert not h.of_type("LOCAL_POSITION_NED")
    gpi = h.last("GLOBAL_POSITION_INT")
    assert (gpi.lat, gpi.lon, gpi.alt) == (0, 0, 0)
    assert h.command(400, 1) == TEMP_REJECTED
    assert any("Preflight Fail" in t for t in h.texts())
    assert h.set_mode_px4(4, 2) == TEMP_REJECTED  # AUTO.TAKEOFF needs a position estimate
    assert h.command(22, 0, 0, 0, NAN, NAN, NAN, NAN) == FAILED
    h.run(1.0)
    assert h.of_type("LOCAL_POSITION_NED")
    assert h.of_type("GPS_GLOBAL_ORIGIN")[-1].latitude == round(HOME.lat_deg * 1e7)
    assert h.command(400, 1) == TEMP_REJECTED
    h.run(1.0)
    assert h.command(400, 1) == ACCEPTED


def test_takeoff_to_mis_takeoff_alt_then_loiter_then_land_and_auto_disarm():
    h = Harness()
    assert h.command(400, 1) == ACCEPTED
    assert h.command(22, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    h.run(0.5)
    assert h.node.mode.name == "AUTO.TAKEOFF"
    assert h.last("EXTENDED_SYS_STATE").landed_state == 3  # TAKEOFF
    assert h.run_until(lambda: h.node.mode.name == "AUTO.LOITER", 15.0)
    h.run(2.0)
    assert h.pos_ned()[2] == pytest.approx(-2.5, abs=0.1)
    assert h.last("HEARTBEAT").custom_mode == loiter_custom()
    assert h.last("EXTENDED_SYS_STATE").landed_state == 2  # IN_AIR
    assert h.command(21) == ACCEPTED
    h.run(0.5)
    assert h.last("EXTENDED_SYS_STATE").landed_state == 4  # LANDING
    assert h.run_until(lambda: not h.node.armed, 15.0)
    assert h.last("EXTENDED_SYS_STATE").landed_state == 1  # ON_GROUND
    assert abs(h.pos_ned()[2]) < 0.05


@pytest.mark.parametrize("turbulence", [2, 3])  # moderate, severe
def test_land_in_turbulence_still_detects_the_landing_and_auto_disarms(turbulence):
    """A landed vehicle hops off the ground for milliseconds in gusts; the land detector's
    hysteresis must still let it count as landed and disarm (found by bench/thesis.py)."""
    h = Harness()
    h.node.ap.params.set("SIM_WIND_TURB", turbulence)
    assert h.command(400, 1) == ACCEPTED
    assert h.command(22, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    assert h.run_until(lambda: h.node.mode.name == "AUTO.LOITER", 15.0)
    assert h.command(21) == ACCEPTED
    assert h.run_until(lambda: not h.node.armed, 20.0)
    assert any("Disarmed (landed)" in t for t in h.texts())
    assert abs(h.pos_ned()[2]) < 0.05


def test_takeoff_param7_is_amsl():
    h = Harness()
    h.takeoff_px4(alt_m=4.0)
    h.run(1.0)
    assert h.pos_ned()[2] == pytest.approx(-4.0, abs=0.1)
    gpi = h.last("GLOBAL_POSITION_INT")
    assert gpi.relative_alt == pytest.approx(4000, abs=100)
    assert gpi.alt == pytest.approx((HOME.alt_m + 4.0) * 1000, abs=150)


def test_offboard_refused_without_setpoint_stream():
    h = Harness()
    h.takeoff_px4(alt_m=3.0)  # armed: the mode change itself needs the stream
    assert h.node.armed
    assert h.set_mode_px4(6) == TEMP_REJECTED
    h.setpoint_local(POS_ONLY, pos=(0, 0, -2))
    h.run(1.0)  # one setpoint, then silence: no stream
    assert h.set_mode_px4(6) == TEMP_REJECTED
    assert h.node.mode.name == "AUTO.LOITER"
    offboard(h, pos=(0, 0, -2))
    assert h.node.mode.name == "OFFBOARD"
    h.run(1.0)
    assert h.last("HEARTBEAT").custom_mode == 6 << 16


def test_disarmed_offboard_without_setpoints_is_accepted_and_arming_there_refused():
    """PX4 allows every mode change while disarmed; arming in OFFBOARD needs the setpoint stream."""
    h = Harness()
    h.run_until(lambda: h.command(400, 1) == ACCEPTED and h.command(400, 0) == ACCEPTED, 30.0)
    assert not h.node.armed
    assert h.set_mode_px4(6) == ACCEPTED
    assert h.node.mode.name == "OFFBOARD"
    assert h.command(400, 1) == TEMP_REJECTED
    assert any("No offboard signal" in t for t in h.texts())
    stream(h, 1.5, type_mask=POS_ONLY, pos=(0.0, 0.0, 0.0))
    assert h.command(400, 1) == ACCEPTED


def test_offboard_from_ground_takes_off_and_flies_to_position():
    h = Harness()
    offboard(h, pos=(2.0, 1.0, -3.0))
    assert h.command(400, 1) == ACCEPTED
    stream(h, 8.0, type_mask=POS_ONLY, pos=(2.0, 1.0, -3.0))
    np.testing.assert_allclose(h.pos_ned(), [2.0, 1.0, -3.0], atol=0.1)
    tgt = h.last("POSITION_TARGET_LOCAL_NED")
    np.testing.assert_allclose([tgt.x, tgt.y, tgt.z], [2.0, 1.0, -3.0], atol=0.02)


def test_armed_on_the_ground_at_a_ground_level_setpoint_waits_for_the_preflight_delay_not_the_landing_one():
    """Armed in OFFBOARD holding z = 0 and turning to the ground station's yaw (a ground station arming
    the rest of a fleet): the thrust wavers about the weight, which is no flight; PX4 disarms after
    COM_DISARM_PRFLT (10 s), not after COM_DISARM_LAND (2 s) as if the vehicle had landed. Then a
    climb setpoint still takes it off."""
    h = Harness()
    ground = dict(type_mask=2048, pos=(0.0, 0.0, 0.0), vel=(0, 0, 0), acc=(0, 0, 0), yaw=math.pi / 2)
    offboard(h, pos=(0.0, 0.0, 0.0), mask=2048, vel=(0, 0, 0), acc=(0, 0, 0), yaw=math.pi / 2)
    assert h.command(400, 1) == ACCEPTED
    stream(h, 5.0, **ground)
    assert h.node.armed and h.node.landed, h.texts()
    assert not any("Disarmed" in t for t in h.texts())
    stream(h, 6.0, **{**ground, "pos": (0.0, 0.0, -2.0)})
    assert h.node.armed and h.pos_ned()[2] < -1.5


def test_armed_on_the_ground_without_a_take_off_is_disarmed_after_the_preflight_delay():
    h = Harness()
    offboard(h, pos=(0.0, 0.0, 0.0), mask=2048, vel=(0, 0, 0), acc=(0, 0, 0), yaw=math.pi / 2)
    assert h.command(400, 1) == ACCEPTED
    stream(h, 12.0, type_mask=2048, pos=(0.0, 0.0, 0.0), vel=(0, 0, 0), acc=(0, 0, 0), yaw=math.pi / 2)
    assert not h.node.armed
    assert any("preflight" in t.lower() for t in h.texts()), h.texts()


@pytest.mark.parametrize("action,mode_after", [(0, "AUTO.LOITER"), (4, "AUTO.LAND"), (3, "AUTO.RTL")])
def test_offboard_loss_failsafe_fires_after_com_of_loss_t(action, mode_after):
    h = Harness()
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 0.5, 9))
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", int32_bits_as_float(action), 6))
    h.takeoff_px4()
    offboard(h, pos=(0, 0, -2.5))
    stream(h, 1.0, type_mask=POS_ONLY, pos=(0, 0, -2.5))
    h.run(0.4)  # silence shorter than COM_OF_LOSS_T
    assert h.node.mode.name == "OFFBOARD"
    h.run(0.3)
    assert h.node.mode.name == mode_after
    assert any("Failsafe" in t for t in h.texts())


def test_velocity_only_mask_moves_at_commanded_velocity():
    h = Harness()
    h.takeoff_px4()
    offboard(h, mask=VEL_ONLY, vel=(0.0, 0.0, 0.0))
    start = h.pos_ned().copy()
    stream(h, 3.0, type_mask=VEL_ONLY, vel=(1.0, 0.0, 0.0))
    assert h.node.vel_ned()[0] == pytest.approx(1.0, abs=0.1)
    moved = h.pos_ned() - start
    assert moved[0] == pytest.approx(2.7, abs=0.4)
    assert abs(moved[1]) < 0.1 and abs(moved[2]) < 0.1


def test_acceleration_only_mask_accelerates():
    h = Harness()
    h.takeoff_px4()
    offboard(h, mask=ACC_ONLY, acc=(0.0, 0.0, 0.0))
    stream(h, 2.0, type_mask=ACC_ONLY, acc=(0.0, 0.5, 0.0))
    assert h.node.vel_ned()[1] == pytest.approx(1.0, abs=0.25)
    assert abs(h.node.vel_ned()[0]) < 0.1


def test_pos_vel_acc_trajectory_is_tracked():
    h = Harness()
    h.takeoff_px4()
    offboard(h, mask=POS_VEL_ACC, pos=(0, 0, -2.5), vel=(0, 0, 0), acc=(0, 0, 0))
    t0 = h.node.t_s
    for _ in range(60):  # a 0.5 m/s line north with consistent feed-forward
        t = h.node.t_s - t0
        h.setpoint_local(POS_VEL_ACC, pos=(0.5 * t, 0, -2.5), vel=(0.5, 0, 0), acc=(0, 0, 0))
        h.run(0.1)
    t = h.node.t_s - t0
    assert h.pos_ned()[0] == pytest.approx(0.5 * t, abs=0.15)
    assert h.node.vel_ned()[0] == pytest.approx(0.5, abs=0.1)


def test_per_axis_mask_position_xy_with_vertical_velocity():
    h = Harness()
    h.takeoff_px4()
    mask = 4 | 8 | 16 | 448 | 1024 | 2048  # z position, vx, vy, acceleration, yaw, yaw rate ignored
    offboard(h, mask=mask, pos=(1.0, 0.0, NAN), vel=(NAN, NAN, 0.0))
    stream(h, 4.0, type_mask=mask, pos=(1.0, 0.0, NAN), vel=(NAN, NAN, -0.5))
    p = h.pos_ned()
    assert p[0] == pytest.approx(1.0, abs=0.1) and abs(p[1]) < 0.1
    assert h.node.vel_ned()[2] == pytest.approx(-0.5, abs=0.1)
    assert p[2] < -3.5


def test_yaw_and_yaw_rate():
    h = Harness()
    h.takeoff_px4()
    mask_yaw = POS_ONLY & ~1024  # position + yaw
    offboard(h, mask=mask_yaw, pos=(0, 0, -2.5), yaw=0.0)
    stream(h, 5.0, type_mask=mask_yaw, pos=(0, 0, -2.5), yaw=math.pi / 2)
    assert h.node.yaw_ned() == pytest.approx(math.pi / 2, abs=0.05)
    att = h.last("ATTITUDE")
    assert att.yaw == pytest.approx(math.pi / 2, abs=0.05)
    mask_rate = POS_ONLY & ~2048 | 1024  # position + yaw rate
    y0 = h.node.yaw_ned()
    stream(h, 1.0, type_mask=mask_rate, pos=(0, 0, -2.5), yaw_rate=-0.4)
    assert h.node.yaw_ned() - y0 == pytest.approx(-0.4, abs=0.1)


def test_body_and_offset_frames():
    h = Harness()
    h.takeoff_px4()
    mask_yaw = POS_ONLY & ~1024
    offboard(h, mask=mask_yaw, pos=(0, 0, -2.5), yaw=math.pi / 2)  # face east
    stream(h, 4.0, type_mask=mask_yaw, pos=(0, 0, -2.5), yaw=math.pi / 2)
    # BODY_OFFSET_NED: 1 m forward = 1 m east; sent once (the offset resolves against the state at reception).
    h.setpoint_local(POS_ONLY, frame=9, pos=(1.0, 0.0, 0.0))
    h.run(0.1)
    target = h.node.target
    np.testing.assert_allclose(target.pos_ned_m[:2], h.pos_ned()[:2] + [0.0, 1.0], atol=0.1)
    # LOCAL_OFFSET_NED: offset in local axes.
    stream(h, 4.0, type_mask=POS_ONLY, frame=1, pos=(0.0, 1.0, -2.5))
    before = h.pos_ned().copy()
    h.setpoint_local(POS_ONLY, frame=7, pos=(1.0, 0.0, 0.0))
    h.run(0.05)
    np.testing.assert_allclose(h.node.target.pos_ned_m, before + [1.0, 0.0, 0.0], atol=0.05)
    # BODY_NED velocity: forward (east) at 1 m/s.
    stream(h, 3.0, type_mask=VEL_ONLY, frame=8, vel=(1.0, 0.0, 0.0))
    v = h.node.vel_ned()
    assert v[1] == pytest.approx(1.0, abs=0.15) and abs(v[0]) < 0.15


def test_refused_setpoints_keep_last_valid_target():
    h = Harness()
    h.takeoff_px4()
    offboard(h, pos=(1.0, 0.0, -2.5))
    stream(h, 1.0, type_mask=POS_ONLY, pos=(1.0, 0.0, -2.5))
    good = h.node.target
    h.clear()
    h.setpoint_local(POS_ONLY, pos=(NAN, 0.0, -2.5))
    h.setpoint_local(POS_ONLY, pos=(float("inf"), 0.0, -2.5))
    h.setpoint_local(VEL_ONLY, vel=(1000.0, 0.0, 0.0))
    h.setpoint_local(POS_ONLY, frame=0, pos=(5.0, 0.0, -2.5))  # MAV_FRAME_GLOBAL in a local message
    h.setpoint_local(POS_ONLY & ~(64 | 128 | 256) | 512, pos=(5.0, 0, -2.5), acc=(1, 1, 1))  # force
    h.run(0.1)
    assert h.node.target is good
    texts = h.texts()
    assert any("not finite" in t for t in texts)
    assert any("out of range" in t for t in texts)
    assert any("unsupported" in t for t in texts)
    assert any("force" in t for t in texts)
    stream(h, 3.0, type_mask=POS_ONLY, pos=(1.0, 0.0, -2.5))
    assert h.node.mode.name == "OFFBOARD"
    np.testing.assert_allclose(h.pos_ned(), [1.0, 0.0, -2.5], atol=0.1)


def test_global_int_setpoints_and_terrain_rejected():
    from geoframes.geodesy import geodetic_from_enu

    h = Harness()
    h.takeoff_px4()
    lat, lon, _ = geodetic_from_enu(np.array([2.0, 3.0, 0.0]), HOME)  # 2 m east, 3 m north
    lat_i, lon_i = int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))

    def global_sp(frame, alt):
        h.send(
            h.dialect.MAVLink_set_position_target_global_int_message(
                0, 1, 1, frame, POS_ONLY, lat_i, lon_i, alt, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )

    for _ in range(5):
        global_sp(6, 3.0)  # relative altitude
        h.run(0.1)
    assert h.set_mode_px4(6) == ACCEPTED
    for _ in range(60):
        global_sp(6, 3.0)
        h.run(0.1)
    np.testing.assert_allclose(h.pos_ned(), [3.0, 2.0, -3.0], atol=0.1)
    for _ in range(50):
        global_sp(5, HOME.alt_m + 4.0)  # AMSL
        h.run(0.1)
    assert h.pos_ned()[2] == pytest.approx(-4.0, abs=0.1)
    h.clear()
    global_sp(11, 10.0)
    h.run(0.05)
    assert any("unsupported" in t for t in h.texts())
    assert h.node.target.pos_ned_m[2] == pytest.approx(-4.0, abs=0.05)


def test_command_ack_results():
    h = Harness()
    assert h.command(31000) == UNSUPPORTED  # MAV_CMD_USER_1
    assert h.command(246) == UNSUPPORTED  # reboot not supported
    assert h.set_mode_px4(1) == TEMP_REJECTED  # MANUAL without RC
    assert h.set_mode_px4(9) == UNSUPPORTED  # no such main mode
    assert h.command(176, 1, NAN, 0) == DENIED
    assert h.command(400, 1) == ACCEPTED
    assert h.command(400, 1) == ACCEPTED  # already armed
    assert h.command(400, 0) == ACCEPTED
    assert h.command(400, 0) == ACCEPTED  # already disarmed


def test_disarm_in_air_needs_force():
    h = Harness()
    h.takeoff_px4()
    assert h.command(400, 0) == TEMP_REJECTED
    assert h.node.armed
    assert h.command(400, 0, 21196) == ACCEPTED
    assert not h.node.armed


def test_rtl_returns_home_and_lands():
    h = Harness()
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"RTL_RETURN_ALT", 4.0, 9))
    h.takeoff_px4()
    offboard(h, pos=(6.0, 0.0, -2.5))
    stream(h, 6.0, type_mask=POS_ONLY, pos=(6.0, 0.0, -2.5))
    assert h.command(20) == ACCEPTED
    assert h.node.mode.name == "AUTO.RTL"
    max_alt = 0.0
    for _ in range(300):
        h.run(0.1)
        max_alt = max(max_alt, -h.pos_ned()[2])
        if not h.node.armed:
            break
    assert not h.node.armed
    assert max_alt == pytest.approx(4.0, abs=0.3)
    assert np.hypot(*h.pos_ned()[:2]) < 0.3


def test_reposition_flies_to_location():
    from geoframes.geodesy import geodetic_from_enu

    h = Harness()
    h.takeoff_px4()
    lat, lon, _ = geodetic_from_enu(np.array([0.0, 4.0, 0.0]), HOME)
    res = h.command_int(192, 6, -1, 0, 0, NAN, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), 3.0)
    assert res == ACCEPTED
    h.run(8.0)
    np.testing.assert_allclose(h.pos_ned(), [4.0, 0.0, -3.0], atol=0.15)


def test_message_interval_request_message_and_version():
    h = Harness()
    assert h.command(511, 30, 50_000) == ACCEPTED  # ATTITUDE at 20 Hz
    h.clear()
    h.run(5.0)
    stamps = [m.time_boot_ms for m in h.of_type("ATTITUDE")]
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)
    assert rate == pytest.approx(20.0, rel=0.1)
    assert h.command(511, 30, -1) == ACCEPTED
    h.clear()
    h.run(1.0)
    assert not h.of_type("ATTITUDE")
    assert h.command(511, 30, 0) == ACCEPTED  # back to the default (50 Hz)
    h.clear()
    h.run(2.0)
    assert len(h.of_type("ATTITUDE")) == pytest.approx(100, rel=0.1)
    assert h.command(510, 30) == ACCEPTED
    assert h.last("MESSAGE_INTERVAL").interval_us == 20_000
    assert h.command(511, 9999, 1000) == UNSUPPORTED
    assert h.command(512, 148) == ACCEPTED
    av = h.last("AUTOPILOT_VERSION")
    for bit in (8192, 8, 128, 256, 16):  # MAVLINK2, COMMAND_INT, LOCAL_NED, GLOBAL_INT, bytewise params
        assert av.capabilities & bit
    assert av.flight_sw_version >> 24 == 1
    assert h.command(512, 242) == ACCEPTED
    assert h.last("HOME_POSITION").latitude == round(HOME.lat_deg * 1e7)
    assert h.command(512, 12345) == UNSUPPORTED


def test_attitude_target_and_position_target_report_what_is_tracked():
    h = Harness()
    h.takeoff_px4()
    offboard(h, pos=(5.0, 0.0, -2.5))
    h.setpoint_local(POS_ONLY, pos=(5.0, 0.0, -2.5))
    h.run(1.0)
    at = h.last("ATTITUDE_TARGET")
    # Accelerating north: nose down (negative pitch in FRD/NED).
    w, x, y, z = at.q
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    assert pitch < -0.02
    assert 0.1 < at.thrust < 1.0
    pt = h.last("POSITION_TARGET_LOCAL_NED")
    ref = h.batch.reference
    assert pt.x == pytest.approx(ref.pos_enu_m[0, 1], abs=0.2)
    assert 0.0 < pt.x < 5.0 and pt.vx > 0.1


def test_parameter_protocol():
    h = Harness()
    h.send(h.dialect.MAVLink_param_request_list_message(1, 1))
    h.run(1.0)
    values = h.of_type("PARAM_VALUE")
    names = [v.param_id for v in values]
    assert len(names) == len(set(names)) == values[0].param_count
    assert sorted(v.param_index for v in values) == list(range(len(values)))
    for name in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MAV_SYS_ID", "IB_X_C7", "PID_Z_P", "SIM_WIND_SPD"):
        assert name in names
    sysid = next(v for v in values if v.param_id == "MAV_SYS_ID")
    assert sysid.param_type == 6  # INT32, sent bytewise
    assert int32_bits_as_float(1) == sysid.param_value
    h.clear()
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.5, 9))
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"IB_X_C7", 3.0, 9))
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 1e9, 9))  # out of range
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"SIM_WIND_SPD", 5.0, 9))  # live wind
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"SIM_WIND_TURB", int32_bits_as_float(2), 6))
    h.send(h.dialect.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 5.0, 9))
    h.run(0.05)
    echoes = {(v.param_id, round(v.param_value, 4)) for v in h.of_type("PARAM_VALUE")}
    assert ("COM_OF_LOSS_T", 2.5) in echoes and ("IB_X_C7", 3.0) in echoes and ("SIM_WIND_SPD", 5.0) in echoes
    assert not any(v.param_id == "NO_SUCH_PARAM" for v in h.of_type("PARAM_VALUE"))
    assert h.batch.params_of(0)["IB_X_C7"] == pytest.approx(3.0)
    assert h.autopilot.params.get("COM_OF_LOSS_T") == 2.5
    assert h.batch.wind_config.mean_speed_mps == 5.0
    assert h.batch.wind_config.intensity.value == "moderate"
    assert any("outside" in t for t in h.texts())
    h.clear()
    h.send(h.dialect.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
    h.send(h.dialect.MAVLink_param_request_read_message(1, 1, b"", 0))
    h.run(0.05)
    got = [v.param_id for v in h.of_type("PARAM_VALUE")]
    assert got == ["COM_OF_LOSS_T", names[0]]


def test_mission_list_is_empty_and_timesync_answers():
    h = Harness()
    h.send(h.dialect.MAVLink_mission_request_list_message(1, 1, 0))
    h.send(h.dialect.MAVLink_timesync_message(0, 123456789))
    h.run(0.05)
    assert h.last("MISSION_COUNT").count == 0
    ts = h.last("TIMESYNC")
    assert ts.ts1 == 123456789 and ts.tc1 > 0


def test_messages_for_other_systems_are_ignored():
    h = Harness()
    h.clear()
    h.send(h.dialect.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    h.send(h.dialect.MAVLink_command_long_message(1, 50, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    h.run(0.05)
    assert not h.of_type("COMMAND_ACK") and not h.node.armed
    h.send(h.dialect.MAVLink_command_long_message(1, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0))  # MAV_COMP_ID_ALL
    h.run(0.05)
    assert h.node.armed


def test_attitude_message_matches_the_shared_frame_conventions():
    from geoframes.frames import euler_from_quat_wxyz, quat_enu_flu_to_ned_frd

    h = Harness()
    h.takeoff_px4()
    mask_yaw = POS_ONLY & ~1024
    offboard(h, mask=mask_yaw, pos=(3.0, -2.0, -2.5), yaw=2.0)
    for _ in range(10):  # while manoeuvring: tilted and turning
        h.setpoint_local(mask_yaw, pos=(3.0, -2.0, -2.5), yaw=2.0)
        h.run(0.1)
        q = h.batch.state.quat_wxyz[0]
        roll, pitch, yaw = euler_from_quat_wxyz(quat_enu_flu_to_ned_frd(q))
        snap = h.node._snap()
        assert (snap.roll_frd, snap.pitch_frd, snap.yaw_ned) == pytest.approx((roll, pitch, yaw), abs=1e-9)
    att = h.last("ATTITUDE")
    assert abs(att.roll) + abs(att.pitch) > 0.05  # the comparison above was made while tilted


def _param(h: Harness, name: str, set_to: float | None = None) -> float:
    """PARAM_SET (if ``set_to``) or PARAM_REQUEST_READ of a REAL32 parameter; the PARAM_VALUE answered."""
    h.clear()
    if set_to is None:
        h.send(h.dialect.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    else:
        h.send(h.dialect.MAVLink_param_set_message(1, 1, name.encode(), set_to, 9))
    h.run(0.05)
    return [v for v in h.of_type("PARAM_VALUE") if v.param_id == name][-1].param_value


def test_velocity_and_tilt_limits_read_with_px4_defaults_and_the_tilt_limit_caps_the_controllers_live():
    """MPC_XY_VEL_MAX 12, MPC_Z_VEL_MAX_UP 3, MPC_Z_VEL_MAX_DN 1.5, MPC_TILTMAX_AIR 45 (PX4's defaults); a
    MPC_TILTMAX_AIR below CTL_TILT_MAX is the limit the controllers fly with, CTL_TILT_MAX itself unchanged."""
    h = Harness()
    assert _param(h, "MPC_XY_VEL_MAX") == 12.0
    assert _param(h, "MPC_Z_VEL_MAX_UP") == 3.0
    assert _param(h, "MPC_Z_VEL_MAX_DN") == 1.5
    assert _param(h, "MPC_TILTMAX_AIR") == 45.0
    own_rad = _param(h, "CTL_TILT_MAX")
    assert own_rad < math.radians(45.0)
    assert h.batch.params_of(0)["CTL_TILT_MAX"] == pytest.approx(own_rad)
    assert _param(h, "MPC_TILTMAX_AIR", 20.0) == 20.0
    assert h.batch.params_of(0)["CTL_TILT_MAX"] == pytest.approx(math.radians(20.0))
    assert _param(h, "CTL_TILT_MAX") == pytest.approx(own_rad)
    assert _param(h, "CTL_TILT_MAX", math.radians(15.0)) == pytest.approx(math.radians(15.0))
    assert h.batch.params_of(0)["CTL_TILT_MAX"] == pytest.approx(math.radians(15.0))
    assert _param(h, "MPC_TILTMAX_AIR", 45.0) == 45.0
    assert h.batch.params_of(0)["CTL_TILT_MAX"] == pytest.approx(math.radians(15.0))
    assert _param(h, "MPC_TILTMAX_AIR", 10.0) == 45.0  # below its range (20-89): refused


def test_offboard_setpoints_fly_into_the_tilt_limit_set_by_mpc_tiltmax_air():
    """A far position step asks (ATTITUDE_TARGET) no more tilt than MPC_TILTMAX_AIR once it is lowered below
    CTL_TILT_MAX (the same step asks about 30 degrees at the default limits)."""
    h = Harness()
    assert _param(h, "MPC_TILTMAX_AIR", 20.0) == 20.0
    assert h.command(511, 83, 20_000) == ACCEPTED  # ATTITUDE_TARGET at 50 Hz
    offboard(h, pos=(0.0, 0.0, -3.0))
    assert h.command(400, 1) == ACCEPTED
    stream(h, 6.0, type_mask=POS_ONLY, pos=(0.0, 0.0, -3.0))
    asked_deg = []
    for _ in range(30):
        h.setpoint_local(POS_ONLY, pos=(30.0, 0.0, -3.0))
        h.run(0.1)
        q = h.last("ATTITUDE_TARGET").q  # tilt of the body z axis: 2 asin(|(q1, q2)|)
        asked_deg.append(math.degrees(2.0 * math.asin(min(1.0, math.hypot(q[1], q[2])))))
    assert 19.5 < max(asked_deg) <= 20.0 + 1e-3
