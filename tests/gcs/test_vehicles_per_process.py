"""``gcs run --vehicles-per-process K``: several vehicles per ``vehicle-sim run --count`` process."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clikit.errors import UserError
from gcs.mission import parse_mission
from gcs.orchestrator import (
    FleetAutopilot,
    RunOptions,
    apply_overrides,
    default_vehicles_per_process,
    group_args,
    overload_notice,
    process_groups,
)
from tests.gcs.flights import fly_mission

RING_MISSION = """
name = "ring7"
[origin]
lat_deg = 40.8906
lon_deg = 29.3797
alt_m = 127.0
[target]
x_m = 0.0
y_m = 0.0
[altitude]
target_m = 5.0
climb_time_s = 5.0
[coordinator]
d_targ = 3.0
v_max_mps = 2.0
a_max_mps2 = 3.0
target_damper = "full"
[formation]
hold_time_s = 3.0
safety_distance_m = 0.5
[vehicles_generate]
pattern = "ring"
count = 7
radius_m = 7.0
start_angle_deg = 10.0
[simulation]
estimator_warmup_s = 1.0
"""


def _ring():
    return parse_mission(RING_MISSION)


def test_groups_are_runs_of_at_most_k_consecutive_vehicles():
    mission = _ring()
    assert process_groups(mission, 3) == [[0, 1, 2], [3, 4, 5], [6]]
    assert process_groups(mission, 1) == [[i] for i in range(7)]
    assert process_groups(mission, 10) == [list(range(7))]


def test_groups_split_where_the_personality_changes():
    mission = apply_overrides(_ring(), RunOptions(out_dir=Path("."), autopilot=FleetAutopilot.MIXED))
    assert process_groups(mission, 4) == [[i] for i in range(7)]  # px4, ardupilot, px4, ... alternate


def test_default_is_a_process_per_vehicle_unless_they_would_load_the_cpus():
    def at(speedup: float):
        return apply_overrides(_ring(), RunOptions(out_dir=Path("."), speedup=speedup))

    # 7 vehicles x 0.039 CPU-s per vehicle-second: 0.27 CPUs at 1x, 0.82 at 3x, 1.09 at 4x, 5.5 at 20x.
    assert default_vehicles_per_process(at(1.0), cpus=2) == 1
    assert default_vehicles_per_process(at(3.0), cpus=2) == 1
    assert default_vehicles_per_process(at(4.0), cpus=2) == 7
    assert default_vehicles_per_process(at(4.0), cpus=4) == 1
    assert default_vehicles_per_process(at(20.0), cpus=2) == 7
    assert default_vehicles_per_process(at(20.0), cpus=8) == 7
    assert default_vehicles_per_process(at(20.0), cpus=12) == 1
    # The mission's own speed-up counts when the command line gives none.
    fast = apply_overrides(
        parse_mission(RING_MISSION.replace("[simulation]\n", "[simulation]\nspeedup = 20.0\n")),
        RunOptions(out_dir=Path(".")),
    )
    assert fast.simulation.speedup == 20.0 and default_vehicles_per_process(fast, cpus=2) == 7


def test_a_process_per_vehicle_beyond_the_cpus_is_told():
    fast = apply_overrides(_ring(), RunOptions(out_dir=Path("."), speedup=20.0))
    text = overload_notice(fast, 1, cpus=2)
    assert text is not None and "7 simulator processes at speed-up 20" in text and "5.5 CPUs" in text
    assert "gives 2" in text
    assert overload_notice(fast, 7, cpus=2) is None  # they share a process
    assert overload_notice(fast, 1, cpus=8) is None  # 5.5 CPUs of 8
    assert overload_notice(apply_overrides(_ring(), RunOptions(out_dir=Path("."), speedup=1.0)), 1, cpus=2) is None


def test_group_of_one_is_never_told_count():
    with pytest.raises(UserError, match="vehicles-per-process"):
        process_groups(_ring(), 0)
    args = group_args(_ring(), [6], [15006])
    assert "--count" not in args and args[args.index("--mavlink") + 1] == "udpout:127.0.0.1:15006"


def test_group_args_give_every_vehicle_its_port_and_its_mission_start_position():
    mission = _ring()
    args = group_args(mission, [3, 4, 5], [15003, 15004, 15005])
    assert args[args.index("--sysid") + 1] == "4" and args[args.index("--count") + 1] == "3"
    assert [args[i + 1] for i, a in enumerate(args) if a == "--mavlink"] == [
        "udpout:127.0.0.1:15003",
        "udpout:127.0.0.1:15004",
        "udpout:127.0.0.1:15005",
    ]
    listed = next(a for a in args if a.startswith("--start-enu-list="))
    offsets = np.array([[float(c) for c in row.split(",")] for row in listed.split("=", 1)[1].split(";")])
    start = mission.start_pos_enu_m()
    np.testing.assert_allclose(offsets, start[3:6] - start[3], atol=1e-6)
    # The simulator accepts exactly these arguments and spawns the vehicles where the mission says.
    from vehicle_sim.cli import build_parser
    from vehicle_sim.commands.run import link_urls, parse_options

    opts = parse_options(build_parser().parse_args(args))
    assert opts.count == 3 and link_urls(opts) == [
        "udpout:127.0.0.1:15003",
        "udpout:127.0.0.1:15004",
        "udpout:127.0.0.1:15005",
    ]
    np.testing.assert_allclose(np.array(opts.start_enu_list), start[3:6] - start[3], atol=1e-6)


@pytest.mark.e2e
@pytest.mark.slow
def test_generated_ring_of_7_converges_with_3_vehicles_per_process(tmp_path):
    report, out = fly_mission(tmp_path, "ring7", RING_MISSION, "--speedup", "3", "--vehicles-per-process", "3")
    assert sorted(p.name for p in out.glob("vehicle*.log")) == ["vehicle7.log", "vehicles1-3.log", "vehicles4-6.log"]
    f = report["formation"]
    assert report["completed"] and f["converged"] and f["min_separation_m"] >= 0.5
    final = np.array([report["vehicles"][str(s)]["final_position_enu_m"] for s in range(1, 8)])
    assert np.all(np.abs(np.hypot(final[:, 0], final[:, 1]) - 3.0) < 0.05)
    assert all(v["landed"] and v["disarmed"] for v in report["vehicles"].values())
