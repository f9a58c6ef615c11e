"""``vehicle-sim run --count N``: per-vehicle links (repeated ``--mavlink``) and spawn points (``--start-enu-list``)."""

from __future__ import annotations

import pytest

from clikit.errors import UserError
from vehicle_sim.cli import build_parser
from vehicle_sim.commands.run import link_urls, parse_options


def _opts(*argv: str):
    return parse_options(build_parser().parse_args(["run", *argv]))


def test_one_mavlink_url_counts_ports_up_and_n_urls_are_used_as_given():
    assert link_urls(_opts("--count", "3", "--mavlink", "udpout:127.0.0.1:15000")) == [
        "udpout:127.0.0.1:15000",
        "udpout:127.0.0.1:15001",
        "udpout:127.0.0.1:15002",
    ]
    urls = ["udpout:10.0.0.1:9000", "udpout:10.0.0.2:9100"]
    assert link_urls(_opts("--count", "2", "--mavlink", urls[0], "--mavlink", urls[1])) == urls


def test_mavlink_given_neither_once_nor_once_per_vehicle_is_an_error():
    with pytest.raises(UserError, match="--mavlink given 2 times for --count 3"):
        _opts("--count", "3", "--mavlink", "udpout:127.0.0.1:1", "--mavlink", "udpout:127.0.0.1:2")


def test_start_enu_list_gives_one_spawn_point_per_vehicle():
    opts = _opts("--count", "3", "--start-enu-list=-5,0,0;5,-5,0;0,2.5,1")
    assert opts.start_enu_list == ((-5.0, 0.0, 0.0), (5.0, -5.0, 0.0), (0.0, 2.5, 1.0))


@pytest.mark.parametrize(
    "argv, message",
    [
        (("--count", "2", "--start-enu-list=0,0,0"), "1 points for --count 2"),
        (("--count", "2", "--start-enu-list=0,0,0;1,x,0"), "not a number"),
        (("--count", "2", "--start-enu-list=0,0,0;1,0"), "expected 3"),
        (("--count", "2", "--start-enu-list=0,0,0;1,0,0", "--start-enu", "1,1,0"), "give one of them"),
    ],
)
def test_bad_start_enu_list_is_rejected_with_the_reason(argv, message):
    with pytest.raises(UserError, match=message):
        _opts(*argv)


def test_homes_follow_the_spawn_offsets(tmp_path):
    import numpy as np

    from geoframes.geodesy import GeodeticPoint, enu_from_geodetic
    from vehicle_sim.commands.run import build

    opts = _opts(
        "--count",
        "3",
        "--mavlink",
        "udpin:127.0.0.1:0",
        "--home",
        "40.89,29.37,127",
        "--start-enu-list=5,0,0;5,-5,0;-5,-5,0",
        "--estimator-delay",
        "0",
    )
    runner, _ = build(opts)
    try:
        homes = [node.home_geo for node in runner.nodes]
        enu = np.array([enu_from_geodetic(h.lat_deg, h.lon_deg, h.alt_m, homes[0]) for h in homes]).reshape(3, 3)
        np.testing.assert_allclose(enu, [[0, 0, 0], [0, -5, 0], [-10, -5, 0]], atol=1e-6)
        assert homes[0] == GeodeticPoint(40.89, 29.37, 127.0)
    finally:
        runner.close()


def test_param_options_are_set_at_boot_on_every_vehicle():
    from vehicle_sim.commands.run import build

    opts = _opts(
        "--count",
        "2",
        "--mavlink",
        "udpin:127.0.0.1:0",
        "--estimator-delay",
        "0",
        "--param",
        "NAV_DLL_ACT=3",
        "--param",
        "COM_DL_LOSS_T=6.5",
    )
    assert opts.params == (("NAV_DLL_ACT", 3.0), ("COM_DL_LOSS_T", 6.5))
    runner, _ = build(opts)
    try:
        for node in runner.nodes:
            assert node.ap.params.get("NAV_DLL_ACT") == 3
            assert node.ap.params.get("COM_DL_LOSS_T") == pytest.approx(6.5)
    finally:
        runner.close()
    ardu = _opts("--profile", "ardupilot", "--mavlink", "udpin:127.0.0.1:0", "--param", "FS_GCS_ENABLE=5")
    runner, _ = build(ardu)
    try:
        assert runner.nodes[0].ap.params.get("FS_GCS_ENABLE") == 5
    finally:
        runner.close()


@pytest.mark.parametrize(
    "argv, message",
    [
        (("--param", "NAV_DLL_ACT"), "expected NAME=VALUE"),
        (("--param", "=3"), "expected NAME=VALUE"),
        (("--param", "NAV_DLL_ACT=three"), "'three' is not a number"),
        (("--param", "NAV_DLL_ACT=nan"), "must be finite"),
    ],
)
def test_bad_param_options_are_rejected_with_the_reason(argv, message):
    with pytest.raises(UserError, match=message):
        _opts(*argv)


@pytest.mark.parametrize(
    "param, message",
    [
        ("NO_SUCH_PARAM=1", "no such parameter on a px4 vehicle"),
        ("NAV_DLL_ACT=99", "outside"),
        ("FS_GCS_ENABLE=1", "no such parameter on a px4 vehicle"),  # an ArduPilot name on PX4
    ],
)
def test_unknown_or_out_of_range_params_are_refused_before_the_vehicle_runs(param, message):
    from vehicle_sim.commands.run import build

    with pytest.raises(UserError, match=message):
        build(_opts("--mavlink", "udpin:127.0.0.1:0", "--param", param))
