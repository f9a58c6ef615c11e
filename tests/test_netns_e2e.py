"""Across machines: vehicles in two network namespaces, the ground station in a third.

Three namespaces stand in for three hosts. The ground-station namespace ``G``
is joined to each vehicle namespace (``A``, ``B``) by its own veth pair with
private addresses that exist only inside those namespaces::

    A: 10.77.1.2/24 <--veth--> 10.77.1.1/24 :G: 10.77.2.1/24 <--veth--> 10.77.2.2/24 :B

Vehicle 1 runs in ``A``; vehicles 2 and 3 run in ``B`` as one ``vehicle-sim
run --count 2`` process (per-vehicle spawn points from ``--start-enu-list``).
Each sends to the ground station's address (``udpout:10.77.x.1:PORT``) and
``gcs fly`` in ``G`` listens on every interface (``udpin:0.0.0.0:PORT``), as
on separate machines; nothing reaches the host's own network. The namespaces
(and with them the veth pairs) are always deleted, their processes killed
first. Skipped, with the reason, where namespaces cannot be created (not
root, no ``ip``, no kernel support).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "thesis_3quad.toml"
SPEEDUP = 4.0
BASE_PORT = 14540
IP = shutil.which("ip")


def _ip(*args: str) -> None:
    subprocess.run([IP, *args], check=True, capture_output=True, timeout=20)


def _netns_unavailable_reason() -> str | None:
    if IP is None:
        return "iproute2's `ip` is not installed (apt-get install -y iproute2)"
    probe = f"fsitl-probe{os.getpid()}"
    try:
        proc = subprocess.run([IP, "netns", "add", probe], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"`ip netns add` failed: {exc}"
    if proc.returncode != 0:
        return f"cannot create network namespaces here (`ip netns add`: {proc.stderr.strip() or proc.returncode})"
    subprocess.run([IP, "netns", "del", probe], capture_output=True, timeout=20)
    return None


def _kill_namespace_processes(ns: str) -> None:
    out = subprocess.run([IP, "netns", "pids", ns], capture_output=True, text=True, timeout=20).stdout
    for pid in (int(p) for p in out.split() if p.isdigit()):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.fixture
def namespaces():
    """Three connected namespaces ``{"g": ..., "a": ..., "b": ...}``; deleted afterwards, whatever happened."""
    reason = _netns_unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    suffix = os.getpid()
    names = {k: f"fsitl-{k}{suffix}" for k in ("g", "a", "b")}
    try:
        for ns in names.values():
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        for k, subnet in (("a", 1), ("b", 2)):
            g_end, v_end = f"vg{k}{suffix}"[:15], f"v{k}g{suffix}"[:15]
            _ip("link", "add", g_end, "type", "veth", "peer", "name", v_end)
            _ip("link", "set", g_end, "netns", names["g"])
            _ip("link", "set", v_end, "netns", names[k])
            _ip("-n", names["g"], "addr", "add", f"10.77.{subnet}.1/24", "dev", g_end)
            _ip("-n", names[k], "addr", "add", f"10.77.{subnet}.2/24", "dev", v_end)
            _ip("-n", names["g"], "link", "set", g_end, "up")
            _ip("-n", names[k], "link", "set", v_end, "up")
        yield names
    finally:
        for ns in names.values():
            _kill_namespace_processes(ns)
        for ns in names.values():
            subprocess.run([IP, "netns", "del", ns], capture_output=True, timeout=20)
        # Deleting a namespace deletes its veth ends; anything left in the host namespace goes too.
        for k in ("a", "b"):
            subprocess.run([IP, "link", "del", f"vg{k}{suffix}"[:15]], capture_output=True, timeout=20)


def _vehicle_command(mission, index: int, gcs_addr: str, count: int = 1) -> list[str]:
    """``vehicle-sim run`` for mission vehicles ``index..index+count-1``, as ``gcs run`` would start them."""
    from gcs.orchestrator import vehicle_args

    args = vehicle_args(mission, index, BASE_PORT + index)
    args[args.index("--mavlink") + 1] = f"udpout:{gcs_addr}:{BASE_PORT + index}"
    args[args.index("--speedup") + 1] = f"{SPEEDUP:g}"
    args += ["--estimator-delay", "1"]
    if count > 1:
        start = mission.start_pos_enu_m()[index : index + count]
        offsets = start - start[0]
        args += [
            "--count",
            str(count),
            "--start-enu-list=" + ";".join(",".join(f"{c:g}" for c in row) for row in offsets),
        ]
    return [sys.executable, "-m", "vehicle_sim", *args]


@pytest.mark.e2e
@pytest.mark.slow
def test_thesis_3quad_converges_with_vehicles_and_ground_station_in_separate_namespaces(namespaces, tmp_path):
    from gcs.mission import load_mission

    mission = load_mission(MISSION)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs: list[subprocess.Popen] = []
    logs = []
    try:
        for ns, index, addr, count in ((namespaces["a"], 0, "10.77.1.1", 1), (namespaces["b"], 1, "10.77.2.1", 2)):
            log = open(tmp_path / f"vehicle-{ns}.log", "wb")
            logs.append(log)
            procs.append(
                subprocess.Popen(
                    [IP, "netns", "exec", ns, *_vehicle_command(mission, index, addr, count)],
                    cwd=ROOT,
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                )
            )
        vehicles = [arg for i in range(3) for arg in ("--vehicle", f"udpin:0.0.0.0:{BASE_PORT + i}")]
        fly = subprocess.run(
            [
                IP,
                "netns",
                "exec",
                namespaces["g"],
                sys.executable,
                "-m",
                "gcs",
                "fly",
                str(MISSION),
                *vehicles,
                "--speedup",
                f"{SPEEDUP:g}",
                "--log",
                str(tmp_path / "flight.mcap"),
                "-q",
            ],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=400,
        )
        vehicle_alive = [p.poll() is None for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for p in procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for log in logs:
            log.close()
    vehicle_logs = "\n".join(
        (tmp_path / f"vehicle-{namespaces[k]}.log").read_text(errors="replace")[-2000:] for k in ("a", "b")
    )
    output = fly.stdout[-3000:] + fly.stderr[-3000:]
    assert all(vehicle_alive), vehicle_logs
    assert fly.returncode == 0, output + vehicle_logs
    assert "mission completed, formation converged" in output, output
    from gcs.recording.logread import read_counters

    counters = read_counters(tmp_path / "flight.mcap")
    assert int(counters["link_rx"]) > 1000 and int(counters["link_tx"]) > 1000
    # Every vehicle spoke from its own namespace's address, not loopback.
    assert "10.77.1.1" in vehicle_logs and "10.77.2.1" in vehicle_logs
