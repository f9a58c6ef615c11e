"""``gcs recover FILE [--out FILE]``: make an unfinished flight log complete and indexed."""

from __future__ import annotations

from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "recover",
        help="turn an unfinished MCAP log (killed ground station) into a complete, indexed one",
        description=(
            "Scan an MCAP flight log from the start, keep every complete record whose CRC checks "
            "(schemas, channels, messages of complete chunks, metadata), stop at the first truncated or "
            "corrupt record, and write a new file with data end, summary, indexes and footer. "
            "The recorder flushes a chunk at least twice a second, so a killed run loses under a second."
        ),
    )
    p.add_argument("file", type=Path, help="the unfinished .mcap file")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="recovered file to write (default: FILE with '.recovered.mcap' in place of '.mcap')",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from gcs.recording.recover import recover_mcap

    out = args.out if args.out is not None else args.file.with_name(args.file.stem + ".recovered.mcap")
    res = recover_mcap(args.file, out)
    state = "was already complete" if res.was_complete else f"was unfinished ({res.stop_reason})"
    print(
        f"{args.file} {state}: kept {res.messages} messages in {res.chunks} chunks, "
        f"{res.channels} channels, {res.schemas} schemas, {res.metadata} metadata records; "
        f"dropped {res.bytes_dropped} trailing bytes"
    )
    print(f"wrote {out}")
    return 0
