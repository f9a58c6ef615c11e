"""Lockstep (``vehicle-sim run --lockstep``): the simulator waits for the ground station's setpoints.

Faster than real time, a free-running simulator flies on while a loaded ground station is late,
and the results drift from the real-time run's. In lockstep one setpoint buys one window of
simulated time; pipelined (``lockstep_pipeline`` P > 0) each is applied P windows after the window
end it answers, so the vehicle simulates on while the ground station computes. A ground station
that stops streaming is waited for only ``lockstep_release_wall_s``.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common

from tests.vehicle_sim.mavlink.harness import HOME, MemoryTransport
from vehicle_sim.airframe import load_airframe
from vehicle_sim.autopilots import make_personality
from vehicle_sim.mavlink.codec import Codec
from vehicle_sim.mavlink.session import LinkSession
from vehicle_sim.mavlink.transport import open_transport, parse_link_url
from vehicle_sim.node import NodeConfig, VehicleNode
from vehicle_sim.runtime import PacedClock, Runner
from vehicle_sim.sim import VehicleBatch

WINDOW_S = 0.02
POS_ONLY = 0b0000_1111_1111_1000  # position used; velocity, acceleration, yaw, yaw rate ignored


def _node(transport, *, window_s: float | None = WINDOW_S, n: int = 1, pipeline: int = 0):
    batch = VehicleBatch(load_airframe("os4"), n, rng=np.random.default_rng(0), start_yaw_enu_rad=math.pi / 2)
    nodes = []
    for i in range(n):
        ap = make_personality("px4", 1 + i)
        session = LinkSession(transport if i == 0 else MemoryTransport(), Codec(ap.dialect, sysid=1 + i, compid=1))
        nodes.append(
            VehicleNode(
                batch,
                i,
                ap,
                [session],
                NodeConfig(
                    sysid=1 + i,
                    home=HOME,
                    origin_delay_s=0.0,
                    ready_delay_s=0.0,
                    lockstep_window_s=window_s,
                    lockstep_pipeline=pipeline,
                ),
            )
        )
    return batch, nodes


def _setpoint(mav, target_system: int = 1, z_ned_m: float = -1.0) -> bytes:
    msg = common.MAVLink_set_position_target_local_ned_message(
        0, target_system, 1, 1, POS_ONLY, 0.0, 0.0, z_ned_m, 0, 0, 0, 0, 0, 0, 0, 0
    )
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return data


def _only_attitude(mav, attitude_interval_us: int) -> bytes:
    """SET_MESSAGE_INTERVAL commands: ATTITUDE at ``attitude_interval_us`` (-1: off), the other
    time-stamped streams off."""
    msgs = [common.MAVLink_command_long_message(1, 1, 511, 0, 30, attitude_interval_us, 0, 0, 0, 0, 0)]
    msgs += [
        common.MAVLink_command_long_message(1, 1, 511, 0, msgid, -1, 0, 0, 0, 0, 0) for msgid in (32, 33, 83, 85, 1, 24)
    ]
    return b"".join(bytes(m.pack(mav)) for m in msgs)


def _stamps(transport, name: str) -> list[int]:
    """``time_boot_ms`` of every ``name`` the vehicle sent."""
    rx = common.MAVLink(None)
    return [m.time_boot_ms for data in transport.outbox for m in rx.parse_buffer(data) or [] if m.get_type() == name]


def test_limit_follows_the_latest_setpoint_and_is_lifted_by_release_or_a_self_flying_mode():
    transport = MemoryTransport()
    batch, (node,) = _node(transport)
    assert node.lockstep_limit_s() == math.inf  # nothing streamed yet: free-running
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    runner = Runner(batch, [node], PacedClock(1.0))
    for _ in range(3):
        runner.tick()
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    runner.tick()  # drained at the start of this tick, at batch time 0.03: inside the window [0.02, 0.04]
    assert node.lockstep_limit_s() == pytest.approx(0.04)  # windows on the grid of whole windows
    assert runner.lockstep_limit_s() == node.lockstep_limit_s()
    node.lockstep_release()
    assert node.lockstep_limit_s() == math.inf
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    runner.tick()
    assert node.lockstep_limit_s() < math.inf
    node.armed = True  # armed in a mode that flies by itself (PX4 boots in HOLD/LOITER): not held
    assert not node.ap.accepts_setpoints_in(node.mode)
    assert node.lockstep_limit_s() == math.inf


@pytest.mark.parametrize("pipeline", [1, 2])
def test_pipelined_setpoint_k_is_applied_at_the_start_of_window_k_plus_p(pipeline):
    """The first setpoint (at t0) is applied at once; setpoint k, arriving inside window k, at t0 + (k + P) W."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=pipeline)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    runner = Runner(batch, [node], PacedClock(1.0))
    for _ in range(2):
        runner.tick()
    t0 = batch.t_s
    transport.inbox.append((_setpoint(mav, z_ned_m=-1.0), ("127.0.0.1", 14550)))
    runner.tick()
    assert node.target.pos_ned_m[2] == pytest.approx(-1.0)  # the stream's first: at once
    assert node.lockstep_limit_s() == pytest.approx(t0 + (1 + pipeline) * WINDOW_S)
    applied: dict[float, float] = {}  # batch time of the tick it went in at -> z
    sent = 0
    for _ in range(200):
        t = batch.t_s
        if t >= t0 + (4 + pipeline + 1) * WINDOW_S - 1e-9:
            break
        if sent < 4 and t >= t0 + (sent + 1) * WINDOW_S + 0.004 - 1e-9:  # inside window k = sent + 1
            sent += 1
            transport.inbox.append((_setpoint(mav, z_ned_m=-1.0 - sent), ("127.0.0.1", 14550)))
        z = float(node.target.pos_ned_m[2])
        runner.tick()
        if float(node.target.pos_ned_m[2]) != z:
            applied[round(t, 6)] = float(node.target.pos_ned_m[2])
        if sent:
            assert node.lockstep_limit_s() == pytest.approx(t0 + (sent + 1 + pipeline) * WINDOW_S)
    # Setpoint k went in at the tick starting window k + P (drained in that tick, before its step).
    assert applied == {round(t0 + (k + pipeline) * WINDOW_S, 6): pytest.approx(-1.0 - k) for k in range(1, 5)}


