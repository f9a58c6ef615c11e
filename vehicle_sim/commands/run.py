"""``vehicle-sim run``: one simulated vehicle speaking MAVLink as PX4 or ArduPilot until interrupted."""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import logging
import math
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clikit.errors import UserError

log = logging.getLogger(__name__)

DEFAULT_HOMES = {
    # PX4 SITL's default home (Zurich) and ArduPilot SITL's (CMAC, Canberra): lat, lon, alt AMSL, yaw deg.
    "px4": (47.397742, 8.545594, 488.0, 0.0),
    "ardupilot": (-35.363261, 149.165230, 584.0, 353.0),
}
PX4_SITL_BASE_PORT = 14540
LOCKSTEP_RELEASE_WALL_S = 2.0
"""``--lockstep-timeout`` default, wall s. The simulation is held while it waits, so the wait costs wall
time only: long enough that a stall of the ground station on a loaded machine (a few tenths of a
second) does not let the vehicles fly on without their setpoints and change the flight."""
LOCKSTEP_PIPELINE = 2
"""``--lockstep-pipeline`` default: each setpoint is applied two windows after the window end it
answers. On the 5-vehicle thesis mission at 20x (flights of ``bench/speedup.py``) the ground
station is the slower side, and two windows in flight let it take the vehicles' reports of two
windows in one wake-up when it falls behind: two are faster than one and than none, four no faster
than two."""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="run simulated quadrotors speaking MAVLink (PX4 or ArduPilot personality), one or --count N",
        description=(
            "Simulate one quadrotor (or --count N of them, stepped together) with 6-DOF dynamics, motors, "
            "Dryden wind and onboard IB or PID control, each speaking MAVLink 2 on the wire exactly like "
            "PX4 or ArduPilot SITL on its own endpoint, until SIGINT/SIGTERM. "
            "Time stamps in messages are simulated time."
        ),
    )
    p.add_argument("--sysid", type=int, default=1, metavar="N", help="MAVLink system id, 1-250 (default 1)")
    p.add_argument(
        "--mavlink",
        metavar="URL",
        default=None,
        action="append",
        help="link as a connection URL: udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, "
        "tcp:HOST:PORT (default udpout:127.0.0.1:14540+sysid-1, as PX4 SITL); with --count N "
        "give it once (vehicle i on PORT+i) or N times (one URL per vehicle, in sysid order)",
    )
    p.add_argument(
        "--home",
        metavar="LAT,LON,ALT[,YAW_DEG]",
        default=None,
        help="geodetic spawn point = home and EKF origin (deg, deg, m AMSL) and initial heading "
        "(deg from north); default: the profile's SITL home",
    )
    p.add_argument("--profile", choices=("px4", "ardupilot"), default="px4", help="autopilot personality (default px4)")
    p.add_argument(
        "--controller",
        choices=("ib", "pid"),
        default="ib",
        help="onboard controller: integral backstepping or PID (default ib)",
    )
    p.add_argument(
        "--airframe",
        metavar="NAME|PATH",
        default=None,
        help="shipped airframe name (os4, x500, crazyflie) or a TOML file (default os4)",
    )
    p.add_argument(
        "--wind",
        choices=("none", "light", "moderate", "severe"),
        default="none",
        help="Dryden turbulence intensity (default none)",
    )
    p.add_argument(
        "--wind-mean",
        metavar="SPEED_MPS,FROM_DEG",
        default=None,
        help="mean wind: speed in m/s and the direction it blows FROM, deg clockwise from north (default: calm)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="random seed of the wind and of the estimator's errors (with --count: "
        "vehicle i's errors from seed + i; default 0)",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="S",
        help="simulated seconds per wall second (default 1); the CPU may cap it",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="MAVLink 2 signing key file: 32 raw bytes or 64 hex characters, not accessible by "
        "other users; unsigned or wrongly signed messages are then dropped and counted",
    )
    p.add_argument(
        "--log",
        metavar="PATH",
        default=None,
        help="write a ground-truth MCAP (true state, reference in use, wind) to PATH",
    )
    p.add_argument(
        "--stats-json",
        metavar="PATH",
        default=None,
        help="at exit, write the run's statistics to PATH as JSON: the vehicles' sysids, simulated and "
        "wall seconds, ticks, CPU seconds, and with --lockstep how often and how long it waited for "
        "the ground station and how often it ran on without it",
    )
    p.add_argument(
        "--start-enu",
        metavar="X,Y,Z",
        default=None,
        help="spawn offset in the simulation's world ENU frame, m (the local origin is the spawn "
        "point anyway; default 0,0,0)",
    )
    p.add_argument(
        "--estimator-delay",
        type=float,
        default=None,
        metavar="S",
        help="simulated seconds until the estimator is ready to arm (the origin is set at the "
        "profile's share of it); default as real SITL: px4 8 s, ardupilot 42 s",
    )
    p.add_argument(
        "--estimator",
        choices=("realistic", "perfect"),
        default="realistic",
        help="what the autopilot reports and flies on: 'realistic' (default), the true state plus a "
        "modelled EKF error -- GPS wander and noise, barometer drift, a small heading error, "
        "about 2.4 cm horizontal and 3.3 cm vertical 1-sigma, as PX4/ArduPilot SITL hover "
        "(SPEC §7.1); 'perfect', the true state (the thesis's assumption)",
    )
    p.add_argument(
        "--gps-noise-m",
        type=float,
        default=None,
        metavar="M",
        help="realistic estimator: the horizontal 1-sigma radius of the position estimate's error, m "
        "(default 0.024; 0 turns the horizontal error off)",
    )
    p.add_argument(
        "--baro-noise-m",
        type=float,
        default=None,
        metavar="M",
        help="realistic estimator: the vertical 1-sigma of the position estimate's error, m "
        "(default 0.033; 0 turns it off)",
    )
    p.add_argument(
        "--count",
        type=int,
        default=1,
        metavar="N",
        help="simulate N vehicles in this process (one batch): sysids SYSID..SYSID+N-1, each on "
        "its own link (the --mavlink port + i), spawned --spacing m apart along east",
    )
    p.add_argument(
        "--spacing",
        type=float,
        default=3.0,
        metavar="M",
        help="distance between spawn points with --count, m (default 3)",
    )
    p.add_argument(
        "--start-enu-list",
        metavar="X,Y,Z;X,Y,Z;...",
        default=None,
        help="with --count N: the N spawn points in the world ENU frame, m, semicolon-separated "
        "(instead of --spacing); vehicle i's home is --home moved by its offset from the first",
    )
    p.add_argument(
        "--param",
        metavar="NAME=VALUE",
        action="append",
        default=[],
        help="set a parameter at boot on every vehicle of this process, as a ground station's "
        "PARAM_SET would (repeatable), e.g. --param NAV_DLL_ACT=3 (PX4: land on ground-station "
        "loss) or --param FS_GCS_ENABLE=5 (ArduPilot); unknown names and out-of-range values "
        "are refused",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="wait for the ground station: while setpoints stream, simulated time is cut into windows "
        "of --lockstep-window-ms; each window's end is reported (telemetry or SYSTEM_TIME) and "
        "answered by one setpoint, and the vehicle never runs past the window that needs a "
        "setpoint it has not got (faster-than-real-time runs then see setpoints at the same "
        "simulated instants as real-time ones)",
    )
    p.add_argument(
        "--lockstep-window-ms",
        type=float,
        default=20.0,
        metavar="MS",
        help="with --lockstep: the window, simulated ms; give the ground station's setpoint period "
        "(default 20, a 50 Hz setpoint stream)",
    )
    p.add_argument(
        "--lockstep-pipeline",
        type=int,
        default=LOCKSTEP_PIPELINE,
        metavar="P",
        help="with --lockstep: windows by which each setpoint is applied after the window end it "
        f"answers (default {LOCKSTEP_PIPELINE}): the vehicle simulates on while the ground station "
        "computes, so both run at once, and every setpoint is P windows late, always the same "
        "(repeatable); 0: the vehicle waits at every window's end",
    )
    p.add_argument(
        "--lockstep-timeout",
        type=float,
        default=LOCKSTEP_RELEASE_WALL_S,
        metavar="S",
        help="with --lockstep: wall seconds to wait for the next setpoint before running on without "
        f"it (a ground station that stopped streaming; default {LOCKSTEP_RELEASE_WALL_S:g}: the "
        "simulation is held meanwhile, so a longer wait costs wall time, not a different flight)",
    )
    p.set_defaults(func=run)


