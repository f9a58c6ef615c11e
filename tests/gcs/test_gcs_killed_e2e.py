"""A ground station killed mid-flight: every vehicle holds, then lands per its parameters;
the log is recoverable.

Three `vehicle-sim run` processes started here (sysids 1 and 3 PX4, 2 ArduPilot), each listening on
its own loopback port (``udpin``), flown by a real `gcs fly ... --vehicle udpout:... --log FILE`
process; a pymavlink observer on each vehicle's port (another peer of the same link, system id
250, heartbeat of type ONBOARD_CONTROLLER, so it is not a ground station for either autopilot)
sets the failsafe parameters before the flight and watches the vehicles' own telemetry.
The gcs is SIGKILLed during the formation phase. Asserted per vehicle, in simulated time (the
vehicles' ``time_boot_ms``), against the vehicle-sim personalities:

* PX4 (COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 0 = hold; NAV_DLL_ACT 3 = land, COM_DL_LOSS_T 7 s): the
  offboard-loss failsafe engages within COM_OF_LOSS_T of the kill and switches to AUTO.LOITER, the
  vehicle holds its position, the data-link-loss failsafe switches to AUTO.LAND about COM_DL_LOSS_T
  after the kill, it lands where it held and disarms (COM_DISARM_LAND).
* ArduPilot (FS_GCS_ENABLE 5 = land, FS_GCS_TIMEOUT 9 s): as ArduCopter, GUIDED flies its last
  target on (its velocity and acceleration) for GUID_TIMEOUT (3 s), then holds where that left it;
  the GCS failsafe switches to LAND about FS_GCS_TIMEOUT after the kill, it lands where it held and
  disarms.

Then `gcs recover` turns the killed ground station's MCAP into a file the ``mcap`` reader opens,
with the flight's setpoints and telemetry in it.
"""

from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink import mavutil

from gcs.mission import load_mission
from tests.vehicle_sim.mavlink.procs import free_udp_port, stop_processes

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "thesis_3quad.toml"
SPEEDUP = 4.0
PROFILES = {1: "px4", 2: "ardupilot", 3: "px4"}
OBSERVER_SYSID = 250
MAV_TYPE_ONBOARD_CONTROLLER = 18
COM_OF_LOSS_T_S = 1.0  # vehicle-sim's PX4 default
COM_DL_LOSS_T_S = 7.0  # as FS_GCS_TIMEOUT below: time to settle at the hold point before the land
# Longer than GUID_TIMEOUT by enough for the vehicle to stop and settle at its hold point before it lands:
# the stop from the climb overshoots and takes about 2 s to settle, the ground station's last 1 Hz heartbeat
# may precede its last setpoint by up to a second, and a loaded machine reads the kill instant late.
FS_GCS_TIMEOUT_S = 9.0
GUID_TIMEOUT_S = 3.0  # vehicle-sim's ArduPilot default, as ArduCopter's
PX4_LOITER = (4 << 16) | (3 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
APM_GUIDED, APM_LAND = 4, 9
ARMED_FLAG = 128
# Simulated-time slack on top of a timeout: the observer's estimate of the kill instant is the newest
# vehicle time stamp it had read when the kill was sent (a loaded machine reads late), plus the
# telemetry period that stamps a STATUSTEXT.
SLACK_S = 1.0
# Resolution of a STATUSTEXT's vehicle time (the telemetry period of the newest time-stamped message
# before it; ArduPilot streams ATTITUDE at 4 Hz).
STAMP_S = 0.4


@dataclass
class Observed:
    """What the observer read from one vehicle: (wall s, vehicle s, message) in arrival order."""

    sysid: int
    messages: list = field(default_factory=list)
    sim_s: float | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    def sim_at_wall(self, wall_s: float) -> float:
        """Newest vehicle time read by wall time ``wall_s`` (Unix s): never later than the vehicle's
        true time then (what arrived was sent earlier)."""
        with self.lock:
            stamps = [s for w, s, _ in self.messages if w <= wall_s and s is not None]
        return max(stamps)

    def of(self, name: str, after_sim_s: float = -1.0) -> list:
        with self.lock:
            return [(s, m) for _, s, m in self.messages if m.get_type() == name and s is not None and s >= after_sim_s]


class Observer:
    """pymavlink peers on the vehicles' links; a reader thread stamps every message with vehicle time."""

    def __init__(self, ports: dict[int, int]) -> None:
        self.conns = {
            sysid: mavutil.mavlink_connection(
                f"udpout:127.0.0.1:{port}", source_system=OBSERVER_SYSID, source_component=191, dialect="ardupilotmega"
            )
            for sysid, port in ports.items()
        }
        self.seen = {sysid: Observed(sysid) for sysid in ports}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)

    def hello(self) -> None:
        for conn in self.conns.values():
            conn.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 0)

    def start(self) -> None:
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            got = False
            for sysid, conn in self.conns.items():
                msg = conn.recv_match(blocking=False)
                if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != sysid:
                    continue
                got = True
                obs = self.seen[sysid]
                boot_ms = getattr(msg, "time_boot_ms", None)
                with obs.lock:
                    if boot_ms is not None:
                        obs.sim_s = boot_ms * 1e-3
                    obs.messages.append((time.time(), obs.sim_s, msg))
            if not got:
                time.sleep(0.002)

    def set_param(self, sysid: int, name: str, value: float, int_param: bool) -> bool:
        """PARAM_SET and wait for the echo (PX4 integers bytewise, ArduPilot's as float casts)."""
        conn = self.conns[sysid]
        wire = value
        if int_param and PROFILES[sysid] == "px4":
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        ptype = mavutil.mavlink.MAV_PARAM_TYPE_INT32 if int_param else mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        for _ in range(20):  # bounded: 20 tries, 0.5 s wall each
            start = len(self.seen[sysid].messages)
            conn.mav.param_set_send(sysid, 1, name.encode(), wire, ptype)
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline:
                with self.seen[sysid].lock:
                    new = [m for _, _, m in self.seen[sysid].messages[start:] if m.get_type() == "PARAM_VALUE"]
                if any(m.param_id == name and m.param_value == pytest.approx(wire) for m in new):
                    return True
                time.sleep(0.02)
        return False

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5)
        for conn in self.conns.values():
            conn.close()