def test_setpoints_ahead_of_the_windows_are_realigned_latest_first():
    """A burst at the stream's start (the ground station's periods lead the vehicle's windows): the
    count follows the vehicle's windows, the latest of the burst is the one applied."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=1)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    runner = Runner(batch, [node], PacedClock(1.0))
    runner.tick()
    t0 = WINDOW_S * math.floor(batch.t_s / WINDOW_S)  # the window the stream begins in (0.01 s: [0, 0.02])
    burst = b"".join(_setpoint(mav, z_ned_m=-1.0 - k) for k in range(4))
    transport.inbox.append((burst, ("127.0.0.1", 14550)))
    runner.tick()
    assert node.target.pos_ned_m[2] == pytest.approx(-1.0)  # the first, at once
    # The other three all answer window 0: one window of credit beyond it, not four.
    assert node.lockstep_limit_s() == pytest.approx(t0 + 2 * WINDOW_S)
    while batch.t_s < t0 + WINDOW_S - 1e-9:
        assert node.target.pos_ned_m[2] == pytest.approx(-1.0)  # nothing else before window 1
        runner.tick()
    runner.tick()
    assert node.target.pos_ned_m[2] == pytest.approx(-4.0)  # the burst's latest, at window 1


def test_streams_go_out_at_the_window_ends_where_they_stand_for_the_time_report():
    """Once setpoints stream, a stream whose interval is whole windows is moved to the windows' ends
    (of the grid of whole windows, a 25 Hz stream onto its own 40 ms grid): every end then carries
    either that telemetry or SYSTEM_TIME, never both."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=1)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    transport.inbox.append((_only_attitude(mav, 40_000), ("127.0.0.1", 14550)))
    runner = Runner(batch, [node], PacedClock(1.0))
    while batch.t_s < 0.05 - 1e-9:  # ATTITUDE due at 0, 40, 80 ms ...
        runner.tick()
    start_ms = round(batch.t_s * 1000)
    assert start_ms % 20 != 0  # the stream starts inside a window: 50 ms, in [40, 60]
    t0_ms = start_ms // 20 * 20
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    transport.outbox.clear()
    sent = 0
    for _ in range(200):
        if batch.t_s >= (t0_ms + 8 * 20) / 1000 - 1e-9:
            break
        if sent < 8 and batch.t_s >= (t0_ms + 20 * (sent + 1) + 4) / 1000 - 1e-9:
            sent += 1
            transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
        runner.tick()
    rx = common.MAVLink(None)
    got = [
        (m.get_type(), m.time_boot_ms)
        for data in transport.outbox
        for m in rx.parse_buffer(data) or []
        if hasattr(m, "time_boot_ms")
    ]
    attitude = [t for name, t in got if name == "ATTITUDE"]
    system_time = [t for name, t in got if name == "SYSTEM_TIME"]
    assert len(attitude) >= 3 and all(t % 40 == 0 for t in attitude)  # moved to window ends, every other one
    ends = set(range(t0_ms + 20, t0_ms + 8 * 20 + 1, 20))
    assert set(attitude) | set(system_time) == ends  # every end reported once, by one or the other
    assert not set(attitude) & set(system_time)