@dataclass(frozen=True)
class RunOptions:
    """Validated command-line options."""

    sysid: int
    url: str
    """The first vehicle's link URL (``--mavlink``)."""
    home: tuple[float, float, float, float]
    profile: str
    controller: str
    airframe: str
    wind: str
    wind_mean: tuple[float, float]
    seed: int
    speedup: float
    signing_key: str | None
    log_path: str | None
    start_enu: tuple[float, float, float]
    estimator_delay_s: float | None
    count: int = 1
    spacing_m: float = 3.0
    start_enu_list: tuple[tuple[float, float, float], ...] | None = None
    """Per-vehicle spawn points (``--start-enu-list``), world ENU, m; None: along east, ``spacing_m`` apart."""
    urls: tuple[str, ...] | None = None
    """One link URL per vehicle (``--mavlink`` given ``count`` times); None: ``url`` with port + i."""
    params: tuple[tuple[str, float], ...] = ()
    """Parameters set at boot (``--param NAME=VALUE``), in the order given."""
    lockstep_window_s: float | None = None
    """``--lockstep``: the window, simulated seconds (one setpoint period); None: free-running."""
    lockstep_pipeline: int = LOCKSTEP_PIPELINE
    """``--lockstep-pipeline``: windows each setpoint is applied late by (see NodeConfig)."""
    lockstep_timeout_s: float = LOCKSTEP_RELEASE_WALL_S
    """``--lockstep-timeout``: wall seconds to wait for a setpoint before running on."""
    estimator: str = "realistic"
    """``--estimator``: "realistic" (the true state plus a modelled EKF error, SPEC §7.1) or "perfect"."""
    gps_noise_m: float | None = None
    """``--gps-noise-m``: horizontal 1-sigma radius of the estimate's error, m (None: the model's default)."""
    baro_noise_m: float | None = None
    """``--baro-noise-m``: vertical 1-sigma of the estimate's error, m (None: the model's default)."""
    stats_path: str | None = None
    """``--stats-json``: where to write :func:`run_stats_json` at exit (None: nowhere)."""


