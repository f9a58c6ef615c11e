"""Byte transports for the vehicle's MAVLink link: datagrams or streams plus a peer address.

A link is named by a connection URL as every MAVLink tool takes it
(SPEC §7, CONTRIBUTING.md "Links are connection URLs"):

* ``udpin:HOST:PORT`` (also ``udp:``) -- bind and listen; reply to whoever
  spoke (the vehicle knows no peer until it hears one, as a GCS-side
  ``udpin`` listener of PX4 SITL).
* ``udpout:HOST:PORT`` -- send to a fixed peer from an ephemeral port and
  accept replies on it (PX4 SITL's default towards ``127.0.0.1:14540``).
* ``tcpin:HOST:PORT`` -- TCP server (ArduPilot SITL's ``tcp:5760``), any
  number of clients.
* ``tcp:HOST:PORT`` -- TCP client, reconnecting every second while the
  server is absent.

``scheme://host:port`` (MAVSDK spelling) is accepted too. Every transport is
non-blocking and exposes its file descriptors so one ``select`` call can
wait on many links and the loop's wake-up pipe. Nothing here knows MAVLink.
"""

from __future__ import annotations

import errno
import select
import socket
from abc import ABC, abstractmethod
from typing import Callable, Hashable

from clikit.errors import UserError
from mavwire.urls import LinkScheme, LinkUrl

Peer = Hashable
"""Opaque peer address: ``(host, port)`` for UDP, a connection id for TCP."""

_MAX_DATAGRAM = 65535
_MAX_READS_PER_POLL = 256


_SIMULATED = (LinkScheme.UDP_IN, LinkScheme.UDP_OUT, LinkScheme.TCP_IN, LinkScheme.TCP_OUT)


def parse_link_url(url: str) -> LinkUrl:
    """Parse ``scheme:host:port`` / ``scheme://host:port`` (:mod:`mavwire.urls`); raise
    :class:`UserError` naming the problem, also for the links a simulator has none of."""
    try:
        parsed = LinkUrl.parse(url, mavsdk_style=True)
    except ValueError as exc:
        raise UserError(f"--mavlink {str(exc).removeprefix('link URL ')}") from None
    if parsed.scheme is LinkScheme.SERIAL:
        raise UserError(
            f"--mavlink {url!r}: serial links are not supported by the simulator; use udpin/udpout/tcpin/tcp"
        )
    if parsed.scheme not in _SIMULATED:
        raise UserError(
            f"--mavlink {url!r}: {parsed.scheme.value} is not supported by the simulator; use udpin/udpout/tcpin/tcp"
        )
    return parsed


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


class Transport(ABC):
    """Non-blocking byte link to zero or more peers."""

    framed: bool
    """True for datagram links: every received chunk holds whole MAVLink frames."""

    @abstractmethod
    def filenos(self) -> list[int]:
        """File descriptors to wait on for readability."""

    @abstractmethod
    def receive(self) -> list[tuple[bytes, Peer]]:
        """Drain what is readable now (never blocks); ``[]`` if nothing."""

    @abstractmethod
    def send(self, data: bytes, peer: Peer) -> None:
        """Send to one peer; errors of an unreachable peer are swallowed (UDP semantics)."""

    @abstractmethod
    def peers(self) -> tuple[Peer, ...]:
        """Peers the link sends to now."""

    def poll(self) -> None:
        """Housekeeping (reconnects); called once per loop turn."""

    @abstractmethod
    def close(self) -> None:
        """Release the sockets (idempotent)."""

    @property
    def local_address(self) -> tuple:
        """``(host, port)`` the link is bound to (useful with port 0)."""
        raise NotImplementedError


def _always_queued(_timeout_ms: int) -> bool:
    return True