def test_a_vehicle_that_flew_past_its_windows_by_itself_is_not_held_by_them():
    """Setpoints streamed, then armed in a mode that flies by itself (PX4 arms in HOLD before the
    switch to OFFBOARD): it runs on; back in a setpoint mode it must not wait for the earlier
    stream's windows (0.25 s wall, until a release) but for the next setpoint, which starts new ones."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=2)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    runner = Runner(batch, [node], PacedClock(1.0))
    runner.tick()
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    runner.tick()
    assert node.lockstep_limit_s() < math.inf
    node.armed = True  # in the boot mode (HOLD): flies by itself, not held
    assert node.lockstep_limit_s() == math.inf
    for _ in range(20):
        runner.tick()
    offboard = next(m for m in node.ap.modes() if node.ap.accepts_setpoints_in(m))
    node.mode = offboard
    assert node.lockstep_limit_s() == math.inf  # the old windows ended: not held by them
    t = batch.t_s
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    runner.tick()
    assert node.lockstep_limit_s() == pytest.approx(t + (1 + 2) * WINDOW_S)  # new windows from here


def test_free_running_without_lockstep():
    transport = MemoryTransport()
    batch, (node,) = _node(transport, window_s=None)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    runner = Runner(batch, [node], PacedClock(200.0))
    stats = runner.run(until_sim_s=0.5, max_wall_s=20.0)
    assert batch.t_s >= 0.5 and stats.lockstep_waits == 0 and runner.lockstep_limit_s() == math.inf


@pytest.mark.parametrize("pipeline", [0, 1])
def test_stops_at_the_limit_reports_its_time_then_runs_on_after_the_release_timeout(pipeline):
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=pipeline)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = common.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    transport.inbox.append((bytes(hb.pack(mav)) + _setpoint(mav), ("127.0.0.1", 14550)))
    VehicleBatch(load_airframe("os4"), 1, rng=np.random.default_rng(1)).step(5)  # compiled before the clock runs
    runner = Runner(batch, [node], PacedClock(50.0), lockstep_release_wall_s=30.0)
    stats = runner.run(until_sim_s=0.5, max_wall_s=0.3)  # ends by max_wall_s, still held
    # The setpoint arrived at 0: it stood at the end of window P (20 ms; pipelined 40 ms).
    assert batch.t_s == pytest.approx((1 + pipeline) * WINDOW_S)
    assert stats.lockstep_waits == 1 and stats.lockstep_releases == 0
    rx = common.MAVLink(None)
    stamps = {
        m.time_boot_ms for data in transport.outbox for m in rx.parse_buffer(data) or [] if hasattr(m, "time_boot_ms")
    }
    # It said how far it got at every window's end (telemetry or SYSTEM_TIME): 20 (and 40) ms.
    assert {20 * (j + 1) for j in range(1 + pipeline)} <= stamps and max(stamps) == 20 * (1 + pipeline)
    runner.lockstep_release_wall_s = 0.1
    stats = runner.run(until_sim_s=0.5, max_wall_s=20.0)
    assert batch.t_s >= 0.5  # not stuck: released
    assert stats.lockstep_releases == 1


def test_every_vehicle_of_a_batch_holds_it():
    transport = MemoryTransport()
    batch, nodes = _node(transport, n=2)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    nodes[1].sessions[0].transport.inbox.append((_setpoint(mav, 2), ("127.0.0.1", 14550)))
    runner = Runner(batch, nodes, PacedClock(1.0))
    runner.tick()
    for _ in range(3):
        transport.inbox.append((_setpoint(mav, 1), ("127.0.0.1", 14550)))
        runner.tick()
    # Vehicle 1 got a setpoint every tick, vehicle 2 only at 0: the batch may not pass 0 + window.
    assert runner.lockstep_limit_s() == pytest.approx(WINDOW_S)


@pytest.mark.e2e
@pytest.mark.parametrize("pipeline", [0, 1])
def test_a_ground_station_that_answers_paces_the_simulation_over_udp(pipeline):
    """Real sockets: a thread plays a slow ground station that answers each new time stamp with a setpoint."""
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.05)
    port = gcs.getsockname()[1]
    transport = open_transport(parse_link_url(f"udpout:127.0.0.1:{port}"), monotonic=time.monotonic)
    batch, (node,) = _node(transport, pipeline=pipeline)
    runner = Runner(batch, [node], PacedClock(20.0), lockstep_release_wall_s=0.2)
    answers = 40
    seen: list[tuple[int, int]] = []  # (setpoints sent so far, time_boot_ms)
    stop = threading.Event()

    def ground_station() -> None:
        mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
        rx = common.MAVLink(None)
        sent = 0
        newest = -1
        deadline = time.monotonic() + 30.0
        while not stop.is_set() and time.monotonic() < deadline:
            try:
                data, peer = gcs.recvfrom(65536)
            except TimeoutError:
                continue
            for m in rx.parse_buffer(data) or []:
                t = getattr(m, "time_boot_ms", None)
                if t is None:
                    continue
                seen.append((sent, t))
                if t > newest and sent < answers:
                    newest = t
                    time.sleep(0.01)  # a slow ground station: 10 ms wall is 200 ms simulated at 20x
                    gcs.sendto(
                        bytes(common.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)) + _setpoint(mav), peer
                    )
                    sent += 1

    thread = threading.Thread(target=ground_station, daemon=True)
    thread.start()
    try:
        stats = runner.run(until_sim_s=3.0, max_wall_s=30.0)
    finally:
        stop.set()
        thread.join(5.0)
        runner.close()
        gcs.close()
    assert batch.t_s >= 3.0  # ran on once the answers stopped
    assert stats.lockstep_waits >= 10 and stats.lockstep_releases >= 1  # it waited; then the answers stopped
    # While it answered, one setpoint bought at most WINDOW_S of simulated time (P more in flight).
    during = [(k, t) for k, t in seen if 1 <= k < answers]
    assert len(during) >= 10
    k0, t0 = during[0]
    k1, t1 = during[-1]
    assert t1 - t0 <= 1000 * WINDOW_S * (k1 - k0 + 1 + pipeline) + 1


def test_time_is_reported_when_the_tick_sent_only_messages_without_a_time_stamp():
    """A held vehicle whose last tick sent only HEARTBEAT / SYS_STATUS / EXTENDED_SYS_STATE (no
    ``time_boot_ms``) still sends SYSTEM_TIME: the ground station's clock learns the time only from stamps."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    msgs = [common.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)]
    for msgid in (30, 32, 33, 83, 85):  # every stream with time_boot_ms off (MAV_CMD_SET_MESSAGE_INTERVAL -1)
        msgs.append(common.MAVLink_command_long_message(1, 1, 511, 0, msgid, -1, 0, 0, 0, 0, 0))
    transport.inbox.append((b"".join(bytes(m.pack(mav)) for m in msgs), ("127.0.0.1", 14550)))
    runner = Runner(batch, [node], PacedClock(1.0))
    rx = common.MAVLink(None)
    sent_heartbeat = False
    for _ in range(150):  # up to 1.5 s: the 1 Hz HEARTBEAT comes due
        transport.outbox.clear()
        runner.tick()
        names = [m.get_type() for data in transport.outbox for m in rx.parse_buffer(data) or []]
        assert not any(n in names for n in ("ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_TARGET"))
        if batch.t_s > 0.5 and "HEARTBEAT" in names:
            sent_heartbeat = True
            break
    assert sent_heartbeat
    transport.outbox.clear()
    node.report_time()
    times = [m for data in transport.outbox for m in rx.parse_buffer(data) or [] if m.get_type() == "SYSTEM_TIME"]
    assert [m.time_boot_ms for m in times] == [round(node.t_s * 1000)]
    transport.outbox.clear()
    node.report_time()  # once per instant
    assert not transport.outbox


