"""``gcs run``: simulated vehicles as processes, a flight, a log and a report.

The orchestrator starts one ``vehicle-sim run ...`` process per mission
vehicle, exactly as a user would type it (it never imports the simulator),
flies the mission over loopback UDP with :class:`gcs.flight.FlightRunner`,
stops the processes and writes ``DIR/flight.mcap``, ``DIR/report.json`` and
the tracking report (:func:`gcs.recording.report.build_report`).

Ports: the ground station binds ``udpin:127.0.0.1:<port>`` per vehicle
first (``base_port + i``, PX4 SITL convention, or an OS-chosen free port
with ``base_port = 0``), then tells each vehicle to ``udpout`` there — no
race for ports.

Processes: each vehicle runs in its own process group with its output in
``DIR/vehicle<sysid>.log``. They are stopped (SIGTERM to the group, then
SIGKILL) in a ``finally`` on every exit path — normal end, failure, Ctrl-C,
SIGTERM (turned into cancellation) — and on Linux each child also receives
SIGTERM if the ground station dies outright (``PR_SET_PDEATHSIG``).

CPUs: in lockstep, when the machine has a CPU for the ground station and one for every simulator
process, each is pinned to its own (Linux ``sched_setaffinity``, :func:`plan_cpus`; ``gcs run
--no-pin-cpus`` leaves them to the scheduler). In lockstep the two sides hand the simulation back
and forth thousands of times per wall second, and pinned the ground station needs less CPU per
simulated window in most of ``bench/speedup.py``'s pairs (presumably its caches stay warm).
``bench/speedup.py`` flies every fast run both ways, pinned and with ``--no-pin-cpus``, to show
what pinning gives on the machine at hand.

Time: with ``speedup = S`` the vehicles run S simulated seconds per wall
second and so does the ground station's :class:`gcs.clock.ScaledClock`;
both pace on the same monotonic wall clock, so setpoint rates and timeouts
agree in simulated time.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import enum
import errno
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from clikit.errors import UserError
from gcs.clock import LOCKSTEP_RELEASE_WALL_S, LogTimeNs, SimulationClock
from gcs.flight import FlightResult, FlightRunner, FlightTimeouts, Progress
from gcs.link import Link
from gcs.mission import Autopilot, Controller, Mission, WindIntensity
from gcs.stopping import StopSwitch

log = logging.getLogger(__name__)

#: Wall seconds a vehicle process gets to exit after SIGTERM before SIGKILL.
STOP_GRACE_S = 3.0
#: Wall seconds the vehicle processes get to start and send their first HEARTBEAT.
CONNECT_WALL_S = 120.0


class FleetAutopilot(enum.Enum):
    """``gcs run --autopilot``: one personality for all, or alternating (even index PX4, odd ArduPilot)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    MIXED = "mixed"

    def for_index(self, index: int) -> Autopilot:
        if self is FleetAutopilot.MIXED:
            return Autopilot.PX4 if index % 2 == 0 else Autopilot.ARDUPILOT
        return Autopilot(self.value)


@dataclass(frozen=True)
class RunOptions:
    """``gcs run`` options; None means "as the mission says"."""

    out_dir: Path
    speedup: float | None = None
    controller: Controller | None = None
    wind: WindIntensity | None = None
    seed: int | None = None
    autopilot: FleetAutopilot | None = None
    base_port: int | None = None
    """First UDP port (vehicle i on base_port + i); 0: free ports chosen by the OS."""
    estimator_warmup_s: float | None = None
    """Simulated estimator warm-up passed to the vehicles (None: the mission's, else theirs)."""
    vehicle_sim: Sequence[str] | None = None
    """Command that starts a simulator (default: ``vehicle-sim`` next to this Python, or on PATH)."""
    figures: bool = True
    """Let the report draw its PNG figures."""
    signing_key_file: Path | None = None
    """MAVLink 2 signing key file shared by the vehicles (``--signing-key``) and the ground station."""
    vehicles_per_process: int | None = None
    """Up to this many vehicles per simulator process (``vehicle-sim run --count``), see :func:`process_groups`;
    None: :func:`default_vehicles_per_process`."""
    live_port: int | None = None
    """Serve the Foxglove channels live on ``ws://127.0.0.1:<live_port>`` (``--live``); None: no live view."""
    vehicle_params: tuple[str, ...] = ()
    """``NAME=VALUE`` parameters every simulator sets at boot (``gcs run --vehicle-param``, passed
    on as ``vehicle-sim run --param``; the simulator validates names and ranges)."""
    lockstep: bool = True
    """Run the simulators in lockstep with the ground station (``vehicle-sim run --lockstep``, the
    window one setpoint period; the clock then never leads the vehicles; see
    :func:`lockstep_window_ms`). False: free-running, the simulators paced by the wall clock alone."""
    lockstep_pipeline: int = 2
    """In lockstep, windows each setpoint is applied late by (``vehicle-sim run --lockstep-pipeline``,
    0 to 4; 2 is that command's own default too), passed to every simulator and written to
    report.json."""
    pin_cpus: bool = True
    """In lockstep, pin the ground station and each simulator process to a CPU of its own when there
    are enough (:func:`plan_cpus`); False: leave them to the scheduler."""


