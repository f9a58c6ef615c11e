"""The runner's batched passes (references, fast telemetry, MAVLink frames from arrays) send what the
nodes send on their own, to the byte, over the real MAVLink stack."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega, common

from mavwire import encode_v2, layouts_of
from mavwire.framepack import MAX_FRAME_BYTES, FrameKind, kind_tables, pack_frames_kernel
from tests.benchmodules import load_bench


def _node_tick():
    return load_bench("node_tick.py")


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_batched_tick_sends_the_bytes_the_nodes_send_on_their_own(profile):
    bench = _node_tick()
    # The whole flight: on the ground disarmed, arming, the climb-out (ArduPilot: its take-off), then
    # following external setpoints.
    batched = bench.fly(6, 1.5, 50.0, 50.0, profile=profile, batched=True, hash_all=True)
    alone = bench.fly(6, 1.5, 50.0, 50.0, profile=profile, batched=False, hash_all=True)
    assert batched["flying_offboard"] == 6  # the vehicles fly on external setpoints: every path is used
    rates = batched["telemetry"]["msgs_per_sim_s"]
    assert rates["ATTITUDE"] > 6 * 50 and rates["POSITION_TARGET_LOCAL_NED"] > 6 * 50  # counted over the timed phase
    assert rates.get("HEARTBEAT", 0) > 0  # ticks with a slower stream due too (mixed datagrams)
    assert batched["telemetry"]["sha256"] == alone["telemetry"]["sha256"]


def _kind(dialect, name: str) -> tuple[FrameKind, object, list[tuple[str, int]], list[str]]:
    cls = next(c for c in dialect.mavlink_map.values() if c.msgname == name)
    layout = next(lay for lay in layouts_of(dialect).values() if lay.name == name)
    lengths = dict(zip(cls.ordered_fieldnames, cls.lengths))
    columns = [(f, e) for f in cls.fieldnames for e in range(lengths[f])]
    kind = FrameKind.of(
        name, layout.msgid, layout.crc_extra, cls.unpacker.format, tuple(cls.ordered_fieldnames), tuple(columns)
    )
    return kind, layout, columns, list(zip(cls.fieldnames, cls.fieldtypes))


@pytest.mark.parametrize("dialect", [common, ardupilotmega])
def test_frames_packed_from_arrays_are_the_encoders_frames(dialect):
    names = ["ATTITUDE", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "GPS_RAW_INT", "HOME_POSITION"]
    kinds = [_kind(dialect, name) for name in names]
    rng = np.random.default_rng(7)
    ints = {"uint8_t": (0, 256), "uint16_t": (0, 65536), "int16_t": (-32768, 32768), "int32_t": (-(2**31), 2**31)}
    ints |= {"uint32_t": (0, 2**32), "uint64_t": (0, 2**53), "int64_t": (-(2**53), 2**53)}
    frames = 300
    which = rng.integers(0, len(names), frames)
    values = np.zeros((frames, 64))
    expected = []
    for f in range(frames):
        kind, layout, columns, types = kinds[which[f]]
        lengths = {name: sum(1 for c in columns if c[0] == name) for name, _ in types}
        fields: dict = {}
        col = 0
        for name, typ in types:
            items = []
            for _ in range(lengths[name]):
                if rng.random() < 0.3:
                    v = 0  # zeros, trailing ones among them: MAVLink 2 truncation
                elif typ.startswith("float"):
                    v = float(rng.normal(scale=100.0))
                else:
                    lo, hi = ints[typ]
                    v = int(rng.integers(lo, hi))
                values[f, col] = v
                items.append(v)
                col += 1
            fields[name] = items if lengths[name] > 1 else items[0]
        expected.append(encode_v2(layout, fields, seq=f % 256, sysid=200, compid=1))
    out = np.zeros(frames * MAX_FRAME_BYTES, np.uint8)
    end = np.zeros(frames, np.int64)
    pack_frames_kernel(
        values,
        which.astype(np.int64),
        np.arange(frames, dtype=np.int64),  # sequence numbers wrap at 256
        np.full(frames, 200, np.int64),
        np.ones(frames, np.int64),
        *kind_tables([k[0] for k in kinds]),
        out,
        end,
    )
    starts = np.r_[0, end[:-1]]
    got = [out[a:b].tobytes() for a, b in zip(starts, end)]
    assert got == expected


def test_frame_kind_rejects_what_it_cannot_pack():
    cls = next(c for c in common.mavlink_map.values() if c.msgname == "STATUSTEXT")
    with pytest.raises(ValueError, match="STATUSTEXT.text"):
        FrameKind.of("STATUSTEXT", cls.id, cls.crc_extra, cls.unpacker.format, tuple(cls.ordered_fieldnames), ())
    cls = next(c for c in common.mavlink_map.values() if c.msgname == "ATTITUDE")
    with pytest.raises(ValueError, match="no such field"):
        FrameKind.of(
            "ATTITUDE", cls.id, cls.crc_extra, cls.unpacker.format, tuple(cls.ordered_fieldnames), (("nope", 0),)
        )


MAV_CMD_NAV_LAND = 21


def _take_off_hold_and_land(profile: str, batched: bool):
    """Four vehicles armed, taken off, holding, landed and disarmed through MAVLink commands: every
    datagram each sent (by sysid, in order), their heights after the climb and at the end, and their
    armed states."""
    bench = _node_tick()
    dialect = common if profile == "px4" else ardupilotmega
    gcs = bench.Gcs(dialect)
    runner = bench.build_runner(4, gcs.port, profile)
    runner.batched = batched
    try:
        for node in runner.nodes:
            gcs.addr[node.sysid] = node.sessions[0].transport.local_address
        # Each vehicle's datagrams in order (the order of datagrams across vehicles within a tick may
        # differ: a node's STATUSTEXT goes out with its state machine, its telemetry after every node's).
        sent: dict[int, list[bytes]] = {}

        def drain() -> None:
            while True:
                try:
                    data, _ = gcs.sock.recvfrom(65535)
                except BlockingIOError:
                    return
                sent.setdefault(data[5], []).append(data)  # the first frame's sysid

        per_s = int(round(1.0 / runner.tick_s))

        def run(seconds: float) -> None:
            for k in range(int(round(seconds * per_s))):
                if k % per_s == 0:
                    for sysid in gcs.addr:
                        gcs.send(sysid, common.MAVLink_heartbeat_message(bench.MAV_TYPE_GCS, 8, 0, 0, 4, 3))
                runner.tick()
                drain()

        def command(cmd: int, *params: float) -> None:
            p = list(params) + [0.0] * (7 - len(params))
            for sysid in gcs.addr:
                gcs.send(sysid, common.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))
            run(0.05)

        run(0.5)
        for name, hz in bench.TELEMETRY_RATES_HZ:  # the ground station's stream requests, fast ones at 50 Hz
            msgid = float(common.__dict__[f"MAVLINK_MSG_ID_{name}"])
            command(bench.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 1e6 / (50.0 if hz >= 10.0 else hz))
        if profile == "ardupilot":
            command(bench.MAV_CMD_DO_SET_MODE, 1.0, float(bench.ARDUPILOT_GUIDED))
        command(bench.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        command(bench.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0)
        run(8.0)  # the climb, then holding
        climbed = [-float(node.pos_ned()[2]) for node in runner.nodes]
        command(MAV_CMD_NAV_LAND)
        run(10.0)  # down, landed, disarmed
        heights = [-float(node.pos_ned()[2]) for node in runner.nodes]
        return sent, climbed, heights, [node.armed for node in runner.nodes]
    finally:
        runner.close()
        gcs.sock.close()


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_batched_behaviours_send_the_bytes_the_nodes_send_on_their_own(profile):
    batched = _take_off_hold_and_land(profile, batched=True)
    alone = _take_off_hold_and_land(profile, batched=False)
    assert batched == alone
    sent, climbed, heights, armed = batched
    assert sorted(sent) == [1, 2, 3, 4] and min(len(d) for d in sent.values()) > 500
    assert min(climbed) > 0.8  # every vehicle took off and held ...
    assert max(heights) < 0.3 and not any(armed)  # ... then landed and disarmed
