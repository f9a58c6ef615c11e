"""The mission runner against scripted autopilots that teleport to their setpoints.

Each fake has its own origin (its spawn point, as real autopilots and
vehicle-sim do), so convergence here also checks the world <-> local maps.
"""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.autopilots import AdapterTimeouts
from gcs.clock import ScaledClock
from gcs.flight import FlightRunner, FlightTimeouts, Phase
from gcs.link import Link
from gcs.mission import load_mission
from gcs.session import SessionParams
from tests.gcs.fake_autopilot import FakeAutopilot, FakeConfig

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
SPEEDUP = 10.0
RATE_HZ = 20.0  # setpoints: 200 Hz of wall time at this speedup, easy on a loaded CI machine


async def _fly(
    mission, autopilots, *, drop_sysid=None, drop_after_s=None, scenario=None, messages=None, progress_seen=None
):
    mission = replace(mission, setpoints=replace(mission.setpoints, rate_hz=RATE_HZ))
    clock = ScaledClock(SPEEDUP)
    links = [Link("udpin:127.0.0.1:0") for _ in mission.vehicles]
    for link in links:
        await link.open()
    origins = mission.start_geodetic()
    fakes = []
    for i, (v, link) in enumerate(zip(mission.vehicles, links)):
        cfg = FakeConfig(
            sysid=v.sysid,
            autopilot=autopilots[i],
            origin_lat_deg=origins[i, 0],
            origin_lon_deg=origins[i, 1],
            origin_alt_m=origins[i, 2],
            arm_refusals=2,
        )
        fakes.append(await FakeAutopilot(cfg, link.local_port).start())
    phases = []

    def progress(p):
        phases.append(p.phase)
        if progress_seen is not None:
            progress_seen.append(p)
        if messages is not None and p.message:
            messages.append((p.message, runner.coordinator.n_active if runner.coordinator else None))

    runner = FlightRunner(
        mission,
        links,
        clock,
        progress=progress,
        timeouts=FlightTimeouts(connect_s=20, preflight_s=20, arm_s=20, land_s=20),
        session_params=SessionParams(heartbeat_timeout_s=2.0),
        adapter_timeouts=AdapterTimeouts(arm_timeout_s=20, retry_period_s=0.5),
    )

    async def dropper():
        while runner.phase is not Phase.FORMATION:
            await asyncio.sleep(0.01)
        await clock.sleep(drop_after_s)
        fake = next(f for f in fakes if f.cfg.sysid == drop_sysid)
        await fake.stop()

    try:
        task = asyncio.create_task(dropper()) if drop_sysid is not None else None
        if scenario is not None:
            task = asyncio.create_task(scenario(runner, fakes, clock))
        result = await asyncio.wait_for(runner.run(), 60)
        if task is not None:
            await task
        return result, phases, fakes, runner
    finally:
        for f in fakes:
            if f.cfg.sysid != drop_sysid:
                await f.stop()
        for link in links:
            await link.close()


@pytest.mark.slow
def test_mixed_fleet_converges_lands_and_disarms():
    mission = load_mission(MISSIONS / "thesis_3quad.toml")
    autopilots = [mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_AUTOPILOT_PX4]
    seen = []
    result, phases, fakes, runner = asyncio.run(_fly(mission, autopilots, progress_seen=seen))
    assert result.completed and result.converged, result
    # While connecting, the count is of the vehicles heard so far; the autopilot is named.
    found = [p for p in seen if p.phase is Phase.CONNECT and " found on " in p.message]
    assert [p.vehicles_connected for p in found] == [1, 2, 3]
    preflight = next(p for p in seen if p.phase is Phase.PREFLIGHT)
    assert preflight.vehicles_connected == 3  # the sessions just made count before their first heartbeat
    assert sorted(p.message.rsplit("(", 1)[1] for p in found) == ["ArduPilot)", "PX4)", "PX4)"]
    assert [p for p in dict.fromkeys(phases)] == [
        Phase.CONNECT,
        Phase.PREFLIGHT,
        Phase.ARM,
        Phase.FORMATION,
        Phase.HOLD,
        Phase.LAND,
        Phase.DISARM,
        Phase.DONE,
    ]
    assert result.final_metrics.radius_error_m < mission.formation.radius_tolerance_m
    assert result.min_separation_m > mission.formation.safety_distance_m
    final = np.array([result.vehicles[s].final_position_enu_m for s in mission.sysids])
    radii = np.hypot(final[:, 0], final[:, 1])
    assert np.allclose(radii, mission.coordinator.d_targ, atol=mission.formation.radius_tolerance_m)
    assert np.allclose(final[:, 2], mission.altitude.target_m, atol=0.05)
    # The minimum separation was measured along the flight: at most the final positions' (the
    # last positions measured may be one telemetry period older than these).
    final_min_m = min(np.linalg.norm(a - b) for i, a in enumerate(final) for b in final[i + 1 :])
    assert result.min_separation_m <= final_min_m + 0.05
    assert {v.autopilot for v in result.vehicles.values()} == {"px4", "ardupilot"}
    # Setpoints reach each fake in its own local frame: the last one is near its own spawn offset
    for fake, pos in zip(fakes, final):
        sp = fake.log.setpoints[-1]
        assert np.hypot(sp.x, sp.y) < 10.0
        assert sp.z < -4.0  # NED: 5 m up
    assert fakes[1].log.setpoints[0].type_mask == 3072 and fakes[0].log.setpoints[0].type_mask == 2048
    assert not any(f.armed for f in fakes)


