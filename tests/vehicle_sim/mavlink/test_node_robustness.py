"""Signing and hostile input at the node level (in process)."""

from __future__ import annotations

import os
import time

from pymavlink.dialects.v20 import common

from tests.vehicle_sim.mavlink.harness import Harness
from vehicle_sim.mavlink.codec import signing_timestamp_now

KEY = os.urandom(32)


def signed_gcs(key: bytes):
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp_now(time.time())
    return mav


def arm():
    return common.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def test_with_a_key_only_signed_commands_are_obeyed():
    h = Harness(signing_key=KEY)
    h.run(0.1)
    h.clear()
    h.send(arm())  # unsigned
    h.send(arm(), mav=signed_gcs(os.urandom(32)))  # wrong key
    h.run(0.1)
    assert not h.of_type("COMMAND_ACK") and not h.node.armed
    assert h.node.link_stats()[0].signature_rejected == 2
    good = signed_gcs(KEY)
    h.send(arm(), mav=good)
    h.run(0.1)
    assert h.of_type("COMMAND_ACK")[-1].result == 0 and h.node.armed
    assert all(m._signed for m in h.received)  # everything the vehicle sends is signed


def test_garbage_truncated_bad_crc_and_unknown_messages_do_not_stop_the_vehicle():
    h = Harness()
    valid = bytes(arm().pack(common.MAVLink(None, 255, 190)))
    rng = __import__("random").Random(1)
    for _ in range(200):
        h.send_raw(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))))
    h.send_raw(valid[:15])
    corrupt = bytearray(valid)
    corrupt[12] ^= 0x55
    h.send_raw(bytes(corrupt))
    h.send_raw(b"\xfd" * 50)
    h.run(0.2)
    assert not h.node.armed
    stats = h.node.link_stats()[0]
    assert stats.bad_crc + stats.malformed + stats.truncated > 0
    h.send_raw(valid)
    h.run(0.05)
    assert h.node.armed
    assert h.of_type("COMMAND_ACK")[-1].result == 0


def test_take_off_to_an_infinite_or_absurd_altitude_is_refused():
    h = Harness()
    h.run(1.0)
    assert h.command(400, 1) == 0
    for alt in (float("inf"), -float("inf"), 1e30, 488.0 + 20_000):
        assert h.command(22, 0, 0, 0, float("nan"), float("nan"), float("nan"), alt) == 2  # MAV_RESULT_DENIED
        assert h.node.mode.name != "AUTO.TAKEOFF"
    assert h.command(22, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan")) == 0  # NaN: default
