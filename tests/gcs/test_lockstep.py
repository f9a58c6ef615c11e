"""The ground station's side of lockstep.

In lockstep the simulators wait for the setpoints; the ground station's clock then follows the
vehicles' time alone (``lead_s = 0``) and its sleepers are woken by the report that brings the
clock to their time, not by polling.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.clock import LOCKSTEP_RELEASE_WALL_S, LOCKSTEP_STALE_WALL_S, SimulationClock
from gcs.mission import load_mission
from gcs.orchestrator import RunOptions, apply_overrides, group_args, lockstep_window_ms, vehicle_args

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "thesis_5quad.toml"


def test_lockstep_clock_follows_the_vehicles_not_the_wall():
    clock = SimulationClock(1.0, lead_s=0.0)
    clock.observe(1, 100.0)
    clock.observe(2, 100.0)
    t0 = clock.now_s()
    time.sleep(0.05)  # the wall moves on; the vehicles do not
    clock._cached_wall = -float("inf")
    assert clock.now_s() == pytest.approx(t0, abs=1e-9)
    clock.observe(1, 100.5)
    clock.observe(2, 100.3)
    clock._cached_wall = -float("inf")
    assert clock.now_s() == pytest.approx(t0 + 0.3, abs=1e-9)  # the slowest vehicle's time


def test_a_source_left_behind_the_newest_is_realigned_when_it_reports_again():
    """Sources first heard at different instants get offsets that
    differ; one more than ``stale_s`` behind the newest is left out while every source is silent (a
    ground-station stall in lockstep), and must not hold the clock back when it reports again."""
    clock = SimulationClock(20.0, lead_s=0.0, stale_wall_s=0.02)  # stale_s 0.4 mission s

    def now() -> float:
        clock._cached_wall = -float("inf")
        return clock.now_s()

    clock.observe(1, 100.0)
    m = now()
    clock.observe(3, 100.2)  # first heard 0.2 s late: its mission time runs 0.2 s behind 1's
    clock.observe(2, 100.5)  # and this one 0.5 s behind
    for source in (1, 2, 3):
        clock.observe(source, 101.0)  # one time base: all at 101 s
    assert now() == pytest.approx(m + 0.5)  # held by the one furthest behind
    time.sleep(0.03)  # every source silent for more than stale_wall_s
    assert now() == pytest.approx(m + 0.8)  # 2 is left out (0.5 s behind the newest), 3 holds it
    for source in (1, 3, 2):
        clock.observe(source, 101.1)
    assert now() == pytest.approx(m + 0.8)  # 2 is back, aligned to the clock
    for source in (1, 3, 2):
        clock.observe(source, 101.2)
    # The clock follows all three again, instead of standing still until 2's own mission time
    # caught up with it (0.1 s later here; in lockstep, never: the vehicles wait for setpoints).
    assert now() == pytest.approx(m + 0.9)


def test_a_ground_station_stall_does_not_leave_a_healthy_vehicle_out_in_lockstep():
    """A vehicle whose offset puts it 0.5 s behind the newest (first heard later) is not left out at
    the first report after a stall of the ground station (0.6 s, as seen on a loaded machine), before
    its own queued report is read (the clock would jump 0.5 s and skip that much of the setpoints).
    In lockstep a vehicle is left out only after LOCKSTEP_STALE_WALL_S of silence; a dead one still is."""
    clock = SimulationClock(25.0, lead_s=0.0)
    # Below the simulators' wait (gcs run passes it as --lockstep-timeout), above a loaded machine's stall.
    assert 0.5 <= clock.stale_wall_s == LOCKSTEP_STALE_WALL_S < LOCKSTEP_RELEASE_WALL_S

    def now() -> float:
        clock._cached_wall = -float("inf")
        return clock.now_s()

    clock.observe(1, 100.0)
    m = now()
    clock.observe(2, 100.5)  # first heard later: its mission time runs 0.5 s behind 1's
    for source in (1, 2):
        clock.observe(source, 101.0)
    assert now() == pytest.approx(m + 0.5)
    time.sleep(0.6)  # a loaded machine's ground-station stall: both silent for 0.6 s wall (15 s simulated at 25x)
    clock.observe(1, 101.02)  # 1's report is read first, 2's is still queued
    assert now() == pytest.approx(m + 0.5)  # 2 still holds the clock
    clock.observe(2, 101.02)
    assert now() == pytest.approx(m + 0.52)
    time.sleep(LOCKSTEP_STALE_WALL_S + 0.02)  # now 2 dies: silent while 1 reports
    clock.observe(1, 101.04)
    assert now() == pytest.approx(m + 1.04)  # the clock goes on without it
    free = SimulationClock(25.0, lead_s=0.1)
    assert free.stale_wall_s == pytest.approx(0.4 / 25.0)  # free-running: stale_s in wall time, as before


def test_free_running_clock_keeps_its_wall_bound():
    clock = SimulationClock(1.0, lead_s=0.1)
    clock.observe(1, 100.0)
    t0 = clock.now_s()
    clock.observe(1, 160.0)  # a vehicle far ahead of the wall: the clock stays on the wall
    clock._cached_wall = -float("inf")
    assert clock.now_s() < t0 + 1.0


def test_a_report_wakes_the_sleeper_at_once():
    async def main() -> tuple[float, float]:
        clock = SimulationClock(1.0, lead_s=0.0, poll_wall_s=5.0)  # polling alone would take 5 s
        clock.observe(1, 10.0)
        target = clock.now_s() + 0.2

        async def report() -> None:
            await asyncio.sleep(0.02)
            clock.observe(1, 10.1)  # not there yet
            await asyncio.sleep(0.02)
            clock.observe(1, 10.2 - 1e-9)  # there, to within the millisecond stamps' rounding

        wall0 = time.monotonic()
        task = asyncio.create_task(report())
        await asyncio.wait_for(clock.sleep_until(target), 3.0)
        await task
        return time.monotonic() - wall0, clock.now_s() - target

    # wait_for's 3 s would end a sleeper that waited for its 5 s poll instead of the report.
    _, late_s = asyncio.run(main())
    assert late_s > -1e-6


def test_a_sleeper_that_timed_out_and_polled_again_leaves_no_waiter():
    """sleep_until re-checks every poll_wall_s; each timed-out wait takes its entry off the list."""

    async def main() -> tuple[int, int]:
        clock = SimulationClock(20.0, lead_s=0.0, poll_wall_s=0.005)  # waits of 0.2 s / 20 = 10 ms wall
        clock.observe(1, 0.0)
        target = clock.now_s() + 0.2
        polls = 0

        class Waiters(list):
            def remove(self, entry):
                nonlocal polls
                polls += 1
                list.remove(self, entry)

        clock._waiters = Waiters()

        async def report() -> None:
            await asyncio.sleep(0.05)  # about five timed-out waits
            clock.observe(1, 0.2)

        reporter = asyncio.create_task(report())
        await asyncio.wait_for(clock.sleep_until(target), 5.0)
        await reporter
        return polls, len(clock._waiters)

    polls, left = asyncio.run(main())
    assert polls >= 3 and left == 0


def test_cancelled_sleeper_leaves_no_waiter():
    async def main() -> int:
        clock = SimulationClock(1.0, lead_s=0.0, poll_wall_s=5.0)
        clock.observe(1, 0.0)
        task = asyncio.create_task(clock.sleep_until(clock.now_s() + 1.0))
        await asyncio.sleep(0.01)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return len(clock._waiters)

    assert asyncio.run(main()) == 0


def test_lockstep_is_on_at_every_speedup_by_default_and_can_be_chosen():
    mission = load_mission(MISSION)
    at = lambda s, **lockstep: lockstep_window_ms(  # noqa: E731
        apply_overrides(mission, RunOptions(out_dir=Path("x"), speedup=s)), RunOptions(out_dir=Path("x"), **lockstep)
    )
    assert at(1.0) == at(20.0) == pytest.approx(1000.0 / mission.setpoints.rate_hz)
    assert at(20.0, lockstep=False) is None and at(1.0, lockstep=False) is None
    assert at(1.0, lockstep=True) == pytest.approx(20.0)
    args = vehicle_args(mission, 0, 15000, lockstep_window_ms=20.0)
    assert args[args.index("--lockstep-window-ms") + 1] == "20" and "--lockstep" in args
    assert float(args[args.index("--lockstep-timeout") + 1]) == LOCKSTEP_RELEASE_WALL_S
    assert "--lockstep" not in vehicle_args(mission, 0, 15000)
    assert "--lockstep-timeout" not in vehicle_args(mission, 0, 15000)
    grouped = group_args(mission, [0, 1, 2], [15000, 15001, 15002], lockstep_window_ms=20.0)
    assert grouped.count("--lockstep") == 1 and "--count" in grouped and "--lockstep-pipeline" not in grouped
    grouped = group_args(mission, [0, 1, 2], [15000, 15001, 15002], lockstep_window_ms=20.0, lockstep_pipeline=0)
    assert grouped[grouped.index("--lockstep-pipeline") + 1] == "0"
    assert "--lockstep-pipeline" not in vehicle_args(mission, 0, 15000, lockstep_pipeline=1)  # not in lockstep


def test_gcs_run_has_a_lockstep_switch():
    from gcs.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["run", str(MISSION)]).lockstep is True
    assert parser.parse_args(["run", str(MISSION), "--lockstep"]).lockstep is True
    assert parser.parse_args(["run", str(MISSION), "--no-lockstep"]).lockstep is False
    assert parser.parse_args(["run", str(MISSION)]).lockstep_pipeline == 2  # vehicle-sim run's default too
    assert parser.parse_args(["run", str(MISSION), "--lockstep-pipeline", "0"]).lockstep_pipeline == 0


def test_vehicle_sim_lockstep_options_are_validated():
    from clikit.errors import UserError
    from vehicle_sim.cli import build_parser
    from vehicle_sim.commands.run import parse_options

    p = build_parser()
    opts = parse_options(p.parse_args(["run", "--lockstep", "--lockstep-window-ms", "40"]))
    assert opts.lockstep_window_s == pytest.approx(0.04)
    assert parse_options(p.parse_args(["run"])).lockstep_window_s is None
    with pytest.raises(UserError, match="--lockstep-window-ms"):
        parse_options(p.parse_args(["run", "--lockstep", "--lockstep-window-ms", "0"]))
    with pytest.raises(UserError, match="--lockstep-timeout"):
        parse_options(p.parse_args(["run", "--lockstep", "--lockstep-timeout", "-1"]))
    assert parse_options(p.parse_args(["run", "--lockstep"])).lockstep_pipeline == 2
    assert parse_options(p.parse_args(["run", "--lockstep"])).lockstep_timeout_s == LOCKSTEP_RELEASE_WALL_S
    assert parse_options(p.parse_args(["run", "--lockstep", "--lockstep-pipeline", "0"])).lockstep_pipeline == 0
    with pytest.raises(UserError, match="--lockstep-pipeline"):
        parse_options(p.parse_args(["run", "--lockstep", "--lockstep-pipeline", "5"]))


@pytest.mark.e2e
def test_the_shared_faster_than_real_time_flight_ran_in_lockstep(real_run):
    """``gcs run --speedup 3`` (the shared flight, tests/gcs/real_run.py) put its simulators in lockstep."""
    assert real_run.report["lockstep"] is True and real_run.report["lockstep_pipeline"] == 2
    logs = "".join(p.read_text() for p in real_run.out.glob("vehicle*.log"))
    assert logs.count("lockstep: 20 ms windows, setpoints applied 2 window(s) late") == 3
    counts = real_run.topic_counts()
    # A window's end without telemetry (moved onto the window grid) is reported by SYSTEM_TIME: many.
    assert all(counts[f"/mavlink/{i}/rx/SYSTEM_TIME"] >= 50 for i in (1, 2, 3)), counts
    stamps = sorted(
        json.loads(data)["time_boot_ms"]
        for cid, _, data in real_run.records
        if real_run.channels[cid].topic == "/mavlink/1/tx/SET_POSITION_TARGET_LOCAL_NED"
    )
    gaps = np.diff(stamps)
    # No setpoint gap anywhere near PX4's 1 s loss timeout. The stamps are the ground station's clock,
    # which in lockstep moves in the vehicles' windows: gaps of a few ticks are usual (60-80 ms), and
    # 120 ms was measured at the hand-over to the landing on a slow stretch of the machine.
    assert len(gaps) > 500 and gaps.max() <= 250


def test_log_time_follows_the_wall_until_a_vehicle_reports_then_the_simulated_time():
    import time

    from gcs.clock import LogTimeNs, SimulationClock

    wall = [1_000_000_000_000]
    clock = SimulationClock(20.0, lead_s=0.0)  # lockstep: the vehicles' reports alone move it
    stamps = LogTimeNs(clock, wall_ns=lambda: wall[0])
    assert stamps() == wall[0]  # the simulators are still starting: wall time
    clock.observe("v1", 0.0)
    t0_mission, t0 = clock.now_s(), stamps()
    assert t0 == wall[0]  # continuous at the switch
    wall[0] += 5_000_000_000  # the wall clock moves on; only the simulated time counts now
    clock.observe("v1", 3.0)
    time.sleep(0.01)  # past the clock's few-millisecond reuse of its last scan
    elapsed_s = clock.now_s() - t0_mission
    assert elapsed_s == pytest.approx(3.0)
    assert stamps() == t0 + int(round(elapsed_s * 1e9))