def _floats(text: str, option: str, counts: tuple[int, ...]) -> tuple[float, ...]:
    parts = [t.strip() for t in text.split(",")]
    if len(parts) not in counts:
        raise UserError(f"{option} {text!r}: expected {' or '.join(str(c) for c in counts)} comma-separated numbers")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise UserError(f"{option} {text!r}: not a number") from None
    if not all(math.isfinite(v) for v in values):
        raise UserError(f"{option} {text!r}: values must be finite")
    return values


def parse_options(args: argparse.Namespace) -> RunOptions:
    """Validate the parsed arguments; raise :class:`UserError` with a one-line reason."""
    if not 1 <= args.sysid <= 250:
        raise UserError(f"--sysid {args.sysid}: must be 1-250")
    if not 1 <= args.count <= 250 or args.sysid + args.count - 1 > 250:
        raise UserError(
            f"--count {args.count}: sysids {args.sysid}..{args.sysid + args.count - 1} must be within 1-250"
        )
    if not (math.isfinite(args.spacing) and 0.5 <= args.spacing <= 1000.0):
        raise UserError(f"--spacing {args.spacing}: must be in [0.5, 1000] m")
    given = list(args.mavlink or [])
    if len(given) not in (0, 1, args.count):
        raise UserError(
            f"--mavlink given {len(given)} times for --count {args.count}: give it once or once per vehicle"
        )
    url = given[0] if given else f"udpout:127.0.0.1:{PX4_SITL_BASE_PORT + args.sysid - 1}"
    urls = tuple(given) if len(given) > 1 else None
    if args.home is None:
        home = DEFAULT_HOMES[args.profile]
    else:
        vals = _floats(args.home, "--home", (3, 4))
        home = (vals[0], vals[1], vals[2], vals[3] if len(vals) == 4 else 0.0)
        if not -90.0 <= home[0] <= 90.0:
            raise UserError(f"--home: latitude {home[0]} outside [-90, 90]")
        if not -180.0 <= home[1] <= 180.0:
            raise UserError(f"--home: longitude {home[1]} outside [-180, 180]")
        if not -500.0 <= home[2] <= 10000.0:
            raise UserError(f"--home: altitude {home[2]} m outside [-500, 10000]")
    wind_mean = (0.0, 0.0)
    if args.wind_mean is not None:
        wind_mean = tuple(_floats(args.wind_mean, "--wind-mean", (2,)))  # type: ignore[assignment]
        if wind_mean[0] < 0.0 or wind_mean[0] > 50.0:
            raise UserError(f"--wind-mean: speed {wind_mean[0]} m/s outside [0, 50]")
    if not (math.isfinite(args.speedup) and 0.0 < args.speedup <= 1000.0):
        raise UserError(f"--speedup {args.speedup}: must be in (0, 1000]")
    start = (0.0, 0.0, 0.0) if args.start_enu is None else _floats(args.start_enu, "--start-enu", (3,))
    delay = args.estimator_delay
    if delay is not None and not (math.isfinite(delay) and 0.0 <= delay <= 600.0):
        raise UserError(f"--estimator-delay {delay}: must be in [0, 600] s")
    start_list = None
    if args.start_enu_list is not None:
        rows = [r for r in args.start_enu_list.split(";") if r.strip()]
        if len(rows) != args.count:
            raise UserError(
                f"--start-enu-list: {len(rows)} points for --count {args.count}; give one X,Y,Z per vehicle"
            )
        start_list = tuple(_floats(r, "--start-enu-list", (3,)) for r in rows)
        if args.start_enu is not None:
            raise UserError("--start-enu and --start-enu-list: give one of them")
    params = []
    for item in args.param or []:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UserError(f"--param {item!r}: expected NAME=VALUE, e.g. NAV_DLL_ACT=3")
        try:
            number = float(value)
        except ValueError:
            raise UserError(f"--param {item!r}: {value.strip()!r} is not a number") from None
        if not math.isfinite(number):
            raise UserError(f"--param {item!r}: value must be finite")
        params.append((name, number))
    window_ms = args.lockstep_window_ms
    timeout_s = args.lockstep_timeout
    if not (math.isfinite(window_ms) and 1.0 <= window_ms <= 1000.0):
        raise UserError(f"--lockstep-window-ms {window_ms}: must be in [1, 1000] ms")
    if not (math.isfinite(timeout_s) and 0.01 <= timeout_s <= 60.0):
        raise UserError(f"--lockstep-timeout {timeout_s}: must be in [0.01, 60] s")
    if not 0 <= args.lockstep_pipeline <= 4:
        raise UserError(f"--lockstep-pipeline {args.lockstep_pipeline}: must be 0 to 4 windows")
    for option, value in (("--gps-noise-m", args.gps_noise_m), ("--baro-noise-m", args.baro_noise_m)):
        if value is None:
            continue
        if not (math.isfinite(value) and 0.0 <= value <= 100.0):
            raise UserError(f"{option} {value}: must be in [0, 100] m")
        if args.estimator != "realistic":
            raise UserError(f"{option} needs --estimator realistic (the perfect estimate has no error)")
    from vehicle_sim.airframe import DEFAULT_AIRFRAME

    return RunOptions(
        sysid=args.sysid,
        url=url,
        home=home,
        profile=args.profile,
        controller=args.controller,
        airframe=args.airframe or DEFAULT_AIRFRAME,
        wind=args.wind,
        wind_mean=wind_mean,
        seed=args.seed,
        speedup=args.speedup,
        signing_key=args.signing_key,
        log_path=args.log,
        stats_path=args.stats_json,
        start_enu=start,  # type: ignore
        estimator_delay_s=delay,
        count=args.count,
        spacing_m=args.spacing,
        start_enu_list=start_list,  # type: ignore
        urls=urls,
        params=tuple(params),
        lockstep_window_s=window_ms / 1000.0 if args.lockstep else None,
        lockstep_timeout_s=timeout_s,
        lockstep_pipeline=args.lockstep_pipeline,
        estimator=args.estimator,
        gps_noise_m=args.gps_noise_m,
        baro_noise_m=args.baro_noise_m,
    )


