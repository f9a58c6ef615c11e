"""``gcs export-tlog FILE OUT.tlog``: a telemetry log for MAVProxy, MAVExplorer, Mission Planner."""

from __future__ import annotations

from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export-tlog",
        help="export the raw MAVLink frames of a flight log to a .tlog",
        description=(
            "Write the exact MAVLink frames recorded on /mavlink/raw (both directions, in log-time "
            "order) as a telemetry log: each frame preceded by its time as an 8-byte big-endian count "
            "of microseconds since the Unix epoch. MAVProxy, MAVExplorer, Mission Planner and "
            "pymavlink's mavlink_connection() read it."
        ),
    )
    p.add_argument("file", type=Path, help="flight log (.mcap)")
    p.add_argument("out", type=Path, help="telemetry log to write (.tlog)")
    p.add_argument(
        "--direction",
        choices=("rx", "tx", "both"),
        default="both",
        help="export only frames received from (rx) or sent to (tx) the vehicles",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from gcs.link.messages import Direction
    from gcs.recording.tlog import export_tlog

    direction = None if args.direction == "both" else Direction(args.direction)
    n = export_tlog(args.file, args.out, direction)
    print(f"wrote {n} frames to {args.out}")
    return 0
