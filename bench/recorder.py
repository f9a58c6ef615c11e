"""Benchmark of the flight recorder: prints one JSON object.

* ``mavlink_msgs_per_s_cpu``: MAVLink messages recorded per second of CPU
  time of the recording thread (one core): decoded JSON channel + raw frame,
  zstd chunks, flush timer on. ``..._wall`` is the same over wall time
  (lower when the machine is shared). Target: >= 50,000 msg/s.
* ``bytes_per_vehicle_minute``: file size per vehicle per minute for the
  SPEC §7 stream set at 50 Hz (ATTITUDE, ATTITUDE_TARGET,
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT, POSITION_TARGET_LOCAL_NED at
  50 Hz; HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE at 1 Hz; the ground
  station's SET_POSITION_TARGET_LOCAL_NED at 50 Hz and HEARTBEAT at 1 Hz),
  MAVLink only and with the Foxglove channels (/tf, pose and reference at
  50 Hz, /scene and coordinator state at 10 Hz).

Usage: python bench/recorder.py [--messages N] [--vehicles N] [--minutes M]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs.recording import recorder as recorder_module
from gcs.recording.recorder import Direction, FlightRecorder

RATE_HZ = 50


def _fast_msgs(link, gcs, k: int, sysid: int):
    """(direction, msg) of one 50 Hz tick of one vehicle (decoded rx / packed tx)."""
    t = k * 20
    rx = [
        mav.MAVLink_attitude_message(t, 0.01 * np.sin(k / 50), 0.02, 1.0 + 1e-4 * k, 0.001, 0.002, 0.003),
        mav.MAVLink_attitude_target_message(t, 0, [0.99, 0.01, 0.02, 0.1], 0.0, 0.0, 0.0, 0.5),
        mav.MAVLink_local_position_ned_message(t, 5.0 + 1e-3 * k, -3.0, -5.0, 0.1, 0.0, 0.0),
        mav.MAVLink_global_position_int_message(t, 473977418 + k, 85455938, 505000, 5000, 10, 0, 0, 9000),
        mav.MAVLink_position_target_local_ned_message(t, 1, 2048, 5.0 + 1e-3 * k, -3.0, -5.0, 0.1, 0, 0, 0, 0, 0, 0, 0),
    ]
    if k % RATE_HZ == 0:
        rx += [
            mav.MAVLink_heartbeat_message(2, 12, 157, 6 << 16, 4, 3),
            mav.MAVLink_sys_status_message(0, 0, 0, 500, 12000, -1, 90, 0, 0, 0, 0, 0, 0),
            mav.MAVLink_extended_sys_state_message(0, 2),
        ]
    out = [(Direction.RX, link.decode(bytearray(m.pack(link)))) for m in rx]
    tx = [
        mav.MAVLink_set_position_target_local_ned_message(
            t, sysid, 1, 1, 2048, 5.0, -3.0, -5.0, 0.1, 0, 0, 0, 0, 0, 0, 0
        )
    ]
    if k % RATE_HZ == 0:
        tx.append(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    for m in tx:
        m.pack(gcs)
        out.append((Direction.TX, m))
    return out


def throughput(n_messages: int, tmp: Path) -> dict:
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    pool = [m for k in range(500) for m in _fast_msgs(link, gcs, k, 1)]
    rec = FlightRecorder(tmp / "throughput.mcap")
    t0_ns = time.time_ns()
    cpu0, wall0 = time.thread_time(), time.perf_counter()
    for i in range(n_messages):
        d, m = pool[i % len(pool)]
        rec.record_mavlink(d, 1, m, t0_ns + i * 10_000)
    rec.close()
    cpu, wall = time.thread_time() - cpu0, time.perf_counter() - wall0
    return {
        "messages": n_messages,
        "mavlink_msgs_per_s_cpu": round(n_messages / cpu),
        "mavlink_msgs_per_s_wall": round(n_messages / wall),
        "bytes_per_message": round((tmp / "throughput.mcap").stat().st_size / n_messages, 1),
    }


def size_per_vehicle_minute(n_vehicles: int, minutes: float, tmp: Path, foxglove: bool) -> dict:
    links = {s: mav.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, n_vehicles + 1)}
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    path = tmp / f"size_{int(foxglove)}.mcap"
    t0_ns = 1_760_000_000_000_000_000
    sysids = list(links)
    n_mav = 0
    with FlightRecorder(path, background_flush=False) as rec:
        for k in range(int(minutes * 60 * RATE_HZ)):
            t_ns = t0_ns + k * 20_000_000
            if k % (RATE_HZ // 2) == 0:
                rec.flush()  # the real recorder flushes on its timer: twice a second
            for s, link in links.items():
                for d, m in _fast_msgs(link, gcs, k, s):
                    rec.record_mavlink(d, s, m, t_ns)
                    n_mav += 1
            if foxglove:
                pos = np.array([[5.0 * np.cos(k / 500 + i), 5.0 * np.sin(k / 500 + i), 5.0] for i in range(n_vehicles)])
                quat = np.tile([1.0, 0.0, 0.0, 0.0], (n_vehicles, 1))
                rec.record_vehicle_poses(t_ns, sysids, pos, quat)
                rec.record_references(t_ns, sysids, pos + 0.01, quat)
                if k % 5 == 0:
                    rec.record_scene(
                        t_ns,
                        sysids,
                        pos,
                        quat,
                        virtual_mass_enu_m=pos,
                        springs=[(i, (i + 1) % n_vehicles) for i in range(n_vehicles)],
                        target_enu_m=(0, 0, 5),
                        circle_center_enu_m=(0, 0, 5),
                        circle_radius_m=5.0,
                    )
                    rec.record_coordinator_state(t_ns, "FORMATION", 0.8, sysids, np.full(n_vehicles, 0.1))
    size = path.stat().st_size
    return {
        "bytes_per_vehicle_minute": round(size / n_vehicles / minutes),
        "mavlink_msgs_per_vehicle_minute": round(n_mav / n_vehicles / minutes),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=200_000)
    ap.add_argument("--vehicles", type=int, default=3)
    ap.add_argument("--minutes", type=float, default=1.0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        out = {
            "json_encoder": "orjson" if recorder_module.orjson is not None else "json (stdlib)",
            "python": sys.version.split()[0],
            "cpus": os.cpu_count(),
        }
        out.update(throughput(args.messages, tmp))
        mav_only = size_per_vehicle_minute(args.vehicles, args.minutes, tmp, foxglove=False)
        with_fox = size_per_vehicle_minute(args.vehicles, args.minutes, tmp, foxglove=True)
        out["bytes_per_vehicle_minute_mavlink"] = mav_only["bytes_per_vehicle_minute"]
        out["bytes_per_vehicle_minute_with_foxglove"] = with_fox["bytes_per_vehicle_minute"]
        out["mavlink_msgs_per_vehicle_minute"] = mav_only["mavlink_msgs_per_vehicle_minute"]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
