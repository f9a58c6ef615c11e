"""Byte transports from pymavlink-style connection strings (parsed by :mod:`mavwire.urls`).

Supported URLs (as MAVProxy/mavutil take them):

* ``udpin:HOST:PORT`` (also ``udp:``) — listen; peers are whoever sends to us,
  replies go back to each peer's address.
* ``udpout:HOST:PORT`` — send to HOST:PORT from an ephemeral port; replies
  come back to that port. ``udpbcast:HOST:PORT`` the same, to a broadcast address.
* ``tcp:HOST:PORT`` — connect to a TCP server (e.g. ArduPilot SITL on 5760).
* ``tcpin:HOST:PORT`` — accept TCP clients.
* ``DEVICE[:BAUD]`` or ``DEVICE,BAUD`` — a serial port (pyserial), e.g.
  ``/dev/ttyACM0:57600``.

A transport moves bytes plus a peer address; it knows nothing about MAVLink.
Received bytes go to the ``on_data(data, peer)`` callback, called on the
event loop. ``send`` never blocks.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import socket
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable

from mavwire.urls import LinkScheme, LinkUrl

Peer = tuple  # transport-specific peer address (host, port) or ("serial", device)
DataCallback = Callable[[bytes, Peer], None]


def open_error_text(url: LinkUrl, exc: OSError) -> str:
    """One line saying why ``url`` could not be opened (pure): a taken port is named as such."""
    if exc.errno == errno.EADDRINUSE:
        proto = "tcp" if url.scheme in (LinkScheme.TCP_IN, LinkScheme.TCP_OUT) else "udp"
        return (
            f"{url.text}: {proto} port {url.port} on {url.host} is already in use by another program "
            "(a second ground station, MAVProxy?): stop it or choose another port"
        )
    return f"{url.text}: {exc.strerror or exc}"


class Transport(ABC):
    """Bytes to and from peers. ``open`` before use, ``close`` when done."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self.on_data: DataCallback = lambda data, peer: None

    @property
    def default_peer(self) -> Peer | None:
        """The peer sends go to when no peer has been heard yet (udpout, tcp, serial)."""
        return None

    @abstractmethod
    async def open(self) -> None: ...

    @abstractmethod
    def send(self, data: bytes, peer: Peer) -> None: ...

    @abstractmethod
    async def close(self) -> None: ...

    @property
    def local_port(self) -> int | None:
        """The bound local port for UDP transports (useful with port 0)."""
        return None


#: Socket receive buffer asked for (the kernel caps it at net.core.rmem_max). Small
#: datagrams cost ~1 kB of buffer each; the default ~200 kB holds well under a second
#: of a busy formation's telemetry if the ground station is briefly starved of CPU.
UDP_RCVBUF_BYTES = 4 << 20
#: Datagrams read per wake-up before yielding to the event loop.
UDP_READ_BATCH = 256


