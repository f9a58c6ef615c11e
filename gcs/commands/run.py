"""``gcs run MISSION``: simulate every vehicle as a ``vehicle-sim`` process and fly the mission."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import math
import shlex
from pathlib import Path

from gcs.commands._help import DefaultsHelpFormatter


@contextlib.contextmanager
def quiet_garbage_collector():
    """While the mission flies: the garbage collected first, the set-up's objects then out of the
    collector's reach (``gc.freeze``), and collections of the young generation at 20 000 objects
    instead of 700.

    Python's collector walks every tracked object of a generation at each collection; the
    set-up's (modules, mission) never become garbage. Collecting takes 0.07 s instead of 0.13 s of
    a 20x thesis ``gcs run`` (timed with ``gc.callbacks``, one run each way). Cycles made in
    flight are still collected. Restored on exit; a caller's own frozen objects stay frozen.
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


def written_line(out_dir: Path, files: list[str], figures: list[str]) -> str:
    """``wrote DIR/: flight.mcap, report.json, ... and N figures (PNG)`` (pure): the files this run wrote
    (not whatever an earlier run left in a reused directory)."""
    return f"wrote {out_dir}/: {', '.join(files)}" + (f" and {len(figures)} figures (PNG)" if figures else "")


def summary_lines(report: dict, completed: bool, convergence: str, errors: list[str]) -> list[str]:
    """The lines ``gcs run`` ends with, from its report.json (pure): outcome and formation figures,
    vehicles lost, errors, and the speed the run achieved against the one asked for."""
    from gcs.commands._progress import formation_figures_text, report_ending_lines

    f = report["formation"]
    lines = [
        f"mission {'completed' if completed else 'NOT completed'}, formation {convergence}: "
        + formation_figures_text(f)
    ]
    if f.get("lost"):
        lines.append(f"  lost at the end: vehicle(s) {', '.join(map(str, f['lost']))}")
    lines += [f"  {error}" for error in errors]
    lines += report_ending_lines(report)
    sim_s, wall_s = report.get("sim_time_s"), report.get("wall_time_s")
    if sim_s and wall_s:
        lines.append(
            f"simulated {sim_s:.1f} s in {wall_s:.1f} s of wall time: {sim_s / wall_s:.1f}x real time "
            f"(--speedup {report['speedup']:g} is the most the simulators run at)"
        )
    return lines