def link_urls(opts: RunOptions) -> list[str]:
    """One URL per vehicle: the given one for the first, its port + i for vehicle i (PX4 multi-instance SITL)."""
    from vehicle_sim.mavlink.transport import parse_link_url

    if opts.urls is not None:
        return list(opts.urls)
    base = parse_link_url(opts.url)
    if base.port == 0 and opts.count > 1:
        return [str(base)] * opts.count
    return [f"{base.scheme.value}:{base.host}:{base.port + i}" for i in range(opts.count)]


def build(opts: RunOptions):
    """Build the batch, one personality + link + node per vehicle; returns ``(runner, ground_truth_or_None)``."""
    from geoframes.geodesy import GeodeticPoint, geodetic_from_enu
    from mavwire.keys import load_key_file
    from vehicle_sim.airframe import load_airframe
    from vehicle_sim.autopilots import make_personality
    from vehicle_sim.mavlink.codec import Codec
    from vehicle_sim.mavlink.session import LinkSession
    from vehicle_sim.mavlink.transport import open_transport, parse_link_url
    from vehicle_sim.node import NodeConfig, VehicleNode
    from vehicle_sim.runtime import PacedClock, Runner
    from vehicle_sim.sim import ControllerKind, VehicleBatch
    from vehicle_sim.wind import TurbulenceIntensity, WindConfig

    urls = [parse_link_url(u) for u in link_urls(opts)]
    key = load_key_file(opts.signing_key) if opts.signing_key else None
    airframe = load_airframe(opts.airframe)
    wind = WindConfig(TurbulenceIntensity(opts.wind), opts.wind_mean[0], opts.wind_mean[1])
    rng = np.random.default_rng(opts.seed)
    n = opts.count
    yaw_ned = math.radians(opts.home[3])
    start = np.array(opts.start_enu, dtype=float)
    if opts.start_enu_list is not None:
        spawns = np.array(opts.start_enu_list, dtype=float).reshape(n, 3)
    else:
        spawns = np.array([start + [i * opts.spacing_m, 0.0, 0.0] for i in range(n)])
    batch = VehicleBatch(
        airframe,
        n,
        rng=rng,
        controller=ControllerKind(opts.controller),
        wind=wind,
        start_pos_enu_m=spawns,
        start_yaw_enu_rad=np.full(n, math.pi / 2.0 - yaw_ned),
    )
    estimator = make_estimator(opts, batch)
    home0 = GeodeticPoint(*opts.home[:3])
    nodes = []
    homes = []
    transports = []
    try:
        for i in range(n):
            sysid = opts.sysid + i
            lat, lon, alt = geodetic_from_enu(spawns[i] - spawns[0], home0)
            home = GeodeticPoint(float(lat), float(lon), float(alt)) if i else home0
            personality = make_personality(opts.profile, sysid)
            origin_default, ready_default = personality.estimator_delays_s()
            ready = ready_default if opts.estimator_delay_s is None else opts.estimator_delay_s
            origin = ready * (origin_default / ready_default)
            transport = open_transport(urls[i], monotonic=time.monotonic)
            transports.append(transport)
            codec = Codec(personality.dialect, sysid=sysid, compid=1, signing_key=key)
            config = NodeConfig(
                sysid=sysid,
                home=home,
                origin_delay_s=origin,
                ready_delay_s=ready,
                wind=wind,
                lockstep_window_s=opts.lockstep_window_s,
                lockstep_pipeline=opts.lockstep_pipeline,
            )
            node = VehicleNode(batch, i, personality, [LinkSession(transport, codec)], config, estimator=estimator)
            _apply_params(node, opts)
            nodes.append(node)
            homes.append(home)
    except BaseException:
        for t in transports:
            t.close()
        raise
    observers = []
    truth = None
    if opts.log_path:
        from vehicle_sim.groundtruth import GroundTruthLog

        truth = GroundTruthLog(
            Path(opts.log_path),
            batch,
            sysids=[nd.sysid for nd in nodes],
            spawn_enu_m=spawns,
            homes=homes,
            estimator=estimator,
        )
        observers.append(truth)
    runner = Runner(
        batch, nodes, PacedClock(opts.speedup), observers=observers, lockstep_release_wall_s=opts.lockstep_timeout_s
    )
    return runner, truth


