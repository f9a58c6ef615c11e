"""Helpers for end-to-end tests: start ``vehicle-sim run`` processes and talk to them over loopback UDP."""

from __future__ import annotations

import contextlib
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

from pymavlink import mavutil

REPO = Path(__file__).resolve().parents[3]
#: SET_POSITION_TARGET_LOCAL_NED type_mask: position used; velocity, acceleration and yaw ignored (3576).
POS_ONLY = 0b110111111000


#: Where the kernel picks the ports of sockets bound to port 0 (net.ipv4.ip_local_port_range).
EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
#: How many ports below the ephemeral range :func:`free_udp_port` draws from.
PORT_POOL_SIZE = 12000
_ports = random.Random()
_given: set[int] = set()  # handed out by this process: never twice (two draws for one test's processes)


def _pool() -> range:
    try:
        low = int(EPHEMERAL_RANGE_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        low = 32768
    return range(max(1024, low - PORT_POOL_SIZE), low)


def free_udp_port() -> int:
    """A loopback UDP port nobody holds, for a process that is about to bind it.

    Drawn at random from just below the kernel's ephemeral range, never from it: a port the
    kernel handed out for ``bind(0)`` and we released could be handed straight to another
    program's next ``udpout`` socket (which binds 0.0.0.0:ephemeral) before the process it was
    meant for binds it, and that program would then hold it. Below the range the kernel hands out
    nothing by itself.
    """
    pool = _pool()
    for _ in range(200):
        port = _ports.choice(pool)
        if port in _given:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        _given.add(port)
        return port
    raise RuntimeError(f"no free UDP port in {pool.start}-{pool.stop - 1} after 200 tries")


def stop_processes(procs, grace_s: float = 10.0) -> None:
    """Stop processes started with ``start_new_session=True``: SIGTERM to each one's process group,
    then SIGKILL to those still running after ``grace_s``."""
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(grace_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)


def vehicle_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "vehicle_sim", "run", *args]


@contextlib.contextmanager
def vehicle(*args: str, stderr=subprocess.DEVNULL) -> Iterator[subprocess.Popen]:
    """Run ``vehicle-sim run ARGS`` for the duration of the block; always stopped (SIGTERM, then SIGKILL)."""
    proc = subprocess.Popen(
        vehicle_cmd(*args), cwd=REPO, stdout=subprocess.DEVNULL, stderr=stderr, start_new_session=True
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)


class Gcs:
    """A pymavlink ground station listening on a free loopback port (the vehicle sends to it)."""

    def __init__(self, dialect: str = "common", **kw) -> None:
        self.port = free_udp_port()
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{self.port}", source_system=255, source_component=190, dialect=dialect, **kw
        )
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)

    @property
    def mav(self):
        return self.conn.mav

    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def wait(self, type_: str | list[str], timeout_s: float = 10.0, cond=None):
        """First message of ``type_`` (satisfying ``cond``) within ``timeout_s`` wall seconds, else None."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(type=type_, blocking=True, timeout=min(left, 0.5))
            if msg is not None and (cond is None or cond(msg)):
                return msg
        return None

    def drain(self, max_messages: int = 100_000) -> None:
        """Discard what is queued: a socket buffer full of old telemetry would drop the answer we wait for."""
        for _ in range(max_messages):
            if self.conn.recv_match(blocking=False) is None:
                break

    def command(self, sysid: int, cmd: int, *params: float, timeout_s: float = 5.0):
        self.drain()
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(sysid, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", timeout_s, cond=lambda m: m.command == cmd and m.get_srcSystem() == sysid)

    def command_until_accepted(
        self, sysid: int, cmd: int, *params: float, attempts: int = 30, pause_s: float = 0.3
    ) -> bool:
        for _ in range(attempts):
            ack = self.command(sysid, cmd, *params)
            if ack is not None and ack.result == 0:
                return True
            time.sleep(pause_s)
        return False

    def close(self) -> None:
        self.conn.close()
