"""The runner's batched passes (references, fast telemetry, MAVLink frames from arrays) send what the
nodes send on their own, to the byte, over the real MAVLink stack."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega, common

from mavwire import encode_v2, layouts_of
from mavwire.framepack import MAX_FRAME_BYTES, FrameKind, kind_tables, pack_frames_kernel

ROOT = Path(__file__).resolve().parents[2]


def _node_tick():
    spec = importlib.util.spec_from_file_location("node_tick_bench", ROOT / "bench" / "node_tick.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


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
