"""Link layer: URLs, per-peer codec, routing by system id, recorder counts."""

from __future__ import annotations

import asyncio
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.link import Link, LinkScheme, LinkUrl, MessageSpec
from gcs.link.codec import MavCodec, message_id


def test_url_schemes_parse_like_mavutil():
    assert LinkUrl.parse("udpin:0.0.0.0:14540") == LinkUrl(LinkScheme.UDP_IN, "0.0.0.0", 14540, "udpin:0.0.0.0:14540")
    assert LinkUrl.parse("udp:127.0.0.1:14550").scheme is LinkScheme.UDP_IN
    assert LinkUrl.parse("udpout:127.0.0.1:14541").scheme is LinkScheme.UDP_OUT
    assert LinkUrl.parse("tcp:127.0.0.1:5760").port == 5760
    serial = LinkUrl.parse("/dev/ttyACM0:57600")
    assert (serial.scheme, serial.host, serial.port) == (LinkScheme.SERIAL, "/dev/ttyACM0", 57600)
    assert LinkUrl.parse("/dev/ttyUSB0,921600").port == 921600


@pytest.mark.parametrize("bad", ["udpin:14540", "udpout:host:notaport", "udpin:h:70000", "bogus"])
def test_bad_urls_say_what_is_expected(bad):
    with pytest.raises(ValueError, match="link URL"):
        LinkUrl.parse(bad)


f32 = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, width=32)


@settings(max_examples=60, deadline=None)
@given(x=f32, y=f32, z=f32, yaw=f32, mask=st.integers(0, 0xFFFF), split=st.integers(1, 60))
def test_codec_round_trip_survives_any_packet_split(x, y, z, yaw, mask, split):
    tx, rx = MavCodec(255, 190), MavCodec(1, 1)
    spec = MessageSpec(
        "SET_POSITION_TARGET_LOCAL_NED",
        {
            "target_system": 1,
            "target_component": 1,
            "coordinate_frame": 1,
            "type_mask": mask,
            "x": x,
            "y": y,
            "z": z,
            "yaw": yaw,
        },
    )
    _, data = tx.encode(spec)
    got = list(rx.decode(data[:split])) + list(rx.decode(data[split:]))
    assert len(got) == 1
    msg = got[0].message
    assert (msg.name, msg.src_sysid, msg.src_compid) == ("SET_POSITION_TARGET_LOCAL_NED", 255, 190)
    assert (msg["x"], msg["y"], msg["z"], msg["yaw"], msg["type_mask"]) == (x, y, z, yaw, mask)
    assert msg["vx"] == 0.0  # omitted fields are zero


def test_codec_counts_garbage_and_rejects_unknown_fields():
    tx, rx = MavCodec(255, 190), MavCodec(1, 1)
    _, data = tx.encode(MessageSpec("STATUSTEXT", {"severity": 2, "text": "PreArm: Need Position Estimate"}))
    corrupted = bytearray(data)
    corrupted[12] ^= 0xFF
    assert list(rx.decode(bytes(corrupted))) == []
    assert rx.bad_packets == 1
    (ok,) = rx.decode(data)
    assert ok.message["text"] == "PreArm: Need Position Estimate"
    with pytest.raises(ValueError, match="no field"):
        tx.encode(MessageSpec("HEARTBEAT", {"altitude": 3}))
    with pytest.raises(ValueError, match="unknown MAVLink message"):
        message_id("NOT_A_MESSAGE")


def test_sequence_numbers_are_per_peer():
    a, b = MavCodec(255, 190), MavCodec(255, 190)
    seqs_a = [a.encode(MessageSpec("HEARTBEAT"))[1][4] for _ in range(3)]
    seq_b = b.encode(MessageSpec("HEARTBEAT"))[1][4]
    assert seqs_a == [0, 1, 2]
    assert seq_b == 0


class CountingRecorder:
    def __init__(self) -> None:
        self.rows = []

    def record_mavlink(self, direction, vehicle_sysid, msg, log_time_ns):
        self.rows.append((direction.value, vehicle_sysid, msg.get_type(), log_time_ns))

    def record_mavlink_many(self, direction, items, log_time_ns):
        for vehicle_sysid, msg in items:
            self.record_mavlink(direction, vehicle_sysid, msg, log_time_ns)


async def _wait(predicate, timeout_s=2.0):
    for _ in range(int(timeout_s / 0.01)):
        if predicate():
            return True
        await asyncio.sleep(0.01)
    return predicate()


