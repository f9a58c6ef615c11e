"""MAVLink 2 signing against a real ``vehicle-sim run --signing-key`` process.

A rogue sender on the link -- without the key, with a wrong key, or replaying
signed frames it captured from the genuine ground station (from its own
address and from the ground station's) -- cannot arm the vehicle, change its
mode or move it; every attempt is dropped, counted (``signature_rejected`` in
the exit log line) and logged (a ``signing:`` warning); the key never
appears in the vehicle's output.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common

from tests.vehicle_sim.mavlink.procs import POS_ONLY, REPO, Gcs
from vehicle_sim.mavlink.codec import signing_timestamp_now

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]

PX4_AUTO, PX4_OFFBOARD, PX4_LOITER = 4, 6, 3


def _mav(key: bytes | None, sysid: int = 255, compid: int = 190):
    mav = common.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = signing_timestamp_now(time.time())
    return mav


def _pack(mav, msg) -> bytes:
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    if mav.signing.sign_outgoing:
        mav.signing.timestamp += 1
    return data


def _attacks(mav) -> list[bytes]:
    """Arm (forced), OFFBOARD, take-off, a setpoint, SET_MODE: everything that changes state."""
    return [
        _pack(mav, common.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0)),
        _pack(mav, common.MAVLink_command_long_message(1, 1, 176, 0, 1, PX4_OFFBOARD, 0, 0, 0, 0, 0)),
        _pack(
            mav,
            common.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, POS_ONLY, 5.0, 5.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0
            ),
        ),
        _pack(mav, common.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 500.0)),
        _pack(mav, common.MAVLink_set_mode_message(1, 1, PX4_OFFBOARD << 16)),
    ]


def _state(gcs: Gcs):
    hb = gcs.wait("HEARTBEAT", 3)
    pos = gcs.wait("LOCAL_POSITION_NED", 3)
    assert hb is not None and pos is not None
    return bool(hb.base_mode & 128), hb.custom_mode, np.array([pos.x, pos.y, pos.z])


def test_rogue_sender_without_key_with_wrong_key_or_replaying_cannot_arm_switch_or_move(tmp_path):
    key = os.urandom(32)
    key_file = tmp_path / "fleet.key"
    key_file.write_text(key.hex() + "\n")
    os.chmod(key_file, 0o600)
    gcs = Gcs()  # receives; the genuine station's frames are packed by ``genuine`` and written to its socket
    genuine = _mav(key)

    def command(cmd: int, *params: float):
        gcs.drain()
        p = list(params) + [0.0] * (7 - len(params))
        gcs.conn.write(_pack(genuine, common.MAVLink_command_long_message(1, 1, cmd, 0, *p)))
        return gcs.wait("COMMAND_ACK", 5, cond=lambda m: m.command == cmd)

    cmd = [
        sys.executable,
        "-m",
        "vehicle_sim",
        "-v",
        "run",
        "--mavlink",
        gcs.url(),
        "--speedup",
        "2",
        "--estimator-delay",
        "0",
        "--signing-key",
        str(key_file),
    ]
    proc = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    rogue_frames = 0
    try:
        assert gcs.wait("HEARTBEAT", 20) is not None
        ack = command(511, 32, 100_000)  # signed: obeyed
        assert ack is not None and ack.result == 0 and ack.get_msgbuf()[2] & 1  # the answer is signed
        armed0, mode0, pos0 = _state(gcs)
        assert not armed0
        vehicle_addr = next(iter(gcs.conn.clients))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rogue:
            rogue.bind(("127.0.0.1", 0))

            def attack(frames: list[bytes], via=None) -> None:
                nonlocal rogue_frames
                for _ in range(3):
                    for f in frames:
                        if via is None:
                            rogue.sendto(f, vehicle_addr)
                        else:
                            via.write(f)
                        rogue_frames += 1
                    time.sleep(0.1)

            attack(_attacks(_mav(None)))  # no key
            attack(_attacks(_mav(os.urandom(32))))  # wrong key
            # Capture genuine signed frames, let them act once, then undo and replay them.
            captured_arm = _pack(genuine, common.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            gcs.drain()
            gcs.conn.write(captured_arm)
            ack = gcs.wait("COMMAND_ACK", 5, cond=lambda m: m.command == 400)
            assert ack is not None and ack.result == 0, "genuine signed arm refused"
            assert gcs.wait("HEARTBEAT", 5, cond=lambda m: m.base_mode & 128) is not None
            disarm = _pack(genuine, common.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
            gcs.conn.write(disarm)
            assert gcs.wait("HEARTBEAT", 5, cond=lambda m: not m.base_mode & 128) is not None
            replayed = _attacks(genuine)  # signed with the right key; never delivered by the genuine station...
            gcs.conn.write(_pack(genuine, common.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)))
            assert gcs.wait("AUTOPILOT_VERSION", 5) is not None  # ...which moved its stream timestamp on
            gcs.drain()
            attack([captured_arm, disarm, *replayed])  # replay from the rogue's address
            attack([captured_arm, *replayed], via=gcs.conn)  # and from the genuine station's address
            time.sleep(0.3)
            assert gcs.wait("COMMAND_ACK", 1) is None, "a rogue or replayed command was answered"
        armed, mode, pos = _state(gcs)
        assert not armed and mode == mode0
        assert np.linalg.norm(pos - pos0) < 0.05
        ack = command(512, 148)  # the genuine station is still obeyed
        assert ack is not None and ack.result == 0
    finally:
        gcs.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate(timeout=5)
    assert proc.returncode == 0, err[-2000:]
    m = re.search(r"signature_rejected=(\d+)", err)
    assert m is not None, err[-2000:]
    assert int(m.group(1)) >= rogue_frames
    assert "signing:" in err and "dropped" in err  # the attempts are logged while they happen
    for secret in (key.hex(), key.hex().upper(), repr(key)):
        assert secret not in out and secret not in err
