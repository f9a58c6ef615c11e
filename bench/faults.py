"""Link-fault matrix (issue 7): the 3-quad thesis mission flown through fault-injecting relays.

For each cell (loss in 0/10/30 %, delay in 0/50/200 ms, both directions of every vehicle's
link) this starts three ``vehicle-sim run`` processes (px4 personality), one ``gcs relay``
in front of each, and ``gcs fly MISSION --vehicle udpin:127.0.0.1:P_g ...`` (one link per
vehicle), then prints one JSON document with, per cell: the outcome (``converged``,
``converged with k of n`` when the ground station declared vehicles lost and re-spaced the
rest, or ``not converged``), the vehicles declared lost, the ground station's notes, the final
radius and spacing errors and minimum separation from the ground station's summary, the
wall time, and per direction the relay's counts (messages in, lost, delivered).

Delays are in the vehicles' simulated time (the relay gets the same ``--speedup``).
It is a benchmark, not a test: nothing is asserted, a cell may take minutes. Usage::

    python bench/faults.py [--quick] [--speedup 5] [--mission missions/thesis_3quad.toml]
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-m", "gcs"]
LOSSES = (0.0, 0.1, 0.3)
DELAYS_MS = (0.0, 50.0, 200.0)
QUICK = ((0.0, 0.0), (0.1, 50.0), (0.3, 200.0))

SUMMARY = re.compile(r"mission (completed|NOT completed), formation (converged|NOT converged)(?: with \d+ of \d+)?"
                     r"(?:: radius error ([0-9.]+) m, spacing error ([0-9.]+) m)?, min separation ([0-9.inf]+) m")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _vehicle_sim() -> str:
    exe = Path(sys.executable).with_name("vehicle-sim")
    return str(exe) if exe.exists() else "vehicle-sim"


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def start_relay(gcs_port: int, loss: float, delay_ms: float, speedup: float, seed: int,
                jitter_ms: float = 0.0) -> tuple[subprocess.Popen, int]:
    """A ``gcs relay`` listening on a free port towards ``udpin:127.0.0.1:gcs_port``; (process, its port)."""
    proc = subprocess.Popen(GCS + ["relay", "--listen", "udpin:127.0.0.1:0", "--to", f"udpout:127.0.0.1:{gcs_port}",
                                   "--loss", str(loss), "--delay-ms", str(delay_ms), "--jitter-ms", str(jitter_ms),
                                   "--seed", str(seed), "--speedup", str(speedup), "--stats-interval", "0"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    match = re.search(r"listening on [^:]+:(\d+)", line)
    if match is None:
        proc.kill()
        raise RuntimeError(f"gcs relay did not start: {line}{proc.stderr.read()}")
    return proc, int(match.group(1))


def relay_stats(proc: subprocess.Popen) -> dict:
    """Stop a relay started by :func:`start_relay` and return its final statistics."""
    if proc.poll() is None:
        proc.terminate()
    _, rest = proc.communicate(timeout=10)
    lines = [ln for ln in (rest or "").splitlines() if ln.startswith("{")]
    return json.loads(lines[-1])["relay_stats"] if lines else {}


def fly_through_relays(mission_path: Path, loss: float, delay_ms: float, *, speedup: float = 5.0,
                       estimator_delay_s: float = 2.0, seed: int = 0, timeout_s: float = 600.0,
                       log_path: Path | None = None) -> dict:
    """Fly ``mission_path`` with every vehicle behind a relay; the outcome as a dict (see the module)."""
    from gcs.mission import load_mission

    mission = load_mission(mission_path)
    relays: list[subprocess.Popen] = []
    vehicles: list[subprocess.Popen] = []
    gcs_ports = []
    result: dict = {"loss": loss, "delay_ms": delay_ms}
    try:
        for i, (lat, lon, alt) in enumerate(mission.start_geodetic()):
            gcs_port = free_udp_port()
            relay, relay_port = start_relay(gcs_port, loss, delay_ms, speedup, seed + i)
            relays.append(relay)
            gcs_ports.append(gcs_port)
            vehicles.append(subprocess.Popen(
                [_vehicle_sim(), "run", "--sysid", str(mission.vehicles[i].sysid), "--profile", "px4",
                 "--mavlink", f"udpout:127.0.0.1:{relay_port}", "--home", f"{lat:.9f},{lon:.9f},{alt:.3f},90",
                 "--speedup", str(speedup), "--estimator-delay", str(estimator_delay_s)],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        argv = GCS + ["fly", str(mission_path), "--speedup", str(speedup), "-q"]
        for port in gcs_ports:
            argv += ["--vehicle", f"udpin:127.0.0.1:{port}"]
        if log_path is not None:
            argv += ["--log", str(log_path)]
        t0 = time.monotonic()
        proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
        result["wall_s"] = round(time.monotonic() - t0, 1)
    finally:
        _stop(vehicles)
        stats = [relay_stats(r) for r in relays]
        _stop(relays)
    result["exit_status"] = proc.returncode
    result["output"] = proc.stderr
    match = SUMMARY.search(proc.stderr)
    result["completed"] = bool(match and match.group(1) == "completed")
    result["converged"] = bool(match and match.group(2) == "converged")
    if match and match.group(3):
        result["radius_error_m"] = float(match.group(3))
        result["spacing_error_m"] = float(match.group(4))
    if match:
        result["min_separation_m"] = float(match.group(5))
    result["lost_vehicles"] = sorted({int(s) for s in re.findall(r"vehicle (\d+) lost", proc.stderr)})
    lost = result["lost_vehicles"]
    with_k = re.search(r"formation converged with (\d+) of (\d+)", proc.stderr)
    if not result["converged"]:
        result["outcome"] = "not converged"
    else:  # lost vehicles are dropped, the rest converge (exit 1 unless every lost vehicle rejoined)
        result["outcome"] = f"converged with {with_k.group(1)} of {with_k.group(2)}" if with_k else "converged"
    result["relay"] = stats
    result["messages_lost"] = sum(s.get(d, {}).get("dropped", 0) for s in stats for d in s)
    result["messages_in"] = sum(s.get(d, {}).get("in", 0) for s in stats for d in s)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the cells " + ", ".join(
        f"{loss:.0%}/{d:.0f} ms" for loss, d in QUICK))
    parser.add_argument("--cells", default=None, metavar="LOSS/DELAY_MS,...",
                        help="explicit cells, e.g. 0.1/50,0.3/0")
    parser.add_argument("--speedup", type=float, default=5.0)
    parser.add_argument("--mission", type=Path, default=ROOT / "missions" / "thesis_3quad.toml")
    parser.add_argument("--timeout", type=float, default=600.0, help="per cell, wall s")
    args = parser.parse_args()
    if args.cells:
        cells = [tuple(float(x) for x in c.split("/")) for c in args.cells.split(",")]
    else:
        cells = QUICK if args.quick else [(loss, d) for loss in LOSSES for d in DELAYS_MS]
    out = []
    for loss, delay_ms in cells:
        try:
            cell = fly_through_relays(args.mission, loss, delay_ms, speedup=args.speedup, timeout_s=args.timeout)
        except subprocess.TimeoutExpired:
            cell = {"loss": loss, "delay_ms": delay_ms, "outcome": f"timeout after {args.timeout:.0f} s"}
        output = cell.pop("output", "")
        cell["gcs_notes"] = [ln.strip() for ln in output.splitlines()
                             if "lost" in ln or "error" in ln.lower() or "hold" in ln.lower()][-10:]
        out.append(cell)
        print(json.dumps(cell), file=sys.stderr, flush=True)  # progress: one line per cell
    print(json.dumps({"mission": str(args.mission.name), "speedup": args.speedup, "cells": out}, indent=2))


if __name__ == "__main__":
    main()