@pytest.mark.parametrize("ticks_before", [4, 5])
def test_the_windows_lie_on_the_grid_of_whole_windows_wherever_the_stream_begins(ticks_before):
    """The first setpoint's arrival depends on the wall clock; the windows do not: a stream begun at
    0.04 s or 0.05 s has the window [0.04, 0.06] first, so both runs see their setpoints applied, and
    report their time, at the same simulated instants (runs at 20x and 1x alike)."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    runner = Runner(batch, [node], PacedClock(1.0))
    for _ in range(ticks_before):
        runner.tick()
    transport.outbox.clear()
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    runner.tick()
    assert node.lockstep_limit_s() == pytest.approx(0.06)
    while batch.t_s < 0.06 - 1e-9:
        runner.tick()
    assert batch.t_s == pytest.approx(0.06)
    rx = common.MAVLink(None)
    stamps = {
        m.time_boot_ms for data in transport.outbox for m in rx.parse_buffer(data) or [] if hasattr(m, "time_boot_ms")
    }
    assert max(stamps) == 60  # the window's end reported (telemetry or SYSTEM_TIME), on the grid


def test_fast_streams_go_onto_their_own_grid_and_slow_ones_onto_the_windows():
    from vehicle_sim.mavlink.streams import StreamSchedule

    s = StreamSchedule({"FAST": 25.0, "WINDOW": 50.0, "ODD": 1.0 / 0.03, "SLOW": 1.0})
    for name in ("FAST", "WINDOW", "ODD", "SLOW"):
        s.set_interval(name, s.interval_s(name), 0.051)
    s.align(0.0, 0.02)
    due = {name: s._streams[name].next_due_s for name in ("FAST", "WINDOW", "ODD", "SLOW")}
    assert due["FAST"] == pytest.approx(0.08)  # 25 Hz on multiples of 40 ms
    assert due["WINDOW"] == pytest.approx(0.06)  # one window: the next window end
    assert due["ODD"] == pytest.approx(0.06)  # not whole windows: the window grid
    assert due["SLOW"] == pytest.approx(0.06)  # 50 windows: the window grid (delayed less than a window)


def _arm(mav) -> bytes:
    msg = common.MAVLink_command_long_message(1, 1, common.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return data


def _acks(transport) -> list[int]:
    rx = common.MAVLink(None)
    return [
        m.command for data in transport.outbox for m in rx.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"
    ]


def test_a_command_to_a_held_vehicle_is_handled_at_its_limit_not_where_it_has_got_to():
    """The ground station sent it between setpoints: it takes effect where the next one will, at the
    window the vehicle may run to, whatever instant of its pipelined windows it arrived at."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=2)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    runner = Runner(batch, [node], PacedClock(1.0))
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    runner.tick()  # the stream's first setpoint, at 0: held, limit 0 + (1 + 2) W
    limit_s = node.lockstep_limit_s()
    assert limit_s == pytest.approx(3 * WINDOW_S)
    transport.inbox.append((_arm(mav), ("127.0.0.1", 14550)))
    armed_at = None
    for _ in range(10):
        runner.tick()
        if node.armed and armed_at is None:
            armed_at = batch.t_s
            assert _acks(transport) == [common.MAV_CMD_COMPONENT_ARM_DISARM]  # answered when handled
        elif armed_at is None:
            assert _acks(transport) == []
    assert armed_at == pytest.approx(limit_s)  # handled when a step reached the limit, not at 0.01