class UdpTransport(Transport):
    """``udpin`` (bind HOST:PORT) or ``udpout`` (send to HOST:PORT).

    Reads with ``loop.add_reader`` and drains up to ``UDP_READ_BATCH``
    datagrams per wake-up (asyncio's datagram transport reads one per loop
    iteration, which falls behind a busy link). Sends never block: a full
    send buffer drops the datagram and counts it in ``send_errors``.
    """

    def __init__(self, url: LinkUrl) -> None:
        super().__init__(url)
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.send_errors = 0

    @property
    def default_peer(self) -> Peer | None:
        return (self.url.host, self.url.port) if self.url.scheme in (LinkScheme.UDP_OUT, LinkScheme.UDP_BCAST) else None

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        host = self.url.host
        infos = await self._loop.getaddrinfo(host, self.url.port, type=socket.SOCK_DGRAM)
        family, _, _, _, addr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
            if self.url.scheme is LinkScheme.UDP_IN:
                # No SO_REUSEADDR: a second ground station on the same port must fail here, not
                # silently share the port and mix two fleets' traffic.
                sock.bind(addr)
            else:
                if self.url.scheme is LinkScheme.UDP_BCAST:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
                sock.bind(("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0))
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        self._loop.add_reader(sock.fileno(), self._read_ready)

    def _read_ready(self) -> None:
        sock = self._sock
        if sock is None:
            return
        recvfrom = sock.recvfrom
        on_data = self.on_data
        for _ in range(UDP_READ_BATCH):
            try:
                data, addr = recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable before a peer is up: not an error for a link
                self.send_errors += 1
                return
            # The peer is (host, port): IPv4's address as it comes, IPv6's without flow and scope ids.
            on_data(data, addr if len(addr) == 2 else (addr[0], addr[1]))

    @property
    def local_port(self) -> int | None:
        return None if self._sock is None else self._sock.getsockname()[1]

    def send(self, data: bytes, peer: Peer) -> None:
        if self._sock is None:
            return
        try:
            self._sock.sendto(data, peer)
        except (BlockingIOError, InterruptedError, OSError):
            self.send_errors += 1

    async def close(self) -> None:
        if self._sock is not None:
            if self._loop is not None:
                self._loop.remove_reader(self._sock.fileno())
            self._sock.close()
            self._sock = None


class TcpTransport(Transport):
    """``tcp`` (connect) or ``tcpin`` (accept clients); each connection is a peer."""

    def __init__(self, url: LinkUrl) -> None:
        super().__init__(url)
        self._writers: dict[Peer, asyncio.StreamWriter] = {}
        self._tasks: set[asyncio.Task] = set()
        self._server: asyncio.Server | None = None

    @property
    def default_peer(self) -> Peer | None:
        return (self.url.host, self.url.port) if self.url.scheme is LinkScheme.TCP_OUT else None

    async def open(self) -> None:
        if self.url.scheme is LinkScheme.TCP_OUT:
            reader, writer = await asyncio.open_connection(self.url.host, self.url.port)
            self._adopt((self.url.host, self.url.port), reader, writer)
        else:

            async def accept(reader, writer):
                addr = writer.get_extra_info("peername")
                self._adopt((addr[0], addr[1]), reader, writer)

            self._server = await asyncio.start_server(accept, self.url.host, self.url.port)

    def _adopt(self, peer: Peer, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers[peer] = writer

        async def pump() -> None:
            try:
                while data := await reader.read(4096):
                    self.on_data(data, peer)
            finally:
                self._writers.pop(peer, None)
                writer.close()

        task = asyncio.get_running_loop().create_task(pump())
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def send(self, data: bytes, peer: Peer) -> None:
        writer = self._writers.get(peer)
        if writer is not None and not writer.is_closing():
            writer.write(data)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(BaseException):
                await task
        for writer in list(self._writers.values()):
            writer.close()
        self._writers.clear()


class SerialTransport(Transport):
    """A serial device read by a background thread (pyserial)."""

    def __init__(self, url: LinkUrl) -> None:
        super().__init__(url)
        self._port = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def default_peer(self) -> Peer | None:
        return ("serial", self.url.host)

    async def open(self) -> None:
        import serial  # pyserial, a pymavlink dependency

        loop = asyncio.get_running_loop()
        self._port = serial.Serial(self.url.host, self.url.port, timeout=0.1)
        peer = self.default_peer

        def reader() -> None:
            while not self._stop.is_set():
                data = self._port.read(4096)
                if data:
                    loop.call_soon_threadsafe(self.on_data, data, peer)

        self._thread = threading.Thread(target=reader, name=f"serial {self.url.host}", daemon=True)
        self._thread.start()

    def send(self, data: bytes, peer: Peer) -> None:
        if self._port is not None:
            self._port.write(data)

    async def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            await asyncio.get_running_loop().run_in_executor(None, self._thread.join, 1.0)
        if self._port is not None:
            self._port.close()


def make_transport(url: LinkUrl) -> Transport:
    if url.scheme in (LinkScheme.UDP_IN, LinkScheme.UDP_OUT, LinkScheme.UDP_BCAST):
        return UdpTransport(url)
    if url.scheme in (LinkScheme.TCP_IN, LinkScheme.TCP_OUT):
        return TcpTransport(url)
    return SerialTransport(url)