@pytest.mark.slow
def test_lost_vehicle_is_dropped_and_the_rest_respace():
    mission = load_mission(MISSIONS / "thesis_5quad.toml")
    autopilots = [mavlink.MAV_AUTOPILOT_PX4] * 5
    result, phases, fakes, runner = asyncio.run(_fly(mission, autopilots, drop_sysid=3, drop_after_s=2.0))
    assert result.vehicles[3].lost
    assert result.converged and result.completed
    assert runner.coordinator.n_active == 4
    final = np.array([result.vehicles[s].final_position_enu_m for s in mission.sysids if s != 3])
    d = np.linalg.norm(final[:, None, :2] - final[None, :, :2], axis=2)
    d[np.diag_indices(4)] = np.inf
    # Four on the circle of radius 2: neighbours a chord 2*sqrt(2) apart
    assert np.allclose(np.sort(d.min(axis=1)), 2.0 * np.sqrt(2.0), atol=2 * mission.formation.spacing_tolerance_m)


def test_vehicle_processes_are_started_as_a_user_would_type_them(tmp_path):
    from gcs.mission import Controller, WindIntensity
    from gcs.orchestrator import FleetAutopilot, RunOptions, apply_overrides, vehicle_args
    from geoframes.geodesy import enu_from_geodetic

    mission = load_mission(MISSIONS / "thesis_5quad.toml")
    options = RunOptions(
        out_dir=tmp_path,
        speedup=3.0,
        controller=Controller.PID,
        wind=WindIntensity.LIGHT,
        seed=11,
        autopilot=FleetAutopilot.MIXED,
        estimator_warmup_s=4.0,
    )
    mission = apply_overrides(mission, options)
    args = [vehicle_args(mission, i, 15000 + i) for i in range(mission.n_vehicles)]

    def pairs(argv: list[str]) -> dict[str, str]:  # "--opt value" and "--opt=value" alike
        tokens = [t for arg in argv[1:] for t in (arg.split("=", 1) if arg.startswith("--") else [arg])]
        return dict(zip(tokens[0::2], tokens[1::2]))

    flags = [pairs(a) for a in args]
    assert all(a[0] == "run" for a in args)
    assert [f["--profile"] for f in flags] == ["px4", "ardupilot", "px4", "ardupilot", "px4"]
    assert [f["--seed"] for f in flags] == ["11", "12", "13", "14", "15"]
    assert {f["--controller"] for f in flags} == {"pid"} and {f["--wind"] for f in flags} == {"light"}
    assert {f["--speedup"] for f in flags} == {"3"} and {f["--estimator-delay"] for f in flags} == {"4"}
    assert [f["--mavlink"] for f in flags] == [f"udpout:127.0.0.1:{15000 + i}" for i in range(5)]
    for f, v in zip(flags, mission.vehicles):
        lat, lon, alt, heading = (float(x) for x in f["--home"].split(","))
        # home = mission origin + the vehicle's start ENU, through WGS-84
        assert enu_from_geodetic(lat, lon, alt, mission.origin.point()) == pytest.approx(v.start_enu_m, abs=1e-3)
        assert heading == pytest.approx(90.0)  # yaw 0 (east, ENU) is compass heading 90
        assert f["--sysid"] == str(v.sysid)