def test_a_command_reaching_a_vehicle_waiting_at_its_limit_is_handled_at_once():
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=1)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    VehicleBatch(load_airframe("os4"), 1, rng=np.random.default_rng(1)).step(5)  # compiled before the clock runs
    runner = Runner(batch, [node], PacedClock(50.0), lockstep_release_wall_s=30.0)
    runner.run(until_sim_s=0.5, max_wall_s=0.2)  # ends by max_wall_s, held at its limit
    assert batch.t_s == pytest.approx(2 * WINDOW_S) and not node.armed
    transport.inbox.append((_arm(mav), ("127.0.0.1", 14550)))
    stats = runner.run(until_sim_s=0.5, max_wall_s=0.2)
    assert node.armed and _acks(transport) == [common.MAV_CMD_COMPONENT_ARM_DISARM]
    assert stats.lockstep_releases == 0  # it did not wait for a release to act on it


def test_a_command_to_a_vehicle_not_held_is_handled_on_arrival():
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=2)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    runner = Runner(batch, [node], PacedClock(1.0))
    runner.tick()
    transport.inbox.append((_arm(mav), ("127.0.0.1", 14550)))
    runner.tick()  # nothing streamed: lockstep does not hold it
    assert node.armed and node.lockstep_limit_s() == math.inf