def run_stats_json(stats, sysids: list[int], lockstep: bool) -> dict:
    """``--stats-json``'s document: a run's :class:`~vehicle_sim.runtime.RunStats` and this process's CPU
    seconds; ``lockstep`` None without ``--lockstep``, else its waits and run-ons (``run_ons``: times the
    simulation went on without the ground station's setpoint, ``--lockstep-timeout``)."""
    return {
        "sysids": list(sysids),
        "sim_s": stats.sim_s,
        "wall_s": stats.wall_s,
        "ticks": stats.ticks,
        "cpu_s": time.process_time(),
        "lockstep": {
            "waits": stats.lockstep_waits,
            "wait_wall_s": stats.lockstep_wait_wall_s,
            "run_ons": stats.lockstep_releases,
        }
        if lockstep
        else None,
    }


def make_estimator(opts: RunOptions, batch):
    """The batch's state estimator (SPEC §7.1), None for ``--estimator perfect``.

    Vehicle ``i`` of the process draws from the seed ``--seed + i``: the same numbers as the same
    vehicle alone in a process started with that seed (``gcs run`` gives vehicle ``k`` the mission's
    seed + ``k``, in whatever process it flies).
    """
    if opts.estimator == "perfect":
        return None
    from vehicle_sim.estimator import Estimator, EstimatorConfig

    rates = batch.rates
    tick_s = batch.dt_s * max(1, int(round(rates.physics_hz / rates.position_hz)))
    config = EstimatorConfig().with_accuracy(
        tick_s, horizontal_drms_m=opts.gps_noise_m, vertical_sigma_m=opts.baro_noise_m
    )
    return Estimator.seeded(config, [opts.seed + i for i in range(batch.n)], tick_s)


