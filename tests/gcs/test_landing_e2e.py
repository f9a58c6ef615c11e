"""End to end: landing and disarming are goals the ground station pursues until each vehicle says it
is down, and a second Ctrl-C exits at once, leaving the vehicles airborne (real ``vehicle-sim``
processes). The first Ctrl-C landing every vehicle before the ground station exits:
tests/gcs/recording/test_real_run.py."""

from __future__ import annotations

import json
import selectors
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.gcs.real_run import mission_copy
from tests.vehicle_sim.mavlink.procs import free_udp_port, stop_processes

ROOT = Path(__file__).resolve().parents[2]
GCS = [sys.executable, "-m", "gcs"]

_MAVLINK2_STX = 0xFD
_COMMANDS = {75, 76, 11}  # COMMAND_INT, COMMAND_LONG, SET_MODE
_MAV_CMD_NAV_LAND = 21


def _msgid(frame: bytes) -> int | None:
    if len(frame) < 10 or frame[0] != _MAVLINK2_STX:
        return None
    return frame[7] | frame[8] << 8 | frame[9] << 16


def _is_nav_land(frame: bytes) -> bool:
    payload = frame[10 : 10 + frame[1]] + bytes(33)  # MAVLink 2 trims trailing zeros
    return _msgid(frame) == 76 and struct.unpack_from("<H", payload, 28)[0] == _MAV_CMD_NAV_LAND


class CommandDroppingRelay:
    """UDP relay between one vehicle (which sends to :attr:`vehicle_port`) and the ground station's
    ``udpin`` port: from the first NAV_LAND the ground station sends, every command it sends
    (COMMAND_LONG, COMMAND_INT, SET_MODE) is dropped for ``drop_s`` wall seconds, then passed."""

    def __init__(self, gcs_port: int, drop_s: float, limit_s: float = 240.0) -> None:
        self.gcs = ("127.0.0.1", gcs_port)
        self.drop_s, self.limit_s = drop_s, limit_s
        self.from_vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.from_vehicle.bind(("127.0.0.1", 0))
        self.to_gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_gcs.bind(("127.0.0.1", 0))
        self.vehicle_port = self.from_vehicle.getsockname()[1]
        self.vehicle_addr = None
        self.dropping_since: float | None = None
        self.dropped = 0
        self.passed_after = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> CommandDroppingRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)
        self.from_vehicle.close()
        self.to_gcs.close()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.from_vehicle, selectors.EVENT_READ)
        sel.register(self.to_gcs, selectors.EVENT_READ)
        deadline = time.monotonic() + self.limit_s
        while not self._stop.is_set() and time.monotonic() < deadline:
            for key, _ in sel.select(0.1):
                data, addr = key.fileobj.recvfrom(65535)
                if key.fileobj is self.from_vehicle:
                    self.vehicle_addr = addr
                    self.to_gcs.sendto(data, self.gcs)
                elif self.vehicle_addr is not None and self._passes(data):
                    self.from_vehicle.sendto(data, self.vehicle_addr)

    def _passes(self, frame: bytes) -> bool:
        if _msgid(frame) not in _COMMANDS:
            return True
        now = time.monotonic()
        if self.dropping_since is None and _is_nav_land(frame):
            self.dropping_since = now
        if self.dropping_since is not None and now - self.dropping_since < self.drop_s:
            self.dropped += 1
            return False
        if self.dropping_since is not None:
            self.passed_after += 1
        return True


def _start_vehicle(sysid: int, geodetic, port: int, speedup: str) -> subprocess.Popen:
    lat, lon, alt = geodetic
    exe = Path(sys.executable).with_name("vehicle-sim")
    return subprocess.Popen(
        [
            str(exe) if exe.exists() else "vehicle-sim",
            "run",
            "--sysid",
            str(sysid),
            "--mavlink",
            f"udpout:127.0.0.1:{port}",
            "--home",
            f"{lat:.9f},{lon:.9f},{alt:.3f},90",
            "--speedup",
            speedup,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


@pytest.mark.e2e
@pytest.mark.slow
def test_commands_dropped_for_a_while_every_vehicle_still_lands_and_disarms(tmp_path):
    from gcs.mission import load_mission

    mission_path = mission_copy(tmp_path, "thesis_3quad.toml")
    mission = load_mission(mission_path)
    gcs_ports = [free_udp_port() for _ in mission.vehicles]
    relays = [CommandDroppingRelay(p, drop_s=4.0) for p in gcs_ports]
    vehicles = []
    try:
        for relay in relays:
            relay.__enter__()
        vehicles = [
            _start_vehicle(v.sysid, g, r.vehicle_port, "3")
            for v, g, r in zip(mission.vehicles, mission.start_geodetic(), relays)
        ]
        log = tmp_path / "fly.mcap"
        proc = subprocess.run(
            GCS
            + [
                "fly",
                str(mission_path),
                *[a for p in gcs_ports for a in ("--vehicle", f"udpin:127.0.0.1:{p}")],
                "--speedup",
                "3",
                "--log",
                str(log),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        stop_processes(vehicles)
        for relay in relays:
            relay.__exit__(None, None, None)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert all(r.dropped >= 2 and r.passed_after >= 1 for r in relays), [(r.dropped, r.passed_after) for r in relays]
    assert "no acknowledgement" in proc.stderr  # it kept asking while the link dropped its commands
    subprocess.run(
        GCS + ["report", str(log), "--out", str(tmp_path / "report"), "--no-figures"],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=120,
    )
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["completed"] and report["formation"]["converged"]
    assert {s: v["ending"] for s, v in report["vehicles"].items()} == {
        "1": "landed_disarmed",
        "2": "landed_disarmed",
        "3": "landed_disarmed",
    }


def _gcs_run_until(tmp_path: Path, phase_line: str, *extra: str):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        GCS
        + [
            "run",
            str(mission_copy(tmp_path, "thesis_3quad.toml")),
            "--out",
            str(out),
            "--speedup",
            "4",
            "--base-port",
            "0",
            "--no-figures",
            *extra,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    deadline = time.monotonic() + 180
    for line in proc.stdout:  # bounded by the deadline and the process's end
        lines.append(line)
        if phase_line in line:
            return proc, out, lines
        if time.monotonic() > deadline:
            break
    proc.kill()
    proc.wait()
    pytest.fail("no '" + phase_line + "' line: " + "".join(lines[-20:]))


@pytest.mark.e2e
@pytest.mark.slow
def test_a_second_ctrl_c_exits_at_once_and_the_report_says_who_was_left_airborne(tmp_path):
    proc, out, lines = _gcs_run_until(tmp_path, "phase: formation")
    try:
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        for line in proc.stdout:  # bounded: the process ends or the landing notice comes
            lines.append(line)
            if "before exiting" in line:
                break
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=60)
        lines.append(rest)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    output = "".join(lines)
    assert proc.returncode == 130, output[-3000:]
    assert "left airborne, to their own failsafes" in output
    report = json.loads((out / "report.json").read_text())
    endings = {v["ending"] for v in report["vehicles"].values()}
    assert "left_airborne" in endings and report["completed"] is False
