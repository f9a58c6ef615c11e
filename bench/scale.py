"""Scale benchmark: n vehicles over MAVLink in real time, as ``gcs run`` flies them.

For each n it flies a generated ring mission (n vehicles, 500 Hz physics, the
ground station's SPEC §7 telemetry requests — ``gcs.flight.TELEMETRY_RATES_HZ``
with its fast streams raised to ``--telemetry-hz``, default 50 Hz — 50 Hz setpoints, full MCAP logging) with the real
orchestrator and ``FlightRunner`` in this process, at speed-up 1, vehicles
``--vehicles-per-process`` to a ``vehicle-sim run --count`` process, and a
formation time-out of ``--seconds`` (so each flight is bounded) and a hold of ``--hold``
simulated seconds once converged (by default a flight lasts about 60 s). Prints JSON,
asserts nothing.

The simulator processes are the real ``vehicle-sim run`` code (this file
re-entered as ``scale.py vehicle-child run ...``, built with
``vehicle_sim.commands.run.build``) with two measurement hooks: every
accepted setpoint is stamped, and the run statistics are written out on exit.

Figures, per n:

* ``real_time_factor``: simulated seconds / wall seconds of the vehicle
  processes over their whole life (the worst process), and ``clock_rebases``:
  how often a process fell more than its allowed lag behind the wall clock.
* ``setpoint_latency_ms`` p50/p99: ground station send -> vehicle applies. The
  ground station's ``Vehicle.send_setpoint_local_ned`` (every setpoint goes through it,
  after the tick's frame conversion for all vehicles) is stamped with ``time.time_ns()``
  just before the message is built; the vehicle stamps ``time.time_ns()`` when its
  node has handled the message and made it its target (the node's
  SET_POSITION_TARGET_LOCAL_NED handler; the next physics tick uses it). The two are paired by (sysid, the message's
  ``time_boot_ms``) and, where several carry one ``time_boot_ms`` (the ground
  station's clock waits for lagging simulators), their order. Same host, same
  clock: no clock offset. ``matched`` is the share of sent setpoints that were
  applied (the rest were lost, or sent before the vehicle had an origin).
* ``gcs_loop_ms`` p50/p99/max: wall time of one iteration of the setpoint loop
  (coordinator step, n setpoints, separation check, scene recording), i.e.
  from its wake-up to its next sleep; ``period_p50/p99``: wall time between
  wake-ups (20 ms when the loop keeps its 50 Hz; more when received traffic
  starves the event loop).
* ``messages``: vehicle -> ground station sent vs received (``dropped`` the
  difference: UDP socket overflow), ground station -> vehicles likewise.

Also ``cpu_load``: CPU seconds per wall second of the ground station (this process, the report
included: ``gcs``; the flight alone, without the report after it and its wall time: ``gcs_flight``)
and of the busiest vehicle process; 1.0 is one core busy. ``report_cpu_s``: the report's CPU seconds.

Where the time goes (cProfile and ``cpu_load`` on two cores; docs/performance.md): Python work per
vehicle per tick and per MAVLink message on both sides, not physics; the two processes cost about
the same per vehicle (``cpu_load``):

* Ground station: half of the per-message work is recording (decoded JSON, /mavlink/raw,
  tracking-error channels), the rest frame splitting (``mavwire``), the session and the clock;
  the 50 Hz loop (``gcs_loop_ms``) is the per-vehicle setpoints and the coordinator step.
* Vehicle process: half of it telemetry (builders, ``mavwire`` packing), the rest the node's
  state machine, smoother and setpoint handling; the fused physics kernel < 5 %.

Usage::

    python bench/scale.py [--n 1 10 50 100 250] [--seconds 60] [--vehicles-per-process 50] [--profile]

``--profile`` writes cProfile output of the ground station (``gcs.prof``) and
of one vehicle process (``vehicle-<sysid>.prof``) into ``--out``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import shlex
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
_OUT_ENV = "SCALE_BENCH_OUT"
_PROFILE_ENV = "SCALE_BENCH_PROFILE"


# ------------------------------------------------------------------------------ vehicle side
def vehicle_child(argv: list[str]) -> int:
    """``vehicle-sim run ARGS`` with setpoint stamps and run statistics written to $SCALE_BENCH_OUT."""
    from vehicle_sim.cli import build_parser
    from vehicle_sim.commands.run import build, parse_options, quiet_garbage_collector, run_stats_json

    opts = parse_options(build_parser().parse_args(argv))
    runner, truth = build(opts)
    applied: dict[int, list[tuple[int, int]]] = {node.sysid: [] for node in runner.nodes}
    for node in runner.nodes:
        original = node._handlers["SET_POSITION_TARGET_LOCAL_NED"]
        stamps = applied[node.sysid]

        def on_setpoint(msg, ls, peer, node=node, original=original, stamps=stamps):
            before = node.target
            original(msg, ls, peer)
            if node.target is not None and node.target is not before:  # accepted: the target from now on
                stamps.append((int(msg.fields["time_boot_ms"]), time.time_ns()))

        node._handlers["SET_POSITION_TARGET_LOCAL_NED"] = on_setpoint
    signal.signal(signal.SIGTERM, lambda *_: runner.request_stop())
    signal.signal(signal.SIGINT, lambda *_: runner.request_stop())
    profiler = None
    if os.environ.get(_PROFILE_ENV) and opts.sysid == 1:
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    try:
        with quiet_garbage_collector():  # as vehicle-sim run
            stats = runner.run()
    finally:
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(str(Path(os.environ[_OUT_ENV]) / f"vehicle-{opts.sysid}.prof"))
        runner.close()
    out = run_stats_json(stats, [node.sysid for node in runner.nodes], opts.lockstep_window_s is not None)
    if opts.stats_path is not None:  # as vehicle-sim run (gcs run asks for it)
        Path(opts.stats_path).write_text(json.dumps(out) + "\n", "utf-8")
    out |= {
        "rebases": runner.clock.rebases,
        "vehicles": {
            str(node.sysid): {
                "sent": sum(s.stats().sent for s in node.sessions),
                "received": sum(s.stats().frames_ok for s in node.sessions),
                "applied": applied[node.sysid],
            }
            for node in runner.nodes
        },
    }
    (Path(os.environ[_OUT_ENV]) / f"child-{opts.sysid}.json").write_text(json.dumps(out))
    return 0


# ------------------------------------------------------------------------------ ground side
def ring_mission(n: int, seconds: float, hold_s: float = 2.0) -> str:
    d_targ = max(2.0, 0.3 * n)  # neighbour chord ~1.9 m for large n
    return f"""