@dataclass(frozen=True)
class RunOutcome:
    """What ``gcs run`` did."""

    result: FlightResult
    report: dict
    report_path: Path
    log_path: Path
    vehicle_logs: tuple[Path, ...] = ()
    """The simulator processes' output files."""

    @property
    def success(self) -> bool:
        """Exit status 0: mission completed, formation converged, no vehicle lost at the end."""
        return self.result.success


def apply_overrides(mission: Mission, options: RunOptions) -> Mission:
    """The mission with the command line's simulation overrides applied."""
    sim = mission.simulation
    sim = replace(
        sim,
        speedup=sim.speedup if options.speedup is None else options.speedup,
        controller=sim.controller if options.controller is None else options.controller,
        wind=sim.wind if options.wind is None else options.wind,
        seed=sim.seed if options.seed is None else options.seed,
        estimator_warmup_s=sim.estimator_warmup_s if options.estimator_warmup_s is None else options.estimator_warmup_s,
    )
    vehicles = mission.vehicles
    if options.autopilot is not None:
        vehicles = tuple(replace(v, autopilot=options.autopilot.for_index(i)) for i, v in enumerate(vehicles))
    if options.controller is not None:
        vehicles = tuple(replace(v, controller=None) for v in vehicles)
    return replace(mission, simulation=sim, vehicles=vehicles)


def lockstep_window_ms(mission: Mission, options: RunOptions) -> float | None:
    """The simulators' lockstep window in ms (one setpoint period), or None for free-running ones.

    Lockstep is the default at every speed-up, as in PX4 SITL. Faster than real time, a
    free-running simulator flies on while a loaded ground station is late with its setpoints: at
    20x a 5 ms wall stall is 100 ms without setpoints, and the results drift from the real-time
    run's. In lockstep the vehicles wait instead, and every setpoint is applied at the
    same simulated instant at any speed-up, so a run at 20x repeats the run at 1x (RMS within
    0.7 %, ``bench/results/speedup.json``). Free-running at 1x, each setpoint lands wherever
    the wall clock puts it within the vehicle's control periods: that jitter alone makes the attitude
    errors 18 % and the yaw error 100 % larger than in the lockstep run (the same file), and no
    two runs alike.
    """
    return 1000.0 / mission.setpoints.rate_hz if options.lockstep else None


def vehicle_sim_command(options: RunOptions) -> list[str]:
    """The simulator's command (as a user would type it)."""
    if options.vehicle_sim:
        return list(options.vehicle_sim)
    beside = Path(sys.executable).with_name("vehicle-sim")
    if beside.exists():
        return [str(beside)]
    found = shutil.which("vehicle-sim")
    if found is None:
        raise UserError("vehicle-sim not found next to this Python or on PATH (is the project installed?)")
    return [found]


