"""A program of subcommands (``gcs``, ``vehicle-sim``): its parser and its ``main``.

Each subcommand lives in a module exposing ``register(subparsers)``, which adds its parser and sets
``func`` (a callable taking the parsed namespace and returning the exit status). Errors the user
can fix are raised as :class:`clikit.errors.UserError` and printed as one line.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from clikit.errors import UserError
from clikit.parser import OneLineErrorParser

#: Exit status after Ctrl-C (128 + SIGINT), as shells report it.
EXIT_INTERRUPTED = 130


def build_program_parser(prog: str, description: str, command_modules: Sequence[str]) -> argparse.ArgumentParser:
    """``prog``'s parser: ``-v/--verbose`` and the subcommands the modules register, in their order."""
    parser = OneLineErrorParser(prog=prog, description=description)
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in command_modules:
        importlib.import_module(name).register(sub)
    return parser


def run_program(parser: argparse.ArgumentParser, argv: list[str] | None, *, say_interrupted: bool) -> int:
    """Parse ``argv`` and run the subcommand: its exit status; 2 (help or a one-line error) without a
    subcommand or for a :class:`UserError`; 130 after Ctrl-C (said on stderr with ``say_interrupted``)."""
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
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if say_interrupted:
            print(f"{parser.prog} {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
