"""One MAVLink link of the vehicle: transport + codec + per-peer decoders.

The session knows nothing of flight: it turns received bytes into
:class:`~vehicle_sim.mavlink.codec.Inbound` messages (dropping and counting
bad ones) and sends :class:`~vehicle_sim.mavlink.codec.MessageSpec` to every
peer of the link, or to one. Whether it has heard anyone yet is exposed for
the ArduPilot quirk "stream only after a packet arrived on the link".
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from vehicle_sim.mavlink.codec import Codec, DecodeStats, Inbound, MessageSpec, PeerDecoder
from vehicle_sim.mavlink.transport import Peer, Transport

log = logging.getLogger(__name__)

#: Largest datagram :meth:`LinkSession.send_many` builds (below an Ethernet MTU's 1472-byte UDP payload).
DATAGRAM_BUDGET_BYTES = 1200


@dataclass
class LinkStats:
    """Totals over all peers of the link."""

    frames_ok: int = 0
    bad_crc: int = 0
    malformed: int = 0
    unknown_id: int = 0
    signature_rejected: int = 0
    truncated: int = 0
    sent: int = 0
    encode_errors: int = 0


class LinkSession:
    """Decode from / encode to every peer of one transport."""

    def __init__(self, transport: Transport, codec: Codec) -> None:
        self.transport = transport
        self.codec = codec
        self._decoders: dict[Peer, PeerDecoder] = {}
        self._sent = 0
        self._encode_errors = 0
        self._next_rejected_report = 1
        self._signing = codec.signing  # fixed for the codec's life
        self.heard_from_peer = False
        """True once a valid (accepted) MAVLink frame arrived on this link."""

    def receive(self) -> list[tuple[Inbound, Peer]]:
        """Drain the transport and decode (never blocks, never raises on bad input)."""
        out: list[tuple[Inbound, Peer]] = []
        framed = self.transport.framed
        decoders = self._decoders
        for data, peer in self.transport.receive():
            dec = decoders.get(peer)
            if dec is None:
                dec = decoders[peer] = self.codec.decoder()
            for msg in dec.feed(data, framed=framed):
                out.append((msg, peer))
        if out:
            self.heard_from_peer = True
        if self._signing:
            self._log_rejected_signatures()
        return out

    def _log_rejected_signatures(self) -> None:
        """Warn when the count of unsigned/forged/replayed frames reaches 1, 2, 4, 8, ... (bounded log volume)."""
        if not self._signing:
            return
        rejected = sum(dec.stats.signature_rejected for dec in self._decoders.values())
        if rejected >= self._next_rejected_report:
            log.warning("signing: %d unsigned, wrongly signed or replayed frame(s) dropped on this link", rejected)
            while self._next_rejected_report <= rejected:
                self._next_rejected_report *= 2

    def encode(self, spec: MessageSpec) -> bytes | None:
        try:
            return self.codec.encode(spec)
        except Exception:  # noqa: BLE001 - a bad field value must not take the vehicle down
            self._encode_errors += 1
            log.exception("cannot encode %s", spec.name)
            return None

    def send(self, spec: MessageSpec, peer: Peer | None = None) -> None:
        """Send to ``peer``, or to every peer of the link if None."""
        data = self.encode(spec)
        if data is not None:
            self.send_bytes(data, peer)

    def send_many(self, specs: list[MessageSpec], peer: Peer | None = None) -> None:
        """Send several messages packed into as few datagrams as fit :data:`DATAGRAM_BUDGET_BYTES`.

        What PX4 does with the messages of one loop iteration (its UDP link collects them in one
        buffer and sends it once): fewer datagrams for the same frames, and receivers split them.
        """
        encode = self.codec.encode
        frames: list[bytes] = []
        for spec in specs:
            try:
                frames.append(encode(spec))
            except Exception:  # noqa: BLE001 - as encode(): a bad field value must not take the vehicle down
                self._encode_errors += 1
                log.exception("cannot encode %s", spec.name)
        self.send_frames(frames, peer)

    def send_frames(self, frames: list[bytes], peer: Peer | None = None) -> None:
        """Send encoded frames (in order) in as few datagrams as fit :data:`DATAGRAM_BUDGET_BYTES`."""
        batch: list[bytes] = []
        size = 0
        for data in frames:
            if size + len(data) > DATAGRAM_BUDGET_BYTES and batch:
                self._send_joined(batch, peer)
                batch, size = [], 0
            batch.append(data)
            size += len(data)
        if batch:
            self._send_joined(batch, peer)

    def _send_joined(self, frames: list[bytes], peer: Peer | None) -> None:
        self.send_bytes(frames[0] if len(frames) == 1 else b"".join(frames), peer)
        self._sent += len(frames) - 1  # send_bytes counted one

    def send_packed(self, data: bytes, frames: int) -> None:
        """Send ``frames`` frames packed elsewhere (their sequence numbers taken from this link's codec,
        :meth:`~vehicle_sim.mavlink.codec.Codec.take_seq`) as one datagram to every peer."""
        self.send_bytes(data)
        self._sent += frames - 1  # send_bytes counted one

    def send_bytes(self, data: bytes, peer: Peer | None = None) -> None:
        peers = self.transport.peers() if peer is None else (peer,)
        for p in peers:
            self.transport.send(data, p)
        self._sent += 1

    def stats(self) -> LinkStats:
        total = LinkStats(sent=self._sent, encode_errors=self._encode_errors)
        for dec in self._decoders.values():
            s: DecodeStats = dec.stats
            total.frames_ok += s.frames_ok
            total.bad_crc += s.bad_crc
            total.malformed += s.malformed
            total.unknown_id += s.unknown_id
            total.signature_rejected += s.signature_rejected
            total.truncated += s.truncated
        return total

    def close(self) -> None:
        self.transport.close()