def vehicle_args(
    mission: Mission,
    index: int,
    gcs_port: int,
    log_path: Path | None = None,
    signing_key_file: Path | None = None,
    lockstep_window_ms: float | None = None,
    lockstep_pipeline: int | None = None,
) -> list[str]:
    """``vehicle-sim run`` arguments for mission vehicle ``index`` talking to ``127.0.0.1:gcs_port``.

    Home: the vehicle's start position (mission origin + start ENU, WGS-84),
    heading the mission yaw (compass degrees). Seed: the mission seed plus
    the index, so each vehicle's turbulence differs but the run is repeatable.
    """
    vehicle = mission.vehicles[index]
    sim = mission.simulation
    lat, lon, alt = mission.start_geodetic()[index]
    heading_deg = (90.0 - mission.setpoints.yaw_deg) % 360.0
    args = [
        "run",
        "--sysid",
        str(vehicle.sysid),
        "--mavlink",
        f"udpout:127.0.0.1:{gcs_port}",
        # One argument with '=': a value that starts with '-' (the southern or western hemisphere)
        # is then never read as an option, whatever simulator the command starts.
        f"--home={lat:.9f},{lon:.9f},{alt:.3f},{heading_deg:.3f}",
        "--profile",
        mission.simulated_autopilot(index).value,
        "--airframe",
        mission.airframe_for(index),
        "--controller",
        mission.controller_for(index).value,
        "--wind",
        sim.wind.value,
        "--seed",
        str(sim.seed + index),
        "--speedup",
        f"{sim.speedup:g}",
        "--estimator",
        sim.estimator.value,
    ]
    if sim.wind_mean_mps > 0.0:
        args += ["--wind-mean", f"{sim.wind_mean_mps:g},{sim.wind_from_deg:g}"]
    if sim.estimator_warmup_s is not None:
        args += ["--estimator-delay", f"{sim.estimator_warmup_s:g}"]
    if log_path is not None:
        args += ["--log", str(log_path)]
    if signing_key_file is not None:
        args += ["--signing-key", str(signing_key_file)]
    if lockstep_window_ms is not None:
        args += ["--lockstep", "--lockstep-window-ms", f"{lockstep_window_ms:g}"]
        args += ["--lockstep-timeout", f"{LOCKSTEP_RELEASE_WALL_S:g}"]
        if lockstep_pipeline is not None:
            args += ["--lockstep-pipeline", str(int(lockstep_pipeline))]
    return args


def param_args(mission: Mission, overrides: Sequence[str] = ()) -> list[str]:
    """``vehicle-sim run --param`` arguments: the mission's ``[simulation.params]`` in file order,
    each replaced by a ``NAME=VALUE`` of ``overrides`` (``gcs run --vehicle-param``) with its name;
    the other overrides after them, in their order. One ``--param`` per name (pure)."""
    values = {name: repr(value) for name, value in mission.simulation.params}
    for item in overrides:
        name, _, value = item.partition("=")
        values[name.strip()] = value.strip()
    return [arg for name, value in values.items() for arg in ("--param", f"{name}={value}")]


#: CPU seconds a simulator process of one vehicle takes per simulated second (``bench/vehicle.py``,
#: speed-up 1, telemetry on: about 0.04). Five vehicles in one batch take about 0.05 together
#: (``bench/speedup.py``: under 1 ms per 20 ms simulated).
CPU_S_PER_VEHICLE_PROCESS_S = 0.039


def default_vehicles_per_process(mission: Mission, cpus: int) -> int:
    """Vehicles per simulator process when ``gcs run`` is not told (pure; ``cpus``: the CPUs it may use).

    One (each vehicle its own process, as PX4 and ArduPilot SITL run) while the separate processes
    would take at most half of the CPUs at the mission's speed-up (after overrides); else every
    vehicle that can share a process (:func:`process_groups`). Five processes at 20x ask for
    about four CPUs, and on a 2-CPU machine each then runs at about 10x. They fall behind,
    each at its own pace, in the phases before the setpoint stream, where nothing holds them
    together, and the ground station, whose clock follows the vehicles, declares them lost again
    and again: the pre-flight checks take minutes of simulated time.
    """
    return 1 if _separate_processes_cpus(mission) <= 0.5 * max(1, cpus) else max(1, mission.n_vehicles)


def _separate_processes_cpus(mission: Mission) -> float:
    """CPUs a process per vehicle takes at the mission's speed-up (:data:`CPU_S_PER_VEHICLE_PROCESS_S`)."""
    return mission.n_vehicles * mission.simulation.speedup * CPU_S_PER_VEHICLE_PROCESS_S


def overload_notice(mission: Mission, per_process: int, cpus: int) -> str | None:
    """What to tell a user who asked for a process per vehicle that the CPUs cannot carry (pure), or None.

    The simulators then fall behind, each at its own pace, before the setpoint stream holds them
    together (see :func:`default_vehicles_per_process`).
    """
    need = _separate_processes_cpus(mission)
    if per_process != 1 or mission.n_vehicles < 2 or need <= cpus:
        return None
    return (
        f"{mission.n_vehicles} simulator processes at speed-up {mission.simulation.speedup:g} take about "
        f"{need:.1f} CPUs ({CPU_S_PER_VEHICLE_PROCESS_S:g} CPU-s per vehicle and simulated second each) and "
        f"this machine gives {cpus}: they will fall behind, each at its own pace; without "
        "--vehicles-per-process 1 they would share one process"
    )


