"""``gcs`` command line: the ground station's edge.

Each subcommand lives in its own module under :mod:`gcs.commands` exposing
``register(subparsers)``, which adds its parser and sets ``func`` (a callable
taking the parsed namespace and returning the exit status). Errors the user
can fix are raised as :class:`clikit.errors.UserError` and printed as one line.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from clikit import OneLineErrorParser
from clikit.errors import UserError

# Modules that register subcommands, in the order `gcs --help` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "gcs.commands.run",
    "gcs.commands.fly",
    "gcs.commands.report",
    "gcs.commands.recover",
    "gcs.commands.export_tlog",
    "gcs.commands.replay",
    "gcs.commands.relay",
    "gcs.commands.simulate",
)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="gcs",
        description=(
            "Formation SITL ground station: flies a formation of MAVLink vehicles "
            "(simulated or real PX4/ArduPilot) with the virtual-structure coordinator "
            "and logs everything to MCAP for Foxglove."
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
        print(f"gcs {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gcs {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
