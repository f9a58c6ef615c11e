"""``gcs simulate MISSION``: Monte-Carlo runs in one process, started as ``python -m formation_mc``.

The in-process simulator uses both the ground station's and the simulator's
cores, so it lives in its own package (:mod:`formation_mc`); ``gcs`` never
imports it (nor ``vehicle_sim``). This command starts it as a command, as
the orchestrator starts ``vehicle-sim``: the options are passed through, its
exit status is returned, Ctrl-C is forwarded.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

from gcs.commands._help import DefaultsHelpFormatter

#: The command that runs the in-process simulator.
SIMULATOR_MODULE = "formation_mc"
#: How long ``--cluster`` keeps trying to reach its scheduler by default, wall s (Dask's own default).
CLUSTER_CONNECT_TIMEOUT_S = 30.0
#: After Ctrl-C, give the simulator this long to stop before it is terminated, wall s.
_STOP_GRACE_S = 10.0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="Monte-Carlo runs of a mission in one process, without MAVLink (many seeds at once)",
        description=(
            "Fly MISSION once per seed in one process, without MAVLink or sockets (runs `python -m "
            "formation_mc`): the ground station's cores (mission file, virtual-structure coordinator, "
            "phases, separation guard, convergence rule, report) drive the simulator's cores (dynamics, "
            "IB/PID controllers at their own rates, Dryden wind), the vehicles of many seeds stepped "
            "together as one batch. Writes DIR/seed_<n>/report.json per seed (the fields of `gcs run`'s "
            "report.json; times from arming, no MAVLink counts) and DIR/summary.json + DIR/summary.md "
            "(per-metric mean, std, min, p5, p50, p95, max across seeds and how many converged). Models "
            "PX4 vehicles (vehicle-sim's setpoint smoother and LAND mode) without link losses or MAVLink "
            "latency, flying on their true state (the mission's [simulation] estimator is ignored: the "
            "perfect state). Progress on stderr. Exit status 0 only if every seed "
            "converged, completed and lost no vehicle; 1 otherwise; 2 for bad input."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p) -> None:
    """The options of ``gcs simulate`` (``python -m formation_mc`` takes the same ones)."""
    p.add_argument("mission", type=Path, help="mission file (TOML)")
    p.add_argument(
        "--seeds",
        default=None,
        metavar="SPEC",
        help="seeds: integers and inclusive ranges, e.g. 1-100 or 1-10,20; vehicle i of seed s gets "
        "turbulence from its own random stream (s, i) (default: the mission's seed)",
    )
    p.add_argument(
        "--controller",
        choices=["ib", "pid"],
        default=None,
        help="onboard controller of every vehicle (default: mission's)",
    )
    p.add_argument(
        "--wind",
        choices=["none", "light", "moderate", "severe"],
        default=None,
        help="Dryden turbulence intensity (default: mission's)",
    )
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help="output directory (default: runs/<mission name>_mc)"
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        metavar="J",
        help="worker processes of a local cluster on this machine, each flying its own batches (1: in this process)",
    )
    p.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS",
        help="fly the batches on the Dask cluster whose scheduler is at ADDRESS (e.g. "
        "tcp://10.0.0.5:8786; its workers need this project installed) instead of on this machine; "
        "a batch whose worker dies is flown again by another",
    )
    p.add_argument(
        "--cluster-timeout",
        type=float,
        default=CLUSTER_CONNECT_TIMEOUT_S,
        metavar="S",
        help="with --cluster: how long to keep trying to reach the scheduler before giving up, wall s",
    )
    p.add_argument(
        "--batch", type=int, default=100, metavar="B", help="seeds per batch: their vehicles are stepped together"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines, only the final summary line")


def simulator_argv(args) -> list[str]:
    """The ``python -m formation_mc`` command line for the parsed ``gcs simulate`` options."""
    argv = [
        sys.executable,
        "-m",
        SIMULATOR_MODULE,
        str(args.mission),
        "--jobs",
        str(args.jobs),
        "--batch",
        str(args.batch),
    ]
    for flag, value in (
        ("--seeds", args.seeds),
        ("--controller", args.controller),
        ("--wind", args.wind),
        ("--out", args.out),
        ("--cluster", args.cluster),
    ):
        if value is not None:
            argv += [flag, str(value)]
    if args.cluster is not None:
        argv += ["--cluster-timeout", f"{args.cluster_timeout:g}"]
    if args.quiet:
        argv.append("-q")
    return argv


def run(args) -> int:
    """Run the simulator to the end; its exit status (130 after Ctrl-C, which it reports itself)."""
    proc = subprocess.Popen(simulator_argv(args))
    try:
        return proc.wait()
    except KeyboardInterrupt:
        # A terminal's Ctrl-C reaches the whole process group; a SIGINT sent to this process alone
        # must still stop the simulator: forward it, then escalate if it does not stop.
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=_STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(timeout=_STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return proc.returncode if proc.returncode and proc.returncode > 0 else 130
