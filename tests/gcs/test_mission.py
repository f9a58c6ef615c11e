"""Mission files: shipped missions load, broken ones give one clear error, defaults apply."""

from __future__ import annotations

import re
import tomllib
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clikit.errors import UserError
from gcs.formation.params import CoordinatorParams, TargetDamper
from gcs.mission import (
    BUILTIN_AIRFRAMES,
    Altitude,
    Autopilot,
    Controller,
    Formation,
    GeneratorPattern,
    Mavlink,
    Mission,
    Origin,
    Setpoints,
    Simulation,
    Target,
    Vehicle,
    VehiclesGenerate,
    WindIntensity,
    check_link_url,
    generated_starts_enu_m,
    load_mission,
    parse_mission,
    section_keys,
)
from geoframes.geodesy import enu_from_geodetic

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
DATA = Path(__file__).resolve().parent / "data"
DOC = ROOT / "docs" / "mission-format.md"

MINIMAL = """
[origin]
lat_deg = 40.8906
lon_deg = 29.3797

[[vehicles]]
sysid = 1
x_m = 5.0
y_m = 0.0
"""

# Keys of [coordinator] the mission format promises (brief / SPEC §5); CoordinatorParams may
# grow further tuning fields, which are accepted under their own names.
COORDINATOR_KEYS = (
    "m_v",
    "c_coord",
    "d_coord",
    "k_targ",
    "c_targ",
    "d_targ",
    "k_far",
    "k_near",
    "alpha",
    "gamma",
    "d_break",
    "v_max_mps",
    "a_max_mps2",
    "jerk_max_mps3",
    "target_damper",
    "neighbour_rule",
    "d_repel_m",
    "k_repel",
    "c_repel",
)
SECTIONS = {
    "origin": Origin,
    "target": Target,
    "altitude": Altitude,
    "setpoints": Setpoints,
    "formation": Formation,
    "mavlink": Mavlink,
    "vehicles": Vehicle,
    "vehicles_generate": VehiclesGenerate,
    "simulation": Simulation,
}


def _documented_paths() -> list[str]:
    paths = [f"{s}.{k}" for s, cls in SECTIONS.items() for k in section_keys(cls)]
    return paths + [f"coordinator.{k}" for k in COORDINATOR_KEYS] + ["name", "description"]


# --- shipped missions -------------------------------------------------------------------------