def process_groups(mission: Mission, per_process: int) -> list[list[int]]:
    """Vehicle indices per simulator process: runs of at most ``per_process`` mission vehicles.

    ``vehicle-sim run --count`` simulates consecutive system ids with one
    personality, airframe and controller, so a group also ends where a
    vehicle differs from the previous one in any of those.
    """
    if per_process < 1:
        raise UserError(f"--vehicles-per-process {per_process}: must be at least 1")

    def key(i: int):
        return (mission.simulated_autopilot(i), mission.airframe_for(i), mission.controller_for(i))

    groups: list[list[int]] = []
    for i, vehicle in enumerate(mission.vehicles):
        g = groups[-1] if groups else None
        if (
            g is not None
            and len(g) < per_process
            and key(g[-1]) == key(i)
            and mission.vehicles[g[-1]].sysid + 1 == vehicle.sysid
        ):
            g.append(i)
        else:
            groups.append([i])
    return groups


@dataclass(frozen=True)
class CpuPlan:
    """The CPU of the ground station and of each simulator process (:func:`plan_cpus`)."""

    ground_station: int
    vehicle_processes: tuple[int, ...]


def plan_cpus(available: Collection[int], n_processes: int) -> CpuPlan | None:
    """A CPU of its own for the ground station and for each of ``n_processes`` simulator processes.

    None when ``available`` (the CPUs this process may run on) has fewer than ``n_processes + 1``:
    pinning several busy processes to one CPU while another CPU idles would be slower than letting
    the scheduler place them. The ground station takes the lowest-numbered CPU.
    """
    cpus = sorted(available)
    if n_processes < 1 or len(cpus) < n_processes + 1:
        return None
    return CpuPlan(ground_station=cpus[0], vehicle_processes=tuple(cpus[1 : n_processes + 1]))


def _usable_cpus() -> set[int]:
    """The CPUs this process may run on (all of them where affinity is unknown)."""
    if hasattr(os, "sched_getaffinity"):
        return os.sched_getaffinity(0)
    return set(range(os.cpu_count() or 1))


def _cpu_plan(options: RunOptions, n_processes: int) -> CpuPlan | None:
    """Lockstep runs only: free-running, a busy ground station gains from the scheduler's spreading
    its bursts (and the recorder's writer thread) over the CPUs a simulator leaves idle."""
    if not options.pin_cpus or not options.lockstep or not hasattr(os, "sched_setaffinity"):
        return None
    return plan_cpus(_usable_cpus(), n_processes)


@contextlib.contextmanager
def _pinned(cpu: int | None):
    """This thread (and the threads it starts meanwhile) on ``cpu``; the old affinity restored after."""
    if cpu is None:
        yield
        return
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def group_args(
    mission: Mission,
    indices: Sequence[int],
    gcs_ports: Sequence[int],
    signing_key_file: Path | None = None,
    lockstep_window_ms: float | None = None,
    lockstep_pipeline: int | None = None,
) -> list[str]:
    """``vehicle-sim run`` arguments for the mission vehicles ``indices`` (one :func:`process_groups` group).

    One vehicle: :func:`vehicle_args`. Several: ``--count`` with one
    ``--mavlink`` per vehicle (``gcs_ports[k]`` for ``indices[k]``) and the
    start positions as ``--start-enu-list`` (the first vehicle's home is the
    ``--home``; the others' follow from their offsets). Their turbulence comes
    from one generator seeded with the first vehicle's seed.
    """
    args = vehicle_args(
        mission,
        indices[0],
        gcs_ports[0],
        signing_key_file=signing_key_file,
        lockstep_window_ms=lockstep_window_ms,
        lockstep_pipeline=lockstep_pipeline,
    )
    if len(indices) == 1:
        return args
    start = mission.start_pos_enu_m()[list(indices)]
    offsets = start - start[0]
    args += [arg for port in gcs_ports[1:] for arg in ("--mavlink", f"udpout:127.0.0.1:{port}")]
    args += [
        "--count",
        str(len(indices)),
        "--start-enu-list=" + ";".join(",".join(f"{c:.6f}" for c in row) for row in offsets),
    ]
    return args


