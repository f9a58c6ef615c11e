"""Per-vehicle Python cost of the simulator's tick: N vehicles flying on external setpoints.

Builds N vehicles in one process exactly as ``vehicle-sim run --count N`` does
(:func:`vehicle_sim.commands.run.build`, the ``--profile`` personality, PX4 by
default, one ``udpout`` link per vehicle) with every link pointed at one
loopback UDP socket this bench owns and drains. Acting as the ground station
does (``gcs.flight``): a GCS HEARTBEAT at 1 Hz, the SPEC §7 telemetry requests
with the fast streams (ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET,
POSITION_TARGET_LOCAL_NED) at ``--telemetry-hz`` (default 50); PX4: setpoints
streamed before OFFBOARD, arm; ArduPilot: GUIDED, arm, MAV_CMD_NAV_TAKEOFF;
then SET_POSITION_TARGET_LOCAL_NED (position + velocity + acceleration + yaw,
a circle about each spawn point, within ArduCopter's shaping limits) at
``--setpoint-hz`` (default 50). After a climb-out it times :meth:`vehicle_sim.runtime.Runner.tick` alone (the bench's
own sending and draining is outside the timed span) over ``--seconds``
simulated seconds and prints JSON:

* ``us_per_vehicle_tick``: wall microseconds of one tick divided by N (mean and
  median over ticks), and the process CPU per vehicle-tick;
* ``ticks_per_s`` and ``real_time_factor``: simulated seconds per wall second
  one core would sustain for these N vehicles (tick work only: no ground
  station, no socket waits);
* ``breakdown_us_per_vehicle_tick`` (``--breakdown``): the same per phase of the tick;
* ``telemetry``: messages received per simulated second by id, and the SHA-256
  of every datagram received during the timed phase, in order -- the run is
  deterministic (no wind, no signing, simulated time only), so an optimisation
  that keeps the wire output bit-identical keeps this hash.

Asserts nothing. Usage::

    python bench/node_tick.py [--n 100] [--seconds 5] [--repeat 1] [--profile px4|ardupilot] [--unbatched]

``--unbatched`` runs the same flight with every node writing its own reference and sending its own
telemetry (``Runner.batched`` off): the hash must be the same, the time says what the batched
passes save.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import socket
import statistics
import time

from pymavlink.dialects.v20 import ardupilotmega, common

from gcs.flight import TELEMETRY_RATES_HZ  # what the ground station asks for (the fast ones raised below)
from mavwire import layouts_of, split_v2

MAV_TYPE_GCS = 6
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
PX4_MAIN_OFFBOARD = 6
ARDUPILOT_GUIDED = 4
TYPE_MASK_NO_YAW_RATE = 1 << 11  # position, velocity, acceleration and yaw used
ALT_M = 2.5
RADIUS_M = 2.0
OMEGA_RADPS = 0.4


class Gcs:
    """The bench's ground-station end: one UDP socket, one pymavlink encoder."""

    def __init__(self, dialect=common) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = dialect.MAVLink(None, srcSystem=255, srcComponent=190)
        self.addr: dict[int, tuple[str, int]] = {}  # sysid -> vehicle link address
        self.layouts = layouts_of(dialect)
        self.hash = hashlib.sha256()
        self.counts: dict[str, int] = {}
        self.recording = False

    def send(self, sysid: int, msg) -> None:
        self.sock.sendto(bytes(msg.pack(self.mav)), self.addr[sysid])

    def drain(self) -> None:
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            if not self.recording:
                continue
            self.hash.update(data)
            for f in split_v2(data, self.layouts) or ():
                self.counts[f.layout.name] = self.counts.get(f.layout.name, 0) + 1


def build_runner(n: int, port: int, profile: str = "px4"):
    from vehicle_sim.cli import build_parser
    from vehicle_sim.commands.run import build, parse_options

    argv = ["run", "--count", str(n), "--estimator-delay", "0", "--profile", profile]
    for _ in range(n):
        argv += ["--mavlink", f"udpout:127.0.0.1:{port}"]
    runner, _ = build(parse_options(build_parser().parse_args(argv)))
    return runner


def setpoint(gcs: Gcs, sysid: int, t_s: float, climbing: bool):
    """Circle about the spawn point (local NED origin), radius RADIUS_M, at ALT_M; hold above spawn while climbing."""
    if climbing:
        pos, vel, acc, yaw = (0.0, 0.0, -ALT_M), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0
    else:
        a = OMEGA_RADPS * t_s + sysid
        c, s = math.cos(a), math.sin(a)
        w = OMEGA_RADPS
        pos = (RADIUS_M * (c - math.cos(sysid)), RADIUS_M * (s - math.sin(sysid)), -ALT_M)
        vel = (-RADIUS_M * w * s, RADIUS_M * w * c, 0.0)
        acc = (-RADIUS_M * w * w * c, -RADIUS_M * w * w * s, 0.0)
        yaw = math.atan2(vel[1], vel[0])
    return common.MAVLink_set_position_target_local_ned_message(
        int(t_s * 1000.0), sysid, 1, 1, TYPE_MASK_NO_YAW_RATE, *pos, *vel, *acc, yaw, 0.0
    )


