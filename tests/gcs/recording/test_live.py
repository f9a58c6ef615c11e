import json
import struct
import time

import numpy as np
import pytest

from gcs.recording.live import LiveView
from gcs.recording.recorder import FlightRecorder
from tests.gcs.recording.wsclient import WsClient


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_live_view_serves_the_recorded_foxglove_channels(tmp_path):
    live = LiveView(port=0)
    client = None
    rec = FlightRecorder(tmp_path / "live.mcap", background_flush=False, live=live)
    try:
        t0 = 1_760_000_000_000_000_000
        quat = np.array([[1.0, 0.0, 0.0, 0.0]])
        rec.record_scene(t0, [1], np.array([[1.0, 2.0, 3.0]]), quat, target_enu_m=(0, 0, 5))
        client = WsClient("127.0.0.1", live.port)
        advertised = {}
        for _ in range(50):  # serverInfo, then the advertisement of the existing channel
            op, payload = client.recv()
            if op == 0x1:
                msg = json.loads(payload)
                if msg.get("op") == "advertise":
                    advertised.update({c["topic"]: c for c in msg["channels"]})
                    if "/scene" in advertised:
                        break
        scene = advertised["/scene"]
        assert scene["schemaName"] == "foxglove.SceneUpdate" and scene["encoding"] == "json"
        assert scene["schemaEncoding"] == "jsonschema"
        client.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": scene["id"]}]})
        got = None
        deadline = time.monotonic() + 10.0
        k = 0
        while got is None and time.monotonic() < deadline:
            k += 1
            rec.record_scene(t0 + k * 10**8, [1], np.array([[1.0, 2.0, 3.0 + k]]), quat, target_enu_m=(0, 0, 5))
            client.sock.settimeout(0.2)
            for _ in range(20):
                try:
                    op, payload = client.recv()
                except (TimeoutError, OSError):
                    break
                if op == 0x2 and payload[0] == 0x01:
                    sub_id, log_time = struct.unpack_from("<IQ", payload, 1)
                    assert sub_id == 7
                    got = (log_time, json.loads(payload[13:]))
                    break
        assert got is not None, "no live message arrived"
        log_time, doc = got
        assert log_time > t0
        vehicle = next(e for e in doc["entities"] if e["id"] == "vehicle1")
        assert vehicle["cubes"][0]["pose"]["position"]["z"] == pytest.approx(3.0 + (log_time - t0) / 10**8)
    finally:
        if client is not None:
            client.close()
        rec.close()
        live.close()