name = "scale{n}"
[origin]
lat_deg = 40.8906
lon_deg = 29.3797
alt_m = 127.0
[target]
x_m = 0.0
y_m = 0.0
[altitude]
target_m = 5.0
climb_time_s = 5.0
[coordinator]
d_targ = {d_targ}
v_max_mps = 2.0
a_max_mps2 = 3.0
target_damper = "full"
[formation]
hold_time_s = {hold_s}
timeout_s = {seconds}
safety_distance_m = 0.5
[vehicles_generate]
pattern = "ring"
count = {n}
radius_m = {1.5 * d_targ + 3.0}
start_angle_deg = 3.0
[simulation]
estimator_warmup_s = 0.5
"""


def telemetry_rates(fast_hz: float) -> tuple[tuple[str, float], ...]:
    """The ground station's stream requests with its fast (>= 10 Hz) streams at ``fast_hz``."""
    from gcs.flight import TELEMETRY_RATES_HZ

    return tuple((name, fast_hz if hz >= 10.0 else hz) for name, hz in TELEMETRY_RATES_HZ)


def _pct(values, q) -> float | None:
    return None if len(values) == 0 else round(float(np.percentile(values, q)), 3)


def measure(
    n: int,
    seconds: float,
    per_process: int,
    out_dir: Path,
    profile: bool,
    telemetry_hz: float,
    max_wall_s: float,
    hold_s: float = 2.0,
) -> dict:
    import gcs.flight.phases
    import gcs.orchestrator as orch
    import gcs.recording.report
    import gcs.vehicle
    from gcs.commands.run import quiet_garbage_collector
    from gcs.mission import parse_mission
    from gcs.recording.logread import read_counters

    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("child-*.json"):
        old.unlink()
    mission = parse_mission(ring_mission(n, seconds, hold_s))
    sent: dict[tuple[int, int], list[int]] = {}  # (sysid, time_boot_ms) -> send times, in order
    loop_s: list[float] = []
    wakes: list[float] = []

    vehicle_cls = gcs.vehicle.Vehicle
    original_send = vehicle_cls.send_setpoint_local_ned
    original_report = gcs.recording.report.build_report  # the orchestrator imports it when it reports
    report_spent = {"cpu_s": 0.0, "wall_s": 0.0}

    def build_report(*args, **kwargs):
        cpu, wall = time.process_time(), time.monotonic()
        try:
            return original_report(*args, **kwargs)
        finally:
            report_spent["cpu_s"] += time.process_time() - cpu
            report_spent["wall_s"] += time.monotonic() - wall

    def send_setpoint_local_ned(self, *args, **kwargs):
        t_ns = time.time_ns()
        boot_ms = int(self.session.clock.now_s() * 1000.0)
        ok = original_send(self, *args, **kwargs)
        if ok:
            sent.setdefault((self.sysid, boot_ms), []).append(t_ns)
        return ok

    class TimedClock(orch.SimulationClock):
        """The orchestrator's clock; measures the setpoint loop's work between its sleeps."""

        _woke: float | None = None

        async def sleep(self, mission_s: float) -> None:
            task = asyncio.current_task()
            is_loop = task is not None and getattr(task.get_coro(), "__qualname__", "") == "SetpointStream.run"
            if is_loop and self._woke is not None:
                loop_s.append(time.perf_counter() - self._woke)
            await super().sleep(mission_s)
            if is_loop:
                self._woke = time.perf_counter()
                wakes.append(self._woke)

    command = [sys.executable, str(Path(__file__).resolve()), "vehicle-child"]
    # Free-running (not gcs run's default lockstep): real time means the simulators keep the wall clock's
    # pace whatever the ground station does, and the latency is then send -> applied, not a pipeline delay.
    options = orch.RunOptions(
        out_dir=out_dir,
        speedup=1.0,
        base_port=0,
        vehicle_sim=command,
        figures=False,
        vehicles_per_process=per_process,
        lockstep=False,
    )
    os.environ[_OUT_ENV] = str(out_dir)
    if profile:
        os.environ[_PROFILE_ENV] = "1"
    profiler = None
    vehicle_cls.send_setpoint_local_ned = send_setpoint_local_ned
    gcs.recording.report.build_report = build_report
    saved_rates = gcs.flight.phases.TELEMETRY_RATES_HZ  # where the pre-flight phase reads it
    gcs.flight.phases.TELEMETRY_RATES_HZ = telemetry_rates(telemetry_hz)
    saved_clock = orch.SimulationClock
    orch.SimulationClock = TimedClock
    wall0 = time.monotonic()
    cpu0 = time.process_time()
    try:
        if profile:
            import cProfile

            profiler = cProfile.Profile()
            profiler.enable()

        async def bounded():
            try:
                return await asyncio.wait_for(orch.run_simulated_mission(mission, options), max_wall_s)
            except TimeoutError:
                return None  # cancelled: vehicles stopped, log closed

        with quiet_garbage_collector():  # as gcs run
            outcome = orch.run_blocking(bounded)
    finally:
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(str(out_dir / "gcs.prof"))
        vehicle_cls.send_setpoint_local_ned = original_send
        gcs.recording.report.build_report = original_report
        gcs.flight.phases.TELEMETRY_RATES_HZ = saved_rates
        orch.SimulationClock = saved_clock
        os.environ.pop(_PROFILE_ENV, None)
    wall_s = time.monotonic() - wall0
    gcs_cpu_s = time.process_time() - cpu0

    children = [json.loads(p.read_text()) for p in sorted(out_dir.glob("child-*.json"))]
    latencies_ms = []
    applied_n = 0
    v_sent = v_recv = 0
    for child in children:
        for sysid, v in child["vehicles"].items():
            v_sent += v["sent"]
            v_recv += v["received"]
            seen: dict[int, int] = {}
            for boot_ms, t_ns in v["applied"]:
                # A lagging simulator holds the ground station's clock, so several setpoints may
                # carry one time_boot_ms: the k-th applied of them is the k-th sent (loopback UDP
                # keeps the order).
                k = seen[boot_ms] = seen.get(boot_ms, -1) + 1
                sends = sent.get((int(sysid), boot_ms), [])
                if k < len(sends):
                    latencies_ms.append((t_ns - sends[k]) * 1e-6)
                    applied_n += 1
    counters = read_counters(out_dir / "flight.mcap")
    gcs_rx, gcs_tx = int(counters["link_rx"]), int(counters["link_tx"])
    rtf = [c["sim_s"] / c["wall_s"] for c in children if c["wall_s"] > 0]
    loop_ms = np.array(loop_s) * 1e3
    return {
        "n": n,
        "processes": len(children),
        "flight_wall_s": round(wall_s, 1),
        "sim_s_min": round(min((c["sim_s"] for c in children), default=0.0), 1),
        "real_time_factor": round(min(rtf), 4) if rtf else None,
        "clock_rebases": sum(c["rebases"] for c in children),
        "report_cpu_s": round(report_spent["cpu_s"], 2),
        # CPU seconds per wall second over the whole run (1.0 = one core busy): the ground station
        # (this process, report building included; and the flight without the report) and the
        # busiest vehicle process.
        "cpu_load": {
            "gcs": round(gcs_cpu_s / wall_s, 3),
            "gcs_flight": round((gcs_cpu_s - report_spent["cpu_s"]) / max(wall_s - report_spent["wall_s"], 1e-9), 3),
            "vehicle_process_max": round(
                max((c["cpu_s"] / c["wall_s"] for c in children if c["wall_s"] > 0), default=0.0), 3
            ),
        },
        "setpoint_latency_ms": {
            "p50": _pct(latencies_ms, 50),
            "p99": _pct(latencies_ms, 99),
            "max": _pct(latencies_ms, 100),
            "matched": round(applied_n / max(1, sum(map(len, sent.values()))), 4),
            "samples": applied_n,
        },
        "gcs_loop_ms": {
            "p50": _pct(loop_ms, 50),
            "p99": _pct(loop_ms, 99),
            "max": _pct(loop_ms, 100),
            "iterations": len(loop_s),
            "period_p50": _pct(np.diff(wakes) * 1e3, 50),
            "period_p99": _pct(np.diff(wakes) * 1e3, 99),
            "budget_ms": round(1e3 / mission.setpoints.rate_hz, 1),
        },
        "messages": {
            "vehicle_to_gcs": {"sent": v_sent, "received": gcs_rx, "dropped": v_sent - gcs_rx},
            "gcs_to_vehicle": {"sent": gcs_tx, "received": v_recv, "dropped": gcs_tx - v_recv},
        },
        "converged": outcome is not None and outcome.result.converged,
        "completed": outcome is not None and outcome.result.completed,
        "stopped_at_max_wall": outcome is None,
    }


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "vehicle-child":
        sys.exit(vehicle_child(sys.argv[2:]))
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1, 10, 50, 100, 250])
    ap.add_argument("--seconds", type=float, default=60.0, help="formation time-out (simulated s) of each flight")
    ap.add_argument(
        "--hold",
        type=float,
        default=35.0,
        help="hold the converged ring this long (simulated s; the default makes a flight of about 60 s)",
    )
    ap.add_argument(
        "--vehicles-per-process",
        type=int,
        default=250,
        help="vehicles per vehicle-sim process (default 250: one process, the batch-first core)",
    )
    ap.add_argument("--out", type=Path, default=None, help="keep logs here (default: a temporary directory)")
    ap.add_argument(
        "--telemetry-hz",
        type=float,
        default=50.0,
        help="rate of the fast SPEC §7 streams (the ground station asks for 25 Hz in flight)",
    )
    ap.add_argument(
        "--max-wall",
        type=float,
        default=300.0,
        help="stop a flight after this many wall seconds (an overloaded machine may never finish)",
    )
    ap.add_argument("--profile", action="store_true", help="cProfile the ground station and vehicle process 1")
    opts = ap.parse_args()
    results = []
    with contextlib.ExitStack() as stack:
        base = opts.out or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="scale-")))
        for n in opts.n:
            results.append(
                measure(
                    n,
                    opts.seconds,
                    opts.vehicles_per_process,
                    base / f"n{n}",
                    opts.profile,
                    opts.telemetry_hz,
                    opts.max_wall,
                    opts.hold,
                )
            )
            print(json.dumps(results[-1]), file=sys.stderr, flush=True)
    print(
        json.dumps(
            {
                "physics_hz": 500,
                "setpoint_hz": 50,
                "telemetry_requested_hz": dict(telemetry_rates(opts.telemetry_hz)),
                "speedup": 1.0,
                "lockstep": False,
                "cpu_count": os.cpu_count(),
                "vehicles_per_process": opts.vehicles_per_process,
                "command": " ".join(shlex.quote(a) for a in sys.argv),
                "results": results,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
