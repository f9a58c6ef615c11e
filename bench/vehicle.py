"""Benchmark of one simulated vehicle (``vehicle-sim run``'s loop, in process, telemetry on).

Prints JSON:

* ``cpu_s_per_vehicle_s_at_1x``: process CPU seconds per simulated second at speed-up 1
  (target <= 0.05);
* ``max_speedup``: simulated seconds per wall second when asked to run as fast as it can
  (target >= 20), with the CPU per simulated second at that speed and
  ``cpu_limited_speedup`` = 1 / that (the speed-up one otherwise idle core sustains);
* the telemetry volume (messages per simulated second) actually sent on the UDP link.

The vehicle streams its personality's default telemetry to a UDP sink on
loopback (which nobody reads: the kernel drops what overflows). Usage::

    python bench/vehicle.py [--profile px4|ardupilot] [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import socket
import time

from vehicle_sim.commands.run import build, parse_options, register


def _runner(profile: str, speedup: float, sink_port: int):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    register(sub)
    args = parser.parse_args(
        [
            "run",
            "--profile",
            profile,
            "--mavlink",
            f"udpout:127.0.0.1:{sink_port}",
            "--speedup",
            str(speedup),
            "--estimator-delay",
            "0",
        ]
    )
    runner, _ = build(parse_options(args))
    node = runner.nodes[0]
    node.sessions[0].heard_from_peer = True  # ArduPilot: as if a GCS had spoken (streams on)
    return runner


def measure(profile: str, speedup: float, wall_s: float, sink_port: int) -> dict:
    runner = _runner(profile, speedup, sink_port)
    try:
        runner.run(until_sim_s=0.5)  # warm-up (JIT, first allocations)
        sent0 = runner.nodes[0].sessions[0].stats().sent
        cpu0, wall0, sim0 = time.process_time(), time.monotonic(), runner.batch.t_s
        runner.clock.keep_up(runner.batch.t_s)
        runner.run(max_wall_s=wall_s)
        cpu, wall, sim = time.process_time() - cpu0, time.monotonic() - wall0, runner.batch.t_s - sim0
        sent = runner.nodes[0].sessions[0].stats().sent - sent0
    finally:
        runner.close()
    return {
        "cpu_s": cpu,
        "wall_s": wall,
        "sim_s": sim,
        "cpu_s_per_vehicle_s": cpu / sim,
        "achieved_speedup": sim / wall,
        "telemetry_msgs_per_sim_s": sent / sim,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", choices=("px4", "ardupilot"), default="px4")
    ap.add_argument("--seconds", type=float, default=5.0, help="wall seconds per measurement")
    opts = ap.parse_args()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        port = sink.getsockname()[1]
        real_time = measure(opts.profile, 1.0, opts.seconds, port)
        fast = measure(opts.profile, 1000.0, opts.seconds, port)
    print(
        json.dumps(
            {
                "profile": opts.profile,
                "cpu_s_per_vehicle_s_at_1x": round(real_time["cpu_s_per_vehicle_s"], 4),
                "max_speedup": round(fast["achieved_speedup"], 1),
                "cpu_s_per_vehicle_s_at_max_speed": round(fast["cpu_s_per_vehicle_s"], 4),
                # What one free core would sustain (max_speedup is lower when other processes share the CPU).
                "cpu_limited_speedup": round(1.0 / fast["cpu_s_per_vehicle_s"], 1),
                "telemetry_msgs_per_sim_s": round(real_time["telemetry_msgs_per_sim_s"], 1),
                "targets": {"cpu_s_per_vehicle_s_at_1x": 0.05, "max_speedup": 20},
                "runs": {"speedup_1": real_time, "as_fast_as_possible": fast},
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
