"""Vehicle sessions against scripted pymavlink peers: acks, retries, timeouts, discovery, loss."""

from __future__ import annotations

import asyncio
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.clock import ScaledClock
from gcs.link import Link
from gcs.session import SessionParams, VehicleSession, discover
from mavwire.enums import MavCmd, MavResult
from tests.gcs.fake_autopilot import FakeAutopilot, FakeConfig

# Mission time runs 10x wall time: 1 mission-second timeouts take 0.1 s.
SPEEDUP = 10.0


async def _with_fake(config: FakeConfig, body, params: SessionParams = SessionParams()):
    clock = ScaledClock(SPEEDUP)
    link = Link("udpin:127.0.0.1:0")
    await link.open()
    fake = await FakeAutopilot(config, link.local_port).start()
    session = VehicleSession(link, config.sysid, clock, params)
    try:
        async with asyncio.TaskGroup() as tg:
            runner = tg.create_task(session.run())
            await asyncio.wait_for(session.found.wait(), 2.0)
            try:
                return await body(session, fake, clock)
            finally:
                runner.cancel()
    finally:
        session.close()
        await fake.stop()
        await link.close()


def test_command_is_retried_with_confirmation_until_acked():
    async def body(session, fake, clock):
        return await session.command_long(MavCmd.COMPONENT_ARM_DISARM, (1.0,), timeout_s=0.5, retries=3), fake

    result, fake = asyncio.run(_with_fake(FakeConfig(ignore_first_commands=2), body))
    assert result.result is MavResult.ACCEPTED and result.accepted
    assert result.attempts == 3
    arm = [cmd for cmd in fake.log.commands if cmd[0] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert [cmd[1] for cmd in arm] == [0, 1, 2]
    assert fake.armed


def test_silence_gives_a_no_ack_result_after_all_attempts():
    async def body(session, fake, clock):
        start = clock.now_s()
        result = await session.command_long(MavCmd.DO_SET_MODE, (1.0, 6.0), timeout_s=0.5, retries=2)
        return result, clock.now_s() - start, len(fake.log.commands)

    result, elapsed_s, sent = asyncio.run(_with_fake(FakeConfig(never_ack=True), body))
    assert result.result is None and not result.accepted
    assert result.attempts == 3 and sent == 3
    assert elapsed_s >= 1.5  # three 0.5 s waits on the mission clock
    assert "no ack" in result.describe()


def test_in_progress_ack_keeps_waiting_for_the_final_one():
    async def body(session, fake, clock):
        return await session.command_long(MavCmd.SET_MESSAGE_INTERVAL, (33.0, 1e5), timeout_s=0.5, retries=0)

    result = asyncio.run(_with_fake(FakeConfig(in_progress_first=True), body))
    assert result.result is MavResult.ACCEPTED and result.attempts == 1


def test_set_message_interval_sends_id_and_microseconds():
    async def body(session, fake, clock):
        await session.set_message_interval("LOCAL_POSITION_NED", 50.0)
        return fake.log.commands[-1]

    command, _, params = asyncio.run(_with_fake(FakeConfig(), body))
    assert command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert params[0] == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert params[1] == 20000.0


def test_telemetry_without_heartbeats_keeps_the_vehicle_alive():
    """Any autopilot message is a sign of life (at 30 % loss 1 Hz heartbeats go missing in a row)."""
    params = SessionParams(heartbeat_timeout_s=1.0)

    async def body(session, fake, clock):
        fake.heartbeats_on = False
        await clock.sleep(3.0)  # three timeouts without a heartbeat, telemetry still flowing
        return session.lost.is_set(), session.health()

    lost, health = asyncio.run(_with_fake(FakeConfig(), body, params))
    assert not lost
    assert health.heartbeat_age_s > 2.0 and health.silence_s < 1.0


def test_a_stall_of_the_ground_station_is_not_a_link_loss():
    """The whole process stops for three timeouts (a loaded machine; at 10x, 0.3 s of wall time):
    the vehicle's datagrams are read after it before the session judges the link."""
    params = SessionParams(heartbeat_timeout_s=1.0)

    async def body(session, fake, clock):
        await clock.sleep(0.5)
        time.sleep(clock.wall_s(3.0))  # blocks the event loop: the session, the link and the fake
        await clock.sleep(1.0)
        stalled = session.lost_count
        fake.link_down = True  # a real loss after it is still detected
        await asyncio.wait_for(session.lost.wait(), 2.0)
        return stalled, session.lost_count

    stalled, lost_count = asyncio.run(_with_fake(FakeConfig(), body, params))
    assert stalled == 0 and lost_count == 1


def test_link_loss_is_detected_within_the_timeout_and_cleared_when_the_link_returns():
    params = SessionParams(heartbeat_timeout_s=2.0)

    async def body(session, fake, clock):
        assert session.alive
        fake.link_down = True
        start_s = clock.now_s()
        await asyncio.wait_for(session.lost.wait(), 2.0)
        detected_after_s = clock.now_s() - start_s
        lost_health = session.health()
        fake.link_down = False
        for _ in range(100):
            if not session.lost.is_set():
                break
            await asyncio.sleep(0.01)
        alive_again = session.alive
        await clock.sleep(2.5)
        return detected_after_s, lost_health, alive_again, session.lost_count, fake.log.gcs_heartbeats

    detected_after_s, lost_health, alive_again, lost_count, gcs_heartbeats = asyncio.run(
        _with_fake(FakeConfig(), body, params)
    )
    assert lost_health.lost and lost_health.silence_s > 2.0
    assert 2.0 <= detected_after_s < 4.0  # not before the timeout; mission time, generous slack
    assert alive_again and lost_count == 1
    assert gcs_heartbeats >= 2  # the session kept sending its own heartbeat (1 Hz mission time)


def test_discovery_finds_expected_autopilots_on_a_shared_link_and_ignores_other_gcs():
    async def scenario():
        clock = ScaledClock(SPEEDUP)
        link = Link("udpin:127.0.0.1:0")
        await link.open()
        fakes = [
            await FakeAutopilot(FakeConfig(sysid=s, autopilot=a), link.local_port).start()
            for s, a in ((3, mavlink.MAV_AUTOPILOT_PX4), (7, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA))
        ]
        other_gcs = Link(f"udpout:127.0.0.1:{link.local_port}", own_sysid=254, own_compid=190)
        await other_gcs.open()
        try:
            from gcs.link import MessageSpec

            for _ in range(3):
                other_gcs.send(MessageSpec("HEARTBEAT", {"type": 6, "autopilot": 8}), 0)
            found = await discover([link], clock, expected_sysids={3, 7}, timeout_s=10.0)
            partial = await discover([link], clock, expected_sysids={3, 9}, timeout_s=1.0)
            return found, partial
        finally:
            for f in fakes:
                await f.stop()
            await other_gcs.close()
            await link.close()

    found, partial = asyncio.run(scenario())
    assert set(found) == {3, 7}
    assert found[3][1]["autopilot"] == mavlink.MAV_AUTOPILOT_PX4
    assert found[7][1]["autopilot"] == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert set(partial) == {3}  # 9 never answers: absent, not an exception


class _FakeMonotonic:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_simulation_clock_waits_for_the_slowest_vehicle_but_not_for_a_dead_one(monkeypatch):
    import gcs.clock as clock_module
    from gcs.clock import SimulationClock

    wall = _FakeMonotonic()
    monkeypatch.setattr(clock_module.time, "monotonic", wall)
    clock = SimulationClock(10.0, lead_s=0.1, stale_s=2.0, stale_wall_s=1.0, fallback_wall_s=5.0)
    clock.observe(1, 0.0)
    clock.observe(2, 0.0)
    # wall runs 1 s (10 mission s nominal) but both simulators only managed 2 simulated seconds
    for step in range(10):
        wall.t += 0.1
        clock.observe(1, 0.2 * (step + 1))
        clock.observe(2, 0.2 * (step + 1))
    assert clock.now_s() == pytest.approx(2.0, abs=1e-6)  # the vehicles' time, not 10 s
    wall.t += 0.005
    assert clock.now_s() == pytest.approx(2.05, abs=1e-6)  # extrapolated between samples...
    wall.t += 0.5
    assert clock.now_s() == pytest.approx(2.1, abs=1e-6)  # ...by at most lead_s
    # vehicle 2 dies; vehicle 1 goes on at 2x
    for step in range(30):
        wall.t += 0.1
        clock.observe(1, 2.0 + 0.2 * (step + 1))
    assert clock.now_s() == pytest.approx(8.0, abs=1e-6)  # follows the live one
    # ground station starved: nobody heard for 0.8 s wall -> the clock does not run away
    before = clock.now_s()
    wall.t += 0.8
    assert clock.now_s() - before <= 0.1 + 1e-9
    # everyone silent for longer than the fallback: the wall clock takes over again
    wall.t += 10.0
    assert clock.now_s() > before + 10.0
    # never backwards, and a rebooted source is re-aligned instead of dragging the clock back
    t = clock.now_s()
    clock.observe(1, 0.0)
    assert clock.now_s() >= t


def test_scaled_clock_scales_wall_time(monkeypatch):
    import gcs.clock as clock_module
    from gcs.clock import ScaledClock

    wall = _FakeMonotonic()
    monkeypatch.setattr(clock_module.time, "monotonic", wall)
    clock = ScaledClock(5.0)
    wall.t += 2.0
    assert clock.now_s() == pytest.approx(10.0)
    assert clock.wall_s(10.0) == pytest.approx(2.0)
    with pytest.raises(ValueError):
        ScaledClock(0.0)


def test_simulation_clock_neither_stalls_for_a_silent_vehicle_nor_after_it_comes_back(monkeypatch):
    """A blacked-out link: the clock waits at most ~stale_s for it (the other vehicles' setpoints
    must keep flowing, PX4 COM_OF_LOSS_T 1 s), and when it speaks again behind the clock it is
    re-aligned instead of holding the clock still until it catches up."""
    import gcs.clock as clock_module
    from gcs.clock import SimulationClock

    wall = _FakeMonotonic()
    monkeypatch.setattr(clock_module.time, "monotonic", wall)
    clock = SimulationClock(5.0)
    clock.observe(1, 0.0)
    clock.observe(2, 0.0)
    for step in range(50):  # both report at 25 Hz of simulated time, nominal speed
        wall.t += 0.008
        clock.observe(1, 0.04 * (step + 1))
        clock.observe(2, 0.04 * (step + 1))
    # vehicle 2 falls silent at 2.0 s; vehicle 1 goes on
    frozen_for = 0.0
    before = clock.now_s()
    for step in range(125):  # 5 simulated seconds
        wall.t += 0.008
        clock.observe(1, 2.0 + 0.04 * (step + 1))
        now = clock.now_s()
        if now == before:
            frozen_for += 0.04
        before = now
    assert frozen_for < 0.5  # mission seconds without progress: well below COM_OF_LOSS_T
    assert clock.now_s() == pytest.approx(7.0, abs=0.2)
    # vehicle 2 comes back; it ran slower meanwhile (its clock says 5.5 s, not 7 s)
    t_back = clock.now_s()
    for step in range(50):
        wall.t += 0.008
        clock.observe(1, 7.0 + 0.04 * (step + 1))
        clock.observe(2, 5.5 + 0.04 * (step + 1))
    assert clock.now_s() > t_back + 1.5  # not stuck waiting for vehicle 2 to catch up 1.5 s


def test_a_datagram_is_taken_in_one_pass_and_named_listeners_hear_only_their_messages():
    """A datagram's messages reach the session in one call: one time observation (its newest
    time_boot_ms), other vehicles' messages ignored, ``latest`` updated in order; a listener given
    names hears only those messages, one without names every message of its vehicle."""
    from gcs.link import Message

    class Clock:
        def __init__(self):
            self.observed = []

        def observe(self, source, t_s):
            self.observed.append((source, t_s))

        def now_s(self):
            return 7.0

    async def body():
        link = Link("udpin:127.0.0.1:0")
        clock = Clock()
        session = VehicleSession(link, 3, clock)
        every, texts = [], []
        session.add_listener(every.append)
        remove = session.add_listener(texts.append, ("STATUSTEXT",))
        msgs = [
            Message("ATTITUDE", 3, 1, {"time_boot_ms": 1500, "roll": 0.1}),
            Message("LOCAL_POSITION_NED", 3, 1, {"time_boot_ms": 1520, "x": 1.0}),
            Message("ATTITUDE", 4, 1, {"time_boot_ms": 9000, "roll": 0.2}),
            Message("STATUSTEXT", 3, 1, {"severity": 6, "text": "hello"}),
        ]
        for handler in link._datagram_handlers:
            handler(msgs)
        remove()
        for handler in link._datagram_handlers:
            handler([Message("STATUSTEXT", 3, 1, {"severity": 6, "text": "again"})])
        session.close()
        return session, clock, every, texts

    session, clock, every, texts = asyncio.run(body())
    assert clock.observed == [(3, 1.52)]
    assert session.latest("ATTITUDE")["roll"] == 0.1
    assert session.latest("LOCAL_POSITION_NED")["x"] == 1.0
    assert session.age_s("ATTITUDE") == 0.0
    assert [m.name for m in every] == ["ATTITUDE", "LOCAL_POSITION_NED", "STATUSTEXT", "STATUSTEXT"]
    assert [m["text"] for m in texts] == ["hello"]
