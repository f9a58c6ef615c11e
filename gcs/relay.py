"""Fault-injecting UDP relay for MAVLink links: loss, delay, jitter, duplicates, reordering, blackouts.

Two layers, as everywhere in the ground station:

* :class:`FaultChannel` — the pure core for one direction: a seeded
  ``numpy.random.Generator`` decides per datagram loss, delay + jitter,
  duplication and reordering; a ``blackout`` switch drops everything (100 %
  loss) and can be toggled at any time. It holds datagrams with their due
  times and hands them back from :meth:`FaultChannel.pop_due`; it never
  touches a socket or a clock, the caller passes ``now_s``.
* :class:`UdpRelay` — the asyncio edge: two UDP endpoints, the *listen* side
  and the *to* side, each a pymavlink-style URL. A ``udpin:HOST:PORT``
  endpoint binds that address and learns its peer from the last datagram it
  received (as MAVLink tools do); a ``udpout:HOST:PORT`` endpoint sends to
  that fixed address from an ephemeral port and receives the replies there.
  Datagrams received on one side are passed through that direction's
  :class:`FaultChannel` and sent out of the other side.

Composition with the project's defaults (vehicle ``i`` sends ``udpout`` to
the ground station's ``udpin`` on 14540+i): start the vehicle with
``--mavlink udpout:127.0.0.1:P_v``, the relay with ``--listen
udpin:127.0.0.1:P_v --to udpout:127.0.0.1:P_g`` and the ground station with
``--vehicle udpin:127.0.0.1:P_g``. The relay learns the vehicle's address
from its first packet; the ground station learns the relay's ``to``-side
port and replies there; replies are forwarded to the vehicle's learned
address.

Times are in the injected clock's seconds (:meth:`now_s`); with
:class:`gcs.clock.ScaledClock` ``(S)`` a delay is in simulated seconds of
vehicles running ``--speedup S``. Library code: nothing here prints.
"""

from __future__ import annotations

import asyncio
import heapq
import math
import socket
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np

from mavwire.urls import LinkScheme, LinkUrl

#: A datagram selected for reordering waits for the next datagram of its direction to overtake it,
#: but no longer than this after its own due time (a quiet link must not keep it forever), s.
REORDER_MAX_HOLD_S = 0.1


class Direction(Enum):
    """Direction through the relay."""

    LISTEN_TO_TARGET = "listen_to_target"  # from the --listen side's peer to the --to side's peer
    TARGET_TO_LISTEN = "target_to_listen"  # replies back