def register(subparsers) -> None:
    from gcs.mission import Controller, WindIntensity
    from gcs.orchestrator import FleetAutopilot

    p = subparsers.add_parser(
        "run",
        help="start one simulated vehicle per mission vehicle and fly the mission",
        description=(
            "Start the mission's simulated vehicles (`vehicle-sim run`, one process per vehicle as a user "
            "would, or several vehicles per process when separate ones would load the CPUs: see "
            "--vehicles-per-process), fly the "
            "formation, land, stop the simulators and write DIR/flight.mcap, DIR/report.json and the "
            "tracking report. Exit status 0 only if the mission completed, the formation converged and "
            "no vehicle is lost at the end; a formation "
            "that converged without its lost vehicles is reported as 'converged with k of n' and exits 1 "
            "(a lost vehicle rejoins if its link returns while it is still airborne; one that landed "
            "in its failsafe stays out)."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("mission", type=Path, help="mission file (TOML)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: runs/<mission name>)")
    p.add_argument(
        "--speedup",
        type=float,
        default=None,
        help="simulated seconds per wall second, for vehicles and ground station (default: mission's)",
    )
    p.add_argument(
        "--controller",
        choices=[c.value for c in Controller],
        default=None,
        help="onboard controller (default: mission's)",
    )
    p.add_argument(
        "--wind",
        choices=[w.value for w in WindIntensity],
        default=None,
        help="Dryden turbulence intensity (default: mission's)",
    )
    p.add_argument("--seed", type=int, default=None, help="random seed (default: mission's)")
    p.add_argument(
        "--autopilot",
        choices=[a.value for a in FleetAutopilot],
        default=None,
        help="personality of every simulated vehicle; mixed alternates px4/ardupilot (default: mission's)",
    )
    p.add_argument(
        "--base-port",
        type=int,
        default=None,
        help="first UDP port, vehicle i on base+i (default: mission's, 14540); 0 picks free ports",
    )
    p.add_argument(
        "--estimator-warmup",
        type=float,
        default=None,
        metavar="S",
        help="simulated estimator warm-up before arming is allowed, s (default: mission's, else realistic)",
    )
    p.add_argument(
        "--vehicle-sim",
        default=None,
        metavar="COMMAND",
        help="command that starts a simulator, e.g. 'python -m vehicle_sim' (default: vehicle-sim)",
    )
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key for the vehicles and the ground station",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="also serve the Foxglove channels over the Foxglove WebSocket protocol while flying",
    )
    p.add_argument(
        "--live-port",
        type=int,
        default=8765,
        metavar="N",
        help="TCP port of the live view on 127.0.0.1 (0: any free port, printed at start)",
    )
    p.add_argument(
        "--vehicles-per-process",
        type=int,
        default=None,
        metavar="K",
        help="simulate up to K vehicles per vehicle-sim process (vehicle-sim run --count), for big "
        "missions; consecutive sysids with the same autopilot, airframe and controller share one "
        "(default: 1 while those processes would take at most half of the CPUs at the mission's "
        "speed-up, else all that can share one, which costs 2-4x less CPU)",
    )
    p.add_argument(
        "--vehicle-param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="parameter every simulated vehicle sets at boot (repeatable; passed on as vehicle-sim "
        "run --param), e.g. NAV_DLL_ACT=3 so PX4 vehicles land if the ground station dies; "
        "overrides the same name in the mission's [simulation.params]",
    )
    p.add_argument(
        "--lockstep",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="simulators wait for the ground station's setpoints instead of flying on without them "
        "(vehicle-sim run --lockstep), so runs at any --speedup see their setpoints at the same "
        "simulated instants; "
        "--no-lockstep: simulators paced by the wall clock alone",
    )
    p.add_argument(
        "--lockstep-pipeline",
        type=int,
        default=2,
        metavar="P",
        help="in lockstep: windows (setpoint periods) each setpoint is applied late by, so the "
        "simulators run on while the ground station computes (vehicle-sim run "
        "--lockstep-pipeline, 0 to 4); 0: the two take turns",
    )
    p.add_argument(
        "--pin-cpus",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="in lockstep, when there are enough CPUs, pin the ground station and each vehicle-sim "
        "process to a CPU of its own (Linux); --no-pin-cpus: leave them to the scheduler",
    )
    p.add_argument(
        "--no-land-on-stop",
        dest="land_on_stop",
        action="store_false",
        help="on Ctrl-C or SIGTERM exit at once, leaving airborne vehicles to their own failsafes "
        "(default: land every vehicle first and exit once they are down; a second Ctrl-C "
        "exits at once)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the report's PNG figures")
    p.add_argument("-q", "--quiet", action="store_true", help="show only phase changes")
    p.set_defaults(func=run)


def run(args) -> int:
    from clikit.errors import UserError
    from gcs.commands._progress import ProgressPrinter
    from gcs.mission import Controller, WindIntensity, load_mission
    from gcs.orchestrator import FleetAutopilot, RunOptions, run_blocking, run_simulated_mission
    from gcs.stopping import StopSwitch

    mission = load_mission(args.mission)
    if args.speedup is not None and not args.speedup > 0:
        raise UserError(f"--speedup must be > 0, got {args.speedup}")
    if args.base_port is not None and not (args.base_port == 0 or 1024 <= args.base_port <= 65535 - mission.n_vehicles):
        raise UserError(f"--base-port must be 0 or in 1024..{65535 - mission.n_vehicles}, got {args.base_port}")
    if args.vehicles_per_process is not None and not 1 <= args.vehicles_per_process <= 250:
        raise UserError(f"--vehicles-per-process must be in 1..250, got {args.vehicles_per_process}")
    if not 0 <= args.lockstep_pipeline <= 4:
        raise UserError(f"--lockstep-pipeline must be in 0..4 windows, got {args.lockstep_pipeline}")
    if args.live and not 0 <= args.live_port <= 65535:
        raise UserError(f"--live-port must be in 0..65535, got {args.live_port}")
    for item in args.vehicle_param:
        name, sep, value = item.partition("=")
        try:
            ok = bool(sep and name.strip()) and math.isfinite(float(value))
        except ValueError:
            ok = False
        if not ok:
            raise UserError(f"--vehicle-param {item!r}: expected NAME=VALUE with a finite number, e.g. NAV_DLL_ACT=3")
    options = RunOptions(
        out_dir=args.out if args.out is not None else Path("runs") / mission.name,
        speedup=args.speedup,
        controller=None if args.controller is None else Controller(args.controller),
        wind=None if args.wind is None else WindIntensity(args.wind),
        seed=args.seed,
        autopilot=None if args.autopilot is None else FleetAutopilot(args.autopilot),
        base_port=args.base_port,
        estimator_warmup_s=args.estimator_warmup,
        figures=not args.no_figures,
        vehicle_sim=None if args.vehicle_sim is None else shlex.split(args.vehicle_sim),
        signing_key_file=args.signing_key,
        live_port=args.live_port if args.live else None,
        vehicles_per_process=args.vehicles_per_process,
        vehicle_params=tuple(args.vehicle_param),
        lockstep=args.lockstep,
        lockstep_pipeline=args.lockstep_pipeline,
        pin_cpus=args.pin_cpus,
    )
    printer = ProgressPrinter(quiet=args.quiet)
    stop = StopSwitch(printer.notice, land_on_stop=args.land_on_stop)
    try:
        with quiet_garbage_collector():
            outcome = run_blocking(
                lambda: run_simulated_mission(mission, options, progress=printer, notice=printer.notice, stop=stop),
                stop,
            )
    except asyncio.CancelledError:
        printer.notice("gcs run: terminated; vehicles stopped, log closed, report marked not completed")
        return stop.exit_status or 143
    errors = outcome.result.errors + [o.error for o in outcome.result.vehicles.values() if o.error]
    for line in summary_lines(outcome.report, outcome.result.completed, outcome.result.convergence_text(), errors):
        printer.notice(line)
    out_dir = outcome.report_path.parent
    written = [outcome.log_path, outcome.report_path, out_dir / "report.md", *outcome.vehicle_logs]
    printer.notice(written_line(out_dir, [f.name for f in written if f.exists()], outcome.report.get("figures") or []))
    if outcome.result.stopped_by_user:
        return stop.exit_status or 130
    return 0 if outcome.success else 1
