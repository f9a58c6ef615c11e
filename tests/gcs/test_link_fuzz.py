"""Fuzzing the ground station's links while it flies a formation.

Three scripted autopilots fly the thesis mission through real UDP links; once
the formation phase starts, a rogue socket throws 25,000 datagrams of
:mod:`tests.mavfuzz` (random bytes, bit flips, truncations, wrong lengths,
bad CRCs, unknown ids, valid frames from a system id that is no vehicle of
the mission, NaN/absurd values) at every link's port. The ground station
must keep its sessions (no vehicle declared lost), converge, land and
disarm; the bad frames are counted (``Link.bad_packets``).

25,000 (earlier 100,000) keeps the suite's wall time down: the seeded stream still carries more than
2,000 datagrams of every kind (asserted), spread over all three links.
"""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.flight import Phase
from gcs.mission import load_mission
from tests.gcs.test_flight import _fly
from tests.mavfuzz import FrameFactory, Kind

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
FRAMES = 25_000
MIN_PER_KIND = 2_000  # about FRAMES / 9 of each kind
CHUNK = 100
ROGUE_SYSID = 77  # no vehicle of the mission; not the ground station's own 255 either


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_ground_station_keeps_flying_through_hostile_frames():
    mission = load_mission(MISSIONS / "thesis_3quad.toml")
    seen: dict = {}
    # Generated before the flight: generation is slower than sending and would starve the event loop.
    datagrams = FrameFactory(np.random.default_rng(77), target_sysid=1, src_sysid=ROGUE_SYSID).datagrams(FRAMES)

    async def scenario(runner, fakes, clock):
        while runner.phase is not Phase.FORMATION:
            await asyncio.sleep(0.01)
        ports = [link.local_port for link in runner.links]
        sent = {k: 0 for k in Kind}
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rogue:
            rogue.setblocking(False)
            for c in range(FRAMES // CHUNK):
                for d in datagrams[c * CHUNK : (c + 1) * CHUNK]:
                    try:
                        rogue.sendto(d.data, ("127.0.0.1", ports[c % len(ports)]))
                    except BlockingIOError:
                        await asyncio.sleep(0.001)
                    sent[d.kind] += 1
                await asyncio.sleep(0.002)  # let the ground station run between bursts
        seen["sent"] = sent
        seen["phase_after"] = runner.phase
        seen["bad"] = sum(link.bad_packets for link in runner.links)
        seen["alive"] = [m.vehicle.session.alive for m in runner.members]

    result, phases, fakes, runner = asyncio.run(_fly(mission, [mavlink.MAV_AUTOPILOT_PX4] * 3, scenario=scenario))
    assert sum(seen["sent"].values()) == FRAMES
    assert min(seen["sent"].values()) >= MIN_PER_KIND, seen["sent"]  # every kind, many times
    assert all(seen["alive"]), "a session died during fuzzing"
    assert not any(v.lost for v in result.vehicles.values())
    assert result.converged and result.completed, result
    assert result.final_metrics.radius_error_m < mission.formation.radius_tolerance_m
    corrupt = sum(seen["sent"][k] for k in (Kind.BIT_FLIP, Kind.BAD_CRC, Kind.TRUNCATED))
    assert seen["bad"] > corrupt // 4, (seen["bad"], seen["sent"])  # counted (a full socket buffer may drop some)
    assert ROGUE_SYSID not in {m.sysid for m in runner.members}
    assert not any(f.armed for f in fakes)
