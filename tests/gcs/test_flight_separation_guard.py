"""The separation guard in the mission runner, with scripted autopilots.

Mid-formation one fake "drifts" (a gust, a bad estimate: it reports a
position next to its neighbour whatever it is told). The ground station must
predict the near-miss, hold every vehicle at its current position (the
coordinator frozen), say why on the progress line and the log, and -- as the
pair stays too close -- never resume; the formation times out and lands.
"""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.flight import Phase
from gcs.formation.safety import GuardAction
from gcs.mission import load_mission
from tests.gcs.test_flight import _fly

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


@pytest.mark.slow
def test_predicted_near_miss_holds_the_formation_logs_why_and_lands_after_the_timeout():
    mission = load_mission(MISSIONS / "thesis_3quad.toml")
    mission = replace(mission, formation=replace(mission.formation, timeout_s=25.0, safety_distance_m=0.5))
    start_enu = mission.start_pos_enu_m()
    messages: list = []
    seen: dict = {}

    async def scenario(runner, fakes, clock):
        while runner.phase is not Phase.FORMATION:
            await asyncio.sleep(0.01)
        await clock.sleep(3.0)
        leader = runner.members[0]
        fake = fakes[1]
        original = fake.datagram_received

        def drifting(data, addr):
            original(data, addr)
            p1 = leader.vehicle.state().pos_enu_m
            e, n, u = p1 + np.array([0.3, 0.0, 0.0]) - start_enu[1]
            fake.pos_ned_m = [n, e, -u]  # reports a spot 0.3 m from vehicle 1, whatever it is told

        fake.datagram_received = drifting
        for _ in range(500):
            if runner.monitor.guard.action is not GuardAction.FLY:
                break
            await asyncio.sleep(0.01)
        fake.datagram_received = original  # the drift ends; it now follows the ground station again
        seen["action"] = runner.monitor.guard.action
        await clock.sleep(1.0)
        counts = [len(f.log.setpoints) for f in fakes]
        coord_t = runner.stream.coordinator_t_s
        await clock.sleep(2.0)
        seen["setpoints"] = [f.log.setpoints[c:] for f, c in zip(fakes, counts)]
        seen["coordinator_t_advanced"] = runner.stream.coordinator_t_s > coord_t
        seen["still_holding"] = runner.monitor.guard.action

    result, phases, fakes, runner = asyncio.run(
        _fly(mission, [mavlink.MAV_AUTOPILOT_PX4] * 3, scenario=scenario, messages=messages)
    )
    assert seen["action"] is GuardAction.HOLD
    texts = [m for m, _ in messages]
    guard = [t for t in texts if t.startswith("separation guard:")]
    assert guard and "vehicles 1 and 2" in guard[0] and "below the safety distance 0.5 m" in guard[0], texts
    assert "holding every vehicle" in guard[0]
    # While held, every vehicle is sent one fixed position (zero velocity), the coordinator's clock
    # runs on (no catch-up burst later) but the formation does not resume: the pair is still too close.
    for sps in seen["setpoints"]:
        assert len(sps) > 5
        xyz = np.array([[s.x, s.y, s.z] for s in sps])
        assert np.ptp(xyz, axis=0).max() < 1e-6
        assert all(s.vx == 0.0 and s.vy == 0.0 for s in sps)
    assert seen["coordinator_t_advanced"] and seen["still_holding"] is GuardAction.HOLD
    assert not any("resuming" in t for t in texts)
    assert not result.converged and any("did not converge" in t for t in texts)
    assert result.completed  # ...and then everyone landed and disarmed
    assert not any(f.armed for f in fakes)


@pytest.mark.parametrize("n", [2, 5, 10, 11, 40])
def test_min_distance_is_the_smallest_pairwise_distance(n):
    """gcs.flight.monitor.min_distance_m (the minimum-separation metric, both of its paths) against brute force."""
    from gcs.flight.monitor import min_distance_m

    pos = np.random.default_rng(n).normal(size=(n, 3)) * 10.0
    brute = min(float(np.linalg.norm(pos[i] - pos[j])) for i in range(n) for j in range(i + 1, n))
    assert min_distance_m(pos) == pytest.approx(brute, rel=1e-12)
