"""WGS-84 geodesy: known values, exact round trips, tangent-plane maps (SPEC §1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geoframes.frames import ned_to_enu
from geoframes.geodesy import (
    WGS84_A_M,
    WGS84_B_M,
    WGS84_E2,
    GeodeticPoint,
    ecef_from_enu,
    ecef_from_geodetic,
    enu_from_ecef,
    enu_from_geodetic,
    enu_rotation_from_ecef,
    geodetic_from_ecef,
    geodetic_from_ecef_scalar,
    geodetic_from_enu,
    local_to_world,
    vehicle_ned_from_world_enu,
    world_enu_from_vehicle_ned,
)

SABANCI = GeodeticPoint(40.8906, 29.3797, 100.0)

lats = st.floats(-89.99, 89.99)
lons = st.floats(-180.0, 180.0)
alts = st.floats(-1000.0, 100_000.0)
local_m = st.floats(-20_000.0, 20_000.0)


def _lon_err_deg(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


def _meridian_radius_m(lat_deg: float) -> float:
    s = np.sin(np.radians(lat_deg))
    return WGS84_A_M * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s * s) ** 1.5


def _prime_vertical_radius_m(lat_deg: float) -> float:
    s = np.sin(np.radians(lat_deg))
    return WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)


# --- known values -------------------------------------------------------------------------------


def test_semi_minor_axis_is_the_published_wgs84_value():
    assert WGS84_B_M == pytest.approx(6356752.314245, abs=1e-6)


@pytest.mark.parametrize(
    ("lat", "lon", "alt", "expected"),
    [
        (0.0, 0.0, 0.0, (WGS84_A_M, 0.0, 0.0)),
        (0.0, 90.0, 0.0, (0.0, WGS84_A_M, 0.0)),
        (0.0, 180.0, 250.0, (-(WGS84_A_M + 250.0), 0.0, 0.0)),
        (0.0, -90.0, -30.0, (0.0, -(WGS84_A_M - 30.0), 0.0)),
        (90.0, 0.0, 0.0, (0.0, 0.0, WGS84_B_M)),
        (90.0, 123.0, 1000.0, (0.0, 0.0, WGS84_B_M + 1000.0)),
        (-90.0, 0.0, 0.0, (0.0, 0.0, -WGS84_B_M)),
    ],
)
def test_equator_meridians_and_poles(lat, lon, alt, expected):
    np.testing.assert_allclose(ecef_from_geodetic(lat, lon, alt), expected, atol=1e-6)
    back_lat, back_lon, back_alt = geodetic_from_ecef(np.array(expected))
    assert back_lat == pytest.approx(lat, abs=1e-12)
    assert back_alt == pytest.approx(alt, abs=1e-6)
    if abs(lat) < 90.0:
        assert _lon_err_deg(back_lon, lon) < 1e-12


# Reference values computed with PROJ 9.5.1 (EPSG:4979 geodetic 3-D -> EPSG:4978 geocentric).
PROJ_REFERENCE = [
    # Sabancı University campus, Tuzla, Istanbul
    ((40.8906, 29.3797, 100.0), (4207607.350268495, 2368901.208576841, 4153311.9545383886)),
    # Mount Everest summit, 8848.86 m
    ((27.988056, 86.925278, 8848.86), (302742.7110902188, 5636029.982608099, 2979489.1791653736)),
    # Sydney Opera House (southern and eastern hemispheres)
    ((-33.8568, 151.2153, 10.0), (-4646975.915566384, 2553080.9188751024, -3533272.698681614)),
    ((45.0, 45.0, 1000.0), (3194919.1450605746, 3194919.145060574, 4488055.515647106)),
]


@pytest.mark.parametrize(("geodetic", "ecef"), PROJ_REFERENCE)
def test_known_points_match_proj(geodetic, ecef):
    np.testing.assert_allclose(ecef_from_geodetic(*geodetic), ecef, atol=1e-6)
    lat, lon, alt = geodetic_from_ecef(np.array(ecef))
    assert lat == pytest.approx(geodetic[0], abs=1e-11)
    assert lon == pytest.approx(geodetic[1], abs=1e-11)
    assert alt == pytest.approx(geodetic[2], abs=1e-6)


def test_inverse_matches_proj_for_a_point_well_above_the_surface():
    # PROJ 9.5.1, EPSG:4978 -> EPSG:4979 (PROJ iterates to a tolerance; its answer maps back
    # 13 um off, the closed form's within a nanometre)
    ecef = np.array([1e6, -2e6, 6e6])
    lat, lon, alt = geodetic_from_ecef(ecef)
    assert lat == pytest.approx(69.68544237310726, abs=1e-9)
    assert lon == pytest.approx(-63.43494882292201, abs=1e-11)
    assert alt == pytest.approx(43775.441334780306, abs=1e-4)
    np.testing.assert_allclose(ecef_from_geodetic(lat, lon, alt), ecef, atol=1e-8)


def test_enu_of_nearby_points_matches_proj_topocentric():
    # PROJ 9.5.1: +proj=cart +ellps=WGS84 then +proj=topocentric about SABANCI
    cases = [
        ((40.8951, 29.3797, 100.0), (0.0, 499.74112134866016, -0.019624791249924556)),
        ((40.8906, 29.3857, 100.0), (505.65278620946367, 0.017331581077968394, -0.020014758624625983)),
        ((40.8940, 29.3840, 150.0), (362.3687830142556, 377.5940129813175, 49.97851746694914)),
    ]
    for (lat, lon, alt), enu in cases:
        np.testing.assert_allclose(enu_from_geodetic(lat, lon, alt, SABANCI), enu, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(lat=lats, lon=lons, alt=alts)
def test_ecef_is_on_the_ellipsoid_normal_at_the_latitude(lat, lon, alt):
    """Independent of the N formula: surface foot on the ellipsoid, offset by h along its normal."""
    p = ecef_from_geodetic(lat, lon, alt)
    lat_r, lon_r = np.radians(lat), np.radians(lon)
    normal = np.array([np.cos(lat_r) * np.cos(lon_r), np.cos(lat_r) * np.sin(lon_r), np.sin(lat_r)])
    foot = p - alt * normal
    on_ellipsoid = (foot[0] ** 2 + foot[1] ** 2) / WGS84_A_M**2 + foot[2] ** 2 / WGS84_B_M**2
    assert on_ellipsoid == pytest.approx(1.0, abs=1e-12)
    # the ellipsoid's outward normal at the foot is the gradient (x/a^2, y/a^2, z/b^2)
    grad = foot / np.array([WGS84_A_M**2, WGS84_A_M**2, WGS84_B_M**2])
    np.testing.assert_allclose(grad / np.linalg.norm(grad), normal, atol=1e-12)


# --- exact round trips --------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(lat=lats, lon=lons, alt=alts)
def test_geodetic_ecef_round_trip(lat, lon, alt):
    back_lat, back_lon, back_alt = geodetic_from_ecef(ecef_from_geodetic(lat, lon, alt))
    assert abs(back_lat - lat) < 1e-9
    assert _lon_err_deg(back_lon, lon) < 1e-9
    assert abs(back_alt - alt) < 1e-3


@settings(max_examples=300, deadline=None)
@given(lat=lats, lon=lons, alt=alts)
def test_geodetic_from_ecef_scalar_is_the_array_version(lat, lon, alt):
    ecef = ecef_from_geodetic(lat, lon, alt)
    want = geodetic_from_ecef(ecef)
    got = geodetic_from_ecef_scalar(*ecef.tolist())
    assert abs(got[0] - want[0]) < 1e-12 and _lon_err_deg(got[1], want[1]) < 1e-12
    assert abs(got[2] - want[2]) < 1e-6
    assert abs(got[0] - lat) < 1e-9  # and it inverts ecef_from_geodetic


def test_geodetic_ecef_round_trip_batch_including_poles_and_orbit():
    rng = np.random.default_rng(7)
    lat = np.concatenate([rng.uniform(-90, 90, 20000), [90.0, -90.0, 0.0, 89.999999999]])
    lon = np.concatenate([rng.uniform(-180, 180, 20000), [0.0, 0.0, 0.0, 10.0]])
    alt = np.concatenate([rng.uniform(-10_000, 40_000_000, 20000), [0.0, 5.0, -100.0, 3.0]])
    back_lat, back_lon, back_alt = geodetic_from_ecef(ecef_from_geodetic(lat, lon, alt))
    assert back_lat.shape == lat.shape
    assert np.max(np.abs(back_lat - lat)) < 1e-9
    not_pole = np.abs(lat) < 89.9999
    assert np.max(_lon_err_deg(back_lon, lon)[not_pole]) < 1e-9
    assert np.max(np.abs(back_alt - alt)) < 1e-3


@settings(max_examples=200, deadline=None)
@given(lat0=lats, lon0=lons, alt0=st.floats(-500.0, 5000.0), e=local_m, n=local_m, u=st.floats(-500.0, 5000.0))
def test_enu_ecef_geodetic_round_trips(lat0, lon0, alt0, e, n, u):
    origin = GeodeticPoint(lat0, lon0, alt0)
    enu = np.array([e, n, u])
    np.testing.assert_allclose(enu_from_ecef(ecef_from_enu(enu, origin), origin), enu, atol=1e-6)
    lat, lon, alt = geodetic_from_enu(enu, origin)
    np.testing.assert_allclose(enu_from_geodetic(lat, lon, alt, origin), enu, atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(lat=lats, lon=lons)
def test_enu_rotation_is_proper_orthonormal_and_up_is_the_normal(lat, lon):
    rot = enu_rotation_from_ecef(lat, lon)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
    # climbing 10 m at the origin moves the point straight up in ENU
    np.testing.assert_allclose(enu_from_geodetic(lat, lon, 10.0, GeodeticPoint(lat, lon, 0.0)), [0, 0, 10.0], atol=1e-6)


def test_origin_is_zero_and_array_origins_broadcast_per_vehicle():
    origins = np.array([[40.0, 29.0, 0.0], [-10.0, 100.0, 50.0], [60.0, -3.0, 10.0]])
    enu = enu_from_geodetic(origins[:, 0], origins[:, 1], origins[:, 2], origins)
    assert enu.shape == (3, 3)
    np.testing.assert_allclose(enu, 0.0, atol=1e-6)
    with pytest.raises(ValueError, match="origin"):
        enu_from_geodetic(0.0, 0.0, 0.0, np.zeros(2))


# --- curvature: proper geodesy vs flat earth ------------------------------------------------------


def test_point_500m_north_drops_by_the_curvature_of_the_meridian():
    d = 500.0
    m = _meridian_radius_m(SABANCI.lat_deg) + SABANCI.alt_m  # radius of the arc at the origin's height
    lat = SABANCI.lat_deg + np.degrees(d / m)  # flat earth: exactly 500 m north, same altitude
    east, north, up = enu_from_geodetic(lat, SABANCI.lon_deg, SABANCI.alt_m, SABANCI)
    assert abs(east) < 1e-6
    assert north == pytest.approx(d, abs=5e-3)  # chord vs arc: d^3 / 6R^2 ~ 0.5 mm
    assert up == pytest.approx(-(d**2) / (2.0 * m), rel=0.01)  # ~ -19.6 mm, not 0 as flat earth says
    assert up < -0.019


def test_point_500m_east_along_the_parallel_drops_and_curves_north():
    d = 500.0
    n_radius = _prime_vertical_radius_m(SABANCI.lat_deg) + SABANCI.alt_m
    lon = SABANCI.lon_deg + np.degrees(d / (n_radius * np.cos(np.radians(SABANCI.lat_deg))))
    east, north, up = enu_from_geodetic(SABANCI.lat_deg, lon, SABANCI.alt_m, SABANCI)
    assert east == pytest.approx(d, abs=5e-3)
    # the parallel is not a great circle: it bends toward the pole by d^2 tan(lat) / 2N
    assert north == pytest.approx(d**2 * np.tan(np.radians(SABANCI.lat_deg)) / (2.0 * n_radius), rel=0.01)
    assert up == pytest.approx(-(d**2) / (2.0 * n_radius), rel=0.01)


# --- vehicle local NED <-> world ENU ------------------------------------------------------------


def test_shared_origin_map_is_the_enu_ned_permutation():
    ned = np.array([[1.0, 2.0, -3.0], [-40.0, 5.5, 0.25]])
    np.testing.assert_allclose(world_enu_from_vehicle_ned(ned, SABANCI, SABANCI), ned_to_enu(ned), atol=1e-9)
    m = local_to_world(SABANCI, SABANCI)
    np.testing.assert_allclose(m.rot_world_from_local_enu, np.eye(3), atol=1e-15)
    assert m.yaw_rotation_rad() == pytest.approx(0.0, abs=1e-15)


def test_vehicle_1km_east_climbing_100m_tilts_with_its_tangent_plane():
    n_radius = _prime_vertical_radius_m(SABANCI.lat_deg)
    d = 1000.0
    lon = SABANCI.lon_deg + np.degrees(d / (n_radius * np.cos(np.radians(SABANCI.lat_deg))))
    vehicle_origin = GeodeticPoint(SABANCI.lat_deg, lon, SABANCI.alt_m)
    up_local = np.array([0.0, 0.0, -100.0])  # NED: 100 m up
    world = world_enu_from_vehicle_ned(up_local, vehicle_origin, SABANCI)
    ground = world_enu_from_vehicle_ned(np.zeros(3), vehicle_origin, SABANCI)
    # its "up" leans east by d/N rad: 100 m * 1000 m / N ~ 15.7 mm more east than a flat-earth translation
    assert world[0] - ground[0] == pytest.approx(100.0 * d / n_radius, rel=0.02)
    assert world[0] - ground[0] > 0.015
    assert ground[2] == pytest.approx(-(d**2) / (2.0 * n_radius), rel=0.01)
    # meridian convergence: local axes turned by ~ dlon sin(lat)
    m = local_to_world(vehicle_origin, SABANCI)
    dlon = np.radians(lon - SABANCI.lon_deg)
    assert m.yaw_rotation_rad() == pytest.approx(dlon * np.sin(np.radians(SABANCI.lat_deg)), rel=0.01)


@settings(max_examples=200, deadline=None)
@given(
    lat0=st.floats(-80.0, 80.0),
    lon0=lons,
    alt0=st.floats(-100.0, 3000.0),
    dn=st.floats(-3000.0, 3000.0),
    de=st.floats(-3000.0, 3000.0),
    dalt=st.floats(-50.0, 50.0),
    ned=st.tuples(local_m, local_m, st.floats(-3000.0, 100.0)),
)
def test_world_vehicle_round_trip_and_agreement_with_the_geodetic_route(lat0, lon0, alt0, dn, de, dalt, ned):
    world_origin = GeodeticPoint(lat0, lon0, alt0)
    v_lat, v_lon, v_alt = geodetic_from_enu(np.array([de, dn, dalt]), world_origin)
    vehicle_origin = GeodeticPoint(float(v_lat), float(v_lon), float(v_alt))
    pos_ned = np.array(ned)
    world = world_enu_from_vehicle_ned(pos_ned, vehicle_origin, world_origin)
    np.testing.assert_allclose(vehicle_ned_from_world_enu(world, vehicle_origin, world_origin), pos_ned, atol=1e-6)
    # same point through the vehicle's geodetic fix
    lat, lon, alt = geodetic_from_enu(ned_to_enu(pos_ned), vehicle_origin)
    np.testing.assert_allclose(enu_from_geodetic(lat, lon, alt, world_origin), world, atol=1e-5)
    # free vectors only rotate
    m = local_to_world(vehicle_origin, world_origin)
    vel_ned = np.array([1.0, -2.0, 0.5])
    vel_world = m.vec_world_enu_from_local_ned(vel_ned)
    assert np.linalg.norm(vel_world) == pytest.approx(np.linalg.norm(vel_ned), rel=1e-12)
    np.testing.assert_allclose(m.vec_local_ned_from_world_enu(vel_world), vel_ned, atol=1e-12)


def test_batch_of_vehicles_with_their_own_origins():
    world_origin = SABANCI
    offsets_enu = np.array([[5.0, 0.0, 0.0], [5.0, -5.0, 0.0], [-300.0, 400.0, 2.0]])
    lat, lon, alt = geodetic_from_enu(offsets_enu, world_origin)
    origins = np.stack([lat, lon, alt], axis=-1)  # (n, 3) per-vehicle origins
    m = local_to_world(origins, world_origin)
    assert m.rot_world_from_local_enu.shape == (3, 3, 3)
    world = m.pos_world_enu_from_local_ned(np.zeros((3, 3)))
    np.testing.assert_allclose(world, offsets_enu, atol=1e-6)
    setpoints_ned = m.pos_local_ned_from_world_enu(np.zeros((3, 3)))  # everyone to T at the world origin
    np.testing.assert_allclose(
        world_enu_from_vehicle_ned(setpoints_ned, origins, world_origin), np.zeros((3, 3)), atol=1e-6
    )
    # vehicle 0 sits 5 m east of T, so T is 5 m west of it: NED (0, -5, ~0)
    np.testing.assert_allclose(setpoints_ned[0], [0.0, -5.0, 0.0], atol=1e-5)


def test_rows_convert_a_position_and_free_vectors_in_one_product():
    """LocalToWorld.rows_local_ned_from_world_enu: row 0 the position map, the others the vector map."""
    offsets_enu = np.array([[5.0, 0.0, 0.0], [5.0, -5.0, 0.0], [-300.0, 400.0, 2.0]])
    lat, lon, alt = geodetic_from_enu(offsets_enu, SABANCI)
    m = local_to_world(np.stack([lat, lon, alt], axis=-1), SABANCI)
    rng = np.random.default_rng(3)
    pos, vel, acc = rng.normal(size=(3, 3, 3)) * [[100.0], [5.0], [2.0]]
    rows = m.rows_local_ned_from_world_enu(pos, vel, acc)
    assert rows.shape == (3, 3, 3)
    np.testing.assert_allclose(rows[:, 0], m.pos_local_ned_from_world_enu(pos), atol=1e-9)
    np.testing.assert_allclose(rows[:, 1], m.vec_local_ned_from_world_enu(vel), atol=1e-12)
    np.testing.assert_allclose(rows[:, 2], m.vec_local_ned_from_world_enu(acc), atol=1e-12)
    one = local_to_world(SABANCI, SABANCI)  # a single map: (3,) rows in, (k, 3) out
    np.testing.assert_allclose(
        one.rows_local_ned_from_world_enu(pos[0], vel[0]),
        [one.pos_local_ned_from_world_enu(pos[0]), one.vec_local_ned_from_world_enu(vel[0])],
        atol=1e-9,
    )


def test_a_remembered_origin_gives_the_numbers_of_an_array_origin_and_shares_nothing_writable():
    """ENU <-> ECEF about a single GeodeticPoint reuses its frame; the same numbers as the
    same origin given as an array, and what a caller gets back is its own."""
    point = GeodeticPoint(40.8906, 29.3797, 127.0)
    as_array = np.array([40.8906, 29.3797, 127.0])
    enu = np.array([[1.0, 2.0, 3.0], [-250.0, 40.0, 5.0]])
    first = ecef_from_enu(enu, point)
    np.testing.assert_array_equal(first, ecef_from_enu(enu, as_array))
    np.testing.assert_array_equal(enu_from_ecef(first, point), enu_from_ecef(first, as_array))
    first += 1000.0  # the caller's array: the remembered origin is not touched
    np.testing.assert_array_equal(ecef_from_enu(enu, point), ecef_from_enu(enu, as_array))
    np.testing.assert_allclose(enu_from_ecef(ecef_from_enu(enu, point), point), enu, atol=1e-6)


def test_state_from_local_ned_is_the_position_and_vector_maps_bit_for_bit():
    """LocalToWorld.state_world_enu_from_local_ned (floats in, the per-message path) gives exactly
    what pos_world_enu_from_local_ned and vec_world_enu_from_local_ned give for the same values."""
    from geoframes.geodesy import GeodeticPoint, local_to_world

    rng = np.random.default_rng(7)
    world = GeodeticPoint(40.89, 29.38, 127.0)
    for _ in range(200):
        frame = local_to_world(
            GeodeticPoint(40.89 + 1e-3 * rng.normal(), 29.38 + 1e-3 * rng.normal(), 127.0 + rng.normal()), world
        )
        v = (rng.normal(size=6) * 40.0).tolist()
        pos, vel = frame.state_world_enu_from_local_ned(*v)
        assert np.array_equal(pos, frame.pos_world_enu_from_local_ned(np.array(v[:3])))
        assert np.array_equal(vel, frame.vec_world_enu_from_local_ned(np.array(v[3:])))
