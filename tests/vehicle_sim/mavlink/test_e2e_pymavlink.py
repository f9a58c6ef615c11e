"""End-to-end: real ``vehicle-sim run`` processes on loopback UDP, driven with pymavlink."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from tests.vehicle_sim.mavlink.procs import POS_ONLY, REPO, Gcs, vehicle, vehicle_cmd
from vehicle_sim.mavlink.codec import signing_timestamp_now

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]
NAN = float("nan")


def test_px4_process_rates_flight_and_clean_shutdown():
    gcs = Gcs()
    try:
        with vehicle("--mavlink", gcs.url(), "--speedup", "5", "--estimator-delay", "1") as proc:
            hb = gcs.wait("HEARTBEAT", 20)
            assert hb is not None and hb.autopilot == 12 and hb.get_srcSystem() == 1
            ack = gcs.command(1, 511, 32, 100_000)  # LOCAL_POSITION_NED at 10 Hz
            assert ack is not None and ack.result == 0
            stamps = []
            deadline = time.monotonic() + 10
            while len(stamps) < 60 and time.monotonic() < deadline:
                m = gcs.wait("LOCAL_POSITION_NED", 2)
                if m is not None:
                    stamps.append(m.time_boot_ms)
            stamps = stamps[5:]  # skip messages queued before the change
            rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)
            assert rate == pytest.approx(10.0, rel=0.1)
            assert gcs.command_until_accepted(1, 400, 1)
            assert gcs.command(1, 22, 0, 0, 0, NAN, NAN, NAN, NAN).result == 0
            up = gcs.wait("LOCAL_POSITION_NED", 20, cond=lambda m: m.z < -2.3)
            assert up is not None
            assert gcs.command(1, 21).result == 0
            assert gcs.wait("HEARTBEAT", 30, cond=lambda m: not m.base_mode & 128) is not None
            proc.terminate()
            assert proc.wait(10) == 0
    finally:
        gcs.close()


def test_three_vehicles_side_by_side():
    gcss = [Gcs() for _ in range(3)]
    try:
        with (
            vehicle("--sysid", "1", "--mavlink", gcss[0].url(), "--speedup", "4", "--estimator-delay", "0"),
            vehicle("--sysid", "2", "--mavlink", gcss[1].url(), "--speedup", "4", "--estimator-delay", "0"),
            vehicle("--sysid", "3", "--mavlink", gcss[2].url(), "--speedup", "4", "--estimator-delay", "0"),
        ):
            for i, g in enumerate(gcss, start=1):
                hb = g.wait("HEARTBEAT", 20)
                assert hb is not None and hb.get_srcSystem() == i
            for i, g in enumerate(gcss, start=1):
                assert g.command_until_accepted(i, 400, 1)
                alt = 488.0 + 1.0 + i  # AMSL take-off altitude: 2, 3, 4 m above home
                assert g.command(i, 22, 0, 0, 0, NAN, NAN, NAN, alt).result == 0
            for i, g in enumerate(gcss, start=1):
                m = g.wait("LOCAL_POSITION_NED", 30, cond=lambda m, i=i: abs(m.z + 1.0 + i) < 0.1)
                assert m is not None, f"vehicle {i} did not reach {1 + i} m"
                sys_ids = {g.wait("HEARTBEAT", 3).get_srcSystem() for _ in range(2)}
                assert sys_ids == {i}
    finally:
        for g in gcss:
            g.close()


def test_signing_over_the_wire(tmp_path):
    key = os.urandom(32)
    key_file = tmp_path / "vehicle.key"
    key_file.write_text(key.hex())
    os.chmod(key_file, 0o600)
    gcs = Gcs()
    try:
        gcs.mav.signing.secret_key = None
        with vehicle(
            "--mavlink", gcs.url(), "--speedup", "5", "--estimator-delay", "0", "--signing-key", str(key_file)
        ):
            assert gcs.wait("HEARTBEAT", 20) is not None
            ack = gcs.command(1, 512, 148, timeout_s=2)  # unsigned: dropped, no answer
            assert ack is None
            gcs.conn.setup_signing(
                key,
                sign_outgoing=True,
                allow_unsigned_callback=lambda *_: True,
                initial_timestamp=signing_timestamp_now(time.time()),
            )
            ack = gcs.command(1, 512, 148)
            assert ack is not None and ack.result == 0 and ack._signed
    finally:
        gcs.close()
    os.chmod(key_file, 0o644)
    out = subprocess.run(
        vehicle_cmd("--signing-key", str(key_file)), cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2
    assert "other users" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_garbage_datagrams_then_a_command():
    import random
    import socket

    gcs = Gcs()
    try:
        with vehicle("--mavlink", gcs.url(), "--speedup", "5", "--estimator-delay", "0") as proc:
            hb = gcs.wait("HEARTBEAT", 20)
            assert hb is not None
            rng = random.Random(3)
            target = next(iter(gcs.conn.clients))
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
                for _ in range(300):
                    raw.sendto(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 400))), target)
                    raw.sendto(b"\xfd\x09\x00\x00\x00\xff\xbe\x4c\x00", target)  # truncated COMMAND_LONG
            time.sleep(0.5)  # a flood may overflow the kernel's socket buffer (UDP drops); let it drain
            assert proc.poll() is None
            ack = gcs.command(1, 512, 148)
            assert ack is not None and ack.result == 0
    finally:
        gcs.close()


def test_ardupilot_process_guided_arm_takeoff_target():
    gcs = Gcs(dialect="ardupilotmega")
    try:
        with vehicle("--profile", "ardupilot", "--mavlink", gcs.url(), "--speedup", "5", "--estimator-delay", "1"):
            hb = gcs.wait("HEARTBEAT", 20)
            assert hb is not None and hb.autopilot == 3
            assert gcs.wait("ATTITUDE", 2) is None  # nothing streamed before we speak
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            assert gcs.wait("ATTITUDE", 5) is not None
            assert gcs.command_until_accepted(1, 176, 1, 4)  # GUIDED once the origin is set
            assert gcs.command_until_accepted(1, 400, 1)
            assert gcs.command(1, 22, 0, 0, 0, 0, 0, 0, 3.0).result == 0
            assert gcs.wait("GLOBAL_POSITION_INT", 20, cond=lambda m: m.relative_alt > 2900) is not None
            gcs.mav.set_position_target_local_ned_send(0, 1, 1, 1, POS_ONLY, 3.0, 0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0)
            assert gcs.wait("LOCAL_POSITION_NED", 20, cond=lambda m: abs(m.x - 3.0) < 0.1) is not None
    finally:
        gcs.close()


def test_bad_command_line_is_one_line():
    for args in (
        ["--sysid", "300"],
        ["--home", "91,0,0"],
        ["--mavlink", "carrier-pigeon:1:2"],
        ["--airframe", "/no/such.toml"],
        ["--wind-mean", "5"],
        ["--speedup", "-1"],
    ):
        out = subprocess.run(vehicle_cmd(*args), cwd=REPO, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, args
        assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        out = subprocess.run(
            vehicle_cmd("--mavlink", f"udpin:127.0.0.1:{taken.getsockname()[1]}"),
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert out.returncode == 2 and "cannot bind" in out.stderr and "Traceback" not in out.stderr


def test_ground_truth_log(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "truth.mcap"
    gcs = Gcs()
    try:
        with vehicle(
            "--mavlink",
            gcs.url(),
            "--speedup",
            "5",
            "--estimator-delay",
            "0",
            "--log",
            str(path),
            "--wind",
            "light",
            "--wind-mean",
            "3,270",
            "--sysid",
            "4",
        ) as proc:
            assert gcs.wait("HEARTBEAT", 20) is not None
            time.sleep(1.0)
            proc.send_signal(2)  # SIGINT
            assert proc.wait(10) == 0
    finally:
        gcs.close()
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        topics = {}
        winds = []
        for _schema, channel, message in reader.iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.topic.endswith("/wind"):
                import json

                winds.append(json.loads(message.data)["wind_enu_mps"])
    assert set(topics) == {"/truth/4/state", "/truth/4/reference", "/truth/4/wind", "/truth/4/estimate"}
    assert min(topics.values()) > 10
    # Wind FROM 270 deg (west) blows towards east: positive ENU x on average.
    assert sum(w[0] for w in winds) / len(winds) > 1.0


def test_count_runs_several_vehicles_in_one_process():
    import socket

    from pymavlink import mavutil

    from geoframes.geodesy import GeodeticPoint, enu_from_geodetic

    # Two consecutive free ports for --mavlink PORT and PORT + 1.
    for _ in range(20):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a:
            a.bind(("127.0.0.1", 0))
            port = a.getsockname()[1]
        try:
            conns = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{port + i}", source_system=255) for i in range(2)]
            break
        except OSError:
            continue
    try:
        with vehicle(
            "--sysid",
            "5",
            "--count",
            "2",
            "--mavlink",
            f"udpout:127.0.0.1:{port}",
            "--speedup",
            "4",
            "--estimator-delay",
            "0",
            "--spacing",
            "4",
        ):
            origins = []
            for i, c in enumerate(conns):
                hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
                assert hb is not None and hb.get_srcSystem() == 5 + i
                o = c.recv_match(type="GPS_GLOBAL_ORIGIN", blocking=True, timeout=10)
                origins.append(o)
            # The second vehicle's origin (its spawn point) is 4 m east of the first's.
            first = GeodeticPoint(origins[0].latitude * 1e-7, origins[0].longitude * 1e-7, origins[0].altitude * 1e-3)
            east, north, _up = enu_from_geodetic(
                origins[1].latitude * 1e-7, origins[1].longitude * 1e-7, origins[1].altitude * 1e-3, first
            )
            assert east == pytest.approx(4.0, abs=0.02) and abs(north) < 0.02
    finally:
        for c in conns:
            c.close()


def test_run_statistics_count_the_waits_and_run_ons_of_lockstep(tmp_path):
    """``--stats-json`` at exit: a lockstep vehicle holds for its setpoint stream and, each time the
    stream stops for longer than ``--lockstep-timeout``, runs on without it (counted); without
    ``--lockstep`` there is nothing of lockstep to count."""
    gcs = Gcs()
    stats = tmp_path / "stats.json"
    plain = tmp_path / "plain.json"
    try:
        args = ("--mavlink", gcs.url(), "--speedup", "2", "--estimator-delay", "0")
        with vehicle(*args, "--lockstep", "--lockstep-timeout", "0.3", "--stats-json", str(stats)) as proc:
            assert gcs.wait("HEARTBEAT", 20) is not None
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            assert gcs.wait("LOCAL_POSITION_NED", 10) is not None
            for _ in range(2):  # two streams, each followed by a silence longer than the timeout
                for _ in range(10):
                    gcs.mav.set_position_target_local_ned_send(0, 1, 1, 1, POS_ONLY, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0)
                    time.sleep(0.01)
                time.sleep(1.0)
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(10) == 0
    finally:
        gcs.close()
    gcs = Gcs()  # a new socket: nothing of the first vehicle's left in it
    try:
        with vehicle("--mavlink", gcs.url(), "--speedup", "2", "--stats-json", str(plain)) as proc:
            assert gcs.wait("HEARTBEAT", 20) is not None
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(10) == 0
    finally:
        gcs.close()
    doc = json.loads(stats.read_text("utf-8"))
    assert doc["sysids"] == [1] and doc["sim_s"] > 1.0 and doc["ticks"] > 0 and doc["cpu_s"] > 0.0
    assert doc["lockstep"]["run_ons"] == 2 and doc["lockstep"]["waits"] >= 2, doc
    assert doc["lockstep"]["wait_wall_s"] >= 2 * 0.3
    assert json.loads(plain.read_text("utf-8"))["lockstep"] is None