def _apply_params(node, opts: RunOptions) -> None:
    """Set ``--param`` values in the vehicle's parameter store (validated as PARAM_SET is)."""
    from vehicle_sim.mavlink.params import ParamSetError

    store = node.ap.params
    for name, value in opts.params:
        if name not in store:
            raise UserError(
                f"--param {name}: no such parameter on a {opts.profile} vehicle "
                f"(list them with a ground station's PARAM_REQUEST_LIST)"
            )
        try:
            store.set(name, value)
        except ParamSetError as exc:
            raise UserError(f"--param {exc}") from None


@contextlib.contextmanager
def quiet_garbage_collector():
    """While the simulators run: the set-up's garbage collected, its objects (modules, models, compiled
    kernels) then out of the collector's reach (``gc.freeze``), and a young generation of 20 000
    objects instead of 700.

    Collecting takes 0.04 s instead of 0.08 s of a 20x thesis flight (timed with
    ``gc.callbacks``, one flight each way). Cycles made in flight are still collected. Restored on
    exit; a caller's own frozen objects stay frozen.
    """
    thresholds = gc.get_threshold()
    frozen_before = gc.get_freeze_count()
    gc.collect()
    gc.freeze()
    gc.set_threshold(20_000, 50, 50)
    try:
        yield
    finally:
        gc.set_threshold(*thresholds)
        if not frozen_before:  # unfreeze cannot tell a caller's frozen objects from ours
            gc.unfreeze()


def run(args: argparse.Namespace) -> int:
    opts = parse_options(args)
    runner, truth = build(opts)

    def on_signal(_signum, _frame) -> None:
        runner.request_stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    for node, url in zip(runner.nodes, link_urls(opts)):
        lockstep = (
            ""
            if opts.lockstep_window_s is None
            else f", lockstep: {opts.lockstep_window_s * 1000.0:g} ms windows, setpoints applied "
            f"{opts.lockstep_pipeline} window(s) late"
        )
        print(
            f"vehicle-sim run: sysid {node.sysid} ({opts.profile}) on {url}, speed-up {opts.speedup:g}x{lockstep}",
            file=sys.stderr,
            flush=True,
        )
    try:
        with quiet_garbage_collector():
            stats = runner.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        runner.close()
        if truth is not None:
            truth.close()
    for node in runner.nodes:
        log.info(
            "vehicle %d stopped after %.1f s simulated (%.1f s wall); link: %s",
            node.sysid,
            stats.sim_s,
            stats.wall_s,
            node.link_stats()[0],
        )
    if opts.stats_path is not None:
        Path(opts.stats_path).write_text(
            json.dumps(run_stats_json(stats, [nd.sysid for nd in runner.nodes], opts.lockstep_window_s is not None))
            + "\n",
            "utf-8",
        )
    if opts.lockstep_window_s is not None:  # on stderr like the start line: the run's log shows how it went
        print(
            f"vehicle-sim run: lockstep: waited {stats.lockstep_waits} times for the ground station "
            f"({stats.lockstep_wait_wall_s:.2f} s wall of {stats.wall_s:.2f}), ran on without it "
            f"{stats.lockstep_releases} times; {stats.sim_s:.1f} s simulated, {time.process_time():.2f} s CPU",
            file=sys.stderr,
            flush=True,
        )
    return 0