@pytest.mark.parametrize("start_ms", [50, 70])
def test_a_25_hz_stream_keeps_its_phase_to_the_first_window_whichever_window_that_is(start_ms):
    """The stream's first window depends on when the ground station began streaming (wall time): a
    25 Hz stream goes out every other window counted from that one, so the telemetry samples the
    flight at the same instants of the stream in every run."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=1)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    transport.inbox.append((_only_attitude(mav, 40_000), ("127.0.0.1", 14550)))
    runner = Runner(batch, [node], PacedClock(1.0))
    while batch.t_s < start_ms / 1000 - 1e-9:
        runner.tick()
    t0_ms = start_ms // 20 * 20  # 40 or 60: an even or an odd window of the absolute grid
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    transport.outbox.clear()
    for sent in range(1, 9):
        while batch.t_s < (t0_ms + 20 * sent + 4) / 1000 - 1e-9:
            runner.tick()
        transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    attitude = _stamps(transport, "ATTITUDE")
    assert len(attitude) >= 3 and all((t - t0_ms) % 40 == 0 for t in attitude), (t0_ms, attitude)


def test_a_command_is_handled_where_the_vehicle_stops_when_the_window_is_not_whole_ticks():
    """30 Hz setpoints: 33.3 ms windows on 10 ms ticks. The vehicle stops at the last tick before
    its limit (60 ms for 66.7 ms), and a command reaching it there is handled at once."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport, window_s=1.0 / 30.0, pipeline=1)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    VehicleBatch(load_airframe("os4"), 1, rng=np.random.default_rng(1)).step(5)  # compiled before the clock runs
    runner = Runner(batch, [node], PacedClock(50.0), lockstep_release_wall_s=30.0)
    runner.run(until_sim_s=0.5, max_wall_s=0.2)
    assert batch.t_s == pytest.approx(0.06) and node.lockstep_limit_s() == pytest.approx(2.0 / 30.0)
    transport.inbox.append((_arm(mav), ("127.0.0.1", 14550)))
    stats = runner.run(until_sim_s=0.5, max_wall_s=0.2)
    assert node.armed and _acks(transport) == [common.MAV_CMD_COMPONENT_ARM_DISARM]
    assert stats.lockstep_releases == 0