def _armed(observed: Observed) -> bool | None:
    beats = observed.of("HEARTBEAT")
    return None if not beats else bool(beats[-1][1].base_mode & ARMED_FLAG)


def _positions(observed: Observed, t0_s: float, t1_s: float) -> np.ndarray:
    return np.array([(m.x, m.y, m.z) for s, m in observed.of("LOCAL_POSITION_NED", t0_s) if s <= t1_s])


def _settled_after(
    observed: Observed, t_s: float, until_s: float, speed_mps: float = 0.15, for_s: float = 0.5
) -> float | None:
    """Vehicle time of the first LOCAL_POSITION_NED at or after ``t_s`` from which the speed stays below
    ``speed_mps`` until ``until_s``, at least ``for_s`` later (the vehicle has come to rest at its hold
    point and stays there; a turning point of the stop's overshoot is not rest)."""
    samples = [(s, math.sqrt(m.vx**2 + m.vy**2 + m.vz**2)) for s, m in observed.of("LOCAL_POSITION_NED", t_s)]
    samples = [(s, v) for s, v in samples if s <= until_s]
    for k, (s0, _) in enumerate(samples):
        if samples[-1][0] >= s0 + for_s and all(v < speed_mps for _, v in samples[k:]):
            return s0
    return None


def _first_text(observed: Observed, text: str, after_s: float) -> float | None:
    hits = [s for s, m in observed.of("STATUSTEXT", after_s) if text in m.text]
    return hits[0] if hits else None


