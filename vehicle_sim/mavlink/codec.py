"""MAVLink codec: the only module on the simulator side that builds or reads pymavlink messages.

Outgoing, the domain hands a :class:`MessageSpec` (MAVLink message name and
field values, strings as ``str``) to :meth:`Codec.encode`, which returns the
wire bytes (MAVLink 2, signed when a key is configured). Incoming, each peer
gets its own :class:`PeerDecoder` (sequence numbers, partial frames and
signing streams are per peer) whose :meth:`PeerDecoder.feed` returns
:class:`Inbound` records: name, fields as a plain dict, source ids.

Bad input never raises: garbage bytes, truncated frames, bad CRCs, unknown
message ids and rejected signatures are counted in :class:`DecodeStats` and
dropped. On datagram links (``framed=True``) a partial frame left at the end
of a datagram is discarded, so a truncated frame cannot swallow the start of
the next datagram.

Signing (MAVLink 2, SHA-256 truncated to 48 bits): with a key, frames that
are unsigned (except :data:`~vehicle_sim.mavlink.protocol.UNSIGNED_ALLOWED`),
wrongly signed, or whose timestamp is not newer than the last one of the same
``(link id, system, component)`` stream -- or, for a new stream, more than a
minute older than ours -- are rejected (pymavlink's stream check). Stream
timestamps are shared by all peers of a link, so a captured frame replayed
from another address is rejected too. Our
timestamp follows the wall clock (10 us units since 2015-01-01 UTC).
"""

from __future__ import annotations

import hashlib
import math
import struct
import time
from dataclasses import dataclass
from enum import Enum
from types import ModuleType
from typing import Any, Callable, Mapping, NamedTuple

from mavwire import decode_one_v2, encode_v2, layouts_of, split_v2
from mavwire.framepack import FrameKind
from vehicle_sim.mavlink.protocol import UNSIGNED_ALLOWED

_SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01T00:00:00Z


class Dialect(Enum):
    """Message set spoken: PX4 speaks ``common``, ArduPilot its ``ardupilotmega`` superset."""

    COMMON = "common"
    ARDUPILOTMEGA = "ardupilotmega"


def _load_dialect(dialect: Dialect) -> ModuleType:
    if dialect is Dialect.COMMON:
        from pymavlink.dialects.v20 import common as module
    else:
        from pymavlink.dialects.v20 import ardupilotmega as module
    return module


_VERIFIED_CLASSES: dict[str, type] = {}


