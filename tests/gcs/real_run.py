"""The shared real flight of the e2e suite: one ``gcs run thesis_3quad --live`` with real ``vehicle-sim``
processes, flown once per test session (the ``real_run`` fixture of tests/conftest.py) and checked by
tests/gcs/recording/test_real_run.py (recording, live view, exports), tests/gcs/test_flight_e2e.py
(convergence to the circle) and tests/test_thesis_reduced.py (the calm IB scenario's tracking). One
flight asserted on several ways instead of several flights.

The mission is the shipped one with a 2 cm convergence tolerance (:func:`mission_copy`), so the errors at
the end of the hold are comfortably below the 5 cm acceptance bound; the thesis scenario's options are
given explicitly (IB controller, calm, seed 1) at the thesis test's speed-up 3.
"""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from tests.gcs.recording.wsclient import WsClient

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
GCS = [sys.executable, "-m", "gcs"]
REAL_RUN_SPEEDUP = "3"
REAL_RUN_SCENARIO = ("--controller", "ib", "--wind", "none", "--seed", "1")


def mission_copy(
    tmp_path: Path, name: str, tolerance_m: float = 0.02, origin: tuple[float, float] | None = None
) -> Path:
    """The shipped mission with a convergence tolerance tighter than the acceptance bound, and
    (``origin``: latitude and longitude, degrees) its world origin moved elsewhere on Earth.

    The mission's own tolerance decides when the hold starts; asking for 2 cm makes the
    errors at the end of the hold comfortably below the 5 cm acceptance bound.
    """
    text = (MISSIONS / name).read_text()
    assert "\n[formation]\n" in text
    text = text.replace(
        "\n[formation]\n",
        f"\n[formation]\nradius_tolerance_m = {tolerance_m}\nspacing_tolerance_m = {tolerance_m}\n",
        1,
    )
    if origin is not None:
        lat_deg, lon_deg = origin
        text, n_lat = re.subn(r"(?m)^lat_deg = [-0-9.]+$", f"lat_deg = {lat_deg}", text, count=1)
        text, n_lon = re.subn(r"(?m)^lon_deg = [-0-9.]+$", f"lon_deg = {lon_deg}", text, count=1)
        assert n_lat == n_lon == 1, "the mission's [origin] gives lat_deg and lon_deg"
    path = tmp_path / name
    path.write_text(text)
    return path


SYSIDS = (1, 2, 3)
LIVE_TOPICS = ("/scene",) + tuple(f"/vehicle{i}/pose" for i in SYSIDS)
LIVE_WANTED = 3  # messages per live topic
RUN_TIMEOUT_S = 300.0


@dataclass
class LiveCapture:
    advertised: dict[str, dict] = field(default_factory=dict)
    messages: dict[str, list[tuple[float, int, dict]]] = field(default_factory=lambda: defaultdict(list))
    """topic -> [(wall time received, log_time_ns, JSON)]"""
    error: str | None = None
    resubscribed: int = 0
    """Subscriptions refused with "Unknown channel ID" and sent again (foxglove-sdk 0.30 advertises a
    channel a moment before it accepts subscriptions to it)."""