def fly(
    n: int,
    seconds: float,
    telemetry_hz: float,
    setpoint_hz: float,
    breakdown: bool = False,
    profile: str = "px4",
    batched: bool = True,
    hash_all: bool = False,
) -> dict:
    """One flight (module docstring); ``hash_all``: the telemetry hash and counts cover the whole
    flight (boot, arming, climb-out), not only the timed phase."""
    from vehicle_sim.autopilots.base import Behaviour

    gcs = Gcs(common if profile == "px4" else ardupilotmega)
    runner = build_runner(n, gcs.port, profile)
    runner.batched = batched
    gcs.recording = hash_all
    try:
        nodes = runner.nodes
        for node in nodes:
            gcs.addr[node.sysid] = node.sessions[0].transport.local_address
        tick_s = runner.tick_s
        setpoint_every = max(1, int(round(1.0 / (setpoint_hz * tick_s))))
        heartbeat_every = max(1, int(round(1.0 / tick_s)))
        k = 0

        def tick(climbing: bool, timed: bool, samples: list | None = None, cpu: list | None = None) -> None:
            nonlocal k
            t = runner.batch.t_s
            if k % heartbeat_every == 0:
                for sysid in gcs.addr:
                    gcs.send(sysid, common.MAVLink_heartbeat_message(MAV_TYPE_GCS, 8, 0, 0, 4, 3))
            if k % setpoint_every == 0:
                for sysid in gcs.addr:
                    gcs.send(sysid, setpoint(gcs, sysid, t, climbing))
            if timed:
                c0 = time.process_time()
                w0 = time.perf_counter()
                runner.tick(spans if breakdown else None)
                samples.append(time.perf_counter() - w0)
                cpu.append(time.process_time() - c0)
            else:
                runner.tick()
            gcs.drain()
            k += 1

        def command(cmd: int, *params: float) -> None:
            p = list(params) + [0.0] * (7 - len(params))
            for sysid in gcs.addr:
                gcs.send(sysid, common.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))
            tick(True, False)

        tick(True, False)
        for name, hz in TELEMETRY_RATES_HZ:
            rate = telemetry_hz if hz >= 10.0 else hz
            command(MAV_CMD_SET_MESSAGE_INTERVAL, float(common.__dict__[f"MAVLINK_MSG_ID_{name}"]), 1e6 / rate)
        if profile == "px4":
            for _ in range(int(round(0.6 / tick_s))):  # the >= 2 Hz stream PX4 wants before OFFBOARD
                tick(True, False)
            command(MAV_CMD_DO_SET_MODE, 1.0, float(PX4_MAIN_OFFBOARD), 0.0)
            command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        else:  # ArduPilot: GUIDED, arm, take off (GUIDED on the ground ignores position targets)
            command(MAV_CMD_DO_SET_MODE, 1.0, float(ARDUPILOT_GUIDED), 0.0)
            command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            command(MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ALT_M)
        for _ in range(int(round(4.0 / tick_s))):  # climb-out, then onto the circle
            tick(True, False)
        for _ in range(int(round(1.0 / tick_s))):
            tick(False, False)
        spans: dict[str, float] = {}
        flying = [nd.sysid for nd in nodes if nd.armed and nd.mode.behaviour is Behaviour.EXTERNAL and not nd.landed]
        gcs.recording = True
        samples: list[float] = []
        cpu: list[float] = []
        sim0 = runner.batch.t_s
        for _ in range(int(round(seconds / tick_s))):
            tick(False, True, samples, cpu)
        sim_s = runner.batch.t_s - sim0
        alts = [-float(nd.pos_ned()[2]) for nd in nodes]
    finally:
        runner.close()
        gcs.sock.close()
    mean_s = statistics.fmean(samples)
    extra = {}
    if breakdown:
        extra["breakdown_us_per_vehicle_tick"] = {k: round(v / len(samples) / n * 1e6, 2) for k, v in spans.items()}
    return {
        **extra,
        "profile": profile,
        "n": n,
        "ticks": len(samples),
        "tick_s": tick_s,
        "sim_s": round(sim_s, 6),
        "flying_offboard": len(flying),
        "altitude_m": {"min": round(min(alts), 3), "max": round(max(alts), 3)},
        "us_per_vehicle_tick": {
            "mean": round(mean_s / n * 1e6, 2),
            "median": round(statistics.median(samples) / n * 1e6, 2),
            "cpu_mean": round(statistics.fmean(cpu) / n * 1e6, 2),
        },
        "ticks_per_s": round(1.0 / mean_s, 1),
        "real_time_factor": round(tick_s / mean_s, 3),
        "telemetry": {
            "msgs_per_sim_s": {k: round(v / sim_s, 1) for k, v in sorted(gcs.counts.items())},
            "sha256": gcs.hash.hexdigest(),
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=100, help="vehicles in the process (default 100)")
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds timed (default 5)")
    ap.add_argument("--telemetry-hz", type=float, default=50.0, help="rate of the four fast streams (default 50)")
    ap.add_argument("--setpoint-hz", type=float, default=50.0, help="setpoint rate per vehicle (default 50)")
    ap.add_argument("--repeat", type=int, default=1, help="fly this many times; the best run is reported first")
    ap.add_argument(
        "--profile",
        choices=("px4", "ardupilot"),
        default="px4",
        help="autopilot personality of the vehicles (default px4)",
    )
    ap.add_argument(
        "--breakdown",
        action="store_true",
        help="time the tick's phases (poll, handle_inbound, before_step, physics, after_step) separately",
    )
    ap.add_argument(
        "--unbatched",
        action="store_true",
        help="every node writes its own reference and sends its own telemetry (Runner.batched off): "
        "the same bytes, the per-node cost",
    )
    opts = ap.parse_args()
    runs = [
        fly(
            opts.n,
            opts.seconds,
            opts.telemetry_hz,
            opts.setpoint_hz,
            opts.breakdown,
            opts.profile,
            batched=not opts.unbatched,
        )
        for _ in range(max(1, opts.repeat))
    ]
    runs.sort(key=lambda r: r["us_per_vehicle_tick"]["mean"])
    best = runs[0]
    print(
        json.dumps(
            {**best, "all_runs_us_per_vehicle_tick_mean": [r["us_per_vehicle_tick"]["mean"] for r in runs]}, indent=2
        )
    )


if __name__ == "__main__":
    main()