@dataclass(frozen=True)
class FaultConfig:
    """Fault model of one direction. Probabilities are per datagram, in [0, 1]."""

    loss: float = 0.0
    """Probability that a datagram is dropped."""
    delay_s: float = 0.0
    """Constant one-way latency added to every datagram, clock seconds (>= 0)."""
    jitter_s: float = 0.0
    """Extra latency uniform in [-jitter_s, +jitter_s] around ``delay_s`` (clipped at 0), clock seconds.
    Jitter alone keeps datagrams in order (a queue with variable latency); use ``reorder`` for reordering."""
    duplicate: float = 0.0
    """Probability that a delivered datagram is delivered twice."""
    reorder: float = 0.0
    """Probability that a datagram is held back until the next datagram of its direction has been
    delivered (then it follows it), at most ``REORDER_MAX_HOLD_S`` late."""

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        for name in ("delay_s", "jitter_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass
class ChannelStats:
    """Counters of one direction (datagrams)."""

    packets_in: int = 0
    """Datagrams that entered the channel."""
    packets_out: int = 0
    """Datagrams handed out for sending (duplicates included)."""
    dropped: int = 0
    """Datagrams dropped: random loss, blackout and no peer to send to."""
    dropped_blackout: int = 0
    """Of ``dropped``: during a blackout."""
    dropped_no_peer: int = 0
    """Of ``dropped``: the destination side had not learned a peer yet (counted by the edge)."""
    duplicated: int = 0
    """Extra copies made."""
    reordered: int = 0
    """Datagrams held back to be overtaken."""

    def as_dict(self) -> dict[str, int]:
        return {
            "in": self.packets_in,
            "out": self.packets_out,
            "dropped": self.dropped,
            "dropped_blackout": self.dropped_blackout,
            "dropped_no_peer": self.dropped_no_peer,
            "duplicated": self.duplicated,
            "reordered": self.reordered,
        }


class FaultChannel:
    """One direction of the relay: random faults on a queue of datagrams. Pure: no I/O, no clock.

    Each datagram consumes exactly four uniform draws from ``rng`` (loss, duplicate, reorder,
    jitter), so the outcome of datagram ``k`` depends only on the seed and ``k``.
    """

    def __init__(self, config: FaultConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.blackout = False
        """100 % loss while True (toggle at any time)."""
        self.stats = ChannelStats()
        self._rng = rng
        self._queue: list[tuple[float, int, bytes]] = []  # (due_s, sequence, payload), a heap
        self._seq = 0
        self._last_due_s = -math.inf
        self._held: tuple[bytes, float] | None = None  # (payload, latest release time)

    def push(self, payload: bytes, now_s: float) -> None:
        """A datagram arrives at ``now_s`` (clock seconds)."""
        self.stats.packets_in += 1
        u_loss, u_dup, u_reorder, u_jitter = self._rng.random(4)
        if self.blackout:
            self.stats.dropped += 1
            self.stats.dropped_blackout += 1
            return
        if u_loss < self.config.loss:
            self.stats.dropped += 1
            return
        jitter_s = (2.0 * u_jitter - 1.0) * self.config.jitter_s
        # FIFO with variable latency: never due before the previous datagram.
        due_s = max(now_s + max(0.0, self.config.delay_s + jitter_s), self._last_due_s)
        self._last_due_s = due_s
        copies = 2 if u_dup < self.config.duplicate else 1
        self.stats.duplicated += copies - 1
        if u_reorder < self.config.reorder and self._held is None:
            self.stats.reordered += 1
            self._held = (payload, due_s + REORDER_MAX_HOLD_S)
            for _ in range(copies - 1):
                self._schedule(payload, due_s)  # the duplicate goes on time; the original is late
            return
        for _ in range(copies):
            self._schedule(payload, due_s)
        if self._held is not None:  # this datagram overtakes the held one, which follows it
            self._schedule(self._held[0], due_s)
            self._held = None

    def pop_due(self, now_s: float) -> list[bytes]:
        """Datagrams due at ``now_s``, in delivery order; counted as sent."""
        if self._held is not None and self._held[1] <= now_s:
            self._schedule(self._held[0], self._held[1])
            self._held = None
        out = []
        while self._queue and self._queue[0][0] <= now_s:
            out.append(heapq.heappop(self._queue)[2])
        self.stats.packets_out += len(out)
        return out

    def next_due_s(self) -> float | None:
        """When the next datagram is due (clock seconds), or None if nothing is pending."""
        times = [self._queue[0][0]] if self._queue else []
        if self._held is not None:
            times.append(self._held[1])
        return min(times) if times else None

    def pending(self) -> int:
        """Datagrams waiting (held back included)."""
        return len(self._queue) + (self._held is not None)

    def _schedule(self, payload: bytes, due_s: float) -> None:
        heapq.heappush(self._queue, (due_s, self._seq, payload))
        self._seq += 1


def fault_channels(
    config: FaultConfig | dict[Direction, FaultConfig], seed: int | None
) -> dict[Direction, FaultChannel]:
    """One channel per direction with independent generators spawned from ``seed``.

    ``config`` is one model for both directions or one per direction.
    """
    configs = config if isinstance(config, dict) else {d: config for d in Direction}
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(Direction))]
    return {d: FaultChannel(configs[d], rng) for d, rng in zip(Direction, rngs)}


# ---------------------------------------------------------------------------------------------
# The edge: sockets.


class RelayClock(Protocol):
    """What the relay needs of a clock (:class:`gcs.clock.ScaledClock` fits)."""

    def now_s(self) -> float:
        """Monotonic clock seconds."""

    def wall_s(self, clock_s: float) -> float:
        """Wall seconds that ``clock_s`` clock seconds take."""


@dataclass(frozen=True)
class Endpoint:
    """One side of the relay, from a URL: ``udpin`` binds and learns its peer, ``udpout`` has a fixed peer."""

    bind: tuple[str, int]
    fixed_peer: tuple[str, int] | None

    @classmethod
    def parse(cls, url: str) -> Endpoint:
        """``ValueError`` naming the problem if ``url`` is not ``udpin:``/``udp:``/``udpout:HOST:PORT``."""
        parsed = LinkUrl.parse(url)
        if parsed.scheme is LinkScheme.UDP_IN:
            return cls((parsed.host, parsed.port), None)
        if parsed.scheme is LinkScheme.UDP_OUT:
            if parsed.port == 0:
                raise ValueError(f"link URL {url!r}: udpout needs a destination port, not 0")
            any_host = "::" if ":" in parsed.host else "0.0.0.0"
            local = "::1" if parsed.host == "::1" else ("127.0.0.1" if parsed.host.startswith("127.") else any_host)
            return cls((local, 0), (parsed.host, parsed.port))
        raise ValueError(f"link URL {url!r}: the relay speaks UDP only (udpin:HOST:PORT or udpout:HOST:PORT)")