def _run(tmp_path: Path) -> dict:
    mission = load_mission(MISSION)
    ports = {v.sysid: free_udp_port() for v in mission.vehicles}
    log_path = tmp_path / "flight.mcap"
    procs: list[subprocess.Popen] = []
    observer = Observer(ports)
    out: dict = {"log_path": log_path}
    try:
        for (lat, lon, alt), v in zip(mission.start_geodetic(), mission.vehicles):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "vehicle_sim",
                        "-v",
                        "run",
                        "--sysid",
                        str(v.sysid),
                        "--profile",
                        PROFILES[v.sysid],
                        "--mavlink",
                        f"udpin:127.0.0.1:{ports[v.sysid]}",
                        "--home",
                        f"{lat:.9f},{lon:.9f},{alt:.3f},90",
                        "--speedup",
                        str(SPEEDUP),
                        "--estimator-delay",
                        "2",
                    ],
                    cwd=ROOT,
                    stdout=subprocess.DEVNULL,
                    stderr=open(tmp_path / f"vehicle{v.sysid}.err", "w"),
                    start_new_session=True,
                )
            )
        observer.start()
        for _ in range(300):  # bounded: 60 s wall for the simulators to start on a loaded machine
            observer.hello()
            time.sleep(0.2)
            if all(observer.seen[s].of("HEARTBEAT") and observer.seen[s].sim_s is not None for s in ports):
                break
        for sysid, profile in PROFILES.items():
            if profile == "px4":
                params = [("NAV_DLL_ACT", 3, True), ("COM_DL_LOSS_T", COM_DL_LOSS_T_S, False)]
            else:
                params = [("FS_GCS_ENABLE", 5, True), ("FS_GCS_TIMEOUT", FS_GCS_TIMEOUT_S, False)]
            for name, value, is_int in params:
                assert observer.set_param(sysid, name, value, is_int), f"vehicle {sysid}: {name} not set"

        gcs_err = open(tmp_path / "gcs.err", "w")
        argv = [sys.executable, "-m", "gcs", "fly", str(MISSION), "--speedup", str(SPEEDUP), "--log", str(log_path)]
        for sysid in sorted(ports):
            argv += ["--vehicle", f"udpout:127.0.0.1:{ports[sysid]}"]
        gcs = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=gcs_err, start_new_session=True)
        procs.append(gcs)
        formation_wall = None
        for _ in range(1500):  # bounded: 150 s wall to reach the formation phase
            if "phase: formation" in (tmp_path / "gcs.err").read_text():
                formation_wall = time.time()
                break
            if gcs.poll() is not None:
                break
            time.sleep(0.1)
        assert formation_wall is not None, (tmp_path / "gcs.err").read_text()[-3000:]
        # 3 s of formation flight (simulated, read off vehicle 1's clock), then kill
        t_formation_s = observer.seen[1].sim_at_wall(formation_wall)
        for _ in range(600):  # bounded: 60 s wall
            if observer.seen[1].sim_s >= t_formation_s + 3.0:
                break
            time.sleep(0.05)
        flying = {s: _armed(observer.seen[s]) for s in ports}
        os.killpg(gcs.pid, signal.SIGKILL)
        kill_wall = time.time()
        gcs.wait(10)
        out["flying_at_kill"] = flying
        out["kill_sim_s"] = {s: observer.seen[s].sim_at_wall(kill_wall) for s in ports}
        for _ in range(1200):  # bounded: 120 s wall for every vehicle to land and disarm
            if all(
                _armed(observer.seen[s]) is False and observer.seen[s].of("HEARTBEAT", out["kill_sim_s"][s])
                for s in ports
            ):
                break
            time.sleep(0.1)
        time.sleep(0.5)
        out["seen"] = observer.seen
        out["gcs_err"] = (tmp_path / "gcs.err").read_text()
        return out
    finally:
        observer.close()
        stop_processes(procs)