class UdpTransport(Transport):
    """UDP in (bind, learn peers) or out (fixed peer, learn others that reply)."""

    framed = True

    def __init__(self, url: LinkUrl, *, max_peers: int = 8) -> None:
        self._sock = socket.socket(_family(url.host), socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        try:  # room for bursts (a GCS's parameter writes, a flood) between two loop wake-ups
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        self._fixed: Peer | None = None
        try:
            if url.scheme is LinkScheme.UDP_IN:
                # No SO_REUSEADDR: two vehicles on one port must be an error, not a silent share.
                self._sock.bind((url.host, url.port))
            else:
                self._fixed = (url.host, url.port)
                self._sock.bind(("::" if _family(url.host) == socket.AF_INET6 else "0.0.0.0", 0))
        except OSError as exc:
            self._sock.close()
            raise UserError(f"--mavlink {url}: cannot bind: {exc.strerror}") from None
        self._learned: list[Peer] = []
        self._max_peers = max_peers
        self._queued: Callable[[int], object] = _always_queued
        """``_queued(0)``: the socket's events now, without waiting (falsy: nothing to read); where
        there is no ``poll()`` (Windows), always truthy: every read is tried."""
        if hasattr(select, "poll"):
            poller = select.poll()
            poller.register(self._sock.fileno(), select.POLLIN)  # errors and hang-ups are always reported
            self._queued = poller.poll

    def filenos(self) -> list[int]:
        return [self._sock.fileno()]

    def receive(self) -> list[tuple[bytes, Peer]]:
        out: list[tuple[bytes, Peer]] = []
        recvfrom = self._sock.recvfrom
        queued = self._queued
        for i in range(_MAX_READS_PER_POLL):
            # After the first read, ask whether another datagram (or a socket error) is queued before
            # reading: a read of an empty socket raises, and raising costs four times this poll. Asked
            # or not, the datagrams read are the same.
            if i and not queued(0):
                break
            try:
                data, addr = recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable reported on a later recv: ignore
                continue
            peer = addr[:2]
            if peer != self._fixed and peer not in self._learned:
                self._learned.append(peer)
                del self._learned[: max(0, len(self._learned) - self._max_peers)]
            out.append((data, peer))
        return out

    def send(self, data: bytes, peer: Peer) -> None:
        try:
            self._sock.sendto(data, peer)
        except OSError:
            pass

    def peers(self) -> tuple[Peer, ...]:
        fixed = (self._fixed,) if self._fixed is not None else ()
        return fixed + tuple(self._learned)

    def close(self) -> None:
        self._sock.close()

    @property
    def local_address(self) -> tuple:
        return self._sock.getsockname()[:2]


class TcpServerTransport(Transport):
    """TCP server: each accepted connection is a peer."""

    framed = False

    def __init__(self, url: LinkUrl, *, max_clients: int = 8) -> None:
        self._listen = socket.socket(_family(url.host), socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listen.bind((url.host, url.port))
            self._listen.listen(max_clients)
        except OSError as exc:
            self._listen.close()
            raise UserError(f"--mavlink {url}: cannot listen: {exc.strerror}") from None
        self._listen.setblocking(False)
        self._clients: dict[int, socket.socket] = {}
        self._max_clients = max_clients

    def filenos(self) -> list[int]:
        return [self._listen.fileno(), *self._clients]

    def receive(self) -> list[tuple[bytes, Peer]]:
        try:
            while len(self._clients) < self._max_clients:
                conn, _ = self._listen.accept()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._clients[conn.fileno()] = conn
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            pass
        out: list[tuple[bytes, Peer]] = []
        for fd, conn in list(self._clients.items()):
            out.extend((data, fd) for data in _drain_stream(conn, lambda c=conn, f=fd: self._drop(f)))
        return out

    def _drop(self, fd: int) -> None:
        conn = self._clients.pop(fd, None)
        if conn is not None:
            conn.close()

    def send(self, data: bytes, peer: Peer) -> None:
        conn = self._clients.get(peer)  # type: ignore[arg-type]
        if conn is None:
            return
        try:
            conn.sendall(data)
        except (BlockingIOError, InterruptedError):
            pass  # a client that cannot keep up loses telemetry, as on a radio link
        except OSError:
            self._drop(peer)  # type: ignore[arg-type]

    def peers(self) -> tuple[Peer, ...]:
        return tuple(self._clients)

    def close(self) -> None:
        for fd in list(self._clients):
            self._drop(fd)
        self._listen.close()

    @property
    def local_address(self) -> tuple:
        return self._listen.getsockname()[:2]


class TcpClientTransport(Transport):
    """TCP client that (re)connects to a server, at most once per ``retry_s`` (monotonic clock)."""

    framed = False
    _PEER = "tcp-server"

    def __init__(self, url: LinkUrl, *, monotonic: Callable[[], float], retry_s: float = 1.0) -> None:
        self._url = url
        self._monotonic = monotonic
        self._retry_s = retry_s
        self._sock: socket.socket | None = None
        self._connected = False
        self._next_try_s = 0.0

    def poll(self) -> None:
        if self._sock is not None:
            if not self._connected:
                err = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
                if err == 0:
                    try:
                        self._sock.getpeername()
                        self._connected = True
                    except OSError:
                        pass
                elif err not in (errno.EINPROGRESS, errno.EALREADY):
                    self._reset()
            return
        now = self._monotonic()
        if now < self._next_try_s:
            return
        self._next_try_s = now + self._retry_s
        sock = socket.socket(_family(self._url.host), socket.SOCK_STREAM)
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        err = sock.connect_ex((self._url.host, self._url.port))
        if err not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            sock.close()
            return
        self._sock = sock
        self._connected = err == 0

    def _reset(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None
        self._connected = False

    def filenos(self) -> list[int]:
        return [self._sock.fileno()] if self._sock is not None and self._connected else []

    def receive(self) -> list[tuple[bytes, Peer]]:
        if self._sock is None or not self._connected:
            return []
        return [(data, self._PEER) for data in _drain_stream(self._sock, self._reset)]

    def send(self, data: bytes, peer: Peer) -> None:
        if self._sock is None or not self._connected:
            return
        try:
            self._sock.sendall(data)
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._reset()

    def peers(self) -> tuple[Peer, ...]:
        return (self._PEER,) if self._connected else ()

    def close(self) -> None:
        self._reset()


def _drain_stream(conn: socket.socket, on_closed: Callable[[], None]) -> list[bytes]:
    chunks: list[bytes] = []
    for _ in range(_MAX_READS_PER_POLL):
        try:
            data = conn.recv(_MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:
            on_closed()
            break
        if not data:
            on_closed()
            break
        chunks.append(data)
    return chunks


def open_transport(url: LinkUrl, *, monotonic: Callable[[], float]) -> Transport:
    """Open the transport a URL names. Raises :class:`UserError` if the port cannot be bound."""
    if url.scheme in (LinkScheme.UDP_IN, LinkScheme.UDP_OUT):
        return UdpTransport(url)
    if url.scheme is LinkScheme.TCP_IN:
        return TcpServerTransport(url)
    return TcpClientTransport(url, monotonic=monotonic)
