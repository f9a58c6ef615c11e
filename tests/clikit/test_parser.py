"""Negative numbers on the command lines: the southern and western hemispheres are reachable."""

from __future__ import annotations

import pytest

from gcs.cli import build_parser as gcs_parser
from gcs.mission import parse_mission
from gcs.orchestrator import group_args, vehicle_args
from vehicle_sim.cli import build_parser as sim_parser
from vehicle_sim.commands.run import parse_options as settings_from_args

SOUTH_WEST = """
name = "santiago"
[origin]
lat_deg = -33.4489
lon_deg = -70.6693
alt_m = 570.0
[coordinator]
d_targ = 2.0
[[vehicles]]
sysid = 1
x_m = -5.0
y_m = -1.0
[[vehicles]]
sysid = 2
x_m = 5.0
y_m = -4.0
"""


def test_a_negative_coordinate_list_is_the_options_value():
    one = settings_from_args(
        sim_parser().parse_args(["run", "--home", "-33.8568,151.2153,10,90", "--start-enu", "-1,-2,0"])
    )
    assert one.home[:2] == (-33.8568, 151.2153)
    assert one.start_enu == (-1.0, -2.0, 0.0)
    many = settings_from_args(
        sim_parser().parse_args(
            ["run", "--home", "-0.5,-78.5,2800", "--count", "2", "--start-enu-list", "-5,0,0;5,-2.5,0"]
        )
    )
    assert many.home[:2] == (-0.5, -78.5)
    assert many.start_enu_list == ((-5.0, 0.0, 0.0), (5.0, -2.5, 0.0))


def test_an_unknown_option_is_still_an_error(capsys):
    with pytest.raises(SystemExit) as exc:
        sim_parser().parse_args(["run", "--homme", "1,2,3"])
    assert exc.value.code == 2
    assert "--homme" in capsys.readouterr().err


def test_gcs_takes_negative_values_too():
    args = gcs_parser().parse_args(
        ["relay", "--listen", "udpin:127.0.0.1:1", "--to", "udpout:127.0.0.1:2", "--seed", "-3"]
    )
    assert args.seed == -3


@pytest.mark.parametrize("per_process", [1, 2])
def test_the_command_lines_gcs_run_builds_for_the_southern_hemisphere_parse(per_process):
    mission = parse_mission(SOUTH_WEST)
    groups = [[0], [1]] if per_process == 1 else [[0, 1]]
    for group in groups:
        argv = vehicle_args(mission, group[0], 14540) if len(group) == 1 else group_args(mission, group, [14540, 14541])
        settings = settings_from_args(sim_parser().parse_args(argv))
        lat, lon, _alt = mission.start_geodetic()[group[0]]
        assert settings.home[0] == pytest.approx(lat, abs=1e-9) and lat < 0
        assert settings.home[1] == pytest.approx(lon, abs=1e-9) and lon < 0
        if len(group) == 2:
            offsets = settings.start_enu_list
            assert offsets[1][0] - offsets[0][0] == pytest.approx(10.0) and offsets[1][1] < 0