@pytest.mark.parametrize("path", sorted(MISSIONS.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_mission_loads(path):
    m = load_mission(path)
    assert m.n_vehicles >= 1
    assert len(set(m.sysids)) == m.n_vehicles
    assert m.start_pos_enu_m().shape == (m.n_vehicles, 3)


def test_at_least_the_three_documented_missions_ship():
    names = {p.name for p in MISSIONS.glob("*.toml")}
    assert {"thesis_3quad.toml", "thesis_5quad.toml", "example.toml"} <= names


@pytest.mark.parametrize(
    ("name", "starts"),
    [
        ("thesis_3quad", [(5, 0), (5, -5), (-5, -5)]),
        ("thesis_5quad", [(5, 0), (5, 5), (0, 5), (-5, 0), (0, -5)]),
    ],
)
def test_thesis_missions_are_spec_section_6(name, starts):
    m = load_mission(MISSIONS / f"{name}.toml")
    assert m.sysids == tuple(range(1, len(starts) + 1))
    np.testing.assert_array_equal(m.start_pos_enu_m(), [(x, y, 0.0) for x, y in starts])
    np.testing.assert_array_equal(m.target_enu_m(), [0.0, 0.0, 0.0])
    assert m.altitude.target_m == 5.0
    assert m.altitude.overlap is False  # thesis: take off first, then move
    c = m.coordinator
    table_5_1 = dict(
        m_v=1.0,
        c_coord=5.0,
        d_coord=1.0,
        k_targ=10.0,
        c_targ=3.5,
        d_targ=2.0,
        k_far=10.0,
        k_near=2.0,
        alpha=10.0,
        gamma=0.5,
    )
    assert {k: getattr(c, k) for k in table_5_1} == table_5_1
    assert c.d_break_m == pytest.approx(3.0)  # 1.5 d_targ
    assert c.damper is TargetDamper.FULL
    assert (c.v_max_mps, c.a_max_mps2) == (2.0, 3.0)
    assert abs(m.origin.lat_deg - 40.89) < 0.01 and abs(m.origin.lon_deg - 29.38) < 0.01  # Sabancı


def test_example_mission_explains_every_field():
    text = (MISSIONS / "example.toml").read_text()
    for path in _documented_paths():
        section, _, key = path.rpartition(".")
        if section:
            header = f"[[{section}]]" if section == "vehicles" else f"[{section}]"
            assert header in text, header
        assert re.search(rf"^#?\s*{re.escape(key)} = ", text, re.MULTILINE), f"{path} missing from example.toml"


def test_reference_doc_lists_every_field():
    text = DOC.read_text()
    for path in _documented_paths():
        assert f"`{path}`" in text, f"{path} missing from docs/mission-format.md"


def test_builtin_airframes_match_the_simulator():
    from vehicle_sim.airframe import AIRFRAME_NAMES  # tests may use both packages

    assert set(BUILTIN_AIRFRAMES) == set(AIRFRAME_NAMES)


# --- broken files ------------------------------------------------------------------------------

BROKEN = [
    # file, field path in the message (None: syntax errors have a line instead), problem words
    ("syntax_error", None, "TOML syntax error: Invalid value (at line 4"),
    ("duplicate_toml_key", None, "'sysid = 2'"),
    ("unknown_top_level_table", "orgin", "unknown key (did you mean 'origin'?)"),
    ("unknown_nested_key", "coordinator.k_tagr", "unknown key (did you mean 'k_targ'?)"),
    ("unknown_vehicle_key", "vehicles[1].sysId", "unknown key (did you mean 'sysid'?)"),
    ("wrong_type_string_for_number", "origin.lat_deg", "expected a number, got a string"),
    ("wrong_type_float_sysid", "vehicles[0].sysid", "expected an integer, got a float (1.5)"),
    ("wrong_type_bool", "altitude.overlap", "expected true or false"),
    ("section_not_a_table", "origin", "expected a table, got an integer"),
    ("vehicles_not_an_array", "vehicles", "expected an array of tables"),
    ("out_of_range_sysid", "vehicles[2].sysid", "300 is out of range [1, 250]"),
    ("out_of_range_latitude", "origin.lat_deg", "95 is out of range [-90, 90]"),
    ("out_of_range_rate", "setpoints.rate_hz", "1 is out of range [2, 500]"),
    ("coordinator_negative_radius", "coordinator.d_targ", "must be > 0"),
    ("not_finite", "coordinator.c_coord", "finite"),
    ("missing_origin", "origin", "missing required table [origin]"),
    ("missing_latitude", "origin.lat_deg", "missing required key"),
    ("missing_vehicle_y", "vehicles[1].y_m", "missing required key"),
    ("no_vehicles", "vehicles", "no vehicles"),
    ("duplicate_sysid", "vehicles[2].sysid", "sysid 1 is already used by vehicles[0]"),
    ("gcs_sysid_clash", "mavlink.gcs_sysid", "also the sysid of vehicles[1]"),
    ("starts_too_close", "vehicles[1]", "0.3 m from vehicles[0], closer than formation.safety_distance_m"),
    ("too_many_vehicles_for_circle", "coordinator.d_targ", "30 vehicles on a circle of radius"),
    ("spring_shorter_than_safety", "coordinator.d_coord", "closer than formation.safety_distance_m"),
    ("repulsion_wider_than_circle", "coordinator.d_repel_m", "wider than the 3.46 m"),
    ("bad_link_scheme", "vehicles[0].link", "unknown scheme 'udpp'"),
    ("bad_link_mavsdk_style", "vehicles[1].link", "MAVSDK-style URL"),
    ("bad_link_port", "vehicles[0].link", "port '99999'"),
    ("bad_shared_link", "mavlink.link", "expected tcp:HOST:PORT"),
    ("bad_enum_damper", "coordinator.target_damper", '"tangential" is not one of "full", "radial"'),
    ("bad_enum_wind", "simulation.wind", '"hurricane" is not one of'),
    ("bad_enum_estimator", "simulation.estimator", '"kalman" is not one of "realistic", "perfect"'),
    ("bad_enum_autopilot", "vehicles[0].autopilot", '"inav" is not one of "px4", "ardupilot", "auto"'),
    ("simulation_autopilot_auto", "simulation.autopilot", '"px4" or "ardupilot"'),
    ("unknown_airframe", "vehicles[0].airframe", "unknown airframe 'f450'"),
    ("missing_airframe_file", "simulation.airframe", "does not exist"),
    ("start_above_target_altitude", "vehicles[0].z_m", "not below altitude.target_m"),
    ("generator_bad_pattern", "vehicles_generate.pattern", '"spiral" is not one of "ring", "grid"'),
    ("generator_missing_radius", "vehicles_generate.radius_m", 'missing required key (pattern "ring"'),
    ("generator_foreign_key", "vehicles_generate.radius_m", 'not used by pattern "grid"'),
    ("generator_sysid_overflow", "vehicles_generate.count", "run to sysid 259, past 250"),
    ("generator_sysid_collision", "vehicles_generate.first_sysid", "sysid 1 is already used by vehicles[0]"),
    ("generator_too_dense", "vehicles_generate.radius_m", "generated start positions are 0.259 m apart"),
    ("generator_count_zero", "vehicles_generate.count", "0 is out of range [1, 250]"),
]


def test_every_broken_file_is_in_the_table():
    assert {p.stem for p in DATA.glob("*.toml")} == {name for name, _, _ in BROKEN}
    assert len(BROKEN) >= 15


@pytest.mark.parametrize(("name", "field_path", "problem"), BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_mission_gives_one_error_naming_file_and_field(name, field_path, problem):
    path = DATA / f"{name}.toml"
    with pytest.raises(UserError) as info:
        load_mission(path)
    message = str(info.value)
    assert "\n" not in message  # one line, one problem
    prefix = f"{path}: " if field_path is None else f"{path}: {field_path}: "
    assert message.startswith(prefix), message
    assert problem in message, message


def test_unreadable_file_is_a_user_error_naming_it(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(UserError, match=re.escape(str(missing)) + ": cannot read mission file"):
        load_mission(missing)
    binary = tmp_path / "latin1.toml"
    binary.write_bytes(b"name = '\xe9'\n")
    with pytest.raises(UserError, match="not UTF-8"):
        load_mission(binary)


def test_string_source_is_named_in_errors():
    with pytest.raises(UserError, match=r"^<string>: vehicles\[0\]\.sysid: 0 is out of range"):
        parse_mission(MINIMAL.replace("sysid = 1", "sysid = 0"))


# --- defaults ----------------------------------------------------------------------------------


def test_defaults_applied_to_a_minimal_mission(tmp_path):
    path = tmp_path / "tiny_field.toml"
    path.write_text(MINIMAL)
    m = load_mission(path)
    assert m.name == "tiny_field" and m.description == ""
    assert m.origin == Origin(lat_deg=40.8906, lon_deg=29.3797, alt_m=0.0)
    assert (m.target, m.altitude, m.setpoints, m.formation, m.mavlink, m.simulation) == (
        Target(),
        Altitude(),
        Setpoints(),
        Formation(),
        Mavlink(),
        Simulation(),
    )
    assert m.coordinator == CoordinatorParams()  # one place for coordinator defaults
    assert (m.target.x_m, m.target.y_m) == (0.0, 0.0)
    assert m.altitude.target_m == 5.0 and m.altitude.overlap is False and m.altitude.start_m is None
    assert m.setpoints.rate_hz == 50.0
    assert m.formation.safety_distance_m == 0.5
    assert m.simulation.controller is Controller.IB and m.simulation.wind is WindIntensity.NONE
    assert m.vehicles == (Vehicle(sysid=1, x_m=5.0, y_m=0.0),)
    assert m.vehicles[0].z_m == 0.0 and m.vehicles[0].link is None
    assert m.vehicles_generate is None


def test_vehicle_defaults_resolve_through_mavlink_and_simulation():
    text = (
        MINIMAL
        + """
[[vehicles]]
sysid = 7
x_m = -5.0
y_m = 0.0
link = "tcp:127.0.0.1:5760"
autopilot = "ardupilot"
airframe = "x500"
controller = "pid"

[[vehicles]]
sysid = 9
x_m = 0.0
y_m = 5.0
autopilot = "auto"

[simulation]
autopilot = "ardupilot"
airframe = "crazyflie"
"""
    )
    m = parse_mission(text)
    assert [m.link_url(i) for i in range(3)] == ["udpin:127.0.0.1:14540", "tcp:127.0.0.1:5760", "udpin:127.0.0.1:14542"]
    assert [m.expected_autopilot(i) for i in range(3)] == [Autopilot.AUTO, Autopilot.ARDUPILOT, Autopilot.AUTO]
    assert [m.simulated_autopilot(i) for i in range(3)] == [Autopilot.ARDUPILOT] * 3
    assert [m.airframe_for(i) for i in range(3)] == ["crazyflie", "x500", "crazyflie"]
    assert [m.controller_for(i) for i in range(3)] == [Controller.IB, Controller.PID, Controller.IB]
    shared = parse_mission(text + '\n[mavlink]\nlink = "udpin:0.0.0.0:14550"\nbase_port = 15000\n')
    assert [shared.link_url(i) for i in range(3)] == [
        "udpin:0.0.0.0:14550",
        "tcp:127.0.0.1:5760",
        "udpin:0.0.0.0:14550",
    ]


def test_coordinator_section_maps_onto_coordinator_params():
    m = parse_mission(
        MINIMAL
        + """
[coordinator]
d_targ = 3.0
d_break = 4.0
target_damper = "radial"
jerk_max_mps3 = 7
v_max_mps = 1.5
"""
    )
    c = m.coordinator
    assert isinstance(c, CoordinatorParams)
    assert (c.d_targ, c.d_break_m, c.damper, c.j_max_mps3, c.v_max_mps) == (3.0, 4.0, TargetDamper.RADIAL, 7.0, 1.5)
    assert isinstance(c.j_max_mps3, float)  # TOML integer accepted for a float field
    assert c.k_targ == CoordinatorParams().k_targ


def test_start_geodetic_is_the_exact_inverse_of_the_world_frame():
    m = load_mission(MISSIONS / "thesis_5quad.toml")
    geo = m.start_geodetic()
    assert geo.shape == (5, 3)
    enu = enu_from_geodetic(geo[:, 0], geo[:, 1], geo[:, 2], m.origin.point())
    np.testing.assert_allclose(enu, m.start_pos_enu_m(), atol=1e-6)
    # 5 m east of the origin is ~6.6e-5 deg of longitude at 40.9 N; the ground curves down ~2 um
    assert geo[0, 1] - m.origin.lon_deg == pytest.approx(
        5.0 / (6387.6e3 * np.cos(np.radians(40.8906))) * 180 / np.pi, rel=1e-3
    )
    assert geo[0, 2] == pytest.approx(m.origin.alt_m, abs=1e-5)


def test_airframe_path_resolves_relative_to_the_mission_file(tmp_path):
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "mine.toml").write_text("name = 'mine'\n")
    path = tmp_path / "m.toml"
    path.write_text(MINIMAL.replace("y_m = 0.0", 'y_m = 0.0\nairframe = "frames/mine.toml"'))
    m = load_mission(path)
    assert m.vehicles[0].airframe == str((tmp_path / "frames" / "mine.toml").resolve())


# --- generator -----------------------------------------------------------------------------------


def test_ring_generator_expands_into_vehicles_after_the_listed_ones():
    m = parse_mission(
        MINIMAL.replace("x_m = 5.0", "x_m = 50.0")
        + """
[vehicles_generate]
pattern = "ring"
count = 12
first_sysid = 10
radius_m = 10.0
start_angle_deg = 90.0
center_x_m = 1.0
center_y_m = -2.0

[coordinator]
d_targ = 4.0
"""
    )
    assert m.n_vehicles == 13
    assert m.sysids == (1, *range(10, 22))
    assert m.vehicles_generate.pattern is GeneratorPattern.RING
    xy = m.start_pos_enu_m()[1:, :2] - [1.0, -2.0]
    np.testing.assert_allclose(np.hypot(xy[:, 0], xy[:, 1]), 10.0)
    np.testing.assert_allclose(xy[0], [0.0, 10.0], atol=1e-12)  # first at 90 deg: north of the centre
    chords = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    np.testing.assert_allclose(chords, 2 * 10.0 * np.sin(np.pi / 12))


def test_grid_generator_is_centred_and_row_major():
    gen = VehiclesGenerate(pattern=GeneratorPattern.GRID, count=5, spacing_m=3.0)  # 3 columns, 2 rows
    starts = generated_starts_enu_m(gen)
    np.testing.assert_allclose(
        starts,
        [
            [-3.0, -1.5, 0.0],
            [0.0, -1.5, 0.0],
            [3.0, -1.5, 0.0],
            [-3.0, 1.5, 0.0],
            [0.0, 1.5, 0.0],
        ],
    )
    wide = generated_starts_enu_m(
        VehiclesGenerate(pattern=GeneratorPattern.GRID, count=4, spacing_m=2.0, columns=4, z_m=1.0)
    )
    np.testing.assert_allclose(wide, [[-3.0, 0, 1], [-1.0, 0, 1], [1.0, 0, 1], [3.0, 0, 1]])


def test_big_generated_formation_loads_and_respects_the_safety_distance():
    m = parse_mission("""
[origin]
lat_deg = 40.8906
lon_deg = 29.3797
[coordinator]
d_targ = 20.0
[vehicles_generate]
pattern = "grid"
count = 100
spacing_m = 3.0
""")
    assert m.n_vehicles == 100 and m.sysids == tuple(range(1, 101))
    assert m.d_near_m() > m.formation.safety_distance_m
    xy = m.start_pos_enu_m()[:, :2]
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(100) * 1e9
    assert d.min() == pytest.approx(3.0)


# --- links ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "url",
    [
        "udpin:0.0.0.0:14540",
        "udpout:127.0.0.1:14550",
        "udp:localhost:14540",
        "tcp:127.0.0.1:5760",
        "tcpin:0.0.0.0:5760",
        "udpbcast:192.168.1.255:14550",
        "/dev/ttyACM0",
        "/dev/ttyACM0:57600",
        "/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange-if00,921600",
        "COM3:115200",
    ],
)
def test_good_link_urls(url):
    assert check_link_url(url) is None


@pytest.mark.parametrize(
    ("url", "problem"),
    [
        ("udp://:14540", "MAVSDK-style"),
        ("serial:/dev/ttyUSB0", "unknown scheme 'serial'"),
        ("127.0.0.1:14540", "unknown scheme '127.0.0.1'"),
        ("udpin:14540", "expected udpin:HOST:PORT"),
        ("udpin:0.0.0.0:0", "port '0'"),
        ("udpin:0.0.0.0:port", "port 'port'"),
        ("tcp:bad host:5760", "not a host name"),
        ("/dev/ttyACM0:fast", "baud rate 'fast'"),
        (" udpin:0.0.0.0:14540", "surrounding spaces"),
        ("", "empty"),
    ],
)
def test_bad_link_urls(url, problem):
    result = check_link_url(url)
    assert result is not None and problem in result


def test_every_field_has_a_docstring_in_the_source():
    """CONTRIBUTING.md "Configuration files": a docstring per field (attribute docstrings right after each field)."""
    source = (ROOT / "gcs" / "mission.py").read_text()
    for cls in (*SECTIONS.values(), Simulation, Mission):
        block = source.split(f"class {cls.__name__}:", 1)[1].split("\n\n\n", 1)[0]
        for f in fields(cls):
            assert re.search(rf"^    {f.name}: .*\n    \"\"\"", block, re.MULTILINE), f"{cls.__name__}.{f.name}"


def test_toml_of_the_reference_doc_examples_parse():
    """Every ```toml block in the doc is valid TOML (they are copied by users)."""
    blocks = re.findall(r"```toml\n(.*?)```", DOC.read_text(), re.DOTALL)
    assert blocks
    for block in blocks:
        tomllib.loads(block)


@settings(max_examples=60, deadline=None)
@given(
    lat=st.floats(-90.0, 90.0),
    lon=st.floats(-180.0, 180.0),
    rate=st.floats(2.0, 500.0),
    sysids=st.lists(st.integers(1, 250), min_size=1, max_size=8, unique=True),
    spacing=st.floats(0.6, 50.0),
    damper=st.sampled_from(["full", "radial"]),
    overlap=st.booleans(),
)
def test_valid_values_round_trip_through_toml(lat, lon, rate, sysids, spacing, damper, overlap):
    lines = [
        f"[origin]\nlat_deg = {lat!r}\nlon_deg = {lon!r}",
        f"[setpoints]\nrate_hz = {rate!r}",
        f'[coordinator]\ntarget_damper = "{damper}"\nd_targ = 10.0',
        f"[altitude]\noverlap = {str(overlap).lower()}",
    ]
    for k, sysid in enumerate(sysids):
        lines.append(f"[[vehicles]]\nsysid = {sysid}\nx_m = {k * spacing!r}\ny_m = -1.0")
    m = parse_mission("\n\n".join(lines))
    assert (m.origin.lat_deg, m.origin.lon_deg, m.setpoints.rate_hz) == (lat, lon, rate)
    assert m.coordinator.damper is TargetDamper(damper)
    assert m.altitude.overlap is overlap
    assert m.sysids == tuple(sysids)
    np.testing.assert_array_equal(m.start_pos_enu_m()[:, 0], [k * spacing for k in range(len(sysids))])


# --- [simulation] estimator ----------------------------------------------------------------------


def test_estimator_is_realistic_unless_the_mission_asks_for_the_perfect_state():
    from gcs.mission import StateEstimator
    from gcs.orchestrator import vehicle_args

    assert parse_mission(MINIMAL).simulation.estimator is StateEstimator.REALISTIC
    perfect = parse_mission(MINIMAL + '\n[simulation]\nestimator = "perfect"\n')
    assert perfect.simulation.estimator is StateEstimator.PERFECT
    for mission, value in ((parse_mission(MINIMAL), "realistic"), (perfect, "perfect")):
        args = vehicle_args(mission, 0, 15000)
        assert args[args.index("--estimator") + 1] == value


def test_thesis_missions_fly_the_thesis_perfect_state():
    from gcs.mission import StateEstimator

    root = Path(__file__).resolve().parents[2]
    paths = sorted(root.glob("missions/thesis*.toml")) + sorted(root.glob("bench/results/thesis/*.toml"))
    assert len(paths) >= 4
    for path in paths:
        assert load_mission(path).simulation.estimator is StateEstimator.PERFECT, path
    assert load_mission(root / "missions" / "example.toml").simulation.estimator is StateEstimator.REALISTIC


# --- [simulation.params] ----------------------------------------------------------------------


def test_simulation_params_keep_file_order_and_reach_vehicle_sim_once_per_name():
    from gcs.orchestrator import param_args

    m = parse_mission(MINIMAL + "\n[simulation.params]\nCOM_OF_LOSS_T = 2.5\nNAV_DLL_ACT = 3\n")
    assert m.simulation.params == (("COM_OF_LOSS_T", 2.5), ("NAV_DLL_ACT", 3.0))
    assert param_args(m) == ["--param", "COM_OF_LOSS_T=2.5", "--param", "NAV_DLL_ACT=3.0"]
    # gcs run --vehicle-param replaces the mission's value of the same name (in place) and adds others.
    assert param_args(m, ["NAV_DLL_ACT=1", "MPC_XY_VEL_MAX=4"]) == [
        "--param",
        "COM_OF_LOSS_T=2.5",
        "--param",
        "NAV_DLL_ACT=1",
        "--param",
        "MPC_XY_VEL_MAX=4",
    ]
    assert parse_mission(MINIMAL).simulation.params == ()
    inline = parse_mission(MINIMAL + "\n[simulation]\nparams = { COM_OF_LOSS_T = 2.0 }\n")
    assert inline.simulation.params == (("COM_OF_LOSS_T", 2.0),)


def test_gcs_fly_tells_that_it_does_not_set_the_simulation_params():
    from gcs.commands.fly import simulation_params_notice

    assert simulation_params_notice(parse_mission(MINIMAL)) is None
    text = simulation_params_notice(
        parse_mission(MINIMAL + "\n[simulation.params]\nCOM_OF_LOSS_T = 2.5\nNAV_DLL_ACT = 3\n")
    )
    assert text is not None and "(COM_OF_LOSS_T, NAV_DLL_ACT)" in text and "does not set them" in text


@pytest.mark.parametrize(
    ("tail", "field_path", "problem"),
    [
        ('[simulation.params]\n"1ST" = 1\n', "simulation.params.1ST", "not a MAVLink parameter name"),
        (
            "[simulation.params]\nA_NAME_LONGER_THAN_16 = 1\n",
            "simulation.params.A_NAME_LONGER_THAN_16",
            "not a MAVLink parameter name",
        ),
        ('[simulation.params]\nCOM_OF_LOSS_T = "2"\n', "simulation.params.COM_OF_LOSS_T", "expected a number"),
        ("[simulation.params]\nCOM_OF_LOSS_T = inf\n", "simulation.params.COM_OF_LOSS_T", "expected a finite number"),
        ("[simulation]\nparams = 3\n", "simulation.params", "expected a table of parameter names"),
    ],
)
def test_bad_simulation_params_name_the_field(tail, field_path, problem):
    with pytest.raises(UserError) as info:
        parse_mission(MINIMAL + "\n" + tail, "m.toml")
    assert str(info.value).startswith(f"m.toml: {field_path}: ") and problem in str(info.value)
