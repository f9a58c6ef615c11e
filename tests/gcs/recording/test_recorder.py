import base64
import json
import math
from collections import Counter

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs.recording import foxglove as fx
from gcs.recording.recorder import Direction, FlightRecorder, mavlink_topic
from gcs.recording.schemas import FoxgloveSchema, foxglove_json_schema
from tests.gcs.recording.synth import DURATION_S, RATE_HZ

FOXGLOVE_TOPICS = {
    "/tf": "foxglove.FrameTransforms",
    "/vehicle1/pose": "foxglove.PoseInFrame",
    "/vehicle2/reference": "foxglove.PoseInFrame",
    "/vehicle1/location": "foxglove.LocationFix",
    "/scene": "foxglove.SceneUpdate",
    "/log": "foxglove.Log",
}


def _read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        msgs = [(s, c, m) for s, c, m in reader.iter_messages(log_time_order=False)]
    return summary, msgs


def _strict(schema):
    """The schema with additionalProperties: false on every object (catches misspelt fields)."""
    if isinstance(schema, dict):
        out = {k: _strict(v) for k, v in schema.items()}
        if schema.get("type") == "object" and "properties" in schema:
            out["additionalProperties"] = False
        return out
    if isinstance(schema, list):
        return [_strict(v) for v in schema]
    return schema


def test_every_json_message_validates_against_its_channel_schema(synth_log):
    summary, msgs = _read_all(synth_log.path)
    validators = {sid: jsonschema.Draft202012Validator(json.loads(s.data)) for sid, s in summary.schemas.items()}
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
    per_topic = Counter()
    for schema, channel, message in msgs:
        assert channel.message_encoding == "json"
        doc = json.loads(message.data)  # strict JSON: no NaN literals
        validators[schema.id].validate(doc)
        per_topic[channel.topic] += 1
    n = int(DURATION_S * RATE_HZ)
    assert per_topic["/mavlink/1/rx/ATTITUDE"] == n
    assert per_topic["/mavlink/2/tx/SET_POSITION_TARGET_LOCAL_NED"] == n // 5
    assert summary.schemas[summary.channels[1].schema_id].name == "formation_sitl.MavlinkRaw"


def test_foxglove_channels_use_official_names_and_field_layouts(synth_log):
    summary, msgs = _read_all(synth_log.path)
    by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    for topic, name in FOXGLOVE_TOPICS.items():
        assert by_topic[topic].name == name
        official = foxglove_json_schema(FoxgloveSchema(name))
        assert json.loads(by_topic[topic].data) == official
    strict = {
        name: jsonschema.Draft7Validator(_strict(foxglove_json_schema(FoxgloveSchema(name))))
        for name in set(FOXGLOVE_TOPICS.values())
    }
    seen = Counter()
    for schema, channel, message in msgs:
        if schema.name.startswith("foxglove."):
            strict[schema.name].validate(json.loads(message.data))
            seen[schema.name] += 1
    assert set(seen) == set(FOXGLOVE_TOPICS.values())


def test_scene_holds_vehicles_masses_springs_target_and_circle(synth_log):
    _, msgs = _read_all(synth_log.path)
    scene = next(json.loads(m.data) for _, c, m in msgs if c.topic == "/scene")
    ids = {e["id"] for e in scene["entities"]}
    assert ids == {"vehicle1", "vehicle2", "virtual_masses", "springs", "target", "formation_circle"}
    springs = next(e for e in scene["entities"] if e["id"] == "springs")["lines"][0]
    assert springs["type"] == fx.LineType.LINE_LIST and len(springs["points"]) == 2
    circle = next(e for e in scene["entities"] if e["id"] == "formation_circle")["lines"][0]
    radii = [math.hypot(p["x"], p["y"]) for p in circle["points"]]
    assert np.allclose(radii, 5.0)


def test_counts_match_what_was_recorded(synth_log):
    summary, msgs = _read_all(synth_log.path)
    logged = Counter()
    for c in summary.channels.values():
        if c.metadata.get("direction") in ("rx", "tx") and c.topic != "/mavlink/raw":
            logged[c.metadata["direction"]] += summary.statistics.channel_message_counts.get(c.id, 0)
    assert logged["rx"] == synth_log.recorded_rx
    assert logged["tx"] == synth_log.recorded_tx
    assert summary.statistics.message_count == len(msgs)
    meta = {}
    with open(synth_log.path, "rb") as f:
        for m in make_reader(f).iter_metadata():
            meta[m.name] = m.metadata
    assert meta["formation_sitl.counters"]["recorded_rx"] == str(synth_log.recorded_rx)
    assert meta["formation_sitl.counters"]["link_tx"] == str(synth_log.recorded_tx)
    assert meta["formation_sitl.run"] == {"mission": "synthetic"}


