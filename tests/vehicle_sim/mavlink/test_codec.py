"""Codec, signing, parameters and stream schedule: units without sockets or physics."""

from __future__ import annotations

import os
import struct
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common

from clikit.errors import UserError
from mavwire.keys import load_key_file, parse_key
from vehicle_sim.mavlink import protocol
from vehicle_sim.mavlink.codec import Codec, Dialect, MessageSpec, signing_timestamp_now
from vehicle_sim.mavlink.params import ParamDef, ParamEncoding, ParamKind, ParamSetError, ParamStore
from vehicle_sim.mavlink.streams import StreamSchedule
from vehicle_sim.mavlink.transport import LinkScheme, parse_link_url

KEY = bytes(range(32))


def gcs(key: bytes | None = None, timestamp: int | None = None):
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 3
        mav.signing.timestamp = signing_timestamp_now(time.time()) if timestamp is None else timestamp
    return mav


def pack(mav, msg) -> bytes:
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return data


def arm_msg():
    return common.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def test_message_ids_match_pymavlink():
    for name, msg_id in protocol.MESSAGE_IDS.items():  # common's, or ArduPilot's dialect's (its superset)
        assert getattr(apm, "MAVLINK_MSG_ID_" + name) == msg_id
        assert getattr(common, "MAVLINK_MSG_ID_" + name, msg_id) == msg_id


def test_round_trip_and_strings():
    vehicle = Codec(Dialect.COMMON, sysid=1, compid=1)
    data = vehicle.encode(MessageSpec("STATUSTEXT", {"severity": 6, "text": "hello", "id": 0, "chunk_seq": 0}))
    rx = common.MAVLink(None)
    msg = rx.parse_buffer(data)[0]
    assert msg.text == "hello" and msg.get_srcSystem() == 1 and data[0] == 0xFD  # MAVLink 2
    dec = vehicle.decoder()
    [inbound] = dec.feed(pack(gcs(), arm_msg()), framed=True)
    assert inbound.name == "COMMAND_LONG" and inbound.fields["command"] == 400 and inbound.src_system == 255
    assert not inbound.signed


def test_bad_input_is_counted_never_raised():
    vehicle = Codec(Dialect.COMMON, sysid=1, compid=1)
    dec = vehicle.decoder()
    good = pack(gcs(), arm_msg())
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = struct.pack("<I", 0xABCDE)[:3]  # msgid nobody knows
    assert dec.feed(b"\x00\x01garbage\xfe\xfd", framed=True) == []
    assert dec.feed(bytes(bad_crc), framed=True) == []
    assert dec.feed(good[:20], framed=True) == []  # truncated frame, discarded at datagram end
    assert dec.feed(bytes(unknown), framed=True) == []
    assert len(dec.feed(good, framed=True)) == 1  # the next good frame still decodes
    s = dec.stats
    assert s.bad_crc == 1 and s.truncated >= 1 and s.unknown_id == 1 and s.frames_ok == 1
    assert s.malformed >= 1


def test_stream_link_reassembles_split_frames():
    dec = Codec(Dialect.COMMON, sysid=1, compid=1).decoder()
    good = pack(gcs(), arm_msg())
    assert dec.feed(good[:10], framed=False) == []
    assert len(dec.feed(good[10:] + good, framed=False)) == 2


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600))
def test_fuzz_arbitrary_bytes_never_raise(data):
    dec = Codec(Dialect.ARDUPILOTMEGA, sysid=1, compid=1).decoder()
    dec.feed(data, framed=True)
    dec.feed(data, framed=False)
    assert len(dec.feed(pack(gcs(), arm_msg()), framed=True)) == 1