def watch_live(port: int, capture: LiveCapture, stop: threading.Event) -> None:
    """Subscribe to LIVE_TOPICS as they are advertised; collect LIVE_WANTED messages of each."""
    try:
        client = WsClient("127.0.0.1", port)
    except OSError as exc:
        capture.error = f"connect: {exc}"
        return
    try:
        client.sock.settimeout(0.5)
        sub_topic: dict[int, str] = {}
        sub_of_channel: dict[int, int] = {}
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not stop.is_set() and time.monotonic() < deadline:
            if all(len(capture.messages[t]) >= LIVE_WANTED for t in LIVE_TOPICS):
                return
            try:
                op, payload = client.recv()
            except TimeoutError:
                continue
            except (ConnectionError, OSError):
                return
            if op == 0x1:
                msg = json.loads(payload)
                unknown = re.fullmatch(r"Unknown channel ID: (\d+)", str(msg.get("message", "")))
                if (
                    msg.get("op") == "status"
                    and unknown
                    and int(unknown.group(1)) in sub_of_channel
                    and capture.resubscribed < 20
                ):
                    channel_id = int(unknown.group(1))
                    capture.resubscribed += 1
                    time.sleep(0.05)
                    client.send_json(
                        {
                            "op": "subscribe",
                            "subscriptions": [{"id": sub_of_channel[channel_id], "channelId": channel_id}],
                        }
                    )
                elif msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        capture.advertised[ch["topic"]] = ch
                        if ch["topic"] in LIVE_TOPICS:
                            sub_id = len(sub_topic) + 1
                            sub_topic[sub_id] = ch["topic"]
                            sub_of_channel[ch["id"]] = sub_id
                            subs.append({"id": sub_id, "channelId": ch["id"]})
                    if subs:
                        client.send_json({"op": "subscribe", "subscriptions": subs})
            elif op == 0x2 and payload[:1] == b"\x01":  # messageData
                sub_id, log_time = struct.unpack_from("<IQ", payload, 1)
                topic = sub_topic.get(sub_id)
                if topic is not None and len(capture.messages[topic]) < LIVE_WANTED:
                    capture.messages[topic].append((time.monotonic(), log_time, json.loads(payload[13:])))
    finally:
        client.close()


@dataclass
class RealRun:
    out: Path
    returncode: int
    output: str
    report: dict
    live: LiveCapture
    ended_wall_s: float
    channels: dict  # id -> mcap Channel
    schemas: dict  # id -> mcap Schema
    records: list  # (channel_id, log_time_ns, data bytes) in file order, read with CRC validation

    @property
    def log(self) -> Path:
        return self.out / "flight.mcap"

    def topic_counts(self) -> Counter:
        return Counter(self.channels[cid].topic for cid, _, _ in self.records)


def stop_live_run(processes, stop: threading.Event, watcher: threading.Thread | None) -> None:
    """End a live-view run: stop the watcher, kill whatever process still runs, join the watcher."""
    stop.set()
    for p in processes:
        if p.poll() is None:
            p.kill()
            p.wait()
    if watcher is not None:
        watcher.join(10.0)


def fly_real_run(base: Path) -> RealRun:
    """Fly the shared run in ``base`` (the mission copy and ``base/out``) and read its log back."""
    from mcap.reader import make_reader

    mission = mission_copy(base, "thesis_3quad.toml")
    out = base / "out"
    proc = subprocess.Popen(
        GCS
        + [
            "run",
            str(mission),
            "--out",
            str(out),
            "--speedup",
            REAL_RUN_SPEEDUP,
            *REAL_RUN_SCENARIO,
            "--base-port",
            "0",
            "--live",
            "--live-port",
            "0",
            "-q",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    capture, stop = LiveCapture(), threading.Event()
    watcher = None
    try:
        reader_done = threading.Event()
        port_found: list[int] = []
        port_event = threading.Event()

        def read_output():
            for line in proc.stdout:  # ends when the process closes its output
                lines.append(line)
                m = re.search(r"live view: ws://127\.0\.0\.1:(\d+)", line)
                if m and not port_found:
                    port_found.append(int(m.group(1)))
                    port_event.set()
            reader_done.set()

        threading.Thread(target=read_output, daemon=True).start()
        assert port_event.wait(60.0), "no live view URL printed:\n" + "".join(lines)
        watcher = threading.Thread(target=watch_live, args=(port_found[0], capture, stop), daemon=True)
        watcher.start()
        proc.wait(RUN_TIMEOUT_S)
        ended = time.monotonic()
        reader_done.wait(10.0)
    finally:
        stop_live_run([proc], stop, watcher)
    output = "".join(lines)
    assert (out / "report.json").exists(), output
    with open(out / "flight.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        records = [(ch.id, m.log_time, m.data) for _s, ch, m in reader.iter_messages(log_time_order=False)]
    return RealRun(
        out,
        proc.returncode,
        output,
        json.loads((out / "report.json").read_text()),
        capture,
        ended,
        dict(summary.channels),
        dict(summary.schemas),
        records,
    )