def _set_parent_death_signal() -> None:
    """Child-side (preexec): get SIGTERM if the ground station dies (Linux)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _child_setup(cpu: int | None) -> Callable[[], None] | None:
    """The child-side (preexec) set-up on Linux: the death signal, and the CPU before any thread starts."""
    if not sys.platform.startswith("linux"):
        return None
    if cpu is None:
        return _set_parent_death_signal

    def setup() -> None:
        _set_parent_death_signal()
        with contextlib.suppress(OSError):  # a CPU gone offline: run unpinned (report.json shows it)
            os.sched_setaffinity(0, {cpu})

    return setup


class SimulatedFleet:
    """Vehicle processes, one process group each. Use as a context manager.

    ``cpus``: one CPU per process to pin it to (set in the child before it runs the simulator, so
    every thread it starts inherits it), or None.
    """

    def __init__(
        self, commands: Sequence[Sequence[str]], log_paths: Sequence[Path], cpus: Sequence[int] | None = None
    ) -> None:
        self.commands = [list(c) for c in commands]
        self.log_paths = list(log_paths)
        if cpus is not None and len(cpus) != len(self.commands):
            raise ValueError(f"{len(cpus)} CPUs for {len(self.commands)} vehicle processes")
        self.cpus = None if cpus is None else list(cpus)
        self.processes: list[subprocess.Popen] = []

    def start(self) -> None:
        for k, (command, log_path) in enumerate(zip(self.commands, self.log_paths)):
            with open(log_path, "wb") as out:
                log.info("starting %s", " ".join(command))
                self.processes.append(
                    subprocess.Popen(
                        command,
                        stdin=subprocess.DEVNULL,
                        stdout=out,
                        stderr=subprocess.STDOUT,
                        start_new_session=True,
                        preexec_fn=_child_setup(None if self.cpus is None else self.cpus[k]),
                    )
                )

    def affinities(self) -> list[list[int] | None]:
        """The CPUs each process may run on, as the OS reports them (None: gone, or not Linux)."""
        out: list[list[int] | None] = []
        for p in self.processes:
            try:
                out.append(sorted(os.sched_getaffinity(p.pid)))
            except (AttributeError, OSError):
                out.append(None)
        return out

    def exited(self) -> list[tuple[int, int]]:
        """(index, return code) of processes that have already exited."""
        return [(i, rc) for i, p in enumerate(self.processes) if (rc := p.poll()) is not None]

    def stop(self) -> None:
        """Stop every process: SIGTERM to its group, then SIGKILL after ``STOP_GRACE_S``. Idempotent."""
        for p in self.processes:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for p in self.processes:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.0, deadline - time.monotonic()))
        for p in self.processes:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGKILL)  # anything the vehicle itself started

    def __enter__(self) -> SimulatedFleet:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


async def _watch_fleet(fleet: SimulatedFleet, labels: Sequence[str], on_exit: Callable[[str], None]) -> None:
    """Report vehicle processes that exit early (their log says why); return once all have exited."""
    reported: set[int] = set()
    while len(reported) < len(fleet.processes):
        for i, rc in fleet.exited():
            if i not in reported:
                reported.add(i)
                on_exit(f"{labels[i]}: vehicle-sim exited with status {rc} (see {fleet.log_paths[i]})")
        await asyncio.sleep(0.5)


async def _record_wall_clock(recorder, period_wall_s: float = 1.0) -> None:
    """Record the wall-clock instant of the log's time line every ``period_wall_s`` (until cancelled)."""
    while True:
        recorder.record_wall_clock(time.time_ns())
        await asyncio.sleep(period_wall_s)


def simulator_stats(paths: Sequence[Path]) -> list[dict | None]:
    """Each simulator process's ``vehicle-sim run --stats-json`` document, in process order (None for a
    process that wrote none: killed, or it never started)."""
    out: list[dict | None] = []
    for path in paths:
        try:
            out.append(json.loads(path.read_text("utf-8")))
        except (OSError, ValueError):
            out.append(None)
    return out


def _last_line(path: Path) -> str:
    with contextlib.suppress(OSError):
        lines = path.read_text("utf-8", errors="replace").strip().splitlines()
        if lines:
            return lines[-1]
    return "(no output)"


def build_report_json(mission: Mission, result: FlightResult, wall_time_s: float) -> dict:
    """report.json content (the flight part). The report built from the log
    (:func:`gcs.recording.report.build_report`) merges in the tracking errors and ``formation``
    recomputed from the log's records, which equals this one (:func:`formation_differences`)."""
    return {
        "mission": mission.name,
        "mission_file": mission.source,
        "controller": mission.simulation.controller.value,
        "wind": mission.simulation.wind.value,
        "seed": mission.simulation.seed,
        "speedup": mission.simulation.speedup,
        "sim_time_s": result.mission_time_s,
        "wall_time_s": wall_time_s,
        "completed": result.completed,
        "errors": list(result.errors),
        "vehicles": {
            str(sysid): {
                "autopilot": o.autopilot or mission.simulated_autopilot(mission.sysids.index(sysid)).value,
                "final_position_enu_m": o.final_position_enu_m,
                "engaged": o.engaged,
                "lost": o.lost,
                "landed": o.landed,
                "disarmed": o.disarmed,
                "times_lost": o.times_lost,
                "rejoined": o.rejoined,
                "landed_in_failsafe": o.landed_in_failsafe,
                "ending": o.ending.name.lower(),
                "land_requests": o.land_requests,
                "error": o.error,
            }
            for sysid, o in result.vehicles.items()
        },
        "formation": result.formation_section(),
    }


