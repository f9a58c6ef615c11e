"""``vehicle-sim`` command line: the simulator's edge.

Subcommands live in modules exposing ``register(subparsers)`` (see
``COMMAND_MODULES`` and :mod:`clikit.program`).
"""

from __future__ import annotations

import argparse
import sys

from clikit.program import build_program_parser, run_program

COMMAND_MODULES: tuple[str, ...] = ("vehicle_sim.commands.run", "vehicle_sim.commands.demo")


def build_parser() -> argparse.ArgumentParser:
    return build_program_parser(
        "vehicle-sim",
        "Simulated quadrotor(s) for Formation SITL: 6-DOF dynamics, motors, Dryden wind "
        "and onboard integral-backstepping or PID control, speaking MAVLink like PX4 or ArduPilot.",
        COMMAND_MODULES,
    )


def main(argv: list[str] | None = None) -> int:
    return run_program(build_parser(), argv, say_interrupted=False)


if __name__ == "__main__":
    sys.exit(main())