@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_killed_ground_station_vehicles_hold_then_land_and_the_log_is_recoverable(tmp_path):
    run = _run(tmp_path)
    assert run["flying_at_kill"] == {1: True, 2: True, 3: True}, run["gcs_err"][-3000:]

    # the killed ground station's log: recover it, open it with the mcap reader, the flight is in it
    recovered = tmp_path / "recovered.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "recover", str(run["log_path"]), "--out", str(recovered)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert "was unfinished" in proc.stdout, proc.stdout
    last_tx_wall: dict[str, float] = {}
    with open(recovered, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {
            ch.topic: summary.statistics.channel_message_counts.get(ch_id, 0) for ch_id, ch in summary.channels.items()
        }
        n_read = 0
        for _, channel, message in reader.iter_messages():
            n_read += 1
            if "/tx/" in channel.topic:
                last_tx_wall[channel.topic] = max(last_tx_wall.get(channel.topic, 0.0), message.log_time * 1e-9)
    assert n_read == summary.statistics.message_count > 0
    for sysid in PROFILES:
        assert topics.get(f"/mavlink/{sysid}/tx/SET_POSITION_TARGET_LOCAL_NED", 0) > 50, sorted(topics)
        assert topics.get(f"/mavlink/{sysid}/rx/HEARTBEAT", 0) > 3, sorted(topics)

    report = []
    for sysid, profile in PROFILES.items():
        obs: Observed = run["seen"][sysid]
        kill_s = run["kill_sim_s"][sysid]
        # Lower-bound references: the vehicle's time when the gcs logged its last heartbeat and setpoint
        # to it (the log may miss its last second, so these are never later than the real last ones; a
        # starved gcs may have gone quiet well before the kill).
        last_hb_s = obs.sim_at_wall(last_tx_wall[f"/mavlink/{sysid}/tx/HEARTBEAT"])
        last_sp_s = obs.sim_at_wall(last_tx_wall[f"/mavlink/{sysid}/tx/SET_POSITION_TARGET_LOCAL_NED"])
        diag = (
            f"vehicle {sysid}: kill {kill_s:.2f}, last logged heartbeat {last_hb_s:.2f}, setpoint "
            f"{last_sp_s:.2f}; " + "; ".join(f"{s:.2f} {m.text}" for s, m in obs.of("STATUSTEXT", kill_s - 5))
        )
        land_text = _first_text(obs, "Failsafe: GCS connection lost, land activated", last_hb_s)
        assert land_text is not None, diag
        if profile == "px4":
            hold_s = _first_text(obs, "Failsafe: setpoints lost, hold activated", last_sp_s)
            assert hold_s is not None, diag
            # within COM_OF_LOSS_T of the kill, and not before COM_OF_LOSS_T without setpoints
            assert hold_s - kill_s <= COM_OF_LOSS_T_S + SLACK_S, diag
            assert hold_s - last_sp_s >= COM_OF_LOSS_T_S - STAMP_S, diag
            modes_held = [m.custom_mode for s, m in obs.of("HEARTBEAT", hold_s) if s < land_text]
            assert modes_held and all(mode == PX4_LOITER for mode in modes_held), diag
            timeout_s, land_mode = COM_DL_LOSS_T_S, PX4_LAND
        else:  # ArduPilot: GUIDED flies its last target on for GUID_TIMEOUT, then holds until the GCS failsafe
            hold_s = last_sp_s + GUID_TIMEOUT_S
            modes_held = [m.custom_mode for s, m in obs.of("HEARTBEAT", kill_s) if s < land_text]
            assert modes_held and all(mode == APM_GUIDED for mode in modes_held), diag
            timeout_s, land_mode = FS_GCS_TIMEOUT_S, APM_LAND
        # the data-link / GCS failsafe: within its timeout of the kill, not before its timeout of silence
        assert land_text - kill_s <= timeout_s + SLACK_S, diag
        assert land_text - last_hb_s >= timeout_s - STAMP_S, diag
        assert land_text > hold_s, diag  # the hold came first
        assert any(m.custom_mode == land_mode for s, m in obs.of("HEARTBEAT", land_text)), diag
        # it held its position (NED, m) from when it came to rest after the hold began until the land
        # failsafe. PX4 holds where the failsafe found it, still moving (the kill falls in the climb), so it
        # settles first; ArduPilot flies its last target on (velocity and acceleration included, as
        # ArduCopter's GUIDED does) until GUID_TIMEOUT and then stops where that took it, and the log's last
        # setpoint may be a second early (SIGKILL loses the unwritten chunk).
        settled_s = _settled_after(obs, hold_s, land_text)
        assert settled_s is not None and settled_s - kill_s <= GUID_TIMEOUT_S + 4.0, (diag, settled_s)
        held = _positions(obs, settled_s, land_text)
        assert len(held) >= 3, diag
        assert np.ptp(held[:, 0]) < 0.3 and np.ptp(held[:, 1]) < 0.3 and np.ptp(held[:, 2]) < 0.3, (diag, held[::10])
        # still up where the climb had taken it: no lower than at the kill (both hold where the failsafe found
        # them, or further up the climb), and well clear of the ground (the kill comes 3 s, simulated, or more
        # after the formation phase began, and the mission climbs first, 5 m in 5 s on the quintic, SPEC §5)
        at_kill = _positions(obs, kill_s - 0.5, kill_s)
        assert len(at_kill), diag
        assert held[-1, 2] < at_kill[-1, 2] + 0.3 and held[-1, 2] < -2.0, (diag, at_kill[-1], held[-1])
        # it landed where it held and disarmed
        disarmed = _first_text(obs, "Disarmed (landed)", land_text)
        assert disarmed is not None and _armed(obs) is False, diag
        landed = _positions(obs, disarmed - 0.5, disarmed + 5.0)
        assert len(landed) and np.hypot(*(landed[-1, :2] - held[-1, :2])) < 0.5, diag
        assert landed[-1, 2] > -0.3, diag
        states = [m.landed_state for s, m in obs.of("EXTENDED_SYS_STATE", disarmed - 2.0)]
        assert states and states[-1] == 1, diag  # MAV_LANDED_STATE_ON_GROUND
        report.append(
            f"vehicle {sysid} ({profile}): hold {hold_s - kill_s:+.2f} s, at rest {settled_s - kill_s:+.2f} s, "
            f"land failsafe {land_text - kill_s:+.2f} s "
            f"({land_text - last_hb_s:.2f} s after the last logged heartbeat), "
            f"disarmed {disarmed - kill_s:+.2f} s after the kill (simulated)"
        )
    print("\n".join(report))