class _Side(asyncio.DatagramProtocol):
    def __init__(self, relay: UdpRelay, direction_in: Direction, fixed_peer) -> None:
        self.relay = relay
        self.direction_in = direction_in
        self.peer = fixed_peer
        self.learns = fixed_peer is None
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        if self.learns:
            self.peer = addr[:2]
        self.relay._received(self.direction_in, data)

    def error_received(self, exc: Exception) -> None:
        self.relay.send_errors += 1  # e.g. ICMP port unreachable while the peer is not up yet


class UdpRelay:
    """Bidirectional fault-injecting UDP relay between two endpoints (see the module docstring).

    Use as ``async with UdpRelay(listen_url, to_url, config, seed=...) as relay:``; the relay
    forwards until the block ends. :attr:`blackout` toggles 100 % loss per direction at runtime.
    :meth:`stats` returns the counters. Datagrams towards a side that has no peer yet are dropped
    and counted (``dropped_no_peer``). ``OSError`` from binding propagates from ``open``.
    """

    def __init__(
        self,
        listen_url: str,
        to_url: str,
        config: FaultConfig | dict[Direction, FaultConfig],
        *,
        seed: int | None = None,
        clock: RelayClock | None = None,
    ) -> None:
        from gcs.clock import ScaledClock

        self._endpoints = (Endpoint.parse(listen_url), Endpoint.parse(to_url))
        self.channels = fault_channels(config, seed)
        self.clock = clock if clock is not None else ScaledClock(1.0)
        self.send_errors = 0
        self._sides: list[_Side] = []
        self._wake = asyncio.Event()
        self._task: asyncio.Task | None = None

    @property
    def listen_address(self) -> tuple[str, int]:
        """Bound address of the listen side (after ``open``; port 0 in the URL picks a free port)."""
        return self._sides[0].transport.get_extra_info("sockname")[:2]

    @property
    def to_address(self) -> tuple[str, int]:
        """Bound (local) address of the to side, the address its peer sees us at."""
        return self._sides[1].transport.get_extra_info("sockname")[:2]

    def peer(self, direction_out: Direction) -> tuple[str, int] | None:
        """Where datagrams going ``direction_out`` are sent (None until learned)."""
        return self._side_out(direction_out).peer

    def set_blackout(self, direction: Direction | None, on: bool) -> None:
        """Switch 100 % loss on or off for one direction (None: both)."""
        for d in Direction if direction is None else (direction,):
            self.channels[d].blackout = on

    def stats(self) -> dict[str, dict[str, int]]:
        """Counters per direction: ``{direction.value: {"in", "out", "dropped", ...}}``."""
        return {d.value: self.channels[d].stats.as_dict() for d in Direction}

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        directions_in = (Direction.LISTEN_TO_TARGET, Direction.TARGET_TO_LISTEN)
        try:
            for endpoint, direction_in in zip(self._endpoints, directions_in):
                family = socket.AF_INET6 if ":" in endpoint.bind[0] else socket.AF_INET
                sock = socket.socket(family, socket.SOCK_DGRAM)
                try:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                    sock.bind(endpoint.bind)
                except OSError:
                    sock.close()
                    raise
                _, side = await loop.create_datagram_endpoint(
                    lambda e=endpoint, d=direction_in: _Side(self, d, e.fixed_peer), sock=sock
                )
                self._sides.append(side)
        except BaseException:
            await self.close()
            raise
        self._task = asyncio.create_task(self._pump(), name="relay-pump")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        for side in self._sides:
            if side.transport is not None:
                side.transport.close()
        self._sides = []

    async def __aenter__(self) -> UdpRelay:
        await self.open()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    def _side_out(self, direction: Direction) -> _Side:
        return self._sides[1] if direction is Direction.LISTEN_TO_TARGET else self._sides[0]

    def _received(self, direction: Direction, data: bytes) -> None:
        channel = self.channels[direction]
        channel.push(data, self.clock.now_s())
        self._flush(self.clock.now_s())
        if channel.pending():
            self._wake.set()

    def _flush(self, now_s: float) -> None:
        for direction, channel in self.channels.items():
            due = channel.pop_due(now_s)
            if not due:
                continue
            side = self._side_out(direction)
            if side.peer is None or side.transport is None:
                channel.stats.packets_out -= len(due)
                channel.stats.dropped += len(due)
                channel.stats.dropped_no_peer += len(due)
                continue
            for payload in due:
                side.transport.sendto(payload, side.peer)

    async def _pump(self) -> None:
        """Send delayed datagrams when due; sleeps until the next due time or a new datagram."""
        while True:
            now_s = self.clock.now_s()
            self._flush(now_s)
            dues = [t for t in (c.next_due_s() for c in self.channels.values()) if t is not None]
            self._wake.clear()
            timeout = self.clock.wall_s(min(dues) - now_s) if dues else None
            try:
                await asyncio.wait_for(self._wake.wait(), timeout)
            except asyncio.TimeoutError:
                pass
