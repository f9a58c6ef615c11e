"""A MAVLink link: one transport, one codec per peer address, routing by system id.

A :class:`Link` carries one vehicle or several (a shared link). It learns on
which peer address each system id speaks and sends messages for that system
there. Every message in and out is handed to the recorder (when one is
given) and counted per vehicle system id, so recorder and link counters
agree. ``time_ns`` stamps the records (ns since the Unix epoch).
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from gcs.link.codec import MavCodec, message_id
from gcs.link.constants import GCS_COMPID_DEFAULT, GCS_SYSID_DEFAULT
from gcs.link.messages import Direction, Message, MessageSpec
from gcs.link.transport import LinkUrl, Peer, Transport, make_transport

log = logging.getLogger(__name__)

MessageHandler = Callable[[Message], None]
DatagramHandler = Callable[[list[Message]], None]


class MavlinkRecorder(Protocol):
    """What the link needs from a flight recorder (``gcs.recording.FlightRecorder``)."""

    def record_mavlink(self, direction: Direction, vehicle_sysid: int, msg: Any, log_time_ns: int) -> None:
        """Record one pymavlink message in (``Direction.RX``) or out (``Direction.TX``)."""

    def record_mavlink_many(self, direction: Direction, items: Sequence[tuple[int, Any]], log_time_ns: int) -> None:
        """Record ``(vehicle_sysid, message)`` pairs that share one time stamp (a datagram's frames)."""


class NullRecorder:
    """Recorder that records nothing."""

    def record_mavlink(self, direction: Direction, vehicle_sysid: int, msg: Any, log_time_ns: int) -> None:
        return None

    def record_mavlink_many(self, direction: Direction, items: Sequence[tuple[int, Any]], log_time_ns: int) -> None:
        return None


class Link:
    """MAVLink over one transport URL.

    ``subscribe(handler)`` receives every decoded message (on the event loop).
    ``send(spec, target_sysid)`` sends to the peer address ``target_sysid`` was
    last heard on, else to the transport's default peer (udpout, tcp,
    serial), else to every known peer; a message that has nowhere to go is
    counted in ``unroutable`` and dropped.
    """

    def __init__(
        self,
        url: str,
        *,
        own_sysid: int = GCS_SYSID_DEFAULT,
        own_compid: int = GCS_COMPID_DEFAULT,
        recorder: MavlinkRecorder | None = None,
        signing_key: bytes | None = None,
        time_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.url = LinkUrl.parse(url)
        self.own_sysid = own_sysid
        self.own_compid = own_compid
        self._recorder = recorder or NullRecorder()
        self._signing_key = signing_key
        self._time_ns = time_ns
        self._transport: Transport = make_transport(self.url)
        self._transport.on_data = self._on_data
        self._codecs: dict[Peer, MavCodec] = {}
        self._peer_of_sysid: dict[int, Peer] = {}
        self._handlers: list[MessageHandler] = []
        self._datagram_handlers: list[DatagramHandler] = []
        self.rx_count: Counter[int] = Counter()  # per source system id
        self.tx_count: Counter[int] = Counter()  # per target system id
        self.unroutable = 0

    def __repr__(self) -> str:
        return f"Link({self.url.text!r})"

    async def open(self) -> None:
        """Open the transport (bind, connect). ``OSError`` if that fails."""
        await self._transport.open()

    async def close(self) -> None:
        await self._transport.close()

    async def __aenter__(self) -> Link:
        await self.open()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    @property
    def local_port(self) -> int | None:
        """Bound local UDP port (for ``udpin:HOST:0``)."""
        return self._transport.local_port

    @property
    def bad_packets(self) -> int:
        return sum(codec.bad_packets for codec in self._codecs.values())

    @property
    def known_sysids(self) -> set[int]:
        return set(self._peer_of_sysid)

    def subscribe(self, handler: MessageHandler) -> Callable[[], None]:
        """Call ``handler`` for every received message; returns an unsubscribe function."""
        self._handlers.append(handler)
        return lambda: self._handlers.remove(handler) if handler in self._handlers else None

    def subscribe_datagrams(self, handler: DatagramHandler) -> Callable[[], None]:
        """Call ``handler`` once per received datagram with its messages, in order (never an empty list);
        returns an unsubscribe function. The messages of a datagram arrived together: a handler can
        take them in one pass (one clock reading, one time observation) instead of one call each."""
        self._datagram_handlers.append(handler)
        return lambda: self._datagram_handlers.remove(handler) if handler in self._datagram_handlers else None

    @staticmethod
    def message_id(name: str) -> int:
        """MAVLink id of message ``name`` (for SET_MESSAGE_INTERVAL)."""
        return message_id(name)

    def _codec(self, peer: Peer) -> MavCodec:
        codec = self._codecs.get(peer)
        if codec is None:
            codec = MavCodec(self.own_sysid, self.own_compid, signing_key=self._signing_key)
            self._codecs[peer] = codec
        return codec

    def _on_data(self, data: bytes, peer: Peer) -> None:
        codec = self._codecs.get(peer)
        if codec is None:
            codec = self._codec(peer)
        raws, messages = codec.decode_split(data)
        if not messages:
            return
        own = self.own_sysid
        sysid = messages[0].src_sysid
        one_vehicle = True
        for msg in messages:
            if msg.src_sysid != sysid:
                one_vehicle = False
                break
        if one_vehicle:  # the normal case: one route, one count for the datagram's frames
            if sysid == own:  # our own echo on a shared bus
                return
            # One stamp, one recorder call for the frames of a datagram: they arrived together.
            self._recorder.record_mavlink_many(Direction.RX, [(sysid, r) for r in raws], self._time_ns())
            self._peer_of_sysid[sysid] = peer
            self.rx_count[sysid] += len(messages)
        else:
            if any(m.src_sysid == own for m in messages):  # our own echo on a shared bus
                kept = [(r, m) for r, m in zip(raws, messages) if m.src_sysid != own]
                if not kept:
                    return
                raws, messages = [r for r, _ in kept], [m for _, m in kept]
            self._recorder.record_mavlink_many(
                Direction.RX, [(m.src_sysid, r) for m, r in zip(messages, raws)], self._time_ns()
            )
            peers = self._peer_of_sysid
            rx = self.rx_count
            for msg in messages:
                peers[msg.src_sysid] = peer
                rx[msg.src_sysid] += 1
        for handler in tuple(self._datagram_handlers):
            try:
                handler(messages)
            except Exception:  # one bad handler must not kill the receive path
                log.exception("datagram handler failed on %s", ", ".join(m.name for m in messages))
        handlers = self._handlers
        if handlers:
            for msg in messages:
                for handler in tuple(handlers):
                    try:
                        handler(msg)
                    except Exception:  # one bad handler must not kill the receive path
                        log.exception("message handler failed on %s", msg.name)

    def send(self, spec: MessageSpec, target_sysid: int) -> bool:
        """Encode and send ``spec`` for vehicle ``target_sysid``; returns False if unroutable."""
        peer = self._peer_of_sysid.get(target_sysid) or self._transport.default_peer
        peers = [peer] if peer is not None else list(self._codecs)
        if not peers:
            self.unroutable += 1
            return False
        for p in peers:
            raw, data = self._codec(p).encode(spec)
            self._transport.send(data, p)
            self.tx_count[target_sysid] += 1
            self._recorder.record_mavlink(Direction.TX, target_sysid, raw, self._time_ns())
        return True