def test_signing_accepts_signed_rejects_unsigned_wrong_replayed_and_stale():
    vehicle = Codec(Dialect.COMMON, sysid=1, compid=1, signing_key=KEY)
    dec = vehicle.decoder()
    g = gcs(KEY)
    signed = pack(g, arm_msg())
    [m] = dec.feed(signed, framed=True)
    assert m.signed
    assert dec.feed(signed, framed=True) == []  # replay: timestamp not newer
    assert dec.feed(pack(gcs(), arm_msg()), framed=True) == []  # unsigned
    forged = gcs(bytes(32), timestamp=g.signing.timestamp + 10**9)  # wrong key, same stream, far future
    forged.signing.link_id = g.signing.link_id
    assert dec.feed(pack(forged, arm_msg()), framed=True) == []
    stale = gcs(KEY, timestamp=signing_timestamp_now(time.time() - 120.0))
    stale.signing.link_id = 9  # a new stream two minutes in the past
    assert dec.feed(pack(stale, arm_msg()), framed=True) == []
    assert len(dec.feed(pack(g, arm_msg()), framed=True)) == 1
    assert dec.stats.signature_rejected == 4
    radio = common.MAVLink_radio_status_message(0, 0, 0, 0, 0, 0, 0)
    assert len(dec.feed(pack(gcs(), radio), framed=True)) == 1  # RADIO_STATUS may come unsigned
    # Outgoing frames are signed with the key.
    out = vehicle.encode(
        MessageSpec(
            "HEARTBEAT",
            {"type": 2, "autopilot": 12, "base_mode": 1, "custom_mode": 0, "system_status": 3, "mavlink_version": 3},
        )
    )
    rx = common.MAVLink(None)
    rx.signing.secret_key = KEY
    assert rx.parse_buffer(out)[0]._signed


def test_key_files(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    os.chmod(raw, 0o600)
    assert load_key_file(raw) == KEY
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex() + "\n")
    os.chmod(hexf, 0o400)
    assert load_key_file(hexf) == KEY
    for loose in (0o640, 0o604, 0o644, 0o620):  # group or world may read or write: refused
        os.chmod(hexf, loose)
        with pytest.raises(UserError, match="group or other users"):
            load_key_file(hexf)
    with pytest.raises(UserError, match="32 raw bytes or 64 hex"):
        parse_key(b"short")
    with pytest.raises(UserError, match="No such file"):
        load_key_file(tmp_path / "missing.key")


def test_param_store_types_ranges_and_encodings():
    seen = []
    defs = [
        ParamDef("A_INT", ParamKind.INT32, 3, 0, 10),
        ParamDef("B_REAL", ParamKind.REAL32, 1.5, 0.0, 2.0, on_set=seen.append),
    ]
    px4 = ParamStore(defs, ParamEncoding.BYTEWISE)
    apm = ParamStore(defs, ParamEncoding.C_CAST)
    value, ptype = px4.wire_value("A_INT")
    assert ptype == 6 and struct.pack("<f", value) == struct.pack("<i", 3)
    assert apm.wire_value("A_INT") == (3.0, 6)
    assert px4.set("A_INT", px4.from_wire("A_INT", value, 6)) == 3
    assert apm.set("A_INT", 7.4) == 7
    with pytest.raises(ParamSetError):
        apm.set("A_INT", 11)
    with pytest.raises(ParamSetError):
        apm.set("B_REAL", float("nan"))
    apm.set("B_REAL", 0.25)
    assert seen == [0.25] and apm.get("B_REAL") == 0.25
    with pytest.raises(ValueError):
        ParamDef("THIS_NAME_IS_TOO_LONG", ParamKind.REAL32, 0.0)


def test_stream_schedule_rates_and_reset():
    s = StreamSchedule({"A": 10.0, "B": 0.0})
    t, count = 0.0, 0
    for k in range(1000):  # 10 s at 100 Hz ticks
        t = k * 0.01
        count += s.due(t).count("A")
    assert count == pytest.approx(100, abs=1)
    s.set_interval("B", 0.5, t)
    s.set_interval("A", None, t)
    due = [n for k in range(1, 101) for n in s.due(t + k * 0.01)]
    assert due.count("B") == 3 and "A" not in due  # at once, then every 0.5 s
    s.reset_default("A", t)
    assert s.interval_s("A") == pytest.approx(0.1)


def test_link_urls():
    assert parse_link_url("udpin:0.0.0.0:14540").scheme is LinkScheme.UDP_IN
    u = parse_link_url("udpout://127.0.0.1:14550")
    assert (u.scheme, u.host, u.port) == (LinkScheme.UDP_OUT, "127.0.0.1", 14550)
    assert parse_link_url("tcpin:[::1]:5760").host == "::1"
    for bad in ("nonsense", "udp:127.0.0.1", "udpout:127.0.0.1:99999", "/dev/ttyACM0:57600", "bogus:1:2"):
        with pytest.raises(UserError):
            parse_link_url(bad)
