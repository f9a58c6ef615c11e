"""100 % loss to one vehicle: three vehicle-sim processes, each behind a `gcs relay`
process (bench/faults.py); vehicle 2's relay blacks out both ways mid-formation.

Asserted: vehicle 2's setpoint-loss failsafe engages (its own log, and AUTO.LOITER when the link
returns) after the blackout and before the ground station's silence timeout ran out, the ground
station declares it lost within 3 s of the blackout (mission time), the other two re-space for
n - 1 (diametrically opposite, d_near = 2 d_targ) and converge; when the link returns vehicle 2
(still hovering in its failsafe hold, seen in AUTO.LOITER) rejoins and the three converge.
"""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from bench.faults import relay_stats, start_relay
from gcs.clock import SimulationClock
from gcs.flight import FlightRunner, FlightTimeouts, Phase
from gcs.link import Link
from gcs.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
SPEEDUP = 3.0  # the ground station, three relays and three simulators on a loaded 2-core machine
# Waits are bounded in mission (simulated) time, with wall caps far above what a starved machine
# needs: a CPU-starved run is slower, not wrong (the mission clock follows the vehicles).
WALL_CAP_S = 300.0
LOST_SYSID = 2
COM_OF_LOSS_T_S = 1.0  # vehicle-sim's PX4 default (vehicle_sim/autopilots/px4.py)
PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LOITER = 4, 3


def _vehicle_sim() -> str:
    exe = Path(sys.executable).with_name("vehicle-sim")
    return str(exe) if exe.exists() else "vehicle-sim"


