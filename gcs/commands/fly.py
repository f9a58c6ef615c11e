"""``gcs fly MISSION --vehicle URL ...``: fly vehicles that are already running (real or simulated)."""

from __future__ import annotations

import asyncio
from pathlib import Path

from gcs.commands._help import DefaultsHelpFormatter


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fly",
        help="fly the mission with vehicles that are already running",
        description=(
            "Connect to running vehicles (PX4, ArduPilot or vehicle-sim), fly the mission's formation, "
            "land and disarm. One --vehicle URL per vehicle (in mission order), or one shared URL carrying "
            "every system id; without --vehicle the mission's links are used. Exit status 0 only if the "
            "mission completed, the formation converged and no vehicle is lost at the end; a formation "
            "that converged without its lost vehicles is reported as 'converged with k of n' and exits 1 "
            "(a lost vehicle rejoins if its link returns while it is still airborne; one that landed "
            "in its failsafe stays out)."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("mission", type=Path, help="mission file (TOML)")
    p.add_argument(
        "--vehicle",
        action="append",
        default=[],
        metavar="URL",
        help="pymavlink connection URL (udpin:0.0.0.0:14540, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyACM0:57600); "
        "repeatable, one per link",
    )
    p.add_argument("--log", type=Path, default=None, help="write an MCAP flight log here")
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="sign every message with this MAVLink 2 key (32 raw bytes or 64 hex characters)",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="also serve the Foxglove channels over the Foxglove WebSocket protocol while flying "
        "(without --log the recording behind it is temporary)",
    )
    p.add_argument(
        "--live-port",
        type=int,
        default=8765,
        metavar="N",
        help="TCP port of the live view on 127.0.0.1 (0: any free port, printed at start)",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        help="the vehicles' simulated seconds per wall second (1 for real vehicles)",
    )
    p.add_argument(
        "--no-land-on-stop",
        dest="land_on_stop",
        action="store_false",
        help="on Ctrl-C or SIGTERM exit at once, leaving airborne vehicles to their own failsafes "
        "(default: land every vehicle first and exit once they are down; a second Ctrl-C "
        "exits at once)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="show only phase changes")
    p.set_defaults(func=run)


def _vehicle_urls(mission, urls: list[str]) -> list[str]:
    from clikit.errors import UserError
    from gcs.link import LinkUrl

    if not urls:
        urls = [mission.link_url(i) for i in range(mission.n_vehicles)]
    elif len(urls) not in (1, mission.n_vehicles):
        raise UserError(
            f"--vehicle given {len(urls)} times: give one shared URL or one per mission vehicle ({mission.n_vehicles})"
        )
    for url in urls:
        try:
            LinkUrl.parse(url)
        except ValueError as exc:
            raise UserError(f"--vehicle: {exc}") from None
    return list(dict.fromkeys(urls))  # one link per distinct URL


def simulation_params_notice(mission) -> str | None:
    """What to tell a ``gcs fly`` user whose mission sets simulator parameters (pure), or None.

    ``[simulation.params]`` are boot parameters ``gcs run`` gives the vehicles it starts; the
    vehicles ``gcs fly`` connects to (real autopilots, or simulators started by hand) keep their own.
    """
    names = [name for name, _ in mission.simulation.params]
    if not names:
        return None
    return (
        f"the mission's [simulation.params] ({', '.join(names)}) are for the simulators gcs run starts; "
        "gcs fly does not set them: set them on each vehicle (QGroundControl's parameter editor, "
        "MAVProxy 'param set', or vehicle-sim run --param)"
    )


async def fly(
    mission,
    urls: list[str],
    log_path: Path | None,
    speedup: float,
    printer,
    signing_key: bytes | None = None,
    live_port: int | None = None,
    stop=None,
) -> object:
    from clikit.errors import UserError
    from gcs.clock import ScaledClock, SimulationClock
    from gcs.flight import FlightRunner
    from gcs.link import Link

    recorder = None
    live = None
    scratch_dir = None
    if live_port is not None:
        from gcs.recording.live import LiveView

        live = LiveView(port=live_port)
        printer.notice(f"live view: ws://127.0.0.1:{live.port} (Foxglove: Open connection, Foxglove WebSocket)")
    if log_path is not None or live is not None:
        import tempfile

        from gcs.recording.recorder import FlightRecorder

        if log_path is None:  # live view only: the recorder still needs a file; removed at the end
            scratch_dir = Path(tempfile.mkdtemp(prefix="gcs-fly-live-"))
            log_path = scratch_dir / "flight.mcap"
        log_path.parent.mkdir(parents=True, exist_ok=True)
        recorder = FlightRecorder(
            log_path, live=live, metadata={"mission": mission.name, "mission_file": mission.source}
        )
    links = []
    try:
        for url in urls:
            link = Link(
                url,
                own_sysid=mission.mavlink.gcs_sysid,
                own_compid=mission.mavlink.gcs_compid,
                recorder=recorder,
                signing_key=signing_key,
            )
            try:
                await link.open()
            except OSError as exc:
                from gcs.link.transport import open_error_text

                raise UserError(f"cannot open link {open_error_text(link.url, exc)}") from None
            links.append(link)
        # Faster than real time means simulators, which may fall behind their nominal speed-up:
        # follow their clocks. Real vehicles (speed-up 1) run on the wall clock.
        clock = SimulationClock(speedup) if speedup != 1.0 else ScaledClock(1.0)
        runner = FlightRunner(mission, links, clock, recorder=recorder, progress=printer)
        if stop is not None:
            stop.runner = runner
        return await runner.run()
    finally:
        for link in links:
            await link.close()
        if recorder is not None:
            from gcs.recording.recorder import LinkCounts

            recorder.close(
                LinkCounts(
                    rx=sum(sum(link.rx_count.values()) for link in links),
                    tx=sum(sum(link.tx_count.values()) for link in links),
                )
            )
        if live is not None:
            live.close()
        if scratch_dir is not None:
            import shutil

            shutil.rmtree(scratch_dir, ignore_errors=True)


def run(args) -> int:
    from clikit.errors import UserError
    from gcs.commands._progress import ProgressPrinter
    from gcs.mission import load_mission
    from gcs.orchestrator import run_blocking
    from gcs.stopping import StopSwitch

    mission = load_mission(args.mission)
    if args.log is not None:
        from gcs.orchestrator import check_output_file

        check_output_file(args.log)  # refused before anything connects
    if not args.speedup > 0:
        raise UserError(f"--speedup must be > 0, got {args.speedup}")
    urls = _vehicle_urls(mission, args.vehicle)
    key = None
    if args.signing_key is not None:
        from mavwire.keys import load_key_file

        key = load_key_file(args.signing_key)
    if args.live and not 0 <= args.live_port <= 65535:
        raise UserError(f"--live-port must be in 0..65535, got {args.live_port}")
    printer = ProgressPrinter(quiet=args.quiet)
    if (text := simulation_params_notice(mission)) is not None:
        printer.notice(text)
    stop = StopSwitch(printer.notice, land_on_stop=args.land_on_stop)
    try:
        result = run_blocking(
            lambda: fly(
                mission, urls, args.log, args.speedup, printer, key, args.live_port if args.live else None, stop
            ),
            stop,
        )
    except asyncio.CancelledError:
        printer.notice("gcs fly: terminated")
        return stop.exit_status or 143
    from gcs.commands._progress import ending_lines, formation_figures_text, result_formation

    printer.notice(
        f"mission {'completed' if result.completed else 'NOT completed'}, formation "
        f"{result.convergence_text()}: {formation_figures_text(result_formation(result))}"
    )
    for error in result.errors + [o.error for o in result.vehicles.values() if o.error]:
        printer.notice(f"  {error}")
    if result.lost_sysids:
        printer.notice(f"  lost at the end: vehicle(s) {', '.join(map(str, result.lost_sysids))}")
    for line in ending_lines(result):
        printer.notice(line)
    if result.stopped_by_user:
        return stop.exit_status or 130
    return 0 if result.success else 1
