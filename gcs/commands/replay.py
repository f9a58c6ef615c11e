"""``gcs replay FILE --to URL [--rate X]``: re-send a recorded flight on a MAVLink link."""

from __future__ import annotations

import argparse
from pathlib import Path

from gcs.commands._help import DefaultsHelpFormatter


def _rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--rate: {text!r} is not a number") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"--rate must be >= 0 (0: as fast as possible), got {text}")
    return value


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "replay",
        help="re-send the recorded vehicle traffic of a flight log on a MAVLink link",
        description=(
            "Send the MAVLink frames recorded on /mavlink/raw again, byte for byte and with their "
            "recorded spacing, so QGroundControl or MAVProxy listening on the link shows the flight "
            "again. Example: gcs replay run/flight.mcap --to udpout:127.0.0.1:14550 --rate 2"
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("file", type=Path, help="flight log (.mcap)")
    p.add_argument(
        "--to",
        required=True,
        metavar="URL",
        help="pymavlink connection URL to send to (udpout:HOST:PORT, tcp:HOST:PORT, serial device)",
    )
    p.add_argument("--rate", type=_rate, default=1.0, help="playback speed factor; 0 = as fast as possible")
    p.add_argument(
        "--direction",
        choices=("rx", "tx", "both"),
        default="rx",
        help="rx: the vehicles' traffic (default); tx: the ground station's; both",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from gcs.link.messages import Direction
    from gcs.recording.replay import replay_log

    direction = None if args.direction == "both" else Direction(args.direction)
    res = replay_log(args.file, args.to, rate=args.rate, direction=direction)
    print(f"sent {res.frames} frames ({res.log_span_s:.1f} s of flight) to {args.to}")
    return 0
