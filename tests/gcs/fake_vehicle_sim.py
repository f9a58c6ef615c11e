"""A stand-in for ``vehicle-sim run`` built on the scripted fake autopilot (tests only).

Accepts the flags the orchestrator passes (``--sysid``, ``--mavlink udpout:HOST:PORT``,
``--home LAT,LON,ALT[,HEADING]``, ``--profile``; the rest are ignored) and
teleports to its setpoints. Its local origin is its home, as the real
simulator's is. Writes its pid to ``$FAKE_SIM_PID_DIR/<sysid>.pid`` when that
variable is set, so tests can check no process survives.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.gcs.fake_autopilot import FakeAutopilot, FakeConfig


async def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("command")
    p.add_argument("--sysid", type=int, required=True)
    p.add_argument("--mavlink", required=True)
    p.add_argument("--home", required=True)
    p.add_argument("--profile", default="px4")
    p.add_argument("--speedup", type=float, default=1.0)
    args, _ = p.parse_known_args()
    port = int(args.mavlink.rsplit(":", 1)[1])
    lat, lon, alt = (float(x) for x in args.home.split(",")[:3])
    autopilot = mavlink.MAV_AUTOPILOT_PX4 if args.profile == "px4" else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    pid_dir = os.environ.get("FAKE_SIM_PID_DIR")
    if pid_dir:
        Path(pid_dir, f"{args.sysid}.pid").write_text(str(os.getpid()))
    fake = await FakeAutopilot(
        FakeConfig(
            sysid=args.sysid,
            autopilot=autopilot,
            origin_lat_deg=lat,
            origin_lon_deg=lon,
            origin_alt_m=alt,
            time_scale=args.speedup,
        ),
        port,
    ).start()
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    await stop.wait()
    await fake.stop()


if __name__ == "__main__":
    asyncio.run(main())