def _verified_mavlink_class(module: ModuleType) -> type:
    """The dialect's MAVLink parser, checking a signature *before* it updates the stream's timestamp.

    pymavlink records a frame's timestamp for its stream before comparing the
    signature, so one forged frame with a far-future timestamp would make every
    later genuine frame of that stream look stale. Verifying first closes that.
    """
    cls = _VERIFIED_CLASSES.get(module.__name__)
    if cls is None:
        base = module.MAVLink

        class VerifiedMAVLink(base):  # type: ignore[misc, valid-type]
            def check_signature(self, msgbuf, srcSystem, srcComponent):  # noqa: N803 - pymavlink's names
                digest = hashlib.sha256(self.signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
                if digest != bytes(msgbuf[-6:]):
                    return False
                return super().check_signature(msgbuf, srcSystem, srcComponent)

        cls = _VERIFIED_CLASSES[module.__name__] = VerifiedMAVLink
    return cls


class MessageSpec(NamedTuple):
    """An outgoing message: MAVLink name and its fields (omitted extension fields default to 0).

    A named tuple (immutable, built per message at every telemetry tick: a frozen dataclass's
    ``__init__`` cost more than packing the message)."""

    name: str
    fields: Mapping[str, Any]


class Inbound(NamedTuple):
    """A decoded incoming message. ``fields`` holds every field by its MAVLink name (a named tuple, as MessageSpec)."""

    name: str
    msg_id: int
    fields: dict[str, Any]
    src_system: int
    src_component: int
    signed: bool


@dataclass
class DecodeStats:
    """Counters of what a link received and dropped."""

    frames_ok: int = 0
    bad_crc: int = 0
    malformed: int = 0
    unknown_id: int = 0
    signature_rejected: int = 0
    """Unsigned, wrongly signed or stale-timestamp frames dropped because a key is set."""
    truncated: int = 0


def signing_timestamp_now(wall_time_s: float) -> int:
    """MAVLink signing timestamp (10 us ticks since 2015-01-01 UTC) for a Unix time."""
    return max(0, int((wall_time_s - _SIGNING_EPOCH_UNIX_S) * 1e5))


class Codec:
    """Encoder of one link plus the factory of its per-peer decoders.

    ``signing_key`` is the 32-byte secret (or None: no signing).
    ``wall_time`` supplies Unix time for signing timestamps only.
    """

    def __init__(
        self,
        dialect: Dialect,
        *,
        sysid: int,
        compid: int,
        signing_key: bytes | None = None,
        link_id: int = 0,
        wall_time: Callable[[], float] = time.time,
    ) -> None:
        self._module = _load_dialect(dialect)
        self._classes: dict[str, type] = {cls.msgname: cls for cls in self._module.mavlink_map.values()}
        self._char_fields: dict[str, tuple[str, ...]] = {
            name: tuple(f for f, t in zip(cls.fieldnames, cls.fieldtypes) if t == "char")
            for name, cls in self._classes.items()
        }
        self._fieldnames: dict[str, frozenset[str]] = {n: frozenset(c.fieldnames) for n, c in self._classes.items()}
        self._ids: dict[str, int] = {name: cls.id for name, cls in self._classes.items()}
        # Unsigned links pack and split plain MAVLink 2 frames with mavwire (same bytes, a fraction
        # of pymavlink's cost); signed ones, and anything unusual received, go through pymavlink.
        self._layouts = layouts_of(self._module)
        self._layout_by_name = {layout.name: layout for layout in self._layouts.values()}
        # Per name, what encode() needs: (layout, field names known, char fields), one lookup per message.
        self._encode_plan: dict[str, tuple[Any, frozenset[str], tuple[str, ...]]] = {
            name: (self._layout_by_name.get(name), self._fieldnames[name], self._char_fields[name])
            for name in self._classes
        }
        self._wall_time = wall_time
        self._key = signing_key
        self._link_id = link_id
        # One table of signing-stream timestamps for the whole link (not per peer address): a signed
        # frame captured and replayed from another address is as stale as one replayed from the same.
        self._stream_timestamps: dict[tuple[int, int, int], int] = {}
        self._encoder = self._new_mav(sysid, compid)
        if signing_key is not None:
            self._encoder.signing.sign_outgoing = True

    @property
    def signing(self) -> bool:
        return self._key is not None

    def has_message(self, name: str) -> bool:
        return name in self._classes

    def message_id(self, name: str) -> int | None:
        return self._ids.get(name)

    @property
    def dialect(self) -> ModuleType:
        """The pymavlink dialect module the link speaks."""
        return self._module

    def frame_kind(self, name: str, columns: tuple[tuple[str, int], ...]) -> FrameKind:
        """Message ``name`` as :func:`~mavwire.framepack.pack_frames_kernel` packs it in this dialect,
        from value ``columns`` (``(field, element)`` each; KeyError for an unknown name)."""
        return FrameKind.from_class(self._classes[name], columns)

    def take_seq(self, count: int) -> int:
        """The sequence number of the next frame, with ``count`` frames' worth taken (frames packed
        elsewhere, :mod:`mavwire.framepack`, numbered from it modulo 256)."""
        mav = self._encoder
        seq = mav.seq
        mav.seq = (seq + count) % 256
        return seq

    def ids(self) -> tuple[int, int]:
        """(sysid, compid) the frames of this link carry."""
        mav = self._encoder
        return mav.srcSystem, mav.srcComponent

    def _new_mav(self, sysid: int, compid: int) -> Any:
        mav = _verified_mavlink_class(self._module)(None, srcSystem=sysid, srcComponent=compid)
        mav.robust_parsing = True
        if self._key is not None:
            allowed = {self._ids[n] for n in UNSIGNED_ALLOWED if n in self._ids}
            mav.signing.secret_key = self._key
            mav.signing.link_id = self._link_id
            mav.signing.timestamp = signing_timestamp_now(self._wall_time())
            mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
            mav.signing.stream_timestamps = self._stream_timestamps
        return mav

    def encode(self, spec: MessageSpec) -> bytes:
        """Wire bytes of one message; raises KeyError for an unknown name, TypeError/struct.error for bad fields."""
        layout, known, chars = self._encode_plan[spec.name]
        values = spec.fields
        mav = self._encoder
        if self._key is None and not chars:
            # The common case. Fields this dialect does not know need no filtering here: mavwire
            # packs the layout's own fields only.
            seq = mav.seq
            data = encode_v2(layout, values, seq=seq, sysid=mav.srcSystem, compid=mav.srcComponent)
            mav.seq = (seq + 1) % 256
            return data
        if chars or not values.keys() <= known:
            # Extension fields this pymavlink version does not know are dropped (older dialect XML).
            values = {k: v for k, v in values.items() if k in known}
            for name in chars:
                value = values.get(name)
                if isinstance(value, str):
                    values[name] = value.encode("ascii", errors="replace")
        if self._key is None:
            seq = mav.seq
            data = encode_v2(layout, values, seq=seq, sysid=mav.srcSystem, compid=mav.srcComponent)
            mav.seq = (seq + 1) % 256
            return data
        msg = self._classes[spec.name](**values)
        if self._key is not None:
            mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp_now(self._wall_time()))
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return bytes(data)

    def decoder(self) -> PeerDecoder:
        """A fresh decoder for one peer."""
        return PeerDecoder(self, self._new_mav(0, 0))

    def _now_timestamp(self) -> int:
        return signing_timestamp_now(self._wall_time())


