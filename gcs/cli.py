"""``gcs`` command line: the ground station's edge.

Each subcommand lives in its own module under :mod:`gcs.commands` exposing
``register(subparsers)`` (:mod:`clikit.program`).
"""

from __future__ import annotations

import argparse
import sys

from clikit.program import build_program_parser, run_program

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
    return build_program_parser(
        "gcs",
        "Formation SITL ground station: flies a formation of MAVLink vehicles "
        "(simulated or real PX4/ArduPilot) with the virtual-structure coordinator "
        "and logs everything to MCAP for Foxglove.",
        COMMAND_MODULES,
    )


def main(argv: list[str] | None = None) -> int:
    return run_program(build_parser(), argv, say_interrupted=True)


if __name__ == "__main__":
    sys.exit(main())
