"""Vehicle proxy frames: local NED about each vehicle's own origin <-> the mission's world ENU."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.autopilots.px4 import Px4Adapter
from gcs.link import Message
from gcs.vehicle import Vehicle, origin_from_gps_global_origin, origin_from_home_position
from geoframes.geodesy import GeodeticPoint, enu_from_geodetic, geodetic_from_enu

WORLD = GeodeticPoint(40.8906, 29.3797, 127.0)


class _Clock:
    speedup = 1.0

    def now_s(self) -> float:
        return 12.5


class _Session:
    """Just enough of a VehicleSession for the proxy: latest telemetry and a send log."""

    def __init__(self) -> None:
        self.sysid = 4
        self.clock = _Clock()
        self.messages: dict[str, Message] = {}
        self.sent = []

    def latest(self, name):
        return self.messages.get(name)

    def send(self, spec) -> bool:
        self.sent.append(spec)
        return True

    def put(self, name: str, **fields) -> None:
        self.messages[name] = Message(name, self.sysid, 1, fields)


def _vehicle_at(start_enu_m, *, same_height: bool = False) -> tuple[Vehicle, _Session, GeodeticPoint]:
    lat, lon, alt = geodetic_from_enu(np.asarray(start_enu_m, float), WORLD)
    origin = GeodeticPoint(float(lat), float(lon), WORLD.alt_m if same_height else float(alt))
    session = _Session()
    session.put(
        "GPS_GLOBAL_ORIGIN",
        latitude=round(origin.lat_deg * 1e7),
        longitude=round(origin.lon_deg * 1e7),
        altitude=round(origin.alt_m * 1e3),
        time_usec=0,
    )
    vehicle = Vehicle(session, Px4Adapter(), WORLD)
    vehicle.set_origin(vehicle._origin_from_telemetry())
    return vehicle, session, origin


def test_vehicle_far_from_the_mission_origin_is_placed_by_wgs84_not_flat_earth():
    # the vehicle's origin is at the mission origin's ellipsoid height, 500 m away
    vehicle, session, origin = _vehicle_at([400.0, -300.0, 0.0], same_height=True)
    session.put("LOCAL_POSITION_NED", time_boot_ms=0, x=0.0, y=0.0, z=-5.0, vx=1.0, vy=0.0, vz=0.0)
    state = vehicle.state()
    # 5 m straight up from the vehicle's origin, along *its* vertical: world position from exact geodesy
    lat, lon, alt = origin.lat_deg, origin.lon_deg, origin.alt_m + 5.0
    expected = enu_from_geodetic(lat, lon, alt, WORLD)
    # origin quantised to 1e-7 deg (~1 cm) and 1 mm as GPS_GLOBAL_ORIGIN carries it
    assert np.allclose(state.pos_enu_m, expected, atol=0.02)
    # same height above the ellipsoid is *below* the world tangent plane by the drop d^2 / 2R ~ 2 cm,
    # which a flat-earth map (z = height difference) would miss
    assert state.pos_enu_m[2] == pytest.approx(5.0 - 500.0**2 / (2 * 6.371e6), abs=0.002)
    # velocity north in the vehicle's frame is (almost exactly) north in the world
    assert state.vel_enu_mps == pytest.approx([0.0, 1.0, 0.0], abs=1e-3)


def test_setpoints_go_out_in_the_vehicle_local_ned_frame():
    vehicle, session, _ = _vehicle_at([5.0, -5.0, 0.0])
    assert vehicle.send_setpoint([2.0, 0.0, 5.0], [0.5, 0.0, 0.0], [0.0, 0.1, 0.0], 0.0)
    spec = session.sent[-1]
    f = spec.fields
    assert spec.name == "SET_POSITION_TARGET_LOCAL_NED" and f["type_mask"] == 2048 and f["coordinate_frame"] == 1
    # world (2, 0, 5) is 3 m west and 5 m north of a vehicle spawned at (5, -5): NED (5, -3, -5)
    assert (f["x"], f["y"], f["z"]) == pytest.approx((5.0, -3.0, -5.0), abs=0.02)
    assert (f["vx"], f["vy"], f["vz"]) == pytest.approx((0.0, 0.5, 0.0), abs=1e-4)
    assert (f["afx"], f["afy"], f["afz"]) == pytest.approx((0.1, 0.0, 0.0), abs=1e-4)
    assert f["yaw"] == pytest.approx(math.pi / 2, abs=1e-4)  # ENU yaw 0 (east) is NED heading pi/2
    assert f["time_boot_ms"] == 12500


@settings(max_examples=40, deadline=None)
@given(e=st.floats(-800, 800), n=st.floats(-800, 800), x=st.floats(-50, 50), y=st.floats(-50, 50), z=st.floats(-20, 0))
def test_world_local_round_trip(e, n, x, y, z):
    vehicle, session, _ = _vehicle_at([e, n, 0.0])
    session.put("LOCAL_POSITION_NED", time_boot_ms=0, x=x, y=y, z=z, vx=0.0, vy=0.0, vz=0.0)
    world = vehicle.state().pos_enu_m
    vehicle.send_setpoint(world, np.zeros(3), np.zeros(3), 0.3)
    f = session.sent[-1].fields
    assert (f["x"], f["y"], f["z"]) == pytest.approx((x, y, z), abs=1e-4)


def test_home_position_gives_the_local_origin_minus_home_offset():
    home = GeodeticPoint(47.397742, 8.545594, 488.0)
    home_local_ned = np.array([3.0, -2.0, -1.0])  # home 3 m north, 2 m west, 1 m above the local origin
    msg = Message(
        "HOME_POSITION",
        1,
        1,
        {
            "latitude": round(home.lat_deg * 1e7),
            "longitude": round(home.lon_deg * 1e7),
            "altitude": round(home.alt_m * 1e3),
            "x": home_local_ned[0],
            "y": home_local_ned[1],
            "z": home_local_ned[2],
        },
    )
    origin = origin_from_home_position(msg)
    offset_enu = enu_from_geodetic(home.lat_deg, home.lon_deg, home.alt_m, origin)
    assert offset_enu == pytest.approx([-2.0, 3.0, 1.0], abs=0.01)
    gpo = origin_from_gps_global_origin(
        Message("GPS_GLOBAL_ORIGIN", 1, 1, {"latitude": 473977420, "longitude": 85455940, "altitude": 488000})
    )
    assert (gpo.lat_deg, gpo.lon_deg, gpo.alt_m) == pytest.approx((47.397742, 8.545594, 488.0))


def test_home_position_without_a_local_offset_gives_no_origin():
    """ArduPilot sends HOME_POSITION with x, y, z NaN until its EKF has an origin: no origin yet, not a NaN one."""
    session = _Session()
    session.put(
        "HOME_POSITION",
        latitude=-353632610,
        longitude=1491652300,
        altitude=584000,
        x=float("nan"),
        y=float("nan"),
        z=float("nan"),
    )
    vehicle = Vehicle(session, Px4Adapter(), WORLD)
    assert origin_from_home_position(session.latest("HOME_POSITION")) is None
    assert vehicle._origin_from_telemetry() is None
    session.put("HOME_POSITION", latitude=-353632610, longitude=1491652300, altitude=584000, x=0.0, y=0.0, z=0.0)
    origin = vehicle._origin_from_telemetry()
    assert (origin.lat_deg, origin.lon_deg, origin.alt_m) == pytest.approx((-35.363261, 149.16523, 584.0))


def test_setpoint_batch_sends_what_each_vehicle_would_send_alone():
    """SetpointBatch (one frame conversion for all vehicles of a tick) = Vehicle.send_setpoint per vehicle."""
    from gcs.vehicle import SetpointBatch

    starts = [[400.0, -300.0, 0.0], [5.0, -5.0, 0.0], [-700.0, 650.0, 0.0]]
    rng = np.random.default_rng(3)
    pos, vel, acc = (rng.normal(size=(3, 3)) * s for s in (20.0, 2.0, 1.0))
    alone = [_vehicle_at(s) for s in starts]
    for (v, _, _), p, u, a in zip(alone, pos, vel, acc):
        assert v.send_setpoint(p, u, a, 0.4)
    batched = [_vehicle_at(s) for s in starts]
    no_origin = Vehicle(_Session(), Px4Adapter(), WORLD)  # not sendable yet: skipped, reported False
    batch = SetpointBatch()
    for _ in range(2):  # the second tick reuses the stacked frames
        sent = batch.send(
            [batched[0][0], no_origin, batched[1][0], batched[2][0]],
            np.stack([pos[0], pos[0], pos[1], pos[2]]),
            np.stack([vel[0], vel[0], vel[1], vel[2]]),
            np.stack([acc[0], acc[0], acc[1], acc[2]]),
            0.4,
        )
        assert sent == [True, False, True, True]
    for (_, s_alone, _), (_, s_batch, _) in zip(alone, batched):
        assert len(s_batch.sent) == 2
        for key, value in s_alone.sent[-1].fields.items():
            assert s_batch.sent[-1].fields[key] == pytest.approx(value, abs=1e-9), key
    # a new origin for one vehicle: the stack follows it
    moved = GeodeticPoint(40.8907, 29.3797, 127.0)
    batched[1][0].set_origin(moved)
    assert batch.send([batched[0][0], batched[1][0]], pos[:2], vel[:2], acc[:2], 0.4) == [True, True]
    reference, ref_session, _ = _vehicle_at([0.0, 0.0, 0.0])
    reference.set_origin(moved)
    assert reference.send_setpoint(pos[1], vel[1], acc[1], 0.4)
    for key, value in ref_session.sent[-1].fields.items():
        assert batched[1][1].sent[-1].fields[key] == pytest.approx(value, abs=1e-9), key


def test_attitudes_of_many_vehicles_at_once_are_each_vehicles_own():
    """attitude_quats_enu_wxyz (the recorder's batch) = the per-vehicle conversion, from the formulas."""
    from gcs.vehicle import attitude_quats_enu_wxyz
    from geoframes.frames import euler_ned_to_enu, quat_from_euler_wxyz, wrap_pi

    vehicles = [_vehicle_at(s)[0] for s in ([400.0, -300.0, 0.0], [5.0, -5.0, 0.0], [-700.0, 650.0, 0.0])]
    rng = np.random.default_rng(5)
    angles = rng.uniform(-3.0, 3.0, size=(3, 3)) * [[0.2, 0.2, 1.0]]
    for v, (r, p, y) in zip(vehicles[:2], angles):  # the third has no ATTITUDE yet
        v.session.put(
            "ATTITUDE",
            roll=float(r),
            pitch=float(p),
            yaw=float(y),
            time_boot_ms=0,
            rollspeed=0.0,
            pitchspeed=0.0,
            yawspeed=0.0,
        )
    quats = attitude_quats_enu_wxyz(vehicles)
    for k, v in enumerate(vehicles[:2]):
        roll, pitch, yaw_local = euler_ned_to_enu(*angles[k])
        expected = quat_from_euler_wxyz(roll, pitch, wrap_pi(yaw_local + v._yaw_offset_rad))
        np.testing.assert_allclose(quats[k], expected, atol=1e-12)
        np.testing.assert_allclose(v.attitude_quat_enu_wxyz(), expected, atol=1e-12)
    assert quats[2].tolist() == [1.0, 0.0, 0.0, 0.0] and vehicles[2].attitude_quat_enu_wxyz() is None
    assert abs(vehicles[0]._yaw_offset_rad) > 1e-6  # far from the world origin: the offset is exercised