def test_a_setpoint_realigned_before_a_command_that_arrived_earlier_does_not_overtake_it():
    """A burst at the stream's start: the command, then a setpoint sent after it, which the
    realignment puts at an earlier window than the command's limit: the command goes with it."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=2)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    runner = Runner(batch, [node], PacedClock(1.0))
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    runner.tick()  # the first setpoint at 0: limit 3 W
    order = []
    node._handlers = dict(node._handlers)
    for name in ("COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"):
        inner = node._handlers[name]
        node._handlers[name] = lambda msg, ls, peer, inner=inner, name=name: (
            order.append((name, batch.t_s)),
            inner(msg, ls, peer),
        )
    burst = _arm(mav) + _setpoint(mav, z_ned_m=-2.0)  # both inside window 0: the setpoint answers it
    transport.inbox.append((burst, ("127.0.0.1", 14550)))
    for _ in range(8):
        runner.tick()
    names = [name for name, _ in order]
    assert names.index("COMMAND_LONG") < names.index("SET_POSITION_TARGET_LOCAL_NED"), order
    assert node.armed


def test_a_stream_set_while_held_goes_out_on_the_streams_windows():
    """SET_MESSAGE_INTERVAL in the middle of a stream that began in an odd window (60 ms): the new
    25 Hz stream joins the others on t0 + 40 k ms, not the boot clock's multiples of 40 ms."""
    transport = MemoryTransport()
    batch, (node,) = _node(transport, pipeline=1)
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    transport.inbox.append((_only_attitude(mav, -1), ("127.0.0.1", 14550)))  # every time-stamped stream off
    runner = Runner(batch, [node], PacedClock(1.0))
    while batch.t_s < 0.07 - 1e-9:
        runner.tick()
    t0_ms = 60
    transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    runner.tick()
    on = common.MAVLink_command_long_message(1, 1, 511, 0, 30, 40_000, 0, 0, 0, 0, 0)  # ATTITUDE 25 Hz
    transport.inbox.append((bytes(on.pack(mav)) + _setpoint(mav), ("127.0.0.1", 14550)))
    transport.outbox.clear()
    for sent in range(2, 10):
        while batch.t_s < (t0_ms + 20 * sent + 4) / 1000 - 1e-9:
            runner.tick()
        transport.inbox.append((_setpoint(mav), ("127.0.0.1", 14550)))
    attitude = _stamps(transport, "ATTITUDE")
    assert len(attitude) >= 3 and all((t - t0_ms) % 40 == 0 for t in attitude), attitude


def test_a_command_to_one_vehicle_of_a_batch_held_by_another_is_answered_after_the_release():
    """In a ``--count`` batch, vehicle 1 gets its setpoints and vehicle 2's stream has stopped: the
    batch stands at vehicle 2's limit. A command to vehicle 1 waits for vehicle 1's own limit, which
    the batch reaches only once the wait for vehicle 2 gives up (``lockstep_release_wall_s``): it is
    answered then, once, and not lost (a ground station resends after 0.2 s, and
    both copies are handled; harmless for arming and mode changes)."""
    transport = MemoryTransport()
    batch, nodes = _node(transport, n=2, pipeline=1)
    other = nodes[1].sessions[0].transport
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    transport.inbox.append((_setpoint(mav, 1), ("127.0.0.1", 14550)))
    other.inbox.append((_setpoint(mav, 2), ("127.0.0.1", 14550)))
    VehicleBatch(load_airframe("os4"), 1, rng=np.random.default_rng(1)).step(5)  # compiled before the clock runs
    runner = Runner(batch, nodes, PacedClock(50.0), lockstep_release_wall_s=0.3)
    runner.run(until_sim_s=1.0, max_wall_s=0.1)  # both held at 0 + (1 + 1) W
    assert batch.t_s == pytest.approx(2 * WINDOW_S)
    for _ in range(5):  # vehicle 1's stream goes on; its limit rises above the batch's
        transport.inbox.append((_setpoint(mav, 1), ("127.0.0.1", 14550)))
    transport.inbox.append((_arm(mav), ("127.0.0.1", 14550)))
    started = time.monotonic()
    stats = runner.run(until_sim_s=1.0, max_wall_s=0.2)  # shorter than the release wait: still held
    assert not nodes[0].armed and _acks(transport) == [] and stats.lockstep_releases == 0
    assert batch.t_s == pytest.approx(2 * WINDOW_S)
    stats = runner.run(until_sim_s=1.0, max_wall_s=5.0)
    assert stats.lockstep_releases >= 1 and time.monotonic() - started < 5.0
    assert nodes[0].armed and _acks(transport) == [common.MAV_CMD_COMPONENT_ARM_DISARM]
    assert not nodes[1].armed
