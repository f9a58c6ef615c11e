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


def _frames_as_inbound(data: bytes, dialect) -> list | None:
    """What the general fast path (mavwire.split_v2) makes of ``data``, as the codec's Inbound records."""
    from mavwire import layouts_of, split_v2
    from vehicle_sim.mavlink.codec import Inbound

    frames = split_v2(data, layouts_of(dialect))
    if frames is None:
        return None
    return [Inbound(f.layout.name, f.layout.msgid, f.fields, f.sysid, f.compid, False) for f in frames]


def _one_frame_samples() -> list[bytes]:
    mav = gcs()
    out = [
        pack(mav, arm_msg()),
        pack(mav, common.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)),
        pack(mav, common.MAVLink_set_position_target_local_ned_message(5, 1, 1, 1, 2048, *range(9), 0.5, 0.0)),
        pack(mav, common.MAVLink_set_position_target_local_ned_message(0, 0, 0, 0, 0, *([0.0] * 11))),  # truncated
        pack(mav, common.MAVLink_statustext_message(6, b"hi")),
        pack(mav, common.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 3.0, 9)),
    ]
    return out


@settings(max_examples=300, deadline=None)
@given(
    sample=st.integers(0, 5),
    edits=st.lists(st.tuples(st.integers(0, 80), st.integers(0, 255)), max_size=2),
    cut=st.integers(-3, 3),
    twice=st.booleans(),
)
def test_one_frame_datagrams_decode_as_split_v2_decodes_them(sample, edits, cut, twice):
    """A datagram of one frame takes the decoder's one-frame path, which gives what mavwire.split_v2
    gives; anything else (two frames, a corrupted or cut frame) is left to the general paths."""
    data = bytearray(_one_frame_samples()[sample])
    for i, b in edits:
        if i < len(data):
            data[i] = b
    if cut < 0:
        data = data[:cut]
    elif cut > 0:
        data += bytes(cut)
    data = bytes(data) * (2 if twice else 1)
    dec = Codec(Dialect.COMMON, sysid=1, compid=1).decoder()
    expected = _frames_as_inbound(data, common)
    one = dec._one_frame(data)
    if expected is not None and len(expected) == 1:
        assert one == expected[0]
    else:
        assert one is None
    got = dec.feed(data, framed=True)
    if expected is not None:
        assert got == expected
    if not edits and cut == 0:
        assert len(got) == (2 if twice else 1)  # the samples are valid: the edits are what breaks them


def test_one_frame_path_restores_truncated_and_drops_unknown_extensions():
    """Trailing zeros cut by MAVLink 2 truncation come back; payload bytes beyond the known layout (a
    newer dialect's extensions) are ignored, as split_v2 and pymavlink do."""
    from fastcrc import crc16

    from mavwire import encode_v2, layouts_of

    layout = layouts_of(common)[common.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED]
    fields = dict(time_boot_ms=7, target_system=1, target_component=0, coordinate_frame=0, type_mask=0)
    fields.update({k: 0.5 for k in ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")})
    data = encode_v2(layout, fields, seq=0, sysid=255, compid=190)
    assert len(data) == 12 + layout.size - 2  # the two zero ids last on the wire are cut
    payload = layout.pack(*(fields[n] for n in layout.wire_names)) + b"\x05\x06"  # two bytes more
    body = bytes((len(payload), 0, 0, 0, 255, 190, layout.msgid, 0, 0)) + payload
    crc = crc16.mcrf4xx(bytes((layout.crc_extra,)), crc16.mcrf4xx(body))
    longer = b"\xfd" + body + struct.pack("<H", crc)
    for frame in (data, longer):
        dec = Codec(Dialect.COMMON, sysid=1, compid=1).decoder()
        assert dec._one_frame(frame) is not None
        [msg] = dec.feed(frame, framed=True)
        assert msg.fields == fields and msg.src_system == 255 and msg.src_component == 190
        assert dec.stats.frames_ok == 1
        assert [msg] == _frames_as_inbound(frame, common)
