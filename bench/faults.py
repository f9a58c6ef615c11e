"""Link-fault matrix: the 3-quad thesis mission flown through fault-injecting relays.

For each cell (loss in 0/10/30/50 %, delay in 0/50/200 ms, both directions of every vehicle's
link; the 30 % and 50 % cells repeated with five relay seeds) this starts three ``vehicle-sim
run`` processes (px4 personality), one ``gcs relay`` in front of each, and ``gcs fly MISSION
--vehicle udpin:127.0.0.1:P_g ... --log`` (one link per vehicle), then prints one JSON document
with, per cell: the outcome (``converged``, ``converged with k of n`` when the ground station
declared vehicles lost and re-spaced the rest, or ``not converged``), how every vehicle ended
(landed and disarmed, landed by its own failsafe, lost while airborne, ...), the vehicles declared
lost, the ground station's notes, the formation figures and the minimum separation as the log's
report gives them (``gcs report``), the land requests sent, the wall time, and per direction the
relay's counts (messages in, lost, delivered).

Before the matrix (unless ``--no-blackout``), the timed 100 % loss of one vehicle
(``one_vehicle_blackout``): vehicle 2's relay blacks out both ways 8 s into the formation and
comes back once the other two hold; recorded are the time from the cut to the vehicle's
setpoint-loss failsafe (its own STATUSTEXT, in its own ``time_boot_ms``, read by a pymavlink
observer on its port) and to its hold mode in HEARTBEAT, to the ground station declaring it lost
and dropping it, for the other two to re-space and converge (HOLD with n - 1), and after the
link returns, to the rejoin and to all three converged again (mission seconds).

Delays are in the vehicles' simulated time (the relay gets the same ``--speedup``).
It is a benchmark, not a test: nothing is asserted, a cell may take minutes. Usage::

    python bench/faults.py [--quick] [--speedup 5] [--mission missions/thesis_3quad.toml] [--no-blackout]
        [--out bench/results/faults.json]
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.vehicle_sim.mavlink.procs import free_udp_port  # noqa: E402

GCS = [sys.executable, "-m", "gcs"]
LOSSES = (0.0, 0.1, 0.3, 0.5)
DELAYS_MS = (0.0, 50.0, 200.0)
REPEATED_LOSSES = (0.3, 0.5)
"""Cells at these losses are flown once per seed of ``SEEDS``; the others once."""
SEEDS = (0, 1, 2, 3, 4)
QUICK = ((0.0, 0.0), (0.1, 50.0), (0.3, 200.0))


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


def start_relay(
    gcs_port: int,
    loss: float,
    delay_ms: float,
    speedup: float,
    seed: int,
    jitter_ms: float = 0.0,
    to_url: str | None = None,
) -> tuple[subprocess.Popen, int]:
    """A ``gcs relay`` listening on a free port towards ``udpin:127.0.0.1:gcs_port`` (or ``to_url``);
    (process, its listen port)."""
    to_url = to_url or f"udpout:127.0.0.1:{gcs_port}"
    proc = subprocess.Popen(
        GCS
        + [
            "relay",
            "--listen",
            "udpin:127.0.0.1:0",
            "--to",
            to_url,
            "--loss",
            str(loss),
            "--delay-ms",
            str(delay_ms),
            "--jitter-ms",
            str(jitter_ms),
            "--seed",
            str(seed),
            "--speedup",
            str(speedup),
            "--stats-interval",
            "0",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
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


def fly_through_relays(
    mission_path: Path,
    loss: float,
    delay_ms: float,
    *,
    speedup: float = 5.0,
    estimator_delay_s: float = 2.0,
    seed: int = 0,
    timeout_s: float = 600.0,
    log_path: Path | None = None,
) -> dict:
    """Fly ``mission_path`` with every vehicle behind a relay; the outcome as a dict (see the module).
    The figures come from the flight's log (a temporary one unless ``log_path``)."""
    import tempfile

    from gcs.mission import load_mission

    mission = load_mission(mission_path)
    relays: list[subprocess.Popen] = []
    vehicles: list[subprocess.Popen] = []
    gcs_ports = []
    result: dict = {"loss": loss, "delay_ms": delay_ms, "seed": seed}
    scratch = None
    if log_path is None:
        scratch = tempfile.TemporaryDirectory(prefix="faults-")
        log_path = Path(scratch.name) / "flight.mcap"
    try:
        for i, (lat, lon, alt) in enumerate(mission.start_geodetic()):
            gcs_port = free_udp_port()
            relay, relay_port = start_relay(gcs_port, loss, delay_ms, speedup, seed + i)
            relays.append(relay)
            gcs_ports.append(gcs_port)
            vehicles.append(
                subprocess.Popen(
                    [
                        _vehicle_sim(),
                        "run",
                        "--sysid",
                        str(mission.vehicles[i].sysid),
                        "--profile",
                        "px4",
                        "--mavlink",
                        f"udpout:127.0.0.1:{relay_port}",
                        "--home",
                        f"{lat:.9f},{lon:.9f},{alt:.3f},90",
                        "--speedup",
                        str(speedup),
                        "--estimator-delay",
                        str(estimator_delay_s),
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
        argv = GCS + ["fly", str(mission_path), "--speedup", str(speedup), "-q"]
        for port in gcs_ports:
            argv += ["--vehicle", f"udpin:127.0.0.1:{port}"]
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
    result.update(log_figures(log_path))
    if scratch is not None:
        scratch.cleanup()
    result["lost_vehicles"] = sorted({int(s) for s in re.findall(r"vehicle (\d+) lost", proc.stderr)})
    result["relay"] = stats
    result["messages_lost"] = sum(s.get(d, {}).get("dropped", 0) for s in stats for d in s)
    result["messages_in"] = sum(s.get(d, {}).get("in", 0) for s in stats for d in s)
    return result


def log_figures(log_path: Path) -> dict:
    """What a cell's log says, as ``gcs report`` recomputes it: converged, the formation figures,
    the minimum separation, and how every vehicle ended (its ending and the land requests it was sent)."""
    from gcs.recording.report import formation_json, read_formation

    config, checks, outcome = read_formation(log_path)
    f = formation_json(config, checks, outcome)
    vehicles = (outcome or {}).get("vehicles", [])
    return {
        "completed": bool(outcome and outcome["completed"]),
        "converged": f["converged"],
        "outcome": f["convergence"] if f["converged"] else "not converged",
        "radius_error_m": f["radius_error_m"],
        "spacing_error_m": f["spacing_error_m"],
        "reference_radius_error_m": f["reference_radius_error_m"],
        "reference_spacing_error_m": f["reference_spacing_error_m"],
        "tracking_error_m": f["tracking_error_m"],
        "min_separation_m": f["min_separation_m"],
        "endings": {str(v["sysid"]): v["ending"] for v in vehicles},
    }


class TelemetryObserver:
    """A pymavlink peer on a vehicle's own ``udpin`` port: the vehicle's telemetry stamped with its clock.

    It says hello with a heartbeat of type ONBOARD_CONTROLLER (system id 250), so the vehicle streams to it
    but does not take it for a ground station. A thread reads; :meth:`sim_at_wall` maps a wall instant
    to the newest vehicle time (``time_boot_ms``) read by then."""

    def __init__(self, port: int, sysid: int) -> None:
        import threading

        from pymavlink import mavutil

        self.sysid = sysid
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250, source_component=191)
        self.messages: list[tuple[float, float | None, object]] = []
        self.sim_s: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def hello(self) -> None:
        self.conn.mav.heartbeat_send(18, 8, 0, 0, 0)

    def _read(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != self.sysid:
                continue
            boot_ms = getattr(msg, "time_boot_ms", None)
            with self._lock:
                if boot_ms is not None:
                    self.sim_s = boot_ms * 1e-3
                self.messages.append((time.monotonic(), self.sim_s, msg))

    def sim_at_wall(self, wall_s: float) -> float | None:
        with self._lock:
            stamps = [s for w, s, _ in self.messages if w <= wall_s and s is not None]
        return max(stamps) if stamps else None

    def first(self, name: str, after_sim_s: float, cond=lambda m: True) -> float | None:
        """Vehicle time of the first ``name`` message satisfying ``cond`` at or after ``after_sim_s``."""
        with self._lock:
            for _, s, m in self.messages:
                if s is not None and s >= after_sim_s and m.get_type() == name and cond(m):
                    return s
        return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.conn.close()


PX4_LOITER_MODE = (4 << 16) | (3 << 24)


def one_vehicle_blackout(
    mission_path: Path, *, speedup: float = 4.0, lost_sysid: int = 2, seed: int = 0, hold_time_s: float = 12.0
) -> dict:
    """100 % loss to one vehicle mid-formation, timed (see :func:`_blackout_scenario`)."""
    import asyncio
    from dataclasses import replace

    from gcs.mission import load_mission

    mission = load_mission(mission_path)
    mission = replace(mission, formation=replace(mission.formation, hold_time_s=hold_time_s))
    return asyncio.run(_blackout_scenario(mission, speedup, lost_sysid, seed))


async def _blackout_scenario(mission, speedup: float, lost_sysid: int, seed: int) -> dict:
    """Three px4 vehicle-sim processes, each behind a relay; the lost one's relay blacks out both ways
    8 s into the formation and comes back once the other two hold a converged n - 1 formation.

    The lost vehicle listens (``udpin``) on its own port, the relay forwards there and a
    :class:`TelemetryObserver` on the same port sees its failsafe in its own telemetry (STATUSTEXT,
    HEARTBEAT) and time (``time_boot_ms``). Ground-station times are mission (simulated) seconds."""
    import asyncio

    import numpy as np

    from gcs.clock import SimulationClock
    from gcs.flight import FlightRunner, FlightTimeouts, Phase
    from gcs.link import Link

    index = mission.sysids.index(lost_sysid)
    lost_port = free_udp_port()
    links, relays, procs = [], [], []
    observer: TelemetryObserver | None = None
    out: dict = {"lost_sysid": lost_sysid, "speedup": speedup, "com_of_loss_t_s": 1.0, "gcs_silence_timeout_s": None}
    events: list[tuple[float, str, str]] = []  # (mission s, phase, message)
    try:
        for i, ((lat, lon, alt), v) in enumerate(zip(mission.start_geodetic(), mission.vehicles)):
            if i == index:
                relay, relay_port = start_relay(0, 0.0, 0.0, speedup, seed + i, to_url=f"udpout:127.0.0.1:{lost_port}")
                link = Link(f"udpout:127.0.0.1:{relay_port}")
                vehicle_url = f"udpin:127.0.0.1:{lost_port}"
            else:
                link = Link("udpin:127.0.0.1:0")
                await link.open()
                relay, relay_port = start_relay(link.local_port, 0.0, 0.0, speedup, seed + i)
                vehicle_url = f"udpout:127.0.0.1:{relay_port}"
            relays.append(relay)
            links.append(link)
            procs.append(
                subprocess.Popen(
                    [
                        _vehicle_sim(),
                        "run",
                        "--sysid",
                        str(v.sysid),
                        "--profile",
                        "px4",
                        "--mavlink",
                        vehicle_url,
                        "--home",
                        f"{lat:.9f},{lon:.9f},{alt:.3f},90",
                        "--speedup",
                        str(speedup),
                        "--estimator-delay",
                        "2",
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
        await links[index].open()
        observer = TelemetryObserver(lost_port, lost_sysid)
        for _ in range(600):  # bounded: 60 s wall for the simulators to start
            observer.hello()
            if observer.sim_s is not None:
                break
            await asyncio.sleep(0.1)
        clock = SimulationClock(speedup)
        runner: FlightRunner | None = None

        def progress(p):
            if (
                p.message
            ):  # on the clock's own time base, as t[...] below (a Progress counts from the first vehicle heard)
                events.append((clock.now_s(), p.phase.value, p.message))

        runner = FlightRunner(
            mission,
            links,
            clock,
            progress=progress,
            timeouts=FlightTimeouts(connect_s=60, preflight_s=60, arm_s=60, land_s=60),
        )
        out["gcs_silence_timeout_s"] = runner.session_params.heartbeat_timeout_s
        member = runner.members[index]
        t: dict = {}

        async def blackout():
            for _ in range(30000):  # bounded: 10 min wall
                if runner.phase is Phase.FORMATION:
                    break
                await asyncio.sleep(0.02)
            await clock.sleep(8.0)  # mid-formation
            relays[index].send_signal(signal.SIGUSR1)  # blackout ON, both ways
            t["cut"], t["cut_wall"] = clock.now_s(), time.monotonic()
            await asyncio.wait_for(member.vehicle.session.lost.wait(), 60.0)
            t["gcs_lost"] = clock.now_s()
            for _ in range(500):  # bounded: 10 s wall
                if member.outcome.lost:
                    break
                await asyncio.sleep(0.02)
            t["dropped"] = clock.now_s()
            for _ in range(6000):  # bounded: 2 min wall; the other two hold a converged n - 1 formation
                if runner.phase is Phase.HOLD and runner.coordinator.n_active == mission.n_vehicles - 1:
                    break
                await asyncio.sleep(0.02)
            t["n_minus_1_converged"] = clock.now_s() if runner.phase is Phase.HOLD else None
            others = [m.vehicle.state().pos_enu_m for m in runner.members if m.sysid != lost_sysid]
            out["n_minus_1_spacing_m"] = round(float(np.linalg.norm(others[0][:2] - others[1][:2])), 3)
            t["restored"], t["restored_wall"] = clock.now_s(), time.monotonic()
            relays[index].send_signal(signal.SIGUSR1)  # blackout OFF
            left_hold = False  # the n - 1 hold ends when it rejoins (back to FORMATION); then all n converge
            for _ in range(6000):  # bounded: 2 min wall
                if member.outcome.rejoined and runner.phase is Phase.FORMATION:
                    left_hold = True
                if left_hold and runner.phase is Phase.HOLD and runner.coordinator.n_active == mission.n_vehicles:
                    t["n_converged_again"] = clock.now_s()
                    break
                if runner.phase in (Phase.LAND, Phase.DISARM, Phase.DONE):
                    break
                await asyncio.sleep(0.02)

        task = asyncio.create_task(blackout())
        result = await asyncio.wait_for(runner.run(), 600.0)
        await asyncio.wait_for(task, 10.0)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        stats = relay_stats(relays[index]) if relays else {}
        _stop(relays)
        for link in links:
            await link.close()
        if observer is not None:
            observer.close()

    def since(a: str, b: str) -> float | None:
        return None if t.get(a) is None or t.get(b) is None else round(t[b] - t[a], 2)

    # vehicle side, in the vehicle's own time: the cut is the newest vehicle time read when it was made
    cut_v = observer.sim_at_wall(t["cut_wall"])
    failsafe_v = observer.first("STATUSTEXT", cut_v - 0.5, lambda m: "Failsafe: setpoints lost" in m.text)
    hold_v = observer.first("HEARTBEAT", cut_v, lambda m: m.custom_mode == PX4_LOITER_MODE)
    restored_v = observer.sim_at_wall(t["restored_wall"])
    rejoin_s = next((s for s, _, msg in events if f"vehicle {lost_sysid} rejoined" in msg and s >= t["restored"]), None)
    out.update(
        {
            "vehicle_failsafe_after_cut_s": None if failsafe_v is None else round(failsafe_v - cut_v, 2),
            "vehicle_failsafe_text": "Failsafe: setpoints lost, hold activated" if failsafe_v is not None else None,
            "vehicle_hold_mode_seen_after_cut_s": None if hold_v is None else round(hold_v - cut_v, 2),
            "vehicle_time_cut_to_restore_s": None if restored_v is None else round(restored_v - cut_v, 2),
            "gcs_declared_lost_after_cut_s": since("cut", "gcs_lost"),
            "dropped_from_formation_after_cut_s": since("cut", "dropped"),
            "rest_respaced_and_converged_after_lost_s": since("gcs_lost", "n_minus_1_converged"),
            "rest_respaced_and_converged_after_cut_s": since("cut", "n_minus_1_converged"),
            "rejoined_after_restore_s": None if rejoin_s is None else round(rejoin_s - t["restored"], 2),
            "all_converged_again_after_restore_s": since("restored", "n_converged_again"),
            "outcome": result.convergence_text(),
            "completed": result.completed,
            "success": result.success,
            "endings": {str(sysid): o.ending.name.lower() for sysid, o in result.vehicles.items()},
            "times_lost": result.vehicles[lost_sysid].times_lost,
            "rejoined": result.vehicles[lost_sysid].rejoined,
            "min_separation_m": round(result.min_separation_m, 3),
            "relay": stats,
            "gcs_events": [
                f"{s:.2f} s {msg}"
                for s, _, msg in events
                if "lost" in msg or "rejoin" in msg or "setpoint control" in msg or msg.startswith("phase")
            ][-20:],
            "gcs_errors": list(result.errors),
        }
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="only the cells " + ", ".join(f"{loss * 100:.0f} %% loss / {d:.0f} ms" for loss, d in QUICK),
    )
    parser.add_argument("--cells", default=None, metavar="LOSS/DELAY_MS,...", help="explicit cells, e.g. 0.1/50,0.3/0")
    parser.add_argument("--speedup", type=float, default=5.0)
    parser.add_argument("--mission", type=Path, default=ROOT / "missions" / "thesis_3quad.toml")
    parser.add_argument("--timeout", type=float, default=600.0, help="per cell, wall s")
    parser.add_argument(
        "--no-blackout", action="store_true", help="skip the timed 100 %% loss of one vehicle (failsafe timings)"
    )
    parser.add_argument("--blackout-only", action="store_true", help="only the timed 100 %% loss of one vehicle")
    parser.add_argument(
        "--out", type=Path, default=None, help="also write the JSON document here (e.g. bench/results/faults.json)"
    )
    args = parser.parse_args()
    import os

    load_start = [round(x, 2) for x in os.getloadavg()]
    if args.cells:
        cells = [tuple(float(x) for x in c.split("/")) for c in args.cells.split(",")]
    else:
        cells = QUICK if args.quick else [(loss, d) for loss in LOSSES for d in DELAYS_MS]
    runs = [
        (loss, d, seed)
        for loss, d in cells
        for seed in (SEEDS if loss in REPEATED_LOSSES and not args.quick else SEEDS[:1])
    ]
    if args.blackout_only:
        cells = []
    out = []
    blackout = None
    if not args.no_blackout:
        try:
            blackout = one_vehicle_blackout(args.mission, speedup=min(args.speedup, 4.0))
        except Exception as exc:  # noqa: BLE001 - a benchmark reports what went wrong and goes on
            blackout = {"error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps(blackout), file=sys.stderr, flush=True)
    for k, (loss, delay_ms, seed) in enumerate(runs):
        print(
            f"cell {k + 1}/{len(runs)}: loss {loss:.0%}, delay {delay_ms:.0f} ms, relay seed {seed}",
            file=sys.stderr,
            flush=True,
        )
        try:
            cell = fly_through_relays(
                args.mission, loss, delay_ms, speedup=args.speedup, timeout_s=args.timeout, seed=100 * seed
            )
        except subprocess.TimeoutExpired:
            cell = {
                "loss": loss,
                "delay_ms": delay_ms,
                "seed": 100 * seed,
                "outcome": f"timeout after {args.timeout:.0f} s",
            }
        output = cell.pop("output", "")
        lines = output.splitlines()
        cell["gcs_notes"] = [
            ln.strip() for ln in lines if "lost" in ln or "error" in ln.lower() or "hold" in ln.lower()
        ][-10:]
        # the summary's follow-up lines: why a mission did not complete, who was lost at the end
        summary_at = next((i for i, ln in enumerate(lines) if ln.startswith("mission ")), len(lines))
        cell["gcs_errors"] = [ln.strip() for ln in lines[summary_at + 1 :] if ln.startswith("  ")][:10]
        out.append(cell)
        print(json.dumps(cell), file=sys.stderr, flush=True)  # progress: one line per cell
    document = json.dumps(
        {
            "mission": str(args.mission.name),
            "speedup": args.speedup,
            "load_average_1_5_15_start": load_start,
            "load_average_1_5_15_end": [round(x, 2) for x in os.getloadavg()],
            "cpus": os.cpu_count(),
            "summary": summarise(out),
            "one_vehicle_blackout": blackout,
            "cells": out,
        },
        indent=2,
    )
    print(document)
    if args.out is not None:
        args.out.write_text(document + "\n")


def summarise(cells: list[dict]) -> dict:
    """Over all cells: how many flew, how every vehicle ended, the smallest separation (pure)."""
    endings: dict[str, int] = {}
    for cell in cells:
        for ending in cell.get("endings", {}).values():
            endings[ending] = endings.get(ending, 0) + 1
    seps = [c["min_separation_m"] for c in cells if c.get("min_separation_m") is not None]
    return {
        "cells": len(cells),
        "converged": sum(1 for c in cells if c.get("converged")),
        "vehicle_endings": endings,
        "every_vehicle_landed_and_disarmed": all(
            c.get("endings") and all(e == "landed_disarmed" for e in c["endings"].values()) for c in cells
        ),
        "min_separation_m": min(seps) if seps else None,
    }


if __name__ == "__main__":
    main()