def formation_differences(flight: dict, logged: dict) -> list[str]:
    """Where a report's ``formation`` rebuilt from the log differs from the flight's own (pure):
    ``key: flight value != log value`` (empty: the same)."""
    return [
        f"{key}: {flight.get(key)!r} != {logged.get(key)!r}"
        for key in sorted(set(flight) | set(logged))
        if key != "checks" and flight.get(key) != logged.get(key)
    ]


def _first_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (the one a mkdir would create beneath)."""
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def check_output_dir(out_dir: Path, option: str = "--out") -> None:
    """Create ``out_dir`` if needed and prove a file can be written in it; else a one-line UserError.

    A real create-and-delete probe, not permission bits (which do not stop root)."""
    import tempfile

    base = _first_existing(out_dir)
    if not base.is_dir():
        raise UserError(f"{option} {out_dir}: cannot create the output directory: {base} is not a directory")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out_dir, prefix=".gcs-write-check-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UserError(f"{option} {out_dir}: cannot create or write in the output directory: {_reason(exc)}") from None


def check_output_file(path: Path, option: str = "--log") -> None:
    """Prove ``path`` can be created (its directory made if needed) without touching an existing file;
    else a one-line UserError naming the option and the path."""
    if path.is_dir():
        raise UserError(f"{option} {path}: is a directory, give a file path")
    base = _first_existing(path.parent)
    if not base.is_dir():
        raise UserError(f"{option} {path}: cannot create the file: {base} is not a directory")
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "ab"):  # appending truncates nothing; a new empty file is removed again
            pass
        if not existed:
            path.unlink()
    except OSError as exc:
        raise UserError(f"{option} {path}: cannot write the file: {_reason(exc)}") from None


async def run_simulated_mission(
    mission: Mission,
    options: RunOptions,
    *,
    progress: Callable[[Progress], None] | None = None,
    notice: Callable[[str], None] | None = None,
    timeouts: FlightTimeouts = FlightTimeouts(),
    stop: StopSwitch | None = None,
) -> RunOutcome:
    """Start the vehicles, fly, stop them, write the log and the report. See the module docstring.
    ``stop``: told which flight is flying, so Ctrl-C can land it first (:mod:`gcs.stopping`)."""
    mission = apply_overrides(mission, options)
    per_process = options.vehicles_per_process
    cpus = len(_usable_cpus())
    if per_process is None:
        per_process = default_vehicles_per_process(mission, cpus)
    elif notice is not None and (text := overload_notice(mission, per_process, cpus)) is not None:
        notice(text)
    groups = process_groups(mission, per_process)
    plan = _cpu_plan(options, len(groups))
    # Pinned before the recorder starts its writer thread, which inherits this thread's CPU.
    with _pinned(None if plan is None else plan.ground_station):
        return await _run_simulated(
            mission,
            options,
            groups,
            plan,
            progress=progress,
            notice=notice or (lambda text: None),
            timeouts=timeouts,
            stop=stop,
        )


async def _run_simulated(
    mission: Mission,
    options: RunOptions,
    groups: list[list[int]],
    plan: CpuPlan | None,
    *,
    progress: Callable[[Progress], None] | None,
    notice: Callable[[str], None],
    timeouts: FlightTimeouts,
    stop: StopSwitch | None = None,
) -> RunOutcome:
    from gcs.recording.recorder import FlightRecorder, LinkCounts
    from gcs.recording.report import build_report

    out_dir = Path(options.out_dir)
    check_output_dir(out_dir)  # before anything starts
    log_path = out_dir / "flight.mcap"
    base_port = mission.mavlink.base_port if options.base_port is None else options.base_port
    simulator = vehicle_sim_command(options)
    signing_key = None
    if options.signing_key_file is not None:
        from mavwire.keys import load_key_file

        signing_key = load_key_file(options.signing_key_file)
    started_wall_s = time.monotonic()
    live = None
    if options.live_port is not None:
        from gcs.recording.live import LiveView

        live = LiveView(port=options.live_port)
        notice(f"live view: ws://127.0.0.1:{live.port} (Foxglove: Open connection, Foxglove WebSocket)")
    window_ms = lockstep_window_ms(mission, options)
    # In lockstep the vehicles wait for setpoints: the clock must not run ahead of them (lead 0),
    # or setpoints computed on stale positions would arrive in bursts.
    clock = SimulationClock(mission.simulation.speedup, lead_s=0.0 if window_ms is not None else 0.1)
    log_time_ns = LogTimeNs(clock)  # the log's time line is the simulated one, at any speed-up
    recorder = FlightRecorder(
        log_path,
        live=live,
        time_ns=log_time_ns,
        metadata={
            "mission": mission.name,
            "mission_file": mission.source,
            "controller": mission.simulation.controller.value,
            "wind": mission.simulation.wind.value,
            "seed": str(mission.simulation.seed),
            "speedup": f"{mission.simulation.speedup:g}",
        },
    )
    links: list[Link] = []
    log_paths: list[Path] = []  # the simulators' output files
    stats_dir = tempfile.TemporaryDirectory(prefix="gcs-run-stats-")  # their --stats-json files
    stats_paths: list[Path] = []
    cpu_affinity: dict | None = None  # as the OS reports it once the simulators started; None: not pinned
    result: FlightResult | None = None
    runner: FlightRunner | None = None
    interrupted: asyncio.CancelledError | None = None
    try:
        taken: list[int] = []
        for i in range(mission.n_vehicles):
            port = 0 if base_port == 0 else base_port + i
            link = await _open_vehicle_link(port, mission, i, recorder, signing_key, log_time_ns)
            if link is None:  # taken (another ground station?): this run's vehicles get a free port
                taken.append(port)
                link = await _open_vehicle_link(0, mission, i, recorder, signing_key, log_time_ns)
            links.append(link)
        if taken:
            notice(
                f"udp port(s) {', '.join(map(str, taken))} on 127.0.0.1 are in use by another program "
                "(a second ground station?): this run's vehicles use free ports instead "
                f"({', '.join(str(links[i].local_port) for i in range(len(links)))})"
            )
        stats_paths = [Path(stats_dir.name) / f"process{k}.json" for k in range(len(groups))]
        commands = [
            simulator
            + group_args(
                mission,
                g,
                [links[i].local_port for i in g],
                signing_key_file=options.signing_key_file,
                lockstep_window_ms=window_ms,
                lockstep_pipeline=options.lockstep_pipeline,
            )
            + param_args(mission, options.vehicle_params)
            + ["--stats-json", str(stats_path)]
            for g, stats_path in zip(groups, stats_paths)
        ]
        log_paths = [
            out_dir
            / (
                f"vehicle{mission.vehicles[g[0]].sysid}.log"
                if len(g) == 1
                else f"vehicles{mission.vehicles[g[0]].sysid}-{mission.vehicles[g[-1]].sysid}.log"
            )
            for g in groups
        ]
        # Until the vehicles speak the clock runs at the nominal speed-up; give slow starts
        # (first run compiles the simulator's kernels) at least CONNECT_WALL_S of wall time.
        timeouts = replace(timeouts, connect_s=max(timeouts.connect_s, CONNECT_WALL_S * mission.simulation.speedup))
        with SimulatedFleet(commands, log_paths, cpus=None if plan is None else plan.vehicle_processes) as fleet:
            if plan is not None:
                cpu_affinity = {
                    "ground_station": sorted(os.sched_getaffinity(0)),
                    "vehicle_processes": fleet.affinities(),
                }
            runner = FlightRunner(
                mission, links, clock, recorder=recorder, progress=progress, timeouts=timeouts, time_ns=log_time_ns
            )
            if stop is not None:
                stop.runner = runner
            flight = asyncio.create_task(runner.run())
            labels = [
                f"vehicle {mission.vehicles[g[0]].sysid}"
                if len(g) == 1
                else f"vehicles {mission.vehicles[g[0]].sysid}-{mission.vehicles[g[-1]].sysid}"
                for g in groups
            ]
            watcher = asyncio.create_task(_watch_fleet(fleet, labels, notice))
            wall_clock = asyncio.create_task(_record_wall_clock(recorder))
            try:
                await asyncio.wait({flight, watcher}, return_when=asyncio.FIRST_COMPLETED)
                if not flight.done():  # every simulator died: nothing left to fly
                    flight.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await flight
                    raise UserError(
                        f"every vehicle-sim process exited; {fleet.log_paths[0]}: {_last_line(fleet.log_paths[0])}"
                    )
                result = flight.result()
            finally:
                for task in (flight, watcher, wall_clock):
                    task.cancel()
                for task in (flight, watcher, wall_clock):
                    with contextlib.suppress(asyncio.CancelledError):
                        await task
    except asyncio.CancelledError as exc:  # Ctrl-C / SIGTERM: still leave a report, marked not completed
        interrupted = exc
        result = runner.result if runner is not None else FlightResult(vehicles={})
        result.errors.append("interrupted: the ground station was stopped before the mission ended")
    except BaseException:  # the run fails: no report reads the simulators' statistics
        stats_dir.cleanup()
        raise
    finally:
        for link in links:
            await link.close()
        recorder.close(
            LinkCounts(
                rx=sum(sum(link.rx_count.values()) for link in links),
                tx=sum(sum(link.tx_count.values()) for link in links),
            )
        )
        if live is not None:
            live.close()
    first_heard = result.first_heard_wall_s
    wall_time_s = result.wall_time_s if result.wall_time_s is not None else time.monotonic() - started_wall_s
    report = build_report_json(mission, result, wall_time_s)
    # Starting the simulators (and the first run's compiling) until the first vehicle was heard.
    report["startup_wall_s"] = None if first_heard is None else first_heard - started_wall_s
    report["lockstep"] = lockstep_window_ms(mission, options) is not None
    report["lockstep_pipeline"] = options.lockstep_pipeline if report["lockstep"] else None
    report["cpu_affinity"] = cpu_affinity
    report["simulators"] = simulator_stats(stats_paths)
    stats_dir.cleanup()
    run_ons = sum((s.get("lockstep") or {}).get("run_ons", 0) for s in report["simulators"] if s is not None)
    report["lockstep_run_ons"] = run_ons if report["lockstep"] else None
    if report["lockstep"] and run_ons:
        notice(
            f"lockstep: the simulators flew on without the ground station's setpoints {run_ons} time(s) (it was "
            f"silent for {LOCKSTEP_RELEASE_WALL_S:g} s of wall time or more): this flight is not the repeatable one"
        )
    report["interrupted"] = interrupted is not None or result.stopped_by_user
    report_path = out_dir / "report.json"
    report_path.write_text(json.dumps(report, indent=2) + "\n", "utf-8")
    try:
        build_report(log_path, out_dir, figures=options.figures)
    except UserError as exc:
        notice(f"report: {exc}")
    else:
        logged = json.loads(report_path.read_text("utf-8")).get("formation", {})
        if differences := formation_differences(report["formation"], logged):
            notice(f"report: the log's formation figures differ from the flight's: {'; '.join(differences)}")
    if interrupted is not None:
        raise interrupted
    report = json.loads(report_path.read_text("utf-8"))
    return RunOutcome(result, report, report_path, log_path, tuple(log_paths))


async def _open_vehicle_link(
    port: int, mission: Mission, index: int, recorder, signing_key: bytes | None, time_ns: Callable[[], int]
) -> Link | None:
    """The ground station's ``udpin`` link for mission vehicle ``index`` on 127.0.0.1:``port`` (0: a
    free port); None if ``port`` is taken; a one-line UserError for any other failure."""
    link = Link(
        f"udpin:127.0.0.1:{port}",
        own_sysid=mission.mavlink.gcs_sysid,
        own_compid=mission.mavlink.gcs_compid,
        recorder=recorder,
        signing_key=signing_key,
        time_ns=time_ns,
    )
    try:
        await link.open()
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE and port != 0:
            return None
        raise UserError(
            f"cannot listen on udp 127.0.0.1:{port} for vehicle {mission.vehicles[index].sysid}: {exc.strerror or exc}"
        ) from None
    return link


def run_blocking(coro_factory: Callable[[], object], stop: StopSwitch | None = None):
    """Run a coroutine with Ctrl-C (SIGINT) and SIGTERM handled by ``stop`` (see
    :mod:`gcs.stopping`): landing first, or cancelling the coroutine (so every ``finally`` runs),
    which then raises ``asyncio.CancelledError``. Without ``stop`` either signal cancels."""

    async def main():
        task = asyncio.current_task()
        loop = asyncio.get_running_loop()

        def on_signal(signum: int) -> None:
            if stop is None or not stop.on_signal(signum):
                task.cancel()

        installed = []
        for signum in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(signum, on_signal, signum)
                installed.append(signum)
        try:
            return await coro_factory()
        finally:
            for signum in installed:
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(signum)

    return asyncio.run(main())
