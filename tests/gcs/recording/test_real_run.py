"""Recording, live view and exports on a REAL flight: one ``gcs run thesis_3quad --live`` with real
``vehicle-sim`` processes,
shared (session scope, tests/conftest.py and tests/gcs/real_run.py) by every check below, by
tests/gcs/test_flight_e2e.py's convergence test and tests/test_thesis_reduced.py's calm scenario.

While it flies, a loopback Foxglove WebSocket client (:class:`tests.gcs.recording.wsclient.WsClient`)
subscribes to ``/scene`` and the vehicles' poses. Afterwards: every JSON message validates against its
channel's schema, Foxglove channels carry the vendored official schemas, the file reads back with CRC
validation, the logged counts equal the link counters in report.json, ``gcs export-tlog`` reads back with
pymavlink in ``/mavlink/raw``'s order, ``gcs report`` reproduces report.json's RMS values, and the shipped
Foxglove layout names topics and fields this run recorded.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict

import jsonschema
import pytest

from tests.gcs.real_run import (
    GCS,
    LIVE_TOPICS,
    LIVE_WANTED,
    ROOT,
    RUN_TIMEOUT_S,
    SYSIDS,
    LiveCapture,
    stop_live_run,
    watch_live,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow, pytest.mark.timeout(RUN_TIMEOUT_S + 120)]


def test_the_run_flew_and_its_exit_status_agrees_with_the_report(real_run):
    # Convergence itself is asserted on this same flight by tests/gcs/test_flight_e2e.py; here the flight
    # only has to happen (the recording's checks do not depend on the formation's tolerance).
    report = real_run.report
    assert all(v["engaged"] for v in report["vehicles"].values()), real_run.output[-3000:]
    assert report["interrupted"] is False
    assert (real_run.returncode == 0) == (report["completed"] and report["formation"]["converged"])


def test_live_view_delivers_scene_and_poses_while_the_flight_happens(real_run):
    live = real_run.live
    assert live.error is None, live.error
    for topic in LIVE_TOPICS:
        got = live.messages[topic]
        assert len(got) == LIVE_WANTED, (topic, sorted(live.advertised), real_run.output[-2000:])
        assert all(received < real_run.ended_wall_s for received, _, _ in got)  # before gcs run exited
    assert live.advertised["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert live.advertised["/vehicle1/pose"]["schemaName"] == "foxglove.PoseInFrame"
    from gcs.recording.schemas import FoxgloveSchema, foxglove_json_schema

    scene_v = jsonschema.Draft7Validator(foxglove_json_schema(FoxgloveSchema.SCENE_UPDATE))
    pose_v = jsonschema.Draft7Validator(foxglove_json_schema(FoxgloveSchema.POSE_IN_FRAME))
    for _, log_time, doc in live.messages["/scene"]:
        scene_v.validate(doc)
        ids = {e["id"] for e in doc["entities"]}
        assert {f"vehicle{i}" for i in SYSIDS} <= ids
    for i in SYSIDS:
        for _, log_time, doc in live.messages[f"/vehicle{i}/pose"]:
            pose_v.validate(doc)
            assert doc["timestamp"]["sec"] * 10**9 + doc["timestamp"]["nsec"] == log_time
    # the live messages are the recorded ones (same topic, log time and content)
    recorded = {(real_run.channels[cid].topic, t): data for cid, t, data in real_run.records}
    for topic in LIVE_TOPICS:
        for _, log_time, doc in live.messages[topic]:
            assert json.loads(recorded[(topic, log_time)]) == doc


def test_every_json_message_validates_against_its_channel_schema(real_run):
    validators = {}
    n = Counter()
    for cid, _t, data in real_run.records:
        ch = real_run.channels[cid]
        assert ch.message_encoding == "json", ch.topic
        v = validators.get(cid)
        if v is None:
            schema = real_run.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema", ch.topic
            doc = json.loads(schema.data)
            cls = jsonschema.validators.validator_for(doc, default=jsonschema.Draft7Validator)  # Foxglove: draft-07
            cls.check_schema(doc)
            v = validators[cid] = cls(doc)
        v.validate(json.loads(data))
        n[ch.topic.split("/")[1]] += 1
    assert n["mavlink"] > 1000 and n["scene"] > 10 and n["tf"] > 10  # a real flight's worth
    assert len(validators) == len(real_run.channels)  # every channel carried messages


def test_foxglove_channels_use_the_official_schemas_and_names(real_run):
    from gcs.recording.schemas import FoxgloveSchema, foxglove_json_schema

    expected = {
        "/tf": FoxgloveSchema.FRAME_TRANSFORMS,
        "/scene": FoxgloveSchema.SCENE_UPDATE,
        "/log": FoxgloveSchema.LOG,
    }
    for i in SYSIDS:
        expected[f"/vehicle{i}/pose"] = expected[f"/vehicle{i}/reference"] = FoxgloveSchema.POSE_IN_FRAME
        expected[f"/vehicle{i}/location"] = FoxgloveSchema.LOCATION_FIX
    by_topic = {ch.topic: ch for ch in real_run.channels.values()}
    counts = real_run.topic_counts()
    for topic, fs in expected.items():
        schema = real_run.schemas[by_topic[topic].schema_id]
        assert schema.name == fs.value, topic
        assert json.loads(schema.data) == foxglove_json_schema(fs), topic
        assert counts[topic] > 0, topic
    foxglove_named = {s.name for s in real_run.schemas.values() if s.name.startswith("foxglove.")}
    assert foxglove_named <= {fs.value for fs in FoxgloveSchema}


def test_file_reads_back_with_crc_validation_and_its_chunks_carry_crcs(real_run):
    from mcap.records import Chunk, DataEnd, Footer, Message
    from mcap.stream_reader import StreamReader

    kinds = Counter()
    with open(real_run.log, "rb") as f:
        for record in StreamReader(f, skip_magic=False, emit_chunks=True, validate_crcs=True).records:
            kinds[type(record).__name__] += 1
            if isinstance(record, Chunk):
                assert record.uncompressed_crc != 0 and record.compression == "zstd"
            elif isinstance(record, DataEnd):
                assert record.data_section_crc != 0
            elif isinstance(record, Footer):
                assert record.summary_crc != 0
    assert kinds["Chunk"] > 10 and kinds["Footer"] == 1 and kinds["DataEnd"] == 1
    with open(real_run.log, "rb") as f:
        n_stream = sum(isinstance(r, Message) for r in StreamReader(f, validate_crcs=True).records)
    assert n_stream == len(real_run.records)


def test_logged_counts_equal_the_link_counters_in_the_report(real_run):
    from gcs.recording.logread import read_counters

    messages = real_run.report["messages"]
    assert messages["source"] == "link"
    counts = real_run.topic_counts()
    logged_rx = sum(n for t, n in counts.items() if re.fullmatch(r"/mavlink/\d+/rx/\w+", t))
    logged_tx = sum(n for t, n in counts.items() if re.fullmatch(r"/mavlink/\d+/tx/\w+", t))
    assert logged_rx == messages["rx"] == messages["logged_rx"] > 1000
    assert logged_tx == messages["tx"] == messages["logged_tx"] > 100
    assert counts["/mavlink/raw"] == messages["raw"] == messages["logged"] == messages["rx"] + messages["tx"]
    counters = read_counters(real_run.log)
    assert int(counters["link_rx"]) == messages["rx"] and int(counters["link_tx"]) == messages["tx"]
    md = (real_run.out / "report.md").read_text()
    assert f"received by the links: {messages['rx']}, sent: {messages['tx']}" in md
    assert f"logged: {messages['logged']}" in md


def test_exported_tlog_reads_back_with_pymavlink_in_the_raw_channel_order(real_run, tmp_path):
    import base64

    from pymavlink import mavutil

    tlog = tmp_path / "flight.tlog"
    proc = subprocess.run(
        GCS + ["export-tlog", str(real_run.log), str(tlog)], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    raw_id = next(cid for cid, ch in real_run.channels.items() if ch.topic == "/mavlink/raw")
    raw = sorted(((t, json.loads(d)) for cid, t, d in real_run.records if cid == raw_id), key=lambda x: x[0])
    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    read = []
    try:
        for _ in range(len(raw) + 10):  # bounded: at most one more than recorded would already fail
            m = conn.recv_match(blocking=False)
            if m is None:
                break
            read.append(m)
    finally:
        conn.close()
    assert f"wrote {len(raw)} frames" in proc.stdout
    assert [m.get_type() for m in read if m.get_type() == "BAD_DATA"] == []
    assert [(m.get_srcSystem(), m.get_msgId(), m.get_seq()) for m in read] == [
        (r["sysid"], r["msgid"], r["seq"]) for _, r in raw
    ]
    assert [bytes(m.get_msgbuf()) for m in read] == [base64.b64decode(r["data_base64"]) for _, r in raw]
    assert [int(round(m._timestamp * 1e6)) for m in read] == [t // 1000 for t, _ in raw]
    # and the decoded channels hold the same messages: per (sysid, direction, name) counts agree
    decoded = Counter()
    for topic, n in real_run.topic_counts().items():
        m = re.fullmatch(r"/mavlink/(\d+)/(rx|tx)/(\w+)", topic)
        if m:
            decoded[m.group(3)] += n
    assert Counter(m.get_type() for m in read) == decoded


def test_gcs_report_on_the_file_reproduces_the_reports_rms_values(real_run, tmp_path):
    proc = subprocess.run(
        GCS + ["report", str(real_run.log), "--out", str(tmp_path), "--no-figures"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    again = json.loads((tmp_path / "report.json").read_text())
    for s in map(str, SYSIDS):
        rms = real_run.report["vehicles"][s]["rms"]
        assert set(rms) == {"phi", "theta", "psi", "x", "y", "z"}
        assert all(math.isfinite(v) and v > 0.0 for v in rms.values()), rms  # a real flight: never exactly zero
        assert again["vehicles"][s]["rms"] == pytest.approx(rms, rel=1e-12, abs=0.0)
    assert again["messages"] == real_run.report["messages"]
    md = (real_run.out / "report.md").read_text()
    for s in map(str, SYSIDS):
        assert re.search(rf"^\|\s*{s}\s*\|", md, re.MULTILINE), md  # a table row per vehicle
    for png in ["trajectories_xy.png", "trajectories_3d.png"] + [
        f"vehicle{i}_{k}.png" for i in SYSIDS for k in ("attitude", "position")
    ]:
        assert (real_run.out / png).stat().st_size > 10_000, png


def test_the_shipped_layout_names_topics_and_fields_this_run_recorded(real_run):
    from gcs.recording.foxglove import FORMATION_FRAME, WORLD_FRAME

    layout = json.loads((ROOT / "foxglove" / "formation-layout.json").read_text())
    config = layout["configById"]
    counts = real_run.topic_counts()
    by_topic = defaultdict(list)
    for cid, _t, data in real_run.records:
        topic = real_run.channels[cid].topic
        if not topic.startswith("/mavlink/") and len(by_topic[topic]) < 50:
            by_topic[topic].append(json.loads(data))
    present = set(counts)
    # plots: every path naming a vehicle of this run (or the coordinator) is a recorded topic and field
    plotted = 0
    for pid, panel in config.items():
        if not pid.startswith("Plot!"):
            continue
        for path in panel["paths"]:
            topic, fld = path["value"].rsplit(".", 1)
            m = re.match(r"/vehicle(\d+)/", topic)
            if m and int(m.group(1)) not in SYSIDS:
                assert topic not in present
                continue
            assert topic in present, path["value"]
            values = [doc[fld] for doc in by_topic[topic] if doc[fld] is not None]  # null: no value (a gap)
            assert values and all(isinstance(v, (int, float)) for v in values), path["value"]
            plotted += 1
    assert plotted == 6 * len(SYSIDS) + 2
    # the 3-D panel shows /scene and follows the formation frame, which /tf publishes from the world
    three_d = config["3D!formation"]
    assert three_d["topics"]["/scene"]["visible"] is True and "/scene" in present
    assert three_d["followTf"] == FORMATION_FRAME
    children = {(tr["parent_frame_id"], tr["child_frame_id"]) for doc in by_topic["/tf"] for tr in doc["transforms"]}
    assert (WORLD_FRAME, FORMATION_FRAME) in children
    assert {(WORLD_FRAME, f"vehicle{i}") for i in SYSIDS} <= children
    scene_frames = {e["frame_id"] for doc in by_topic["/scene"] for e in doc["entities"]}
    assert scene_frames <= {WORLD_FRAME, FORMATION_FRAME} | {f"vehicle{i}" for i in SYSIDS}
    for topic, cfg in three_d["topics"].items():
        m = re.match(r"/vehicle(\d+)/", topic)
        if not m or int(m.group(1)) in SYSIDS:
            assert topic in present, topic
    # the map shows the recorded location fixes, and follows one of them
    map_panel = config["Map!map"]
    for i in SYSIDS:
        assert f"/vehicle{i}/location" in map_panel["topicColors"] and f"/vehicle{i}/location" in present
    assert map_panel["followTopic"] in present
    fix = by_topic["/vehicle1/location"][0]
    assert -90 <= fix["latitude"] <= 90 and -180 <= fix["longitude"] <= 180
    assert config["RosOut!log"]["topicToRender"] == "/log" and "/log" in present


def test_ctrl_c_lands_every_vehicle_then_leaves_a_readable_log_and_a_report_marked_not_completed(tmp_path):
    import signal

    from gcs.recording.logread import read_counters

    out = tmp_path / "out"
    proc = subprocess.Popen(
        GCS
        + [
            "run",
            str(ROOT / "missions" / "thesis_3quad.toml"),
            "--out",
            str(out),
            "--speedup",
            "4",
            "--base-port",
            "0",
            "--no-figures",
            "-q",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 180
        for line in proc.stdout:  # phase lines; bounded by the deadline and the process's end
            lines.append(line)
            if "phase: formation" in line:
                time.sleep(2.0)
                proc.send_signal(signal.SIGINT)
                break
            assert time.monotonic() < deadline, "".join(lines[-20:])
        rest, _ = proc.communicate(timeout=60)
        lines.append(rest)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    output = "".join(lines)
    assert proc.returncode == 130, output[-3000:]
    # The ground station does not exit while a vehicle it hears is airborne: it says so, lands them all.
    assert "Ctrl-C: landing vehicle(s) 1, 2, 3 before exiting" in output
    assert output.index("Ctrl-C: landing") < output.index("phase: disarm")
    report = json.loads((out / "report.json").read_text())
    assert report["completed"] is False and report["interrupted"] is True and report["stopped_by_user"] is True
    assert any("stopped by the user" in e for e in report["errors"])
    assert set(report["vehicles"]) == {"1", "2", "3"}
    assert all(
        v["engaged"] and v["landed"] and v["disarmed"] and v["ending"] == "landed_disarmed"
        for v in report["vehicles"].values()
    )
    assert report["formation"]["converged"] is False  # stopped before it could
    messages = report["messages"]
    assert messages["source"] == "link" and messages["rx"] == messages["logged_rx"] > 0
    assert messages["tx"] == messages["logged_tx"] > 0
    assert all(set(report["vehicles"][s]["rms"]) == {"phi", "theta", "psi", "x", "y", "z"} for s in "123")
    counters = read_counters(out / "flight.mcap")  # complete and indexed without `gcs recover`
    assert int(counters["link_rx"]) == messages["rx"]
    assert (out / "report.md").exists()


@pytest.mark.timeout(180)
def test_gcs_fly_live_serves_the_flight_without_a_log_file(tmp_path):
    """``gcs fly --live`` (no --log) with stand-in simulators started by hand on one shared link."""
    import os

    from gcs.mission import load_mission
    from tests.vehicle_sim.mavlink.procs import free_udp_port

    mission = load_mission(ROOT / "missions" / "thesis_3quad.toml")
    port = free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp_path))
    vehicles = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tests.gcs.fake_vehicle_sim",
                "run",
                "--sysid",
                str(v.sysid),
                "--mavlink",
                f"udpout:127.0.0.1:{port}",
                "--home",
                f"{lat:.9f},{lon:.9f},{alt:.3f}",
                "--speedup",
                "10",
            ],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        for v, (lat, lon, alt) in zip(mission.vehicles, mission.start_geodetic())
    ]
    gcs = subprocess.Popen(
        GCS
        + [
            "fly",
            str(ROOT / "missions" / "thesis_3quad.toml"),
            "--vehicle",
            f"udpin:127.0.0.1:{port}",
            "--speedup",
            "10",
            "--live",
            "--live-port",
            "0",
            "-q",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    capture, stop = LiveCapture(), threading.Event()
    watcher = None
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 60
        for line in gcs.stderr:
            lines.append(line)
            m = re.search(r"live view: ws://127\.0\.0\.1:(\d+)", line)
            if m:
                watcher = threading.Thread(target=watch_live, args=(int(m.group(1)), capture, stop), daemon=True)
                watcher.start()
                break
            assert time.monotonic() < deadline, "".join(lines)
        assert watcher is not None, "".join(lines)
        lines.extend(gcs.stderr)  # until gcs fly exits
        gcs.wait(120)
    finally:
        stop_live_run([gcs, *vehicles], stop, watcher)
    output = "".join(lines)
    assert capture.error is None, capture.error
    for topic in LIVE_TOPICS:
        assert len(capture.messages[topic]) == LIVE_WANTED, (topic, sorted(capture.advertised), output[-2000:])
    assert "formation converged" in output, output[-2000:]
    assert not list(tmp_path.glob("gcs-fly-live-*"))  # the scratch recording is removed


def test_replay_of_the_real_log_delivers_the_vehicles_frames_in_order(real_run):
    import base64
    import socket

    raw_id = next(cid for cid, ch in real_run.channels.items() if ch.topic == "/mavlink/raw")
    raw = sorted(((t, json.loads(d)) for cid, t, d in real_run.records if cid == raw_id), key=lambda x: x[0])
    expected = [base64.b64decode(r["data_base64"]) for _, r in raw if r["direction"] == "rx"]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(60.0)  # the replay process first reads the whole log (slow on a loaded machine)
    received: list[bytes] = []
    span_s = (raw[-1][0] - raw[0][0]) / 1e9
    rate = max(10.0, span_s * 5000.0 / len(expected))  # at most about 5000 frames/s: no kernel drops

    def listen():
        try:
            for _ in range(len(expected)):
                received.append(sock.recv(4096))
                sock.settimeout(5.0)
        except (TimeoutError, OSError):
            pass

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    try:
        proc = subprocess.run(
            GCS
            + ["replay", str(real_run.log), "--to", f"udpout:127.0.0.1:{sock.getsockname()[1]}", "--rate", f"{rate:g}"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=180,
        )
        listener.join(timeout=70)
    finally:
        sock.close()
    assert proc.returncode == 0, proc.stderr
    assert f"sent {len(expected)} frames" in proc.stdout
    assert len(expected) == real_run.report["messages"]["rx"]
    assert received == expected
