"""``gcs run`` pins the ground station and each simulator process to a CPU of its own.

In lockstep the two sides hand the simulation back and forth thousands of times per wall second.
:func:`gcs.orchestrator.plan_cpus` is the pure rule; the rest is checked on real processes: a child
the fleet starts, and a real ``gcs run``.
"""

from __future__ import annotations

import os
import re
import sys
import time

import pytest

from gcs.orchestrator import CpuPlan, RunOptions, SimulatedFleet, _cpu_plan, _pinned, plan_cpus
from tests.gcs.flights import fly_mission

linux_affinity = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity"), reason="CPU affinity needs Linux (os.sched_setaffinity)"
)

PAIR_MISSION = """
name = "pair"
[origin]
lat_deg = 40.8906
lon_deg = 29.3797
alt_m = 127.0
[target]
x_m = 0.0
y_m = 0.0
[altitude]
target_m = 3.0
climb_time_s = 3.0
[coordinator]
d_targ = 2.0
v_max_mps = 2.0
a_max_mps2 = 3.0
[formation]
hold_time_s = 1.0
radius_tolerance_m = 0.1
spacing_tolerance_m = 0.1
safety_distance_m = 0.5
[[vehicles]]
sysid = 1
x_m = 3.0
y_m = 0.0
[[vehicles]]
sysid = 2
x_m = -3.0
y_m = 0.0
[simulation]
estimator_warmup_s = 1.0
"""


def test_a_cpu_each_when_there_are_enough():
    assert plan_cpus({0, 1}, 1) == CpuPlan(ground_station=0, vehicle_processes=(1,))
    assert plan_cpus({5, 2, 9, 7}, 3) == CpuPlan(ground_station=2, vehicle_processes=(5, 7, 9))
    assert plan_cpus(range(8), 2) == CpuPlan(ground_station=0, vehicle_processes=(1, 2))


def test_no_pinning_when_processes_would_share_a_cpu():
    assert plan_cpus({0, 1}, 2) is None  # two simulators on one CPU while the scheduler could spread them
    assert plan_cpus({3}, 1) is None
    assert plan_cpus({0, 1}, 0) is None


def test_no_pin_cpus_and_free_running_plan_nothing(tmp_path):
    assert _cpu_plan(RunOptions(out_dir=tmp_path, pin_cpus=False), 1) is None
    assert _cpu_plan(RunOptions(out_dir=tmp_path, lockstep=False), 1) is None


@linux_affinity
def test_lockstep_plans_a_cpu_each_where_there_are_enough(tmp_path):
    assert _cpu_plan(RunOptions(out_dir=tmp_path), 1) == plan_cpus(os.sched_getaffinity(0), 1)


def test_gcs_run_pins_by_default_and_no_pin_cpus_turns_it_off(tmp_path):
    from gcs.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["run", "m.toml"]).pin_cpus is True
    assert parser.parse_args(["run", "m.toml", "--no-pin-cpus"]).pin_cpus is False


@linux_affinity
def test_pinned_moves_this_thread_and_restores_it():
    before = os.sched_getaffinity(0)
    cpu = max(before)
    with _pinned(cpu):
        assert os.sched_getaffinity(0) == {cpu}
    assert os.sched_getaffinity(0) == before


@linux_affinity
def test_the_fleet_starts_each_process_on_its_cpu(tmp_path):
    cpu = max(os.sched_getaffinity(0))
    child = [
        sys.executable,
        "-c",
        "import os, time; print(sorted(os.sched_getaffinity(0)), flush=True); time.sleep(30)",
    ]
    log = tmp_path / "child.log"
    with SimulatedFleet([child], [log], cpus=[cpu]) as fleet:
        assert fleet.affinities() == [[cpu]]
        deadline = time.monotonic() + 20.0
        while not log.read_text() and time.monotonic() < deadline and fleet.processes[0].poll() is None:
            time.sleep(0.05)
    assert fleet.processes[0].poll() is not None  # stopped by the context manager
    assert log.read_text().strip() == f"[{cpu}]"  # what the child itself saw


def test_the_fleet_refuses_a_cpu_list_of_the_wrong_length(tmp_path):
    with pytest.raises(ValueError, match="2 CPUs for 1 vehicle processes"):
        SimulatedFleet([["true"]], [tmp_path / "log"], cpus=[0, 1])


@pytest.mark.e2e
@linux_affinity
def test_a_run_with_one_simulator_process_reports_the_cpus_it_pinned(tmp_path):
    report, out = fly_mission(
        tmp_path, "pair", PAIR_MISSION, "--speedup", "5", "--vehicles-per-process", "2", timeout_s=300.0
    )
    assert report["formation"]["converged"]
    # The mission's time runs from the first vehicle heard: no more than the simulator itself simulated
    # (the simulators' start-up, during which the clock has no vehicle to follow, is not counted).
    (log,) = out.glob("vehicles*.log")
    simulated_s = float(re.search(r"; ([0-9.]+) s simulated", log.read_text()).group(1))
    assert 0.0 < report["sim_time_s"] <= simulated_s + 0.2, (report["sim_time_s"], simulated_s)
    assert report["startup_wall_s"] > 0.0 and report["wall_time_s"] > 0.0
    plan = plan_cpus(os.sched_getaffinity(0), 1)
    if plan is None:  # a one-CPU machine: nothing to pin
        assert report["cpu_affinity"] is None
    else:  # read back from the OS while the simulator ran
        assert report["cpu_affinity"] == {
            "ground_station": [plan.ground_station],
            "vehicle_processes": [[plan.vehicle_processes[0]]],
        }


@linux_affinity
def test_a_cpu_that_is_not_there_leaves_the_child_unpinned(tmp_path):
    mine = sorted(os.sched_getaffinity(0))
    child = [sys.executable, "-c", "import time; time.sleep(30)"]
    with SimulatedFleet([child], [tmp_path / "child.log"], cpus=[max(mine) + 1000]) as fleet:
        assert fleet.processes[0].poll() is None  # started all the same
        assert fleet.affinities() == [mine]
