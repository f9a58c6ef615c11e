"""Fault-injecting relay: the pure fault core (statistics, determinism), the UDP edge on loopback,
the ``gcs relay`` command line, and one end-to-end flight through lossy, delayed relays."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.relay import REORDER_MAX_HOLD_S, Direction, FaultChannel, FaultConfig, UdpRelay, fault_channels

ROOT = Path(__file__).resolve().parents[2]
GCS = [sys.executable, "-m", "gcs"]
N = 5000


def _channel(seed: int = 1, **kw) -> FaultChannel:
    return FaultChannel(FaultConfig(**kw), np.random.default_rng(seed))


def _run_stream(channel: FaultChannel, n: int = N, period_s: float = 0.01) -> list[tuple[float, int]]:
    """Push ``n`` numbered datagrams every ``period_s``; return (delivery time, number) in delivery order."""
    out = []
    t = 0.0
    for k in range(n):
        t = k * period_s
        out += [(t, int(p)) for p in channel.pop_due(t)]
        channel.push(str(k).encode(), t)
        out += [(t, int(p)) for p in channel.pop_due(t)]
    for step in range(1, 10_000):  # drain: bounded
        t2 = t + step * period_s
        out += [(t2, int(p)) for p in channel.pop_due(t2)]
        if channel.pending() == 0:
            break
    return out


# ---------------------------------------------------------------------------------------------
# The pure core


def test_loss_rate_is_the_configured_probability():
    ch = _channel(loss=0.1)
    delivered = _run_stream(ch)
    assert abs(ch.stats.dropped / N - 0.1) < 0.02
    assert len(delivered) == ch.stats.packets_out == N - ch.stats.dropped
    assert [k for _, k in delivered] == sorted(k for _, k in delivered)  # loss alone keeps order


def test_duplicates_at_the_configured_rate_and_each_copy_once_more():
    ch = _channel(duplicate=0.05)
    numbers = [k for _, k in _run_stream(ch)]
    counts = np.bincount(numbers, minlength=N)
    assert set(np.unique(counts)) == {1, 2}
    assert int(np.sum(counts == 2)) == ch.stats.duplicated
    assert abs(ch.stats.duplicated / N - 0.05) < 0.01
    assert ch.stats.packets_out == N + ch.stats.duplicated


def test_reorder_delivers_out_of_order_and_loses_nothing():
    ch = _channel(reorder=0.05)
    numbers = [k for _, k in _run_stream(ch)]
    assert sorted(numbers) == list(range(N))
    inversions = sum(1 for a, b in zip(numbers, numbers[1:]) if b < a)
    assert abs(ch.stats.reordered / N - 0.05) < 0.015
    assert inversions == ch.stats.reordered  # each held datagram comes right after the one that overtook it


def test_a_held_datagram_is_released_on_a_quiet_link():
    ch = _channel(reorder=1.0)
    ch.push(b"only", 0.0)
    assert ch.pop_due(0.0) == []
    assert ch.next_due_s() == pytest.approx(REORDER_MAX_HOLD_S)
    assert ch.pop_due(REORDER_MAX_HOLD_S) == [b"only"]
    assert ch.pending() == 0


def test_delay_and_jitter_within_bounds_and_order_kept():
    delay_s, jitter_s = 0.05, 0.02
    ch = _channel(delay_s=delay_s, jitter_s=jitter_s)
    sent = {}
    out = []
    for k in range(N):
        t = k * 0.001  # datagrams 1 ms apart, much closer than the jitter: order must still hold
        sent[k] = t
        ch.push(str(k).encode(), t)
        out += [(t, int(p)) for p in ch.pop_due(t)]
    t_end = N * 0.001
    for step in range(1000):
        t = t_end + step * 0.001
        out += [(t, int(p)) for p in ch.pop_due(t)]
    latency = np.array([t - sent[k] for t, k in out])
    assert len(out) == N and [k for _, k in out] == list(range(N))
    assert latency.min() >= delay_s - jitter_s - 1e-9
    # FIFO may push a datagram behind a later-due predecessor; never beyond max delay + one step
    assert latency.max() <= delay_s + jitter_s + 0.0011
    assert np.mean(latency) > delay_s  # the queue makes dense traffic later on average


def test_sparse_traffic_sees_uniform_jitter_around_the_delay():
    delay_s, jitter_s = 0.05, 0.02
    ch = _channel(delay_s=delay_s, jitter_s=jitter_s)
    latency = []
    for k in range(N):  # 100 ms apart: the queue never binds
        t = k * 0.1
        ch.push(b"x", t)
        latency.append(ch.next_due_s() - t)
        assert ch.pop_due(ch.next_due_s()) == [b"x"]
    latency = np.array(latency)
    assert latency.min() >= delay_s - jitter_s - 1e-9 and latency.max() <= delay_s + jitter_s + 1e-9
    assert abs(latency.mean() - delay_s) < 0.001  # uniform: sd 2J/sqrt(12) = 11.5 ms, sd of mean 0.16 ms
    assert abs(latency.std() - 2 * jitter_s / np.sqrt(12)) < 0.001


def test_pure_delay_is_exact_on_the_injected_time():
    ch = _channel(delay_s=0.2)
    ch.push(b"a", 1.0)
    assert ch.pop_due(1.199) == [] and ch.next_due_s() == pytest.approx(1.2)
    assert ch.pop_due(1.2) == [b"a"]


def test_blackout_drops_everything_and_toggles_back():
    ch = _channel()
    ch.blackout = True
    for k in range(100):
        ch.push(b"x", k * 0.01)
    assert ch.pop_due(10.0) == [] and ch.stats.dropped == ch.stats.dropped_blackout == 100
    ch.blackout = False
    ch.push(b"y", 10.0)
    assert ch.pop_due(10.0) == [b"y"] and ch.stats.dropped == 100


def test_same_seed_same_faults_other_seed_other_faults():
    cfg = FaultConfig(loss=0.2, duplicate=0.1, reorder=0.1, delay_s=0.01, jitter_s=0.01)
    runs = [_run_stream(FaultChannel(cfg, np.random.default_rng(s)), n=2000) for s in (7, 7, 8)]
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_directions_have_independent_random_streams():
    chans = fault_channels(FaultConfig(loss=0.5), seed=3)
    for k in range(200):
        for ch in chans.values():
            ch.push(bytes([k]), 0.0)
    a, b = (chans[d].pop_due(0.0) for d in Direction)
    assert a != b and 50 < len(a) < 150 and 50 < len(b) < 150


@pytest.mark.parametrize(
    "kw", [{"loss": -0.1}, {"loss": 1.5}, {"duplicate": float("nan")}, {"delay_s": -1.0}, {"jitter_s": float("inf")}]
)
def test_bad_fault_config_is_refused(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        FaultConfig(**kw)


# ---------------------------------------------------------------------------------------------
# The UDP edge on loopback


async def _recv_all(sock: socket.socket, expected: int, timeout_s: float = 3.0) -> list[tuple[bytes, tuple]]:
    loop = asyncio.get_running_loop()
    got = []
    deadline = loop.time() + timeout_s
    while len(got) < expected and loop.time() < deadline:
        try:
            got.append(await asyncio.wait_for(loop.sock_recvfrom(sock, 2048), deadline - loop.time()))
        except asyncio.TimeoutError:
            break
    return got


def _udp(bind_port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setblocking(False)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind(("127.0.0.1", bind_port))
    return s


def test_relay_forwards_both_ways_and_learns_the_vehicle_address():
    async def scenario():
        gcs = _udp()  # the ground station: udpin, learns whoever sends
        vehicle = _udp()  # the vehicle: udpout to the relay's listen port
        gcs_port = gcs.getsockname()[1]
        async with UdpRelay("udpin:127.0.0.1:0", f"udpout:127.0.0.1:{gcs_port}", FaultConfig(), seed=0) as relay:
            assert relay.peer(Direction.TARGET_TO_LISTEN) is None
            listen = relay.listen_address
            for k in range(20):
                vehicle.sendto(b"hb%d" % k, listen)
            at_gcs = await _recv_all(gcs, 20)
            assert [d for d, _ in at_gcs] == [b"hb%d" % k for k in range(20)]
            assert {a for _, a in at_gcs} == {relay.to_address}
            assert relay.peer(Direction.TARGET_TO_LISTEN) == vehicle.getsockname()
            for k in range(10):
                gcs.sendto(b"cmd%d" % k, at_gcs[0][1])  # the gcs replies to the address it learned
            at_vehicle = await _recv_all(vehicle, 10)
            assert [d for d, _ in at_vehicle] == [b"cmd%d" % k for k in range(10)]
            assert {a for _, a in at_vehicle} == {listen}
            stats = relay.stats()
        assert stats["listen_to_target"]["in"] == stats["listen_to_target"]["out"] == 20
        assert stats["target_to_listen"]["in"] == stats["target_to_listen"]["out"] == 10
        gcs.close()
        vehicle.close()

    asyncio.run(asyncio.wait_for(scenario(), 20))


def test_replies_before_a_peer_is_known_are_counted_not_sent():
    async def scenario():
        gcs = _udp()
        async with UdpRelay("udpin:127.0.0.1:0", "udpin:127.0.0.1:0", FaultConfig()) as relay:
            gcs.sendto(b"hello?", relay.to_address)
            for _ in range(100):  # bounded wait for the datagram to arrive
                if relay.stats()["target_to_listen"]["in"]:
                    break
                await asyncio.sleep(0.01)
            s = relay.stats()["target_to_listen"]
        gcs.close()
        assert s["in"] == 1 and s["out"] == 0 and s["dropped"] == s["dropped_no_peer"] == 1

    asyncio.run(asyncio.wait_for(scenario(), 20))


def test_relay_loss_blackout_and_delay_on_real_sockets():
    async def scenario():
        gcs = _udp()
        vehicle = _udp()
        cfg = {Direction.LISTEN_TO_TARGET: FaultConfig(loss=0.1), Direction.TARGET_TO_LISTEN: FaultConfig(delay_s=0.1)}
        async with UdpRelay("udpin:127.0.0.1:0", f"udpout:127.0.0.1:{gcs.getsockname()[1]}", cfg, seed=5) as relay:
            n = 2000
            for k in range(n):
                vehicle.sendto(b"%d" % k, relay.listen_address)
                if k % 200 == 199:
                    await asyncio.sleep(0.005)  # let the relay drain; loopback would drop a burst otherwise
            got = await _recv_all(gcs, n, timeout_s=1.0)
            up = relay.stats()["listen_to_target"]
            assert up["in"] == n and len(got) == up["out"] == n - up["dropped"]
            assert abs(up["dropped"] / n - 0.1) < 0.03
            # blackout of the vehicle-to-gcs direction only
            relay.set_blackout(Direction.LISTEN_TO_TARGET, True)
            for k in range(50):
                vehicle.sendto(b"dark", relay.listen_address)
            assert await _recv_all(gcs, 1, timeout_s=0.3) == []
            assert relay.stats()["listen_to_target"]["dropped_blackout"] == 50
            # the other direction still flows, 100 ms late (generous upper bound: behaviour, not speed)
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            gcs.sendto(b"cmd", relay.to_address)
            back = await _recv_all(vehicle, 1, timeout_s=3.0)
            assert [d for d, _ in back] == [b"cmd"]
            assert loop.time() - t0 >= 0.095
            relay.set_blackout(None, False)
            for _ in range(10):
                vehicle.sendto(b"light", relay.listen_address)
            after = relay.stats()["listen_to_target"]
            lit = await _recv_all(gcs, 10, timeout_s=1.0)
            assert 5 <= len(lit) and {d for d, _ in lit} == {b"light"}  # 10 % loss still applies
            assert relay.stats()["listen_to_target"]["dropped_blackout"] == after["dropped_blackout"] == 50
        gcs.close()
        vehicle.close()

    asyncio.run(asyncio.wait_for(scenario(), 30))


def test_relay_bind_error_is_an_oserror_and_leaves_nothing_open():
    async def scenario():
        busy = _udp()
        port = busy.getsockname()[1]
        relay = UdpRelay(f"udpin:127.0.0.1:{port}", "udpout:127.0.0.1:9", FaultConfig())
        with pytest.raises(OSError):
            await relay.open()
        busy.close()

    asyncio.run(scenario())


@pytest.mark.parametrize("url", ["tcp:127.0.0.1:5760", "/dev/ttyACM0:57600", "udpout:127.0.0.1:0", "udpin:nope"])
def test_non_udp_or_malformed_urls_are_refused(url):
    with pytest.raises(ValueError, match="link URL"):
        UdpRelay(url, "udpout:127.0.0.1:9", FaultConfig())


# ---------------------------------------------------------------------------------------------
# Command line


def _gcs(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        GCS + list(args),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )


def test_help_documents_the_composition_with_vehicle_and_gcs():
    proc = _gcs("relay", "--help")
    assert proc.returncode == 0
    for text in (
        "--loss",
        "--delay-ms",
        "--jitter-ms",
        "--duplicate",
        "--reorder",
        "--seed",
        "--stats-interval",
        "--mavlink udpout:127.0.0.1:P_v",
        "--vehicle udpin:127.0.0.1:P_g",
    ):
        assert text in proc.stdout


BAD_ARGUMENTS = [
    (["--loss", "1.5"], "--loss must be a probability"),
    (["--duplicate", "-0.1"], "--duplicate must be a probability"),
    (["--delay-ms", "-5"], "--delay-ms must be >= 0"),
    (["--jitter-ms", "nan"], "--jitter-ms must be >= 0"),
    (["--speedup", "0"], "--speedup must be > 0"),
    (["--to", "tcp:127.0.0.1:5760"], "UDP only"),
    (["--listen", "udpin:127.0.0.1:99999"], "out of range"),
]


@pytest.fixture(scope="module")
def bad_argument_runs() -> dict[str, subprocess.CompletedProcess]:
    """``gcs relay`` with each of BAD_ARGUMENTS, the processes run side by side (one start-up's wall time)."""
    from tests.parallel_cli import run_all

    base = {"--listen": "udpin:127.0.0.1:0", "--to": "udpout:127.0.0.1:9"}
    argvs = []
    for args, _ in BAD_ARGUMENTS:
        argv = ["relay"]
        for flag, value in base.items():
            if flag not in args:
                argv += [flag, value]
        argvs.append(GCS + argv + args)
    procs = run_all(argvs, timeout_s=60.0, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    return {" ".join(args): proc for (args, _), proc in zip(BAD_ARGUMENTS, procs)}


@pytest.mark.parametrize("args, message", BAD_ARGUMENTS)
def test_bad_arguments_are_one_line_errors(args, message, bad_argument_runs):
    proc = bad_argument_runs[" ".join(args)]
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcs relay: error:") and message in lines[0], proc.stderr


def test_cli_relays_and_prints_statistics_on_exit():
    gcs = _udp()
    vehicle = _udp()
    proc = subprocess.Popen(
        GCS
        + [
            "relay",
            "--listen",
            "udpin:127.0.0.1:0",
            "--to",
            f"udpout:127.0.0.1:{gcs.getsockname()[1]}",
            "--stats-interval",
            "0.2",
        ],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    try:
        first = proc.stderr.readline()
        m = re.search(r"listening on 127\.0\.0\.1:(\d+)", first)
        assert m, first
        vehicle.setblocking(True)
        gcs.setblocking(True)
        gcs.settimeout(3.0)
        for k in range(5):
            vehicle.sendto(b"%d" % k, ("127.0.0.1", int(m.group(1))))
        assert [gcs.recvfrom(100)[0] for _ in range(5)] == [b"0", b"1", b"2", b"3", b"4"]
        periodic = json.loads(proc.stderr.readline())  # a periodic line within --stats-interval
        assert set(periodic["relay_stats"]) == {"listen_to_target", "target_to_listen"}
        proc.send_signal(signal.SIGUSR1)  # blackout on
        for _ in range(50):  # skip periodic stats lines (one per 0.2 s) up to the notice
            line = proc.stderr.readline()
            if not line.startswith("{"):
                break
        assert "blackout ON" in line
        for _ in range(3):
            vehicle.sendto(b"dark", ("127.0.0.1", int(m.group(1))))
        gcs.settimeout(0.3)
        with pytest.raises(socket.timeout):
            gcs.recvfrom(100)
        time.sleep(0.1)
        proc.terminate()
        _, rest = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        gcs.close()
        vehicle.close()
    assert proc.returncode == 0
    final = json.loads(rest.strip().splitlines()[-1])["relay_stats"]
    assert final["listen_to_target"]["in"] == 8 and final["listen_to_target"]["out"] == 5
    assert final["listen_to_target"]["dropped_blackout"] == 3


# ---------------------------------------------------------------------------------------------
# End to end: the thesis mission through lossy, delayed links


@pytest.mark.e2e
@pytest.mark.slow
def test_thesis_3quad_converges_through_10_percent_loss_and_50_ms_delay_both_ways(tmp_path):
    # The bench's runner (three vehicle-sim px4 processes, one `gcs relay` each, `gcs fly` with one
    # udpin link per vehicle); it stops every process it started, also on failure.
    from bench.faults import fly_through_relays

    cell = fly_through_relays(
        ROOT / "missions" / "thesis_3quad.toml",
        loss=0.1,
        delay_ms=50.0,
        speedup=5.0,
        estimator_delay_s=2.0,
        seed=11,
        timeout_s=300.0,
    )
    assert cell["exit_status"] == 0 and cell["completed"] and cell["converged"], cell["output"][-3000:]
    assert cell["radius_error_m"] < 0.05 and cell["spacing_error_m"] < 0.05
    assert cell["min_separation_m"] >= 0.5  # the mission's safety distance
    assert cell["lost_vehicles"] == []
    assert cell["endings"] == {"1": "landed_disarmed", "2": "landed_disarmed", "3": "landed_disarmed"}
    assert len(cell["relay"]) == 3
    for stats in cell["relay"]:  # every link really was lossy, both ways
        for direction in ("listen_to_target", "target_to_listen"):
            s = stats[direction]
            assert s["in"] > 500 and 0.06 < s["dropped"] / s["in"] < 0.14, stats
