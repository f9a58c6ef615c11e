"""The recorder's compiled hot loops (gcs/recording/_framerecords.c) against their Python references:
the same objects, byte for byte, on real frames and on the edge cases (sequence numbers of one to
three digits, every base64 remainder, several vehicles in one datagram, fields orjson refuses, a
missing channel entry, sequence numbers wrapping, an unknown channel)."""

import base64
import json
import struct
from types import SimpleNamespace

import orjson
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs.link.codec import MavCodec
from gcs.recording import mcap_writer, recorder
from gcs.recording.recorder import _fields_json, _raw_template


def test_the_compiled_loops_are_the_ones_the_recorder_uses():
    """The package was built with its C extension (CI builds it): the flights run the compiled loops."""
    assert recorder.frame_datas is not recorder.frame_datas_py
    assert mcap_writer.append_messages is not mcap_writer.append_messages_py
    assert type(recorder.frame_datas).__name__ == "builtin_function_or_method"


def _frames(sysid: int, seq: int) -> list:
    """Frames of several lengths (MAVLink 2 trims trailing zero bytes) from ``sysid``, first seq ``seq``."""
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    link.seq = seq
    msgs = [
        mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3),
        mav.MAVLink_attitude_message(seq, 0.02 * seq, -0.01, 0.5, 0.0, 0.0, 0.0),
        mav.MAVLink_local_position_ned_message(seq, 1.1, 2.0, -5.0, 0.0, 0.0, 0.0),
        *(mav.MAVLink_statustext_message(6, b"a" * k, 0, 0) for k in (1, 2, 3)),  # lengths 14, 15, 16
        mav.MAVLink_system_time_message(0, 0),
    ]
    data = b"".join(bytes(m.pack(link)) for m in msgs)
    return [d.raw for d in MavCodec(255, 190).decode(data)]


def _entries(items, raw_cid: int = 1) -> dict:
    """The recorder's channel entries for ``items``' frames (decoded channel ids from 2 on)."""
    by_vehicle: dict = {}
    for sysid, frame in items:
        per = by_vehicle.setdefault(sysid, {})
        data = frame.data
        key = data[5:10]
        if key not in per:
            head, mid = _raw_template(data[5], data[6], data[7] | (data[8] << 8) | (data[9] << 16), "rx", sysid)
            name = frame.layout.name
            per[key] = (raw_cid + 1 + sum(map(len, by_vehicle.values())), head, mid, name, name == "ATTITUDE")
    return by_vehicle


def _both(items, by_vehicle, raw_cid=1):
    args = (items, by_vehicle, raw_cid, orjson.dumps, _fields_json)
    return recorder.frame_datas(*args), recorder.frame_datas_py(*args)


