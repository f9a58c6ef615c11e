"""Transports on loopback: UDP in/out and TCP server/client move bytes and learn peers."""

from __future__ import annotations

import select
import socket
import time

import pytest

from vehicle_sim.mavlink import transport as transport_module
from vehicle_sim.mavlink.transport import open_transport, parse_link_url


def _drain(transport, timeout_s: float = 2.0):
    deadline = time.monotonic() + timeout_s
    got = []
    while time.monotonic() < deadline and not got:
        transport.poll()
        got = transport.receive()
        time.sleep(0.01)
    return got


def test_udp_in_learns_the_peer_and_replies():
    t = open_transport(parse_link_url("udpin:127.0.0.1:0"), monotonic=time.monotonic)
    try:
        assert t.peers() == ()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
            gcs.settimeout(2.0)
            gcs.sendto(b"hello", t.local_address)
            [(data, peer)] = _drain(t)
            assert data == b"hello" and peer[1] == gcs.getsockname()[1]
            assert t.peers() == (peer,)
            t.send(b"world", peer)
            assert gcs.recv(100) == b"world"
    finally:
        t.close()


def test_udp_out_sends_to_its_fixed_peer_and_hears_replies():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(2.0)
        t = open_transport(parse_link_url(f"udpout:127.0.0.1:{gcs.getsockname()[1]}"), monotonic=time.monotonic)
        try:
            [peer] = t.peers()
            t.send(b"ping", peer)
            data, addr = gcs.recvfrom(100)
            assert data == b"ping"
            gcs.sendto(b"pong", addr)
            assert _drain(t)[0][0] == b"pong"
        finally:
            t.close()


def _wait_readable(transport, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not select.select(transport.filenos(), [], [], 0.01)[0]:
        pass


@pytest.mark.parametrize("with_poll", [True, False])
def test_udp_receive_reads_every_queued_datagram_at_once(with_poll):
    """One receive() returns every datagram queued, in order (an empty one too), whether it asks the
    socket if more is queued or (no poll()) reads until the read fails; a send to an unreachable port
    in between changes nothing."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        t = open_transport(parse_link_url(f"udpout:127.0.0.1:{gcs.getsockname()[1]}"), monotonic=time.monotonic)
        try:
            if not with_poll:
                t._queued = transport_module._always_queued
            sent = [b"one", b"", b"three", bytes(range(200))]
            for data in sent:
                gcs.sendto(data, t.local_address)
            _wait_readable(t)
            time.sleep(0.05)  # loopback delivers at once; leave room for a loaded machine
            got = t.receive()
            assert [d for d, _ in got] == sent
            assert {p for _, p in got} == {gcs.getsockname()}
            assert t.receive() == []
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as closed:
                closed.bind(("127.0.0.1", 0))
                dead = closed.getsockname()
            t.send(b"to nobody", dead)
            time.sleep(0.05)
            gcs.sendto(b"after", t.local_address)
            _wait_readable(t)
            time.sleep(0.05)
            assert [d for d, _ in t.receive()] == [b"after"]
        finally:
            t.close()


def test_tcp_server_and_client():
    server = open_transport(parse_link_url("tcpin:127.0.0.1:0"), monotonic=time.monotonic)
    host, port = server.local_address
    client = open_transport(parse_link_url(f"tcp:{host}:{port}"), monotonic=time.monotonic)
    try:
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not (client.peers() and server.peers()):
            client.poll()
            server.receive()
            time.sleep(0.01)
        assert client.peers() and server.peers()
        client.send(b"abc", client.peers()[0])
        assert _drain(server)[0][0] == b"abc"
        server.send(b"xyz", server.peers()[0])
        assert _drain(client)[0][0] == b"xyz"
        client.close()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and server.peers():
            server.receive()
            time.sleep(0.01)
        assert server.peers() == ()  # the closed connection is dropped
    finally:
        client.close()
        server.close()


def test_free_udp_ports_for_test_processes_lie_below_the_ephemeral_range():
    """The ports tests hand to the processes they start are never ones the kernel gives out by itself,
    and never one handed out before."""
    from tests.vehicle_sim.mavlink.procs import EPHEMERAL_RANGE_FILE, _pool, free_udp_port

    pool = _pool()
    low = int(EPHEMERAL_RANGE_FILE.read_text().split()[0])
    assert pool.stop == low
    drawn = [free_udp_port() for _ in range(20)]
    ports = set(drawn)
    assert all(pool.start <= p < low for p in ports), ports
    assert len(ports) == len(drawn)  # never the same port twice in one process
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", ports.pop()))  # and free
