"""``vehicle-sim`` command line: the simulator's edge.

Subcommands live in modules exposing ``register(subparsers)`` (see
``COMMAND_MODULES``); each sets ``func`` returning an exit status.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from clikit import OneLineErrorParser
from clikit.errors import UserError

COMMAND_MODULES: tuple[str, ...] = ("vehicle_sim.commands.run", "vehicle_sim.commands.demo")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="vehicle-sim",
        description=(
            "Simulated quadrotor(s) for Formation SITL: 6-DOF dynamics, motors, Dryden wind "
            "and onboard integral-backstepping or PID control, speaking MAVLink like PX4 or ArduPilot."
        ),
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"vehicle-sim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