class PeerDecoder:
    """Decoder state of one peer: its partial frame and signing streams."""

    def __init__(self, codec: Codec, mav: Any) -> None:
        self._codec = codec
        self._mav = mav
        self._signing = codec.signing  # fixed for the codec's life
        self._pending = False
        """The pymavlink parser holds a partial frame (only the general path feeds it, so only it and
        :meth:`_reset` change this)."""
        self.stats = DecodeStats()

    def feed(self, data: bytes, *, framed: bool) -> list[Inbound]:
        """Decode what ``data`` completes. Never raises on bad input (it is counted in :attr:`stats`)."""
        mav = self._mav
        signing = self._signing
        if signing:
            mav.signing.timestamp = max(mav.signing.timestamp, self._codec._now_timestamp())
        out: list[Inbound] = []
        pending = self._pending
        if framed and pending:
            self._reset()
            pending = False
        if not signing and not pending:
            one = self._one_frame(data)
            if one is not None:  # a datagram of one message, the ground station's usual
                self.stats.frames_ok += 1
                return [one]
            frames = split_v2(data, self._codec._layouts)
            if frames is not None:  # whole, valid, unsigned MAVLink 2 frames: the normal case
                self.stats.frames_ok += len(frames)
                return [Inbound(f.layout.name, f.layout.msgid, f.fields, f.sysid, f.compid, False) for f in frames]
        try:
            msg = mav.parse_char(data)
            while msg is not None:
                self._account(msg, out)
                msg = mav.parse_char(b"")
        except Exception:  # noqa: BLE001 - a parser bug on hostile input must not kill the vehicle
            self.stats.malformed += 1
            self._reset()
            return out
        self._pending = mav.buf_len() > 0
        if framed and self._pending:
            self.stats.truncated += 1
            self._reset()
        return out

    def _one_frame(self, data: bytes) -> Inbound | None:
        """``data`` decoded if it is exactly one whole, valid, unsigned MAVLink 2 frame of a known id
        (:func:`mavwire.decode_one_v2`); None otherwise."""
        got = decode_one_v2(data, self._codec._layouts)
        if got is None:
            return None
        layout, _seq, sysid, compid, fields = got
        return Inbound(layout.name, layout.msgid, fields, sysid, compid, False)

    def _reset(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = 8  # HEADER_LEN_V1 + 2, the parser's idle state
        mav.have_prefix_error = False
        self._pending = False

    def _account(self, msg: Any, out: list[Inbound]) -> None:
        name = msg.get_type()
        if name == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason:
                self.stats.signature_rejected += 1
            elif "CRC" in reason:
                self.stats.bad_crc += 1
            else:
                self.stats.malformed += 1
            return
        if name == "UNKNOWN" or name.startswith("UNKNOWN_"):
            self.stats.unknown_id += 1
            return
        header = msg.get_header()
        self.stats.frames_ok += 1
        out.append(
            Inbound(
                name=name,
                msg_id=msg.get_msgId(),
                fields={f: getattr(msg, f) for f in msg.get_fieldnames()},
                src_system=header.srcSystem,
                src_component=header.srcComponent,
                signed=bool(getattr(msg, "_signed", False)),
            )
        )


def finite(*values: float) -> bool:
    """True if every value is a finite number (helper for field validation)."""
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def float_bits_as_int32(value: float) -> int:
    """Reinterpret a float32's bits as int32 (PX4's bytewise PARAM_VALUE encoding)."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


def int32_bits_as_float(value: int) -> float:
    """Reinterpret an int32's bits as float32 (inverse of :func:`float_bits_as_int32`)."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]