def test_raw_channel_holds_the_exact_frames_in_order(synth_log):
    _, msgs = _read_all(synth_log.path)
    raw = [json.loads(m.data) for _, c, m in sorted(msgs, key=lambda x: x[2].sequence) if c.topic == "/mavlink/raw"]
    assert [(r["direction"], base64.b64decode(r["data_base64"])) for r in raw] == [f[:2] for f in synth_log.frames]
    first_tx = next(r for r in raw if r["direction"] == "tx")
    assert (first_tx["sysid"], first_tx["compid"], first_tx["msgid"]) == (255, 190, 84)


def test_nan_is_null_and_log_times_are_unix_ns(synth_log):
    _, msgs = _read_all(synth_log.path)
    att = [m for _, c, m in msgs if c.topic == mavlink_topic(1, Direction.RX, "ATTITUDE")]
    assert json.loads(att[0].data)["yawspeed"] is None
    assert att[0].log_time == att[0].publish_time and att[0].log_time > 1.6e18


def test_chunks_are_zstd_and_indexed(synth_log):
    with open(synth_log.path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.chunk_indexes and all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    assert all(ci.message_index_offsets for ci in summary.chunk_indexes)


def test_flush_timer_closes_chunks_with_injected_clock(tmp_path):
    now = [0.0]
    path = tmp_path / "t.mcap"
    rec = FlightRecorder(path, monotonic_s=lambda: now[0], flush_interval_s=0.5, background_flush=False)
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    size0 = path.stat().st_size
    for i in range(10):
        msg = link.decode(bytearray(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(link)))
        rec.record_mavlink(Direction.RX, 1, msg, 10**18 + i)
    assert path.stat().st_size == size0  # still in the chunk buffer
    now[0] = 0.6
    rec.record_mavlink(Direction.RX, 1, msg, 10**18 + 99)
    assert path.stat().st_size > size0 + 100  # the timer closed and wrote the chunk
    rec.close()


def test_undecodable_and_unpacked_messages_are_counted(tmp_path):
    with FlightRecorder(tmp_path / "u.mcap", background_flush=False) as rec:
        bad = mav.MAVLink_bad_data(bytearray(b"\xfd\x01\x02"), "bad")
        rec.record_mavlink(Direction.RX, 1, bad, 10**18)
        unpacked = mav.MAVLink_statustext_message(4, b"no bytes \xff", 0, 0)
        rec.record_mavlink(Direction.TX, 1, unpacked, 10**18 + 1)
        counts = rec.counts()
    assert (counts.undecoded, counts.tx, counts.raw, counts.raw_missing) == (1, 1, 1, 1)
    assert counts.logged == 2


def test_non_finite_foxglove_payload_is_refused(tmp_path):
    with FlightRecorder(tmp_path / "n.mcap", background_flush=False) as rec:
        ok = rec.record_foxglove(
            FoxgloveSchema.POSE_IN_FRAME,
            "/vehicle1/pose",
            fx.pose_in_frame(10**18, [np.nan, 0, 0], [1, 0, 0, 0]),
            10**18,
        )
        assert not ok and rec.counts().rejected == 1


def test_foxglove_helpers_for_many_vehicles_write_what_one_call_each_writes(tmp_path):
    """record_locations / record_vehicle_poses / record_references (one recorder pass for every vehicle)
    = one record_foxglove per vehicle; a vehicle with NaN in its payload is refused alone."""
    sysids = [1, 2, 3]
    pos = np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 2.0], [0.0, 0.0, 5.0]])
    quat = np.array([[1.0, 0, 0, 0], [0.0, 1.0, 0, 0], [0.7071, 0, 0, 0.7071]])
    lats, lons, alts = [40.1, 40.2, math.nan], [29.1, 29.2, 29.3], [100.0, 101.0, 102.0]
    t = 10**18
    results = {}
    for path, many in ((tmp_path / "one.mcap", False), (tmp_path / "many.mcap", True)):
        with FlightRecorder(path, background_flush=False) as rec:
            if many:
                rec.record_locations(t, sysids, lats, lons, alts)
                rec.record_vehicle_poses(t, sysids, pos, quat)
                rec.record_references(t, sysids, pos + 1.0, quat)
            else:
                for s, la, lo, al in zip(sysids, lats, lons, alts):
                    rec.record_foxglove(
                        FoxgloveSchema.LOCATION_FIX,
                        fx.vehicle_topic(s, "location"),
                        fx.location_fix(t, la, lo, al, s),
                        t,
                        {"sysid": str(s)},
                    )
                rec.record_foxglove(
                    FoxgloveSchema.FRAME_TRANSFORMS, "/tf", fx.frame_transforms(t, sysids, pos, quat), t
                )
                for leaf, p in (("pose", pos), ("reference", pos + 1.0)):
                    for i, s in enumerate(sysids):
                        rec.record_foxglove(
                            FoxgloveSchema.POSE_IN_FRAME,
                            fx.vehicle_topic(s, leaf),
                            fx.pose_in_frame(t, p[i], quat[i]),
                            t,
                            {"sysid": str(s)},
                        )
            counts = rec.counts()
        _, msgs = _read_all(path)
        results[many] = (
            sorted((c.topic, c.schema_id, tuple(sorted(c.metadata.items())), bytes(m.data)) for _, c, m in msgs),
            counts.other,
            counts.rejected,
        )
    assert results[True] == results[False]
    records, other, rejected = results[True]
    assert (other, rejected) == (2 + 1 + 3 + 3, 1)  # vehicle 3's location (NaN latitude) refused
    assert "/vehicle3/location" not in {topic for topic, *_ in records}


