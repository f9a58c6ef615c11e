"""The state estimate (SPEC §7.1) in process: what the vehicle reports, what it flies on, how it starts up."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geoframes.geodesy import enu_from_geodetic
from tests.vehicle_sim.mavlink.harness import HOME, Harness
from vehicle_sim.estimator import Estimator, EstimatorConfig, stationary_stats

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
POS_YAW = 0b100111111000  # position and yaw used
SENSOR_GPS, SENSOR_XY_POSITION_CONTROL, PREARM_CHECK = 32, 16384, 268435456
EKF_POS_HORIZ_ABS, EKF_POS_HORIZ_REL, EKF_CONST_POS_MODE = 16, 8, 128
TICK_S = 0.01


class ConstantError:
    """A stand-in for :class:`vehicle_sim.estimator.Estimator` (one vehicle) whose errors never change."""

    def __init__(self, pos_err_ned_m, yaw_err_rad: float, gps_err_ned_m) -> None:
        self.n = 1
        self.tick = 0
        self.stats = stationary_stats(EstimatorConfig(), TICK_S)
        self.pos_err_ned_m = np.array([pos_err_ned_m], dtype=float)
        self.vel_err_ned_mps = np.zeros((1, 3))
        self.yaw_err_rad = np.array([yaw_err_rad])
        self.gps_err_ned_m = np.array([gps_err_ned_m], dtype=float)
        self.heading_meas_err_rad = self.yaw_err_rad.copy()
        self.resting = np.zeros(1, dtype=bool)

    def advance_to(self, tick: int, state=None, ground_z_m=None) -> None:
        self.tick = max(self.tick, int(tick))

    def settle(self, state, ground_z_m) -> None:
        pass

    def apply(self, pos_ned_m, vel_ned_mps):
        return pos_ned_m + self.pos_err_ned_m, vel_ned_mps + self.vel_err_ned_mps

    def rows(self):
        return [[*self.pos_err_ned_m[0], *self.vel_err_ned_mps[0], float(self.yaw_err_rad[0])]]


def _true_ned(h: Harness) -> np.ndarray:
    pe = h.batch.state.pos_enu_m[0]
    return np.array([pe[1], pe[0], -pe[2]])  # SPEC §1, spawned at the world origin


def _true_yaw_ned(h: Harness) -> float:
    return math.pi / 2.0 - float(h.batch.attitude_rad[0, 2])


def _ned_of(lat_e7: int, lon_e7: int, alt_mm: int) -> np.ndarray:
    e, n, u = enu_from_geodetic(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3, HOME)
    return np.array([n, e, -u])


def _fly_offboard_to(h: Harness, target, yaw: float, seconds: float) -> None:
    """OFFBOARD: take off to ``target`` facing north, then turn to ``yaw``, ``seconds`` in all."""
    for _ in range(5):
        h.setpoint_local(POS_YAW, pos=target, yaw=0.0)
        h.run(0.1)
    assert h.set_mode_px4(6) == ACCEPTED
    assert h.command(400, 1) == ACCEPTED
    for k in range(int(seconds * 10)):
        h.setpoint_local(POS_YAW, pos=target, yaw=yaw if k >= 50 else 0.0)
        h.run(0.1)


def test_controllers_fly_on_the_estimate_and_the_vehicle_reports_it():
    """A constant estimation error: the vehicle believes it is on the setpoint (and says so on every
    message) while it truly hovers offset by minus the error; heading likewise."""
    err, yaw_err, gps_err = (0.30, -0.20, 0.15), 0.05, (0.34, -0.26, 0.0)
    h = Harness(estimator=ConstantError(err, yaw_err, gps_err))
    target, yaw = (1.0, 2.0, -3.0), 0.5
    _fly_offboard_to(h, target, yaw, 15.0)
    h.clear()
    h.setpoint_local(POS_YAW, pos=target, yaw=yaw)
    h.run(0.5)
    assert _true_ned(h) == pytest.approx(np.subtract(target, err), abs=0.02)
    assert h.node.pos_ned() == pytest.approx(target, abs=0.02)
    lp = h.last("LOCAL_POSITION_NED")
    assert (lp.x, lp.y, lp.z) == pytest.approx(target, abs=0.02)
    pt = h.last("POSITION_TARGET_LOCAL_NED")
    assert (pt.x, pt.y, pt.z) == pytest.approx(target, abs=1e-3) and pt.yaw == pytest.approx(yaw, abs=1e-3)
    assert h.last("ATTITUDE").yaw == pytest.approx(yaw, abs=0.01)
    assert _true_yaw_ned(h) == pytest.approx(yaw - yaw_err, abs=0.01)
    q = h.last("ATTITUDE_TARGET").q  # scalar-first, yaw of a near-level attitude
    assert 2.0 * math.atan2(q[3], q[0]) == pytest.approx(yaw, abs=0.01)
    gpi = h.last("GLOBAL_POSITION_INT")
    assert _ned_of(gpi.lat, gpi.lon, gpi.alt) == pytest.approx(target, abs=0.02)
    assert gpi.hdg == pytest.approx(math.degrees(yaw) * 100, abs=100)
    raw = h.last("GPS_RAW_INT")  # the receiver sees the truth plus its own error
    assert _ned_of(raw.lat, raw.lon, raw.alt)[:2] == pytest.approx((_true_ned(h) + gps_err)[:2], abs=0.03)


def test_realistic_estimate_the_truth_wanders_the_report_tracks():
    """With the model's errors (2.4 cm horizontal 1-sigma) the true position wanders about the setpoint
    as much as the estimate errs, while the reported one stays close to the setpoint."""
    est = Estimator.seeded(EstimatorConfig(), [7], TICK_S)
    h = Harness(estimator=est)
    target = (0.0, 0.0, -2.5)
    _fly_offboard_to(h, target, 0.0, 10.0)
    true_dev, rep_dev, err = [], [], []
    for _ in range(300):  # 30 s
        h.setpoint_local(POS_YAW, pos=target, yaw=0.0)
        h.run(0.1)
        true_dev.append(_true_ned(h) - target)
        rep_dev.append(h.node.pos_ned() - target)
        err.append(est.pos_err_ned_m[0].copy())
    true_dev, rep_dev, err = np.array(true_dev), np.array(rep_dev), np.array(err)
    np.testing.assert_allclose(true_dev, -err, atol=0.01)  # the truth is the setpoint minus the error
    assert np.sqrt((true_dev[:, :2] ** 2).sum(axis=1).mean()) > 0.005  # it does wander
    assert np.sqrt((rep_dev[:, :2] ** 2).sum(axis=1).mean()) < 0.01


def _sys_status_bits(msg) -> tuple[bool, bool, bool]:
    health = msg.onboard_control_sensors_health
    return bool(health & SENSOR_GPS), bool(health & SENSOR_XY_POSITION_CONTROL), bool(health & PREARM_CHECK)


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_start_up_order_and_health_never_contradict_arming(profile):
    """Origin first, then home, position health and armable together: a ground station that arms as
    soon as SYS_STATUS says GPS healthy and a HOME_POSITION arrived (MAVSDK's health) is not refused;
    every attempt before is."""
    est = Estimator.seeded(EstimatorConfig(), [3], TICK_S)
    h = Harness(profile, origin_delay_s=1.0, ready_delay_s=2.0, estimator=est)
    h.send(h.dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # ArduPilot streams after a packet
    seen: list[str] = []
    gps_ok = home = ready_now = False
    gps_ok_at = origin_at = None
    results = []
    for step in range(60):  # 3 s in 0.05 s steps
        h.run(0.05)
        for m in h.received:
            name = m.get_type()
            if name == "SYS_STATUS":
                gps_ok, pos_ok, armable = _sys_status_bits(m)
                assert pos_ok == armable  # position control and the pre-arm checks come together
                if gps_ok and gps_ok_at is None:
                    gps_ok_at = step
            elif name == "HOME_POSITION":
                home = True
            elif name == "GPS_GLOBAL_ORIGIN" and origin_at is None:
                origin_at = step
            elif name == "STATUSTEXT":
                seen.append(m.text)
            elif name == "COMMAND_ACK" and m.command == 400:
                results.append((ready_now, m.result))
            seen.append(name)
        h.clear()
        ready_now = gps_ok and home
        h.send(h.dialect.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        if ready_now:
            break
    h.run(0.05)
    acks = [m for m in h.received if m.get_type() == "COMMAND_ACK" and m.command == 400]
    results.append((True, acks[-1].result))
    assert results[-1] == (True, ACCEPTED) and h.node.armed
    assert all(r != ACCEPTED for ok, r in results[:-1]) and all(not ok for ok, _ in results[:-1])
    assert len(results) > 10  # arming was tried (and refused) all along the start-up
    origin_text, ready_text = h.node.ap.estimator_texts()
    assert (
        seen.index(origin_text) < seen.index("GPS_GLOBAL_ORIGIN") < seen.index("HOME_POSITION") < seen.index(ready_text)
    )
    assert origin_at is not None and (origin_at + 1) * 0.05 == pytest.approx(1.0, abs=0.06)
    if profile == "px4":  # the estimator's GPS checks: healthy with the position estimate
        assert (gps_ok_at + 1) * 0.05 == pytest.approx(2.0, abs=0.3)
    else:  # the receiver's health: from boot
        assert gps_ok_at <= 10


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_home_position_and_set_home_wait_for_the_position_estimate(profile):
    h = Harness(profile, origin_delay_s=0.5, ready_delay_s=1.5)
    h.send(h.dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    h.run(1.0)
    assert h.node.origin_set and not h.node.home_set
    assert not h.of_type("HOME_POSITION")
    assert h.command(512, 242) == TEMP_REJECTED  # REQUEST_MESSAGE HOME_POSITION: not yet
    assert h.command(179, 1) == (TEMP_REJECTED if profile == "px4" else FAILED)  # DO_SET_HOME (current)
    h.run(1.0)
    assert h.command(512, 242) == ACCEPTED
    assert h.command(179, 1) == ACCEPTED


@pytest.mark.parametrize("profile, default_hz", [("px4", 5.0), ("ardupilot", 2.0)])
def test_gps_raw_int_reports_the_fix_and_the_models_accuracy(profile, default_hz):
    est = Estimator.seeded(EstimatorConfig(), [11], TICK_S)
    h = Harness(profile, estimator=est)
    h.send(h.dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    h.run(0.1)
    h.clear()
    h.run(4.0)
    raws = h.of_type("GPS_RAW_INT")
    assert len(raws) == pytest.approx(4.0 * default_hz, abs=1)
    raw = raws[-1]
    st = est.stats
    assert (raw.fix_type, raw.satellites_visible, raw.eph, raw.epv) == (3, 10, 70, 110)
    assert raw.h_acc == round(st.gps_horizontal_drms_m * 1000) and 25 <= raw.h_acc <= 35
    assert raw.v_acc == round(st.pos_sigma_ned_m[2] * 1000)
    assert raw.vel_acc == round(st.vel_horizontal_drms_mps * 1000)
    # The fix is the true position plus the receiver's error, of the size h_acc says.
    off = _ned_of(raw.lat, raw.lon, raw.alt)[:2] - _true_ned(h)[:2]
    assert np.hypot(*off) < 5e-3 * raw.h_acc
    assert h.command(511, 24, 100_000) == ACCEPTED  # SET_MESSAGE_INTERVAL: 10 Hz
    h.clear()
    h.run(2.0)
    assert len(h.of_type("GPS_RAW_INT")) == pytest.approx(20, abs=1)


def test_gps_raw_int_of_the_perfect_state_claims_no_error():
    h = Harness()
    h.run(1.0)
    raw = h.last("GPS_RAW_INT")
    assert (raw.h_acc, raw.v_acc) == (1, 1)
    assert _ned_of(raw.lat, raw.lon, raw.alt) == pytest.approx(_true_ned(h), abs=2e-3)


@pytest.mark.parametrize(
    "profile, report, other", [("px4", "ESTIMATOR_STATUS", 193), ("ardupilot", "EKF_STATUS_REPORT", 230)]
)
def test_estimator_report_follows_the_start_up(profile, report, other):
    est = Estimator.seeded(EstimatorConfig(), [5], TICK_S)
    h = Harness(profile, origin_delay_s=1.0, ready_delay_s=2.0, estimator=est)
    h.send(h.dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    flags = []
    for _ in range(6):
        h.run(0.5)
        flags.append(h.last(report).flags)
    assert flags[0] & EKF_CONST_POS_MODE and not flags[0] & EKF_POS_HORIZ_REL  # no origin yet
    assert flags[2] & EKF_POS_HORIZ_REL and not flags[2] & (EKF_POS_HORIZ_ABS | EKF_CONST_POS_MODE)
    assert flags[-1] & EKF_POS_HORIZ_ABS
    last = h.last(report)
    if report == "ESTIMATOR_STATUS":
        assert last.pos_horiz_accuracy == pytest.approx(est.stats.pos_horizontal_drms_m, rel=1e-6)
        assert 0.0 < last.pos_horiz_ratio < 1.0
    else:
        assert 0.0 < last.pos_horiz_variance < 1.0
    assert h.command(511, other, 100_000) == UNSUPPORTED  # the other autopilot's report


@pytest.mark.parametrize("profile, in_present_and_enabled", [("px4", False), ("ardupilot", True)])
def test_the_pre_arm_check_bit_is_where_the_autopilot_puts_it(profile, in_present_and_enabled):
    """PX4 sets MAV_SYS_STATUS_PREARM_CHECK in SYS_STATUS ``health`` only (while the vehicle can arm);
    ArduPilot also in ``present`` and ``enabled`` from boot. Healthy once armable, in both."""
    h = Harness(profile, origin_delay_s=1.0, ready_delay_s=2.0)
    h.send(h.dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # ArduPilot streams after a packet
    masks = []  # (present, enabled, healthy) of the pre-arm check bit, per SYS_STATUS
    for _ in range(60):  # 3 s in 0.05 s steps
        h.run(0.05)
        masks += [
            (
                bool(m.onboard_control_sensors_present & PREARM_CHECK),
                bool(m.onboard_control_sensors_enabled & PREARM_CHECK),
                bool(m.onboard_control_sensors_health & PREARM_CHECK),
            )
            for m in h.received
            if m.get_type() == "SYS_STATUS"
        ]
        h.clear()
    assert len(masks) >= 2
    assert masks[0] == (in_present_and_enabled, in_present_and_enabled, False)  # not armable at boot
    assert masks[-1] == (in_present_and_enabled, in_present_and_enabled, True)  # armable after 2 s
