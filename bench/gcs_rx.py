"""The ground station's receive path alone: n vehicles' telemetry datagrams through link, session,
vehicle state, tracking errors and recorder, without sockets or simulators.

Builds what ``gcs run`` builds per vehicle (one :class:`gcs.link.Link` of its own, a
:class:`gcs.session.VehicleSession` on the orchestrator's :class:`gcs.clock.SimulationClock`, a
:class:`gcs.vehicle.Vehicle` with its origin, one shared :class:`gcs.recording.FlightRecorder` with
the tracking-error channels) and feeds every link the datagrams a simulated vehicle sends: one per
vehicle per 20 ms of simulated time with ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET and
POSITION_TARGET_LOCAL_NED at ``--telemetry-hz`` (default 50), and the slow streams of SPEC §7
(HEARTBEAT and SYS_STATUS at 1 Hz, EXTENDED_SYS_STATE and GLOBAL_POSITION_INT at 2 Hz,
GPS_RAW_INT at 1 Hz, HOME_POSITION and GPS_GLOBAL_ORIGIN at 0.5 Hz) on the ticks they fall on. The
frames are packed beforehand (:func:`mavwire.encode_v2`), so only the receive side is timed. Every
50 Hz tick the readers of the setpoint stream run too: every vehicle's world-ENU state, and every
fifth tick every attitude quaternion (the 10 Hz Foxglove poses).

The rounds run with the garbage collector set as ``gcs run`` sets it for a flight. The recorder's
clocks are injected (log time: simulated time; no background flush), so the MCAP
file is the same whatever the machine: ``log_sha256`` is its hash, and a change that keeps every
recorded byte keeps it.

Prints JSON:

* ``us_per_datagram``: process CPU microseconds per datagram received (best of ``--repeat``);
* ``us_per_message``: the same per MAVLink message;
* ``cpu_s_per_vehicle_s``: CPU seconds per vehicle per simulated second (1 / this = vehicles one
  core would carry in real time, receive path only);
* ``vehicles_per_core``: that reciprocal;
* ``messages``, ``datagrams``, ``log_bytes``, ``log_sha256``;
* ``loadavg_before`` / ``loadavg_after``: the machine's load average around the rounds (others' work
  shares the CPUs).

Asserts nothing. Usage::

    python bench/gcs_rx.py [--n 100] [--seconds 5] [--repeat 3] [--telemetry-hz 50]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import hashlib
import json
import math
import os
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega

from gcs.autopilots import adapter_for
from gcs.clock import SimulationClock
from gcs.commands.run import quiet_garbage_collector
from gcs.link import Link
from gcs.recording import FlightRecorder
from gcs.session import VehicleSession
from gcs.vehicle import Vehicle, attitude_quats_enu_wxyz
from geoframes.geodesy import GeodeticPoint
from mavwire import encode_v2, layouts_of

_LAYOUT = {layout.name: layout for layout in layouts_of(ardupilotmega).values()}
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
TICK_S = 0.02
WORLD_ORIGIN = GeodeticPoint(47.397742, 8.545594, 488.0)


def vehicle_datagrams(sysid: int, ticks: int, fast_hz: float) -> list[bytes]:
    """The datagrams vehicle ``sysid`` sends over ``ticks`` 20 ms ticks (one per tick with any frame)."""
    seq = 0
    out = []
    fast_every = max(1, round(1.0 / (fast_hz * TICK_S)))
    phase = sysid * 0.37

    def frame(name: str, fields: dict) -> bytes:
        nonlocal seq
        data = encode_v2(_LAYOUT[name], fields, seq=seq, sysid=sysid, compid=1)
        seq = (seq + 1) % 256
        return data

    for k in range(ticks):
        t_s = k * TICK_S
        boot_ms = int(round(t_s * 1000.0)) + 1000
        a = 0.4 * t_s + phase
        x, y, z = 2.0 * math.cos(a) + sysid, 2.0 * math.sin(a), -2.5 - 0.01 * math.sin(3 * a)
        vx, vy = -0.8 * math.sin(a), 0.8 * math.cos(a)
        roll, pitch, yaw = 0.02 * math.sin(5 * a), -0.03 * math.cos(4 * a), (a + math.pi) % (2 * math.pi) - math.pi
        frames = []
        if k % 50 == 0:
            frames.append(
                frame(
                    "HEARTBEAT",
                    {
                        "type": MAV_TYPE_QUADROTOR,
                        "autopilot": MAV_AUTOPILOT_PX4,
                        "base_mode": 157,
                        "custom_mode": 6 << 16,
                        "system_status": 4,
                        "mavlink_version": 3,
                    },
                )
            )
            frames.append(
                frame(
                    "SYS_STATUS",
                    {
                        "onboard_control_sensors_present": 0x3FFF,
                        "onboard_control_sensors_enabled": 0x3FFF,
                        "onboard_control_sensors_health": 0x3FFF,
                        "load": 300,
                        "voltage_battery": 16200,
                        "current_battery": 1200,
                        "battery_remaining": 90,
                        "drop_rate_comm": 0,
                        "errors_comm": 0,
                        "errors_count1": 0,
                        "errors_count2": 0,
                        "errors_count3": 0,
                        "errors_count4": 0,
                    },
                )
            )
            frames.append(
                frame(
                    "GPS_RAW_INT",
                    {
                        "time_usec": boot_ms * 1000,
                        "fix_type": 3,
                        "lat": 473977420,
                        "lon": 85455940,
                        "alt": 488000,
                        "eph": 80,
                        "epv": 120,
                        "vel": 80,
                        "cog": 9000,
                        "satellites_visible": 12,
                        "h_acc": 500,
                        "v_acc": 800,
                    },
                )
            )
        if k % 25 == 0:
            frames.append(frame("EXTENDED_SYS_STATE", {"vtol_state": 0, "landed_state": 2}))
            frames.append(
                frame(
                    "GLOBAL_POSITION_INT",
                    {
                        "time_boot_ms": boot_ms,
                        "lat": 473977420 + int(y * 90),
                        "lon": 85455940 + int(x * 130),
                        "alt": 490500,
                        "relative_alt": 2500,
                        "vx": int(vx * 100),
                        "vy": int(vy * 100),
                        "vz": 0,
                        "hdg": 9000,
                    },
                )
            )
        if k % 100 == 0:
            frames.append(
                frame(
                    "HOME_POSITION",
                    {
                        "latitude": 473977420,
                        "longitude": 85455940,
                        "altitude": 488000,
                        "x": 0.0,
                        "y": 0.0,
                        "z": 0.0,
                        "q": [1.0, 0.0, 0.0, 0.0],
                        "approach_x": 0.0,
                        "approach_y": 0.0,
                        "approach_z": 0.0,
                        "time_usec": boot_ms * 1000,
                    },
                )
            )
            frames.append(
                frame(
                    "GPS_GLOBAL_ORIGIN",
                    {"latitude": 473977420, "longitude": 85455940, "altitude": 488000, "time_usec": boot_ms * 1000},
                )
            )
        if k % fast_every == 0:
            frames.append(
                frame(
                    "ATTITUDE",
                    {
                        "time_boot_ms": boot_ms,
                        "roll": roll,
                        "pitch": pitch,
                        "yaw": yaw,
                        "rollspeed": 0.01,
                        "pitchspeed": -0.02,
                        "yawspeed": 0.4,
                    },
                )
            )
            frames.append(
                frame(
                    "LOCAL_POSITION_NED",
                    {"time_boot_ms": boot_ms, "x": x, "y": y, "z": z, "vx": vx, "vy": vy, "vz": 0.0},
                )
            )
            half = 0.5 * (yaw + 0.01)
            frames.append(
                frame(
                    "ATTITUDE_TARGET",
                    {
                        "time_boot_ms": boot_ms,
                        "type_mask": 7,
                        "q": [math.cos(half), 0.01, -0.01, math.sin(half)],
                        "body_roll_rate": 0.0,
                        "body_pitch_rate": 0.0,
                        "body_yaw_rate": 0.0,
                        "thrust": 0.55,
                    },
                )
            )
            frames.append(
                frame(
                    "POSITION_TARGET_LOCAL_NED",
                    {
                        "time_boot_ms": boot_ms,
                        "coordinate_frame": 1,
                        "type_mask": 2048,
                        "x": x + 0.05,
                        "y": y - 0.03,
                        "z": z + 0.01,
                        "vx": vx,
                        "vy": vy,
                        "vz": 0.0,
                        "afx": 0.0,
                        "afy": 0.0,
                        "afz": 0.0,
                        "yaw": yaw,
                        "yaw_rate": 0.0,
                    },
                )
            )
        out.append(b"".join(frames) if frames else b"")
    return out


def run_once(n: int, ticks: int, fast_hz: float, datagrams: list[list[bytes]], log_path: Path) -> dict:
    async def main() -> dict:
        sim_ns = [1_800_000_000_000_000_000]
        mono_s = [0.0]
        recorder = FlightRecorder(
            log_path, time_ns=lambda: sim_ns[0], monotonic_s=lambda: mono_s[0], background_flush=False
        )
        clock = SimulationClock(1.0)
        links, vehicles = [], []
        for i in range(n):
            link = Link("udpin:127.0.0.1:0", recorder=recorder, time_ns=lambda: sim_ns[0])
            session = VehicleSession(link, i + 1, clock)
            vehicle = Vehicle(session, adapter_for(MAV_AUTOPILOT_PX4), WORLD_ORIGIN)
            vehicle.set_origin(GeodeticPoint(WORLD_ORIGIN.lat_deg + 1e-5 * i, WORLD_ORIGIN.lon_deg, WORLD_ORIGIN.alt_m))
            links.append(link)
            vehicles.append(vehicle)
        peers = [("127.0.0.1", 20000 + i) for i in range(n)]
        feeds = [link._on_data for link in links]
        messages = 0
        n_datagrams = 0
        gc.collect()
        cpu0 = time.process_time()
        for k in range(ticks):
            sim_ns[0] += int(TICK_S * 1e9)
            mono_s[0] += TICK_S
            for i in range(n):
                data = datagrams[i][k]
                if data:
                    feeds[i](data, peers[i])
                    n_datagrams += 1
            states = [v.state() for v in vehicles]
            if k % 5 == 0:
                attitude_quats_enu_wxyz(vehicles)
        cpu_s = time.process_time() - cpu0
        messages = sum(sum(link.rx_count.values()) for link in links)
        for v in vehicles:
            v.session.close()
        recorder.close()
        assert all(s is not None for s in states)
        return {"cpu_s": cpu_s, "messages": messages, "datagrams": n_datagrams}

    return asyncio.run(main())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100, help="vehicles")
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of telemetry per round")
    ap.add_argument("--repeat", type=int, default=3, help="rounds (the best is reported)")
    ap.add_argument("--telemetry-hz", type=float, default=50.0, help="rate of the fast streams")
    opts = ap.parse_args()
    ticks = int(round(opts.seconds / TICK_S))
    datagrams = [vehicle_datagrams(i + 1, ticks, opts.telemetry_hz) for i in range(opts.n)]
    rounds = []
    load_before = [round(x, 2) for x in os.getloadavg()]
    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "flight.mcap"
        for _ in range(opts.repeat):
            with quiet_garbage_collector():  # as gcs run flies
                rounds.append(run_once(opts.n, ticks, opts.telemetry_hz, datagrams, log_path))
        data = log_path.read_bytes()
    best = min(r["cpu_s"] for r in rounds)
    r = rounds[0]
    sim_s = ticks * TICK_S
    per_vehicle_s = best / (opts.n * sim_s)
    print(
        json.dumps(
            {
                "n": opts.n,
                "sim_s": sim_s,
                "telemetry_hz": opts.telemetry_hz,
                "us_per_datagram": round(best / r["datagrams"] * 1e6, 2),
                "us_per_message": round(best / r["messages"] * 1e6, 3),
                "cpu_s_per_vehicle_s": round(per_vehicle_s, 5),
                "vehicles_per_core": round(1.0 / per_vehicle_s, 1),
                "rounds_cpu_s": [round(x["cpu_s"], 3) for x in rounds],
                "messages": r["messages"],
                "datagrams": r["datagrams"],
                "log_bytes": len(data),
                "log_sha256": hashlib.sha256(data).hexdigest(),
                "loadavg_before": load_before,
                "loadavg_after": [round(x, 2) for x in os.getloadavg()],
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