def test_shared_link_routes_each_sysid_to_its_own_peer_and_records_every_message():
    async def scenario():
        recorder = CountingRecorder()
        gcs = Link("udpin:127.0.0.1:0", recorder=recorder)
        await gcs.open()
        port = gcs.local_port
        vehicles = [Link(f"udpout:127.0.0.1:{port}", own_sysid=s, own_compid=1) for s in (3, 7)]
        got = {3: [], 7: []}
        try:
            for v in vehicles:
                await v.open()
                v.subscribe(lambda m, v=v: got[v.own_sysid].append(m))
                v.send(MessageSpec("HEARTBEAT", {"type": 2, "autopilot": 12, "mavlink_version": 3}), 255)
            assert await _wait(lambda: gcs.known_sysids == {3, 7})
            for _ in range(4):
                gcs.send(MessageSpec("COMMAND_LONG", {"target_system": 7, "command": 400}), 7)
            gcs.send(MessageSpec("COMMAND_LONG", {"target_system": 3, "command": 176}), 3)
            assert await _wait(lambda: len(got[7]) == 4 and len(got[3]) == 1)
            await asyncio.sleep(0.05)
            return recorder, gcs, got
        finally:
            for v in vehicles:
                await v.close()
            await gcs.close()

    recorder, gcs, got = asyncio.run(scenario())
    assert [m["target_system"] for m in got[7]] == [7] * 4
    assert got[3][0]["command"] == 176
    assert gcs.rx_count == {3: 1, 7: 1}
    assert gcs.tx_count == {7: 4, 3: 1}
    rx_rows = [r for r in recorder.rows if r[0] == "rx"]
    tx_rows = [r for r in recorder.rows if r[0] == "tx"]
    assert sorted(r[1] for r in rx_rows) == [3, 7]
    assert sorted(r[1] for r in tx_rows) == [3, 7, 7, 7, 7]
    assert all(r[3] > 0 for r in recorder.rows)


def test_send_without_any_peer_is_counted_not_raised():
    async def scenario():
        gcs = Link("udpin:127.0.0.1:0")
        async with gcs:
            return gcs.send(MessageSpec("HEARTBEAT"), 1), gcs.unroutable

    sent, unroutable = asyncio.run(scenario())
    assert sent is False and unroutable == 1
    assert math.isfinite(float(unroutable))


def test_signing_keys_load_from_raw_or_hex_files_and_sign_every_packet(tmp_path):
    import os

    from clikit.errors import UserError
    from mavwire.keys import load_key_file

    secret = bytes(range(32))
    raw, hexed, loose, short = (tmp_path / n for n in ("raw", "hex", "loose", "short"))
    raw.write_bytes(secret)
    hexed.write_text(secret.hex() + "\n")
    loose.write_bytes(secret)
    short.write_text("abcd")
    for p in (raw, hexed, short):
        os.chmod(p, 0o600)
    os.chmod(loose, 0o644)
    assert load_key_file(raw) == secret == load_key_file(hexed)
    with pytest.raises(UserError, match="other users"):
        load_key_file(loose)
    with pytest.raises(UserError, match="32 raw bytes or 64 hex"):
        load_key_file(short)
    _, packet = MavCodec(255, 190, signing_key=secret).encode(MessageSpec("HEARTBEAT"))
    assert packet[2] & 0x01  # MAVLINK_IFLAG_SIGNED
    assert len(packet) == 10 + packet[1] + 2 + 13  # header, (truncated) payload, CRC, 13-byte signature


@pytest.mark.parametrize("scheme", ["udpin", "tcpin"])
def test_a_taken_port_is_an_error_naming_it_never_a_shared_port(scheme):
    from gcs.link.transport import open_error_text

    async def scenario():
        first = Link(f"{scheme}:127.0.0.1:0")
        await first.open()
        try:
            port = first.local_port if scheme == "udpin" else first._transport._server.sockets[0].getsockname()[1]
            second = Link(f"{scheme}:127.0.0.1:{port}")
            with pytest.raises(OSError) as exc:
                await second.open()
            await second.close()
            return port, open_error_text(second.url, exc.value)
        finally:
            await first.close()

    port, text = asyncio.run(scenario())
    assert f"port {port} on 127.0.0.1 is already in use" in text and "\n" not in text


def test_gcs_fly_on_a_taken_port_exits_with_one_line_naming_it(tmp_path):
    import socket
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "gcs",
                "fly",
                str(root / "missions" / "thesis_3quad.toml"),
                "--vehicle",
                f"udpin:127.0.0.1:{port}",
            ],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"udp port {port} on 127.0.0.1 is already in use" in lines[0], proc.stderr