@pytest.mark.parametrize("seq", [0, 9, 10, 99, 100, 254])
def test_frame_records_are_the_references_byte_for_byte(seq):
    items = [(1, f) for f in _frames(1, seq)] + [(2, f) for f in _frames(2, seq)]
    assert {len(f.data) % 3 for _, f in items} == {0, 1, 2}  # every base64 remainder
    by_vehicle = _entries(items)
    for batch in (items[:7], items[7:], items):  # one vehicle's frames, then two vehicles' at once
        compiled, reference = _both(batch, by_vehicle)
        assert compiled == reference
        cids, datas, tracked, single = compiled
        assert single is (batch is not items)
        assert cids[1::2] == [1] * len(batch)
        for (sysid, frame), decoded, raw in zip(batch, datas[0::2], datas[1::2]):
            assert json.loads(decoded) == json.loads(_fields_json(frame.fields))
            record = json.loads(raw)  # the /mavlink/raw record, read back on its own
            assert base64.b64decode(record["data_base64"]) == frame.data
            assert (record["sysid"], record["seq"], record["vehicle"]) == (frame.sysid, frame.seq, sysid)
        assert tracked[1::3] == ["ATTITUDE"] * (len(tracked) // 3) and len(tracked) == 3 * (len(batch) // 7)
        assert all(
            f is frame.fields for f, (_, frame) in zip(tracked[2::3], [i for i in batch if i[1].name == "ATTITUDE"])
        )


def test_a_missing_channel_entry_returns_none_and_fields_orjson_refuses_take_the_fallback():
    items = [(3, f) for f in _frames(3, 7)]
    by_vehicle = _entries(items)
    assert _both(items, {}) == (None, None)  # no vehicle entry
    partial = {3: dict(list(by_vehicle[3].items())[:-1])}
    assert _both(items, partial) == (None, None)  # the last frame's channel is new
    odd = SimpleNamespace(data=items[0][1].data, fields={"blob": b"\x00\x01", "x": 1.5})
    compiled, reference = _both([(3, odd)], by_vehicle)
    assert compiled == reference and compiled[1][0] == _fields_json(odd.fields)


def test_appended_messages_are_the_references_byte_for_byte():
    channels = {1: b"", 2: b"", 7: b""}
    datas = [b'{"k":%d}' % k for k in range(9)] + [b"", b"x" * 300]
    ids = [1, 2, 7] * 3 + [1, 7]
    outs = []
    for fn in (mcap_writer.append_messages, mcap_writer.append_messages_py):
        parts, cids, lens = [b"head"], [5], [3]
        result = fn(parts, cids, lens, channels, ids, datas, 1_700_000_000_123_456_789, 0xFFFFFFFA)
        outs.append((b"".join(parts), cids, lens, result))
    assert outs[0] == outs[1]
    blob, cids, lens, (last_seq, n_bytes) = outs[0]
    assert last_seq == 5 and n_bytes == sum(map(len, datas))  # wrapped past 2**32 - 1
    assert cids == [5, *ids] and lens == [3, *map(len, datas)]
    op, length, cid, seq, log_time, publish_time = struct.unpack_from("<BQHIQQ", blob, 4)
    assert (op, length, cid, seq, log_time, publish_time) == (5, 22 + 7, 1, 0xFFFFFFFB, 1_700_000_000_123_456_789) + (
        1_700_000_000_123_456_789,
    )


@pytest.mark.parametrize("fn", [mcap_writer.append_messages, mcap_writer.append_messages_py])
def test_appending_to_an_unknown_channel_appends_nothing(fn):
    parts, cids, lens = [], [], []
    with pytest.raises(KeyError, match="MCAP channel 9 is not registered"):
        fn(parts, cids, lens, {1: b""}, [1, 9], [b"a", b"b"], 1, 0)
    with pytest.raises(ValueError, match="1 channel ids for 2 messages"):
        fn(parts, cids, lens, {1: b""}, [1], [b"a", b"b"], 1, 0)
    assert parts == cids == lens == []


def test_the_compiled_loops_keep_no_reference_they_do_not_return():
    """Reference counts of the inputs are where they were once the results are dropped: the C code
    neither leaks nor frees what it borrowed, on the normal path, the fallback and a missing entry."""
    import gc
    import sys

    items = [(1, f) for f in _frames(1, 42)]
    by_vehicle = _entries(items)
    odd = SimpleNamespace(data=items[0][1].data, fields={"blob": b"\x00", "x": 1.5})
    watched = [*(f.fields for _, f in items), *(f.data for _, f in items), odd.fields, *by_vehicle[1].values()]
    gc.collect()
    before = [sys.getrefcount(o) for o in watched]
    for _ in range(200):
        recorder.frame_datas(items, by_vehicle, 1, orjson.dumps, _fields_json)
        recorder.frame_datas([(1, odd)], by_vehicle, 1, orjson.dumps, _fields_json)
        recorder.frame_datas(items, {1: {}}, 1, orjson.dumps, _fields_json)
        parts, cids, lens = [], [], []
        mcap_writer.append_messages(parts, cids, lens, {1: b""}, [1, 1], [b"a", b"bc"], 5, 7)
    gc.collect()
    assert [sys.getrefcount(o) for o in watched] == before


@pytest.mark.parametrize("seed", range(5))
def test_random_frames_give_the_references_records(seed):
    """Random frame bytes, sequence numbers, field values and vehicle mixes: compiled = reference."""
    import random

    rng = random.Random(seed)
    by_vehicle: dict = {}
    items = []
    for i in range(60):
        sysid = rng.choice((1, 2, 250))
        data = bytes([0xFD, rng.randrange(256), 0, 0, rng.randrange(256), sysid, 1]) + rng.randbytes(
            rng.randrange(3, 280)
        )
        values = [rng.random(), rng.randrange(-(2**40), 2**40), "t" * rng.randrange(5), [rng.random()] * 3]
        if rng.random() < 0.2:
            values.append(rng.randbytes(3))  # orjson refuses bytes: the fallback
        fields = {f"f{k}": v for k, v in enumerate(values)}
        head, mid = _raw_template(data[5], data[6], data[7] | (data[8] << 8) | (data[9] << 16), "tx", sysid)
        by_vehicle.setdefault(sysid, {})[data[5:10]] = (100 + i, head, mid, f"M{i}", rng.random() < 0.5)
        items.append((sysid, SimpleNamespace(data=data, fields=fields)))
    for start in range(0, 60, 7):
        batch = items[start : start + rng.randrange(1, 9)]
        compiled, reference = _both(batch, by_vehicle, raw_cid=3)
        assert compiled == reference
    channels = {c: b"" for c in range(1, 40)}
    for _ in range(20):
        k = rng.randrange(0, 12)
        ids = [rng.randrange(1, 40) for _ in range(k)]
        datas = [rng.randbytes(rng.randrange(0, 500)) for _ in range(k)]
        t, seq = rng.randrange(2**63), rng.randrange(2**32)
        outs = []
        for fn in (mcap_writer.append_messages, mcap_writer.append_messages_py):
            parts, cids, lens = [], [], []
            outs.append((fn(parts, cids, lens, channels, ids, datas, t, seq), b"".join(parts), cids, lens))
        assert outs[0] == outs[1]