def test_writing_after_close_is_an_error(tmp_path):
    rec = FlightRecorder(tmp_path / "c.mcap", background_flush=False)
    rec.close()
    with pytest.raises(RuntimeError, match="closed"):
        rec.record_log(10**18, fx.LogLevel.INFO, "late")


def test_live_tracking_error_channels(synth_log):
    from tests.gcs.recording.synth import E_Z_M, LANDING_START_S, SETPOINT_START_S, T0_NS

    _, msgs = _read_all(synth_log.path)
    pos = [(m.log_time, json.loads(m.data)) for _, c, m in msgs if c.topic == "/vehicle2/tracking_error/position"]
    att = [(m.log_time, json.loads(m.data)) for _, c, m in msgs if c.topic == "/vehicle2/tracking_error/attitude"]

    def window(series):
        return [d for t, d in series if SETPOINT_START_S + 0.1 < (t - T0_NS) * 1e-9 < LANDING_START_S]

    inside = window(pos)
    assert len(inside) > 100
    assert all(abs(d["z"] - E_Z_M) < 1e-6 and abs(d["y"]) < 1e-6 for d in inside)
    assert len(window(att)) > 100 and all(abs(d["theta"]) < 1e-6 for d in window(att))
    assert max(abs(d["theta"]) for _, d in att) > 0.4  # the junk outside the window shows


def test_tf_has_the_formation_frame_at_the_centroid(synth_log):
    _, msgs = _read_all(synth_log.path)
    tf = next(json.loads(m.data) for _, c, m in msgs if c.topic == "/tf")
    frames = {t["child_frame_id"]: t["translation"] for t in tf["transforms"]}
    assert set(frames) == {"formation", "vehicle1", "vehicle2"}
    for axis in "xyz":
        assert frames["formation"][axis] == pytest.approx((frames["vehicle1"][axis] + frames["vehicle2"][axis]) / 2)


def test_data_section_and_summary_crcs(synth_log):
    import struct
    import zlib

    from mcap.records import DataEnd, Footer
    from mcap.stream_reader import StreamReader

    with open(synth_log.path, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)  # checks chunk and data-section CRCs
    data_end = next(r for r in records if isinstance(r, DataEnd))
    footer = next(r for r in records if isinstance(r, Footer))
    assert data_end.data_section_crc != 0
    blob = open(synth_log.path, "rb").read()
    footer_at = len(blob) - 8 - 29
    assert blob[footer_at] == 0x02
    assert zlib.crc32(blob[footer.summary_start : footer_at + 1 + 8 + 16]) == footer.summary_crc
    assert struct.unpack_from("<I", blob, footer_at + 25)[0] == footer.summary_crc


