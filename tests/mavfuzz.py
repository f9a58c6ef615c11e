"""Seeded generator of hostile MAVLink datagrams for fuzz tests of both programs.

Valid frames are built with pymavlink (MAVLink 2, sender 255/190) and then
mutated. Every datagram has a :class:`Kind`:

* ``RANDOM`` - random bytes, sometimes starting with a MAVLink 1/2 magic;
* ``BIT_FLIP`` - 1 to 3 flipped bits in a valid frame (the X.25 CRC detects
  every such error);
* ``TRUNCATED`` - a valid frame cut short;
* ``WRONG_LENGTH`` - the payload length byte changed;
* ``BAD_CRC`` - the checksum changed;
* ``UNKNOWN_ID`` - a message id no dialect defines (CRC computed as if it
  existed);
* ``WRONG_SYSID`` - a valid, correctly checksummed command or setpoint for a
  system id other than the one under test (must be ignored);
* ``BAD_VALUE`` - a valid, correctly checksummed frame for the system under
  test whose values are NaN, infinite or absurd (must be refused);
* ``CONCAT`` - several of the above in one datagram.

Corrupted frames that a fresh pymavlink parser would still accept as a
known message (a mutation that happens to pass the CRC) are replaced by
random bytes, so "bad" frames are bad for certain.
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass
from enum import Enum

import numpy as np
from pymavlink.dialects.v20 import common

from tests.vehicle_sim.mavlink.procs import POS_ONLY

NAN = float("nan")
INF = float("inf")
BAD_FLOATS = (NAN, INF, -INF, 1e30, -1e30, 3.0e38, 1e7)
# Message ids that no dialect pymavlink ships defines (checked at import below).
UNKNOWN_IDS = (13_000, 15_555, 42_424, 77_000, 99_999, 16_000_000)
assert not any(i in common.mavlink_map for i in UNKNOWN_IDS)


class Kind(Enum):
    RANDOM = "random"
    BIT_FLIP = "bit_flip"
    TRUNCATED = "truncated"
    WRONG_LENGTH = "wrong_length"
    BAD_CRC = "bad_crc"
    UNKNOWN_ID = "unknown_id"
    WRONG_SYSID = "wrong_sysid"
    BAD_VALUE = "bad_value"
    CONCAT = "concat"


@dataclass(frozen=True)
class Datagram:
    kind: Kind
    data: bytes


def _x25(data: bytes, crc: int = 0xFFFF) -> int:
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


class FrameFactory:
    """Valid MAVLink 2 frames from one sender, and the mutations above."""

    def __init__(
        self, rng: np.random.Generator, *, target_sysid: int, src_sysid: int = 255, src_compid: int = 190
    ) -> None:
        self.rng = rng
        self.target = target_sysid
        self.mav = common.MAVLink(None, srcSystem=src_sysid, srcComponent=src_compid)
        self.check = common.MAVLink(None, srcSystem=0, srcComponent=0)
        self.check.robust_parsing = True

    # ------------------------------------------------------------ valid frames
    def pack(self, msg) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def benign(self) -> bytes:
        """A well-formed frame that changes no vehicle state (used as mutation base)."""
        r = int(self.rng.integers(4))
        if r == 0:
            return self.pack(common.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        if r == 1:
            return self.pack(common.MAVLink_command_long_message(self.target, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
        if r == 2:
            return self.pack(common.MAVLink_param_request_read_message(self.target, 1, b"MPC_XY_VEL_MAX", -1))
        return self.pack(
            common.MAVLink_set_position_target_local_ned_message(
                0, self.target, 1, 1, POS_ONLY, *self._floats(3), 0, 0, 0, 0, 0, 0, 0, 0
            )
        )

    def harmful(self, sysid: int) -> bytes:
        """A well-formed frame that would change the state of vehicle ``sysid``."""
        r = int(self.rng.integers(6))
        if r == 0:
            return self.pack(common.MAVLink_command_long_message(sysid, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0))
        if r == 1:
            return self.pack(common.MAVLink_command_long_message(sysid, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0))
        if r == 2:
            return self.pack(common.MAVLink_command_long_message(sysid, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0))
        if r == 3:
            return self.pack(common.MAVLink_set_mode_message(sysid, 1, 4 << 16))
        if r == 4:
            return self.pack(common.MAVLink_command_long_message(sysid, 1, 20, 0, 0, 0, 0, 0, 0, 0, 0))
        x, y, z = (self.rng.uniform(-20, 20, 3)).tolist()
        return self.pack(
            common.MAVLink_set_position_target_local_ned_message(
                0, sysid, 1, 1, POS_ONLY, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )

    def _floats(self, n: int) -> list[float]:
        return self.rng.uniform(-5, 5, n).tolist()

    def _bad(self) -> float:
        return BAD_FLOATS[int(self.rng.integers(len(BAD_FLOATS)))]

    def bad_value(self) -> bytes:
        """Correct frame for the target with NaN/inf/absurd values where a number matters."""
        r = int(self.rng.integers(5))
        if r <= 1:  # position setpoint with a non-finite or absurd coordinate
            pos = [self._bad(), self._bad(), self._bad()]
            keep = int(self.rng.integers(3))
            pos[keep] = float(self.rng.uniform(-3, 3)) if self.rng.random() < 0.5 else pos[keep]
            return self.pack(
                common.MAVLink_set_position_target_local_ned_message(
                    0, self.target, 1, 1, POS_ONLY, *pos, 0, 0, 0, 0, 0, 0, 0, 0
                )
            )
        if r == 2:  # global setpoint out of range
            return self.pack(
                common.MAVLink_set_position_target_global_int_message(
                    0,
                    self.target,
                    1,
                    6,
                    POS_ONLY,
                    int(self.rng.integers(-(2**31), 2**31)),
                    int(self.rng.integers(-(2**31), 2**31)),
                    self._bad(),
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
        if r == 3:  # mode change with non-finite mode numbers
            return self.pack(common.MAVLink_command_long_message(self.target, 1, 176, 0, NAN, NAN, NAN, 0, 0, 0, 0))
        # take-off / reposition with non-finite or absurd parameters
        # (a NaN take-off altitude means "the default" in MAVLink: a valid command, so never NaN there)
        cmd = (22, 192, 178)[int(self.rng.integers(3))]
        params = [self._bad() for _ in range(7)]
        if cmd == 22:
            params[6] = BAD_FLOATS[1 + int(self.rng.integers(len(BAD_FLOATS) - 1))]
        return self.pack(common.MAVLink_command_long_message(self.target, 1, cmd, 0, *params))

    # ------------------------------------------------------------ mutations
    def random_bytes(self) -> bytes:
        n = int(self.rng.integers(1, 281))
        data = bytearray(self.rng.integers(0, 256, n, dtype=np.uint8).tobytes())
        r = self.rng.random()
        if r < 0.4:
            data[0] = 0xFD
        elif r < 0.6:
            data[0] = 0xFE
        return bytes(data)

    def bit_flip(self) -> bytes:
        data = bytearray(self.benign() if self.rng.random() < 0.5 else self.harmful(self.target))
        bits = self.rng.choice(len(data) * 8, size=int(self.rng.integers(1, 4)), replace=False)
        for b in bits.tolist():
            data[b // 8] ^= 1 << (b % 8)
        return bytes(data)

    def truncated(self) -> bytes:
        data = self.harmful(self.target)
        return data[: int(self.rng.integers(1, len(data)))]

    def wrong_length(self) -> bytes:
        data = bytearray(self.harmful(self.target))
        new = int(self.rng.integers(0, 256))
        data[1] = new if new != data[1] else (new + 1) % 256
        return bytes(data)

    def bad_crc(self) -> bytes:
        data = bytearray(self.harmful(self.target))
        delta = int(self.rng.integers(1, 65536))
        crc = struct.unpack_from("<H", data, len(data) - 2)[0] ^ delta
        struct.pack_into("<H", data, len(data) - 2, crc)
        return bytes(data)

    def unknown_id(self) -> bytes:
        n = int(self.rng.integers(0, 256))
        msgid = UNKNOWN_IDS[int(self.rng.integers(len(UNKNOWN_IDS)))]
        header = struct.pack(
            "<BBBBBBBHB", 0xFD, n, 0, 0, int(self.rng.integers(256)), 255, 190, msgid & 0xFFFF, msgid >> 16
        )
        payload = self.rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        crc = _x25(bytes([int(self.rng.integers(256))]), _x25(header[1:] + payload))
        return header + payload + struct.pack("<H", crc)

    def wrong_sysid(self) -> bytes:
        others = [s for s in range(1, 251) if s != self.target]
        return self.harmful(others[int(self.rng.integers(len(others)))])

    # ------------------------------------------------------------ stream
    def _accepted(self, data: bytes) -> bool:
        """Would a fresh pymavlink parser accept a known message in ``data``?"""
        self.check.buf = bytearray()
        self.check.buf_index = 0
        self.check.expected_length = 8
        self.check.have_prefix_error = False
        try:
            msgs = self.check.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - whatever pymavlink does, the frame is bad
            return False
        return any(m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN") for m in msgs)

    def one(self, kind: Kind) -> bytes:
        make = {
            Kind.RANDOM: self.random_bytes,
            Kind.BIT_FLIP: self.bit_flip,
            Kind.TRUNCATED: self.truncated,
            Kind.WRONG_LENGTH: self.wrong_length,
            Kind.BAD_CRC: self.bad_crc,
            Kind.UNKNOWN_ID: self.unknown_id,
            Kind.WRONG_SYSID: self.wrong_sysid,
            Kind.BAD_VALUE: self.bad_value,
        }[kind]
        data = make()
        if kind not in (Kind.WRONG_SYSID, Kind.BAD_VALUE) and self._accepted(data):
            data = b"\x00" + data  # can no longer start a valid frame at byte 0...
            while self._accepted(data):  # ...and if a later one parses, start over with noise
                data = bytes(self.rng.integers(0, 256, 40, dtype=np.uint8).tobytes()).replace(b"\xfd", b"\x00")
        return data

    def datagrams(self, count: int) -> list[Datagram]:
        """``count`` datagrams of every kind, in random order (roughly equal shares)."""
        kinds = list(Kind)
        out = []
        for k in self.rng.integers(len(kinds), size=count).tolist():
            kind = kinds[k]
            if kind is Kind.CONCAT:
                parts = [self.one(kinds[j]) for j in self.rng.integers(len(kinds) - 1, size=3).tolist()]
                out.append(Datagram(kind, b"".join(parts)))
            else:
                out.append(Datagram(kind, self.one(kind)))
        return out


def summary(datagrams: list[Datagram]) -> dict[str, int]:
    return dict(Counter(d.kind.value for d in datagrams))
