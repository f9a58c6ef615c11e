"""Fuzzing a real ``vehicle-sim run`` process, PX4 and ArduPilot: 25,000 hostile datagrams while it
holds a position target.

A pymavlink ground station engages the vehicle as its autopilot expects -- PX4: setpoints first,
then OFFBOARD and arm; ArduPilot (ardupilotmega dialect): it speaks first (ArduPilot streams only
after hearing a packet), switches to GUIDED, arms and takes off with MAV_CMD_NAV_TAKEOFF -- and keeps
sending its target; a second socket (a rogue peer) throws the datagrams of :mod:`tests.mavfuzz` at
the vehicle's port: random bytes, bit flips, truncations, wrong lengths, bad CRCs, unknown ids,
harmful commands for other system ids, NaN/infinite/absurd values in valid frames. The vehicle must
not crash or hang (it keeps answering and streaming), must still be at its last valid target, still
armed in its mode, and its drop counters (logged at exit) must account for the bad frames.

25,000 (earlier 100,000) keeps the suite's wall time down: the seeded stream still carries more than
2,000 datagrams of every kind (asserted), so every parser and validation branch is hit many times.
"""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.mavfuzz import FrameFactory, Kind
from tests.vehicle_sim.mavlink.procs import POS_ONLY, REPO, Gcs

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]

TARGET_NED = (2.0, -1.0, -3.0)
FRAMES = 25_000
MIN_PER_KIND = 2_000  # about FRAMES / 9 of each kind
CHUNK = 100
PX4_OFFBOARD = 6
APM_GUIDED = 4


def _setpoint(gcs: Gcs) -> None:
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, 1, POS_ONLY, *TARGET_NED, 0, 0, 0, 0, 0, 0, 0, 0)


def _position(gcs: Gcs):
    m = gcs.wait("LOCAL_POSITION_NED", 3)
    assert m is not None, "vehicle stopped streaming LOCAL_POSITION_NED"
    return np.array([m.x, m.y, m.z])


def _engage_px4(gcs: Gcs) -> None:
    assert gcs.command(1, 511, 32, 50_000).result == 0  # LOCAL_POSITION_NED at 20 Hz
    for _ in range(10):
        _setpoint(gcs)
        time.sleep(0.05)
    assert gcs.command_until_accepted(1, 176, 1, PX4_OFFBOARD, 0)
    assert gcs.command_until_accepted(1, 400, 1)


def _engage_ardupilot(gcs: Gcs) -> None:
    gcs.mav.heartbeat_send(6, 8, 0, 0, 0)  # ArduPilot streams telemetry once it hears the link
    assert gcs.command_until_accepted(1, 511, 32, 50_000)  # LOCAL_POSITION_NED at 20 Hz
    assert gcs.command_until_accepted(1, 176, 1, APM_GUIDED)
    assert gcs.command_until_accepted(1, 400, 1)
    assert gcs.command_until_accepted(1, 22, 0, 0, 0, 0, 0, 0, -TARGET_NED[2])


# profile: (ground station dialect, engage, seed of the hostile stream, armed in the right mode?)
PROFILES = {
    "px4": ("common", _engage_px4, 20261213, lambda hb: (hb.custom_mode >> 16) & 0xFF == PX4_OFFBOARD),
    "ardupilot": ("ardupilotmega", _engage_ardupilot, 20261214, lambda hb: hb.custom_mode == APM_GUIDED),
}


@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_vehicle_survives_hostile_frames_while_holding_its_target(profile):
    dialect, engage, seed, in_mode = PROFILES[profile]
    gcs = Gcs(dialect=dialect)
    cmd = [
        sys.executable,
        "-m",
        "vehicle_sim",
        "-v",
        "run",
        "--profile",
        profile,
        "--mavlink",
        gcs.url(),
        "--speedup",
        "1",
        "--estimator-delay",
        "0",
    ]
    proc = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        assert gcs.wait("HEARTBEAT", 20) is not None
        engage(gcs)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # bounded: 30 s wall to climb and reach the target
            _setpoint(gcs)
            if np.linalg.norm(_position(gcs) - TARGET_NED) < 0.1:
                break
        assert np.linalg.norm(_position(gcs) - TARGET_NED) < 0.15, "never reached the target"

        factory = FrameFactory(np.random.default_rng(seed), target_sysid=1)
        vehicle_addr = next(iter(gcs.conn.clients))
        sent = {k: 0 for k in Kind}
        positions = []
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rogue:
            for _ in range(FRAMES // CHUNK):
                for d in factory.datagrams(CHUNK):
                    rogue.sendto(d.data, vehicle_addr)
                    sent[d.kind] += 1
                _setpoint(gcs)  # the ground station keeps streaming its (last valid) target
                m = gcs.conn.recv_match(type="LOCAL_POSITION_NED", blocking=False)
                if m is not None:
                    positions.append((m.x, m.y, m.z))
                gcs.drain()
                assert proc.poll() is None, "vehicle process died during fuzzing"
        print({k.value: v for k, v in sent.items()})
        assert min(sent.values()) >= MIN_PER_KIND, sent  # every kind of hostile datagram, many times
        # Still alive, still answering, still where it was told to be, still armed in its mode.
        ack = gcs.command(1, 512, 148)
        assert ack is not None and ack.result == 0
        hb = gcs.wait("HEARTBEAT", 3)
        assert hb is not None and hb.base_mode & 128 and in_mode(hb), hb
        for _ in range(10):
            _setpoint(gcs)
            time.sleep(0.05)
        gcs.drain()
        assert np.linalg.norm(_position(gcs) - TARGET_NED) < 0.15
        assert positions, "no telemetry during fuzzing"
        worst = max(float(np.linalg.norm(np.array(p) - TARGET_NED)) for p in positions)
        assert worst < 0.3, f"vehicle left its target during fuzzing by {worst:.2f} m"
    finally:
        gcs.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate(timeout=5)
    assert proc.returncode == 0, err[-2000:]
    assert "Traceback" not in err, err[-4000:]
    # The drop counters are visible in the exit log line and account for the corrupt frames.
    m = re.search(r"link: LinkStats\(([^)]*)\)", err)
    assert m is not None, err[-2000:]
    stats = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", m.group(1))}
    print(stats)
    dropped = stats["bad_crc"] + stats["malformed"] + stats["truncated"] + stats["unknown_id"]
    corrupt = sent[Kind.BIT_FLIP] + sent[Kind.BAD_CRC] + sent[Kind.TRUNCATED] + sent[Kind.UNKNOWN_ID]
    assert dropped >= corrupt // 2, (stats, sent)
    assert stats["unknown_id"] > 0 and stats["bad_crc"] > 0
