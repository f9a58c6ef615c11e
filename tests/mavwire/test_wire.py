"""mavwire's fast MAVLink 2 path against pymavlink, the reference: same bytes out, same fields in."""

from __future__ import annotations

import random
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common

from mavwire import encode_v2, layouts_of, split_v2

TABLE = layouts_of(apm)


def _random_fields(layout, rng: random.Random) -> dict:
    cls = apm.mavlink_map[layout.msgid]
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    fmt = {n: c for n, c in zip(cls.ordered_fieldnames, _struct_codes(cls))}
    out = {}
    for name in layout.names:
        t = types[name]
        if t == "char":
            n = cls.array_lengths[cls.ordered_fieldnames.index(name)] or 1
            out[name] = "".join(rng.choice("abcXYZ_09") for _ in range(rng.randint(0, n)))
            continue
        length = layout.array_lengths.get(name, 0)
        draw = (
            (lambda: rng.choice([0.0, rng.uniform(-1e3, 1e3)]))
            if t in ("float", "double")
            else (lambda c=fmt[name]: rng.choice([0, rng.randint(*_int_range(c))]))
        )
        out[name] = [draw() for _ in range(length)] if length else draw()
    return out


def _struct_codes(cls) -> list[str]:
    """The struct code of each wire-order field (pymavlink's format, arrays collapsed)."""
    codes = []
    fmt = cls.unpacker.format.lstrip("<")
    i = 0
    for k in cls.array_lengths or [0] * len(cls.ordered_fieldnames):
        count = ""
        while fmt[i].isdigit():
            count += fmt[i]
            i += 1
        codes.append(fmt[i])
        i += 1
    return codes


def _int_range(code: str) -> tuple[int, int]:
    bits = struct.calcsize(code) * 8
    return (0, 2**bits - 1) if code.isupper() else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)


def _pymavlink_fields(msg) -> dict:
    out = {}
    for name in msg.get_fieldnames():
        value = getattr(msg, name)
        if isinstance(value, bytes):
            value = value.split(b"\x00", 1)[0].decode("utf-8", errors="replace")
        out[name] = value
    return out


@pytest.mark.parametrize("seed", range(3))
def test_encode_is_byte_identical_to_pymavlink_for_every_message(seed):
    rng = random.Random(seed)
    mav = apm.MAVLink(None, srcSystem=7, srcComponent=1)
    checked = 0
    for msgid, layout in sorted(TABLE.items()):
        fields = _random_fields(layout, rng)
        cls = apm.mavlink_map[msgid]
        kwargs = {k: (v.encode() if layout.name and k in layout.char_fields else v) for k, v in fields.items()}
        mav.seq = seq = rng.randint(0, 255)
        expected = bytes(cls(**kwargs).pack(mav))
        got = encode_v2(layout, fields, seq=seq, sysid=7, compid=1)
        assert got == expected, layout.name
        checked += 1
    assert checked == len(apm.mavlink_map) > 200


@pytest.mark.parametrize("seed", range(3))
def test_split_decodes_what_pymavlink_decodes(seed):
    rng = random.Random(100 + seed)
    sender = apm.MAVLink(None, srcSystem=42, srcComponent=1)
    for layout in TABLE.values():
        fields = _random_fields(layout, rng)
        data = encode_v2(layout, fields, seq=rng.randint(0, 255), sysid=42, compid=1)
        frames = split_v2(data, TABLE)
        parser = apm.MAVLink(None)
        reference = parser.parse_buffer(data)
        assert frames is not None and len(frames) == len(reference) == 1, layout.name
        frame, ref = frames[0], reference[0]
        assert frame.name == ref.get_type()
        assert (frame.sysid, frame.compid, frame.seq) == (ref.get_srcSystem(), ref.get_srcComponent(), ref.get_seq())
        assert frame.fields == _pymavlink_fields(ref), layout.name
        assert frame.data == data
    del sender


def test_split_takes_several_frames_and_restores_truncated_payload_and_extensions():
    hb = encode_v2(
        TABLE[0],
        {"type": 2, "autopilot": 12, "base_mode": 0, "custom_mode": 0, "system_status": 4, "mavlink_version": 3},
        seq=1,
        sysid=3,
        compid=1,
    )
    # An all-zero ATTITUDE is truncated to one payload byte on the wire.
    att = encode_v2(TABLE[30], dict.fromkeys(TABLE[30].names, 0), seq=2, sysid=3, compid=1)
    assert att[1] == 1
    # A sender that does not know SYS_STATUS's extensions sends only the base payload.
    cls = apm.mavlink_map[1]
    base = {n: 0 for n in TABLE[1].required}
    base["voltage_battery"] = 12000
    old = apm.MAVLink(None, srcSystem=3, srcComponent=1)
    full = bytes(cls(**base).pack(old))
    frames = split_v2(hb + att + full, TABLE)
    assert [f.name for f in frames] == ["HEARTBEAT", "ATTITUDE", "SYS_STATUS"]
    assert frames[1].fields["roll"] == 0.0 and frames[2].fields["voltage_battery"] == 12000
    assert all(frames[2].fields[n] == 0 for n in TABLE[1].names if n not in TABLE[1].required)


@pytest.mark.parametrize("mangle", ["crc", "truncate", "v1", "signed", "unknown_id", "garbage_tail", "empty"])
def test_split_refuses_anything_but_plain_valid_v2_frames(mangle):
    fields = dict.fromkeys(TABLE[30].names, 0.5) | {"time_boot_ms": 1234}
    data = bytearray(encode_v2(TABLE[30], fields, seq=9, sysid=3, compid=1))
    assert split_v2(bytes(data), TABLE)[0].fields == fields  # intact, it is accepted
    if mangle == "crc":
        data[-1] ^= 0x01
    elif mangle == "truncate":
        data = data[:-3]
    elif mangle == "v1":
        v1 = common.MAVLink(None, srcSystem=3, srcComponent=1)
        v1.WIRE_PROTOCOL_VERSION = "1.0"
        data = bytearray(common.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0).pack(v1, force_mavlink1=True))
    elif mangle == "signed":
        data[2] = 0x01
    elif mangle == "unknown_id":
        data[7:10] = bytes((0xFF, 0xFF, 0x00))
    elif mangle == "garbage_tail":
        data += b"\x00\x01"
    else:
        data = bytearray()
    assert split_v2(bytes(data), TABLE) == ([] if mangle == "empty" else None)


def test_encode_refuses_missing_fields_and_wrong_array_lengths():
    with pytest.raises(TypeError, match="missing"):
        encode_v2(TABLE[30], {"roll": 0.0}, seq=0, sysid=1, compid=1)
    fields = dict.fromkeys(TABLE[83].names, 0)
    fields["q"] = [1.0, 0.0, 0.0]
    with pytest.raises(TypeError, match="4 values"):
        encode_v2(TABLE[83], fields, seq=0, sysid=1, compid=1)
    fields["q"] = [1.0, 0.0, 0.0, 0.0]
    fields["type_mask"] = 300  # uint8
    with pytest.raises(struct.error):
        encode_v2(TABLE[83], fields, seq=0, sysid=1, compid=1)