def test_a_run_whose_simulators_all_exit_fails_clearly_and_leaves_no_temporary_files(tmp_path, monkeypatch):
    import sys
    import tempfile

    from clikit.errors import UserError
    from gcs.orchestrator import RunOptions, run_simulated_mission

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    mission = load_mission(MISSIONS / "thesis_3quad.toml")
    options = RunOptions(out_dir=tmp_path / "out", vehicle_sim=[sys.executable, "-c", "import sys; sys.exit(3)"])
    (tmp_path / "out").mkdir()
    with pytest.raises(UserError, match="every vehicle-sim process exited"):
        asyncio.run(run_simulated_mission(mission, options))
    assert list(scratch.iterdir()) == []  # the simulators' statistics directory went with the run


PX4_LOITER = (4 << 16) | (3 << 24)  # AUTO.LOITER: what a setpoint-loss failsafe hold looks like


def _blackout_scenario(sysid, *, land_in_failsafe, record):
    """Black out ``sysid``'s link 100 % after 2 s of formation; its failsafe holds (or lands) it;
    restore the link once the other two hold a converged n-1 formation."""

    async def scenario(runner, fakes, clock):
        while runner.phase is not Phase.FORMATION:
            await asyncio.sleep(0.01)
        await clock.sleep(2.0)
        fake = next(f for f in fakes if f.cfg.sysid == sysid)
        fake.link_down = True
        fake.custom_mode = PX4_LOITER
        if land_in_failsafe:
            fake._land()
        for _ in range(3000):  # until the other two converged for n - 1 (bounded: 30 s wall)
            if runner.phase is Phase.HOLD and runner.coordinator.n_active == 2:
                break
            await asyncio.sleep(0.01)
        others = [runner.members[i].vehicle.state().pos_enu_m for i in range(3) if runner.members[i].sysid != sysid]
        record["n_minus_1_spacing_m"] = float(np.linalg.norm(others[0][:2] - others[1][:2]))
        record["lost_before_return"] = runner.result.vehicles[sysid].lost
        fake.link_down = False

    return scenario


@pytest.mark.slow
def test_blacked_out_vehicle_is_lost_then_rejoins_and_the_three_converge():
    mission = load_mission(MISSIONS / "thesis_3quad.toml")
    mission = replace(mission, formation=replace(mission.formation, hold_time_s=10.0))
    record, messages = {}, []
    result, phases, fakes, runner = asyncio.run(
        _fly(
            mission,
            [mavlink.MAV_AUTOPILOT_PX4] * 3,
            messages=messages,
            scenario=_blackout_scenario(2, land_in_failsafe=False, record=record),
        )
    )
    outcome = result.vehicles[2]
    assert record["lost_before_return"]
    # n - 1 = 2 on a circle of radius 2: diametrically opposite, d_near = 4 m
    assert record["n_minus_1_spacing_m"] == pytest.approx(4.0, abs=2 * mission.formation.spacing_tolerance_m)
    assert any("vehicle 2 lost" in text and n == 2 for text, n in messages)
    assert any("vehicle 2 rejoined" in text and n == 3 for text, n in messages)
    assert outcome.times_lost == 1 and outcome.rejoined == 1 and not outcome.lost
    assert result.converged and result.completed and result.success
    assert result.convergence_text() == "converged" and result.in_formation_sysids == [1, 2, 3]
    assert runner.coordinator.n_active == 3
    final = np.array([result.vehicles[s].final_position_enu_m for s in mission.sysids])
    assert np.allclose(np.hypot(final[:, 0], final[:, 1]), 2.0, atol=mission.formation.radius_tolerance_m)
    # it was asked back into OFFBOARD after the link returned
    modes = [c for c in fakes[1].log.commands if c[0] == mavlink.MAV_CMD_DO_SET_MODE and int(c[2][1]) == 6]
    assert len(modes) >= 2
    assert result.min_separation_m > mission.formation.safety_distance_m


@pytest.mark.slow
def test_vehicle_that_landed_in_its_failsafe_stays_out_and_the_run_is_not_a_full_success():
    mission = load_mission(MISSIONS / "thesis_3quad.toml")
    mission = replace(mission, formation=replace(mission.formation, hold_time_s=10.0))
    record, messages = {}, []
    result, phases, fakes, runner = asyncio.run(
        _fly(
            mission,
            [mavlink.MAV_AUTOPILOT_PX4] * 3,
            messages=messages,
            scenario=_blackout_scenario(2, land_in_failsafe=True, record=record),
        )
    )
    outcome = result.vehicles[2]
    assert outcome.lost and outcome.landed_in_failsafe and outcome.rejoined == 0
    assert any("stays out" in text for text, _ in messages)
    assert runner.coordinator.n_active == 2
    assert result.converged and result.completed and not result.success
    assert result.lost_sysids == [2] and result.in_formation_sysids == [1, 3]
    assert result.convergence_text() == "converged with 2 of 3"