def test_message_indexes_are_sorted_even_for_out_of_order_log_times(tmp_path):
    with FlightRecorder(tmp_path / "o.mcap", background_flush=False) as rec:
        for t in (5, 3, 9, 1):
            rec.record_log(10**18 + t, fx.LogLevel.INFO, str(t))
    with open(tmp_path / "o.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert [json.loads(m.data)["message"] for _, _, m in reader.iter_messages()] == ["1", "3", "5", "9"]


def _datagram_frames(sysid, k):
    """One vehicle datagram (the four fast streams) as the ground station's codec splits it."""
    from gcs.link.codec import MavCodec

    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    msgs = [
        mav.MAVLink_attitude_target_message(k, 0, [math.cos(0.01 * k), math.sin(0.01 * k), 0.0, 0.0], 0, 0, 0, 0.5),
        mav.MAVLink_position_target_local_ned_message(k, 1, 0, 1.0, 2.0, -5.0 - 0.1 * k, 0, 0, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_attitude_message(k, 0.02 * k, -0.01, 0.5, 0.0, 0.0, 0.0),
        mav.MAVLink_local_position_ned_message(k, 1.1, 2.0, -5.0, 0.0, 0.0, 0.0),
    ]
    data = b"".join(bytes(m.pack(link)) for m in msgs)
    return [d.raw for d in MavCodec(255, 190).decode(data)]


def test_recording_a_datagram_at_once_writes_what_one_call_per_frame_writes(tmp_path):
    """record_mavlink_many (the receive path's batch) = record_mavlink per frame: same records, counts, errors."""
    batches = [(sysid, k, _datagram_frames(sysid, k)) for k in range(1, 40) for sysid in (1, 2)]
    assert all(len(frames) == 4 for _, _, frames in batches)
    expected_records: list = []
    expected_counts: dict = {}
    for path, many in ((tmp_path / "one.mcap", False), (tmp_path / "many.mcap", True)):
        with FlightRecorder(path, background_flush=False, chunk_size_bytes=4096) as rec:
            for sysid, k, frames in batches:
                t = 1_000_000_000 * k + sysid
                if many:
                    rec.record_mavlink_many(Direction.RX, [(sysid, f) for f in frames], t)
                else:
                    for f in frames:
                        rec.record_mavlink(Direction.RX, sysid, f, t)
            counts = rec.counts()
        _, msgs = _read_all(path)
        records = sorted((m.log_time, c.topic, bytes(m.data)) for _, c, m in msgs)
        if many:
            assert records == expected_records and counts == expected_counts
        else:
            expected_records, expected_counts = records, counts
    topics = Counter(topic for _, topic, _ in expected_records)
    assert topics["/mavlink/raw"] == 4 * len(batches)
    assert topics["/vehicle2/tracking_error/attitude"] == 39 and topics["/vehicle1/tracking_error/position"] == 39
    assert expected_counts.rx == 4 * len(batches) and expected_counts.raw == 4 * len(batches)


def test_a_batched_block_records_its_messages_at_its_end_in_one_stamp(tmp_path):
    """FlightRecorder.batched(): record_mavlink calls of the block (this thread) are written together,
    stamped with the block's time; the same records otherwise, a nested block joins, other threads not."""
    import threading

    frames = {sysid: _datagram_frames(sysid, 3) for sysid in (1, 2, 3)}
    path = tmp_path / "batched.mcap"
    with FlightRecorder(path, background_flush=False) as rec:
        with rec.batched(log_time_ns=5_000):
            for sysid in (1, 2):
                rec.record_mavlink(Direction.TX, sysid, frames[sysid][0], 7_000 + sysid)
            with rec.batched(log_time_ns=9_999):  # nested: part of the outer block
                rec.record_mavlink(Direction.TX, 3, frames[3][0], 8_000)
            worker = threading.Thread(target=rec.record_mavlink, args=(Direction.RX, 3, frames[3][1], 6_000))
            worker.start()
            worker.join()
            assert rec.counts().tx == 0 and rec.counts().rx == 1  # deferred; the other thread's went in
        counts = rec.counts()
    _, msgs = _read_all(path)
    tx = sorted((c.topic, m.log_time) for _, c, m in msgs if "/tx/" in c.topic)
    assert [topic for topic, _ in tx] == [f"/mavlink/{s}/tx/ATTITUDE_TARGET" for s in (1, 2, 3)]
    assert {t for _, t in tx} == {5_000}
    assert counts.tx == 3 and counts.rx == 1
    assert sum(1 for _, c, m in msgs if c.topic == "/mavlink/raw" and m.log_time == 5_000) == 3


def test_mcap_writer_add_messages_writes_what_add_message_writes():
    """Same messages in the same order (a chunk closes after a batch, not inside it)."""
    import io

    from gcs.recording.mcap_writer import McapWriter

    outputs = []
    for batch in (False, True):
        stream = io.BytesIO()
        w = McapWriter(stream, chunk_size=2048)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        cids = [w.register_channel(f"/t{i}", "json", sid) for i in range(3)]
        records = [(cids[k % 3], 10_000 + (k * 7) % 50, 20_000 + k, b'{"k":%d}' % k, k) for k in range(400)]
        if batch:
            for i in range(0, len(records), 9):
                w.add_messages(records[i : i + 9])
        else:
            for cid, t, pub, data, seq in records:
                w.add_message(cid, t, data, pub, seq)
        w.finish()
        stream.seek(0)
        reader = make_reader(stream, validate_crcs=True)
        outputs.append(
            (
                [
                    (c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                    for _, c, m in reader.iter_messages(log_time_order=False)
                ],
                len(reader.get_summary().chunk_indexes),
            )
        )
    assert outputs[0][0] == outputs[1][0] and len(outputs[0][0]) == 400
    assert outputs[0][1] > 5 and outputs[1][1] > 5  # several chunks either way
    with pytest.raises(KeyError):
        McapWriter(io.BytesIO()).add_messages([(99, 0, 0, b"{}", 0)])


def test_frames_are_recorded_as_the_same_messages_parsed_by_pymavlink_are(tmp_path):
    """The datagram pass over mavwire frames (templates for /mavlink/raw and the tracking errors)
    writes byte for byte what the general path writes for the same frames parsed by pymavlink:
    every record, its channel, time and sequence number, and the counts."""
    batches = [(sysid, k, _datagram_frames(sysid, k)) for k in range(1, 40) for sysid in (1, 2)]
    outputs = []
    for path, parsed in ((tmp_path / "frames.mcap", False), (tmp_path / "pymavlink.mcap", True)):
        with FlightRecorder(path, background_flush=False, chunk_size_bytes=4096) as rec:
            for sysid, k, frames in batches:
                if parsed:
                    parser = mav.MAVLink(None)
                    frames = parser.parse_buffer(b"".join(f.data for f in frames))
                    assert all(not isinstance(f, type(batches[0][2][0])) for f in frames)
                rec.record_mavlink_many(Direction.RX, [(sysid, f) for f in frames], 1_000_000_000 * k + sysid)
            counts = rec.counts()
        _, msgs = _read_all(path)
        outputs.append(([(c.topic, m.log_time, m.sequence, bytes(m.data)) for _, c, m in msgs], counts))
    assert outputs[0] == outputs[1]
    assert len(outputs[0][0]) == (2 * 4 + 2) * len(batches)  # decoded + raw per frame, two tracking errors


def test_mcap_writer_add_messages_at_writes_what_add_messages_writes():
    """Messages of one time stamp with consecutive sequence numbers (wrapping at 2**32): the same records."""
    import io

    from gcs.recording.mcap_writer import McapWriter

    outputs = []
    for flat in (False, True):
        stream = io.BytesIO()
        w = McapWriter(stream, chunk_size=2048)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        cids = [w.register_channel(f"/t{i}", "json", sid) for i in range(3)]
        seq = 0xFFFFFFF0
        for i in range(0, 400, 9):
            datas = [b'{"k":%d}' % k for k in range(i, min(i + 9, 400))]
            channels = [cids[k % 3] for k in range(i, min(i + 9, 400))]
            t = 10_000 + i
            if flat:
                seq = w.add_messages_at(t, seq, channels, datas)
            else:
                records = [(c, t, t, d, (seq + 1 + j) & 0xFFFFFFFF) for j, (c, d) in enumerate(zip(channels, datas))]
                w.add_messages(records)
                seq = records[-1][4]
        w.finish()
        stream.seek(0)
        reader = make_reader(stream, validate_crcs=True)
        outputs.append(
            [
                (c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _, c, m in reader.iter_messages(log_time_order=False)
            ]
        )
    assert outputs[0] == outputs[1] and len(outputs[0]) == 400
    assert min(m[3] for m in outputs[0]) == 0 and max(m[3] for m in outputs[0]) == 0xFFFFFFFF