async def _scenario(mission, tmp_path: Path, record: dict):
    links = [Link("udpin:127.0.0.1:0") for _ in mission.vehicles]
    relays, procs = [], []
    try:
        for link in links:
            await link.open()
        for i, ((lat, lon, alt), v) in enumerate(zip(mission.start_geodetic(), mission.vehicles)):
            relay, relay_port = start_relay(links[i].local_port, 0.0, 0.0, SPEEDUP, seed=i)  # a `gcs relay` process
            relays.append(relay)
            procs.append(
                subprocess.Popen(
                    [
                        _vehicle_sim(),
                        "-v",
                        "run",
                        "--sysid",
                        str(v.sysid),
                        "--profile",
                        "px4",
                        "--mavlink",
                        f"udpout:127.0.0.1:{relay_port}",
                        "--home",
                        f"{lat:.9f},{lon:.9f},{alt:.3f},90",
                        "--speedup",
                        str(SPEEDUP),
                        "--estimator-delay",
                        "2",
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=open(tmp_path / f"vehicle{v.sysid}.err", "w"),
                    start_new_session=True,
                )
            )
        for _ in range(1200):  # bounded: 120 s wall for the simulators to start (slow on a loaded machine)
            if all(sum(link.rx_count.values()) > 0 for link in links):
                break
            await asyncio.sleep(0.1)
        clock = SimulationClock(SPEEDUP)
        messages: list[tuple[str, int | None]] = []
        runner: FlightRunner | None = None

        def progress(p):
            if p.message:
                messages.append((p.message, runner.coordinator.n_active if runner.coordinator else None))

        runner = FlightRunner(
            mission,
            links,
            clock,
            progress=progress,
            timeouts=FlightTimeouts(connect_s=60, preflight_s=60, arm_s=60, land_s=60),
        )
        index = mission.sysids.index(LOST_SYSID)
        member = runner.members[index]
        boot_s = {"last": None}
        heartbeats_after: list[int] = []

        def on_message(msg):
            if msg.fields.get("time_boot_ms") is not None:
                boot_s["last"] = msg["time_boot_ms"] * 1e-3
            if msg.name == "HEARTBEAT" and record.get("restored_at_s") is not None and len(heartbeats_after) < 3:
                heartbeats_after.append(msg["custom_mode"])

        async def until(predicate, mission_s: float) -> bool:
            """Poll until ``predicate()``, at most ``mission_s`` mission seconds (and WALL_CAP_S wall)."""
            end_s, end_wall = clock.now_s() + mission_s, time.monotonic() + WALL_CAP_S
            while not predicate():
                if clock.now_s() > end_s or time.monotonic() > end_wall:
                    return False
                await asyncio.sleep(0.02)
            return True

        async def blackout():
            await until(lambda: runner.phase is Phase.FORMATION, 300.0)
            member.vehicle.session.add_listener(on_message)
            await clock.sleep(8.0)  # mid-formation
            relays[index].send_signal(signal.SIGUSR1)  # blackout ON, both ways
            t_black_s = clock.now_s()
            record["blackout_wall"] = time.time()
            record["blackout_vehicle_boot_s"] = boot_s["last"]  # its clock at its last message to us
            # the session declares the vehicle lost; the runner drops it from the formation at its next poll
            await until(member.vehicle.session.lost.is_set, 60.0)
            record["lost_after_s"] = clock.now_s() - t_black_s
            await until(lambda: member.outcome.lost, 30.0)
            record["lost_wall"] = time.time()
            record["n_active_after_loss"] = runner.coordinator.n_active
            # the other two hold a converged n - 1 formation (about 45 mission s on an idle machine)
            await until(lambda: runner.phase is Phase.HOLD and runner.coordinator.n_active == 2, 240.0)
            others = [m.vehicle.state().pos_enu_m for m in runner.members if m.sysid != LOST_SYSID]
            record["n_minus_1_spacing_m"] = float(np.linalg.norm(others[0][:2] - others[1][:2]))
            record["n_minus_1_converged"] = runner.phase is Phase.HOLD
            record["restored_at_s"] = clock.now_s()
            relays[index].send_signal(signal.SIGUSR1)  # blackout OFF

        task = asyncio.create_task(blackout())

        result = await asyncio.wait_for(runner.run(), 2 * WALL_CAP_S)
        await asyncio.wait_for(task, 30.0)
        record["heartbeats_after"] = heartbeats_after
        record["messages"] = messages
        record["relay_stats"] = relay_stats(relays[index])
        return result, runner
    finally:
        for p in procs + relays:
            if p.poll() is None:
                p.terminate()
        for p in procs + relays:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for link in links:
            await link.close()


@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_blacked_out_vehicle_fails_safe_is_lost_the_rest_respace_and_it_rejoins(tmp_path):
    mission = load_mission(ROOT / "missions" / "thesis_3quad.toml")
    # the link returns when the n - 1 hold begins; 12 s of hold leave room for a second rejoin cycle
    # when a starved ground station's stream was too thin for PX4 to accept OFFBOARD the first time
    mission = replace(mission, formation=replace(mission.formation, hold_time_s=12.0))
    record: dict = {}
    result, runner = asyncio.run(_scenario(mission, tmp_path, record))
    texts = [t for t, _ in record["messages"]]
    stderr = (tmp_path / f"vehicle{LOST_SYSID}.err").read_text()
    diagnostics = "\n".join(texts[-40:]) + "\n" + stderr[-2000:]

    # the vehicle's failsafe: its own log says so, and it came back in AUTO.LOITER (hold)
    assert "Failsafe: setpoints lost, hold activated" in stderr, diagnostics
    first_mode = record["heartbeats_after"][0]
    assert ((first_mode >> 16) & 0xFF, (first_mode >> 24) & 0xFF) == (PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LOITER)
    # ...after the blackout and before the ground station's 2.5 s silence timeout ran out, i.e. within
    # COM_OF_LOSS_T (1 s) rather than at some later event (an ordering, not a timed assertion). The
    # vehicle's stderr stamps are wall clock; the simulated delay is printed (bench material).
    failsafes_wall = [
        datetime.strptime(ln[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
        for ln in stderr.splitlines()
        if "Failsafe: setpoints lost" in ln
    ]
    after = [t for t in failsafes_wall if t >= record["blackout_wall"] - 0.01]  # not an earlier CPU-starved gap
    assert after, diagnostics
    failsafe_wall = after[0]
    assert failsafe_wall <= record["lost_wall"], diagnostics
    print(
        f"failsafe ~{(failsafe_wall - record['blackout_wall']) * SPEEDUP:.2f} s simulated after the blackout "
        f"(COM_OF_LOSS_T {COM_OF_LOSS_T_S:g} s); gcs declared it lost after {record['lost_after_s']:.2f} s (mission)"
    )

    # the ground station: lost within 3 s, the other two re-spaced diametrically (d_near = 4 m) and converged
    assert record["lost_after_s"] <= 3.0, diagnostics
    assert record["n_active_after_loss"] == 2
    assert record["n_minus_1_converged"], diagnostics
    assert record["n_minus_1_spacing_m"] == pytest.approx(4.0, abs=0.1)
    assert record["relay_stats"]["target_to_listen"]["dropped_blackout"] > 0

    # the link came back: it rejoined, the three converged, landed and disarmed
    outcome = result.vehicles[LOST_SYSID]
    assert any(f"vehicle {LOST_SYSID} rejoined" in t for t in texts), diagnostics
    assert outcome.times_lost == 1 and outcome.rejoined == 1 and not outcome.lost
    assert result.converged and result.completed and result.success, diagnostics
    assert result.in_formation_sysids == [1, 2, 3] and runner.coordinator.n_active == 3
    final = np.array([result.vehicles[s].final_position_enu_m for s in mission.sysids])
    assert np.allclose(np.hypot(final[:, 0], final[:, 1]), 2.0, atol=0.1)
    d = np.linalg.norm(final[:, None, :2] - final[None, :, :2], axis=2)
    d[np.diag_indices(3)] = np.inf
    assert np.allclose(d.min(axis=1), 2.0 * np.sqrt(3.0), atol=0.1)  # d_near for three on radius 2
    assert result.min_separation_m > mission.formation.safety_distance_m
