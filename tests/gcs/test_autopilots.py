"""PX4 and ArduPilot adapters against scripted peers: order of the engage sequence, warm-up retries."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.autopilots import AdapterTimeouts, AutopilotKind, EngageError, adapter_for
from gcs.autopilots.ardupilot import ArduPilotAdapter
from gcs.autopilots.px4 import Px4Adapter, Px4MainMode, px4_custom_mode
from gcs.clock import ScaledClock
from gcs.link import Link
from gcs.session import VehicleSession
from tests.gcs.fake_autopilot import FakeAutopilot, FakeConfig

SPEEDUP = 10.0
FAST = AdapterTimeouts(arm_timeout_s=20.0, retry_period_s=0.5, mode_timeout_s=5.0, takeoff_timeout_s=5.0)


async def _engage(config: FakeConfig, timeouts: AdapterTimeouts = FAST, stream: bool = True):
    clock = ScaledClock(SPEEDUP)
    link = Link("udpin:127.0.0.1:0")
    await link.open()
    fake = await FakeAutopilot(config, link.local_port).start()
    session = VehicleSession(link, config.sysid, clock)
    progress: list[str] = []
    try:
        await asyncio.wait_for(session.found.wait(), 2.0)
        adapter = adapter_for(session.heartbeat.autopilot, timeouts)

        async def streamer():
            while True:
                session.send(adapter.setpoint_spec(config.sysid, 0, np.zeros(3), np.zeros(3), np.zeros(3), 0.0))
                await clock.sleep(0.1)

        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(session.run())]
            if stream and adapter.streams_before_engage:
                tasks.append(tg.create_task(streamer()))
            try:
                error = None
                try:
                    await adapter.engage(session, progress.append)
                except EngageError as exc:
                    error = exc
                await asyncio.sleep(0.1)  # next heartbeat carries the new mode
                return adapter, fake, progress, error, session.heartbeat
            finally:
                for t in tasks:
                    t.cancel()
    finally:
        session.close()
        await fake.stop()
        await link.close()


def _command_ids(fake):
    return [c[0] for c in fake.log.commands if c[0] != mavlink.MAV_CMD_REQUEST_MESSAGE]


def test_adapter_is_chosen_from_heartbeat_autopilot():
    assert isinstance(adapter_for(mavlink.MAV_AUTOPILOT_PX4), Px4Adapter)
    assert isinstance(adapter_for(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), ArduPilotAdapter)
    with pytest.raises(ValueError, match="no adapter"):
        adapter_for(mavlink.MAV_AUTOPILOT_GENERIC)


def test_px4_streams_first_then_offboard_then_arms():
    adapter, fake, progress, error, heartbeat = asyncio.run(_engage(FakeConfig()))
    assert error is None
    assert adapter.kind is AutopilotKind.PX4
    ids = _command_ids(fake)
    assert ids.index(mavlink.MAV_CMD_DO_SET_MODE) < ids.index(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    set_mode = next(c for c in fake.log.commands if c[0] == mavlink.MAV_CMD_DO_SET_MODE)
    assert set_mode[2][:3] == (1.0, 6.0, 0.0)
    assert len(fake.log.setpoints) >= 2
    assert fake.log.setpoints[0].type_mask == 2048
    assert fake.armed and adapter.in_control_mode(heartbeat) and heartbeat.armed
    assert heartbeat.custom_mode == px4_custom_mode(Px4MainMode.OFFBOARD)
    assert adapter.mode_name(heartbeat) == "OFFBOARD"


def test_px4_without_setpoints_is_refused_offboard_with_a_clear_error():
    timeouts = AdapterTimeouts(arm_timeout_s=5.0, retry_period_s=0.5, mode_timeout_s=2.0)
    _, fake, progress, error, _ = asyncio.run(_engage(FakeConfig(), timeouts, stream=False))
    assert isinstance(error, EngageError)
    assert "OFFBOARD" in str(error) and "DENIED" in str(error)
    assert not fake.armed


def test_arming_waits_for_estimator_warm_up_and_reports_prearm_reason():
    adapter, fake, progress, error, heartbeat = asyncio.run(_engage(FakeConfig(arm_refusals=3)))
    assert error is None and fake.armed
    arm_attempts = [c for c in fake.log.commands if c[0] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert len(arm_attempts) == 4
    waits = [p for p in progress if "waiting for arming" in p]
    assert len(waits) == 3
    assert all("PreArm: Need Position Estimate" in p for p in waits)


def test_arming_gives_up_after_its_timeout_with_the_reason():
    timeouts = AdapterTimeouts(arm_timeout_s=2.0, retry_period_s=0.5, mode_timeout_s=2.0)
    _, fake, _, error, _ = asyncio.run(_engage(FakeConfig(arm_refusals=1000), timeouts))
    assert isinstance(error, EngageError)
    assert "arming refused" in str(error) and "PreArm: Need Position Estimate" in str(error)
    assert not fake.armed


def test_ardupilot_guided_arm_takeoff_in_that_order():
    config = FakeConfig(autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    adapter, fake, progress, error, heartbeat = asyncio.run(_engage(config))
    assert error is None
    assert adapter.kind is AutopilotKind.ARDUPILOT
    assert _command_ids(fake) == [
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_CMD_NAV_TAKEOFF,
    ]
    takeoff = fake.log.commands[-1]
    assert takeoff[2][6] == pytest.approx(ArduPilotAdapter.takeoff_alt_m)
    assert fake.log.setpoints == []  # position targets only after the takeoff
    assert adapter.mode_name(heartbeat) == "GUIDED" and heartbeat.armed
    assert adapter.setpoint_type_mask == 3072


def test_a_refusal_reason_sent_in_chunks_is_the_whole_text():
    """PX4 splits a STATUSTEXT longer than 50 characters into chunks of one ``id`` (``chunk_seq`` 0, 1):
    the reason is their concatenation; a new text (another id, or chunk 0) replaces it."""
    from gcs.autopilots.base import _PreArmReason
    from gcs.link.messages import Message

    class Listeners:
        def __init__(self):
            self.listeners = []

        def add_listener(self, fn, names=None):
            self.listeners.append(fn)
            return lambda: self.listeners.remove(fn)

    def text(t, id_, seq, severity=4):
        return Message("STATUSTEXT", 1, 1, {"severity": severity, "text": t, "id": id_, "chunk_seq": seq})

    session = Listeners()
    reason = _PreArmReason(session)
    for msg in (text("Arming denied: Resolve system health failures firs", 7, 0), text("t", 7, 1)):
        session.listeners[0](msg)
    assert reason.text == "Arming denied: Resolve system health failures first"
    session.listeners[0](text("t", 8, 1))  # a chunk whose start was not seen: itself
    assert reason.text == "t"
    session.listeners[0](text("PreArm: Need Position Estimate", 0, 0))  # ArduPilot: unchunked, id 0
    session.listeners[0](text("PreArm: Need Position Estimate", 0, 0))
    assert reason.text == "PreArm: Need Position Estimate"
    session.listeners[0](text("Takeoff detected", 9, 0, severity=6))  # below warning: not a reason
    assert reason.text == "PreArm: Need Position Estimate"
    reason.close()
    assert session.listeners == []
