"""``gcs relay --listen URL --to URL [faults]``: a fault-injecting UDP relay between a vehicle and a ground station."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys

EPILOG = """\
Each side is a UDP connection URL. udpin:HOST:PORT binds HOST:PORT and sends to whoever
last sent to it (the peer is learned, as MAVLink tools do); udpout:HOST:PORT sends to
HOST:PORT from an ephemeral port and takes the replies there. Until a side has a peer,
datagrams towards it are dropped and counted (dropped_no_peer).

With the project's defaults (vehicle i sends udpout to 127.0.0.1:14540+i), put a relay in
front of vehicle i like this (P_v: the port the vehicle sends to, P_g: the ground station's):

  vehicle-sim run --sysid 1 --mavlink udpout:127.0.0.1:P_v
  gcs relay --listen udpin:127.0.0.1:P_v --to udpout:127.0.0.1:P_g --loss 0.1 --delay-ms 50
  gcs fly MISSION --vehicle udpin:127.0.0.1:P_g

Faults apply to both directions, each with its own random stream from --seed. Delays are
in the vehicles' simulated time: with --speedup S a delay D takes D/S wall seconds.
Statistics (in, out, dropped, duplicated, reordered per direction) are printed to stderr
as one JSON line every --stats-interval wall seconds and on exit. SIGUSR1 toggles a
blackout (100 % loss, both directions), e.g. to trigger a vehicle's link-loss failsafe:
  kill -USR1 <relay pid>
Runs until SIGINT/SIGTERM.
"""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "relay",
        help="fault-injecting UDP relay (loss, delay, jitter, duplicates, reordering) for testing links",
        description=(
            "Forward MAVLink UDP datagrams both ways between the --listen side and the --to side,\n"
            "dropping, delaying, duplicating and reordering them at random (seeded)."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--listen",
        required=True,
        metavar="URL",
        help="side one, usually where the vehicle sends: udpin:HOST:PORT (or udpout:HOST:PORT)",
    )
    p.add_argument(
        "--to",
        required=True,
        metavar="URL",
        help="side two, usually the ground station: udpout:HOST:PORT (or udpin:HOST:PORT)",
    )
    p.add_argument("--loss", type=float, default=0.0, metavar="P", help="drop probability per datagram (default 0)")
    p.add_argument("--delay-ms", type=float, default=0.0, metavar="D", help="one-way delay, ms (default 0)")
    p.add_argument(
        "--jitter-ms",
        type=float,
        default=0.0,
        metavar="J",
        help="delay varies uniformly by +-J ms, order kept (default 0)",
    )
    p.add_argument(
        "--duplicate",
        type=float,
        default=0.0,
        metavar="P",
        help="probability a datagram is delivered twice (default 0)",
    )
    p.add_argument(
        "--reorder",
        type=float,
        default=0.0,
        metavar="P",
        help="probability a datagram is overtaken by the next one (default 0)",
    )
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="S",
        help="the vehicles' simulated seconds per wall second; delays are simulated time (default 1)",
    )
    p.add_argument(
        "--stats-interval",
        type=float,
        default=5.0,
        metavar="S",
        help="print statistics every S wall seconds, 0 for only at exit (default 5)",
    )
    p.set_defaults(func=run)


def _config(args):
    from clikit.errors import UserError
    from gcs.relay import FaultConfig

    for name in ("loss", "duplicate", "reorder"):
        value = getattr(args, name)
        if not 0.0 <= value <= 1.0:
            raise UserError(f"--{name} must be a probability in 0..1, got {value:g}")
    for name in ("delay_ms", "jitter_ms"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value >= 0.0):
            raise UserError(f"--{name.replace('_', '-')} must be >= 0 ms, got {value:g}")
    if not (math.isfinite(args.speedup) and args.speedup > 0.0):
        raise UserError(f"--speedup must be > 0, got {args.speedup:g}")
    if not (math.isfinite(args.stats_interval) and args.stats_interval >= 0.0):
        raise UserError(f"--stats-interval must be >= 0 s, got {args.stats_interval:g}")
    return FaultConfig(
        loss=args.loss,
        delay_s=args.delay_ms / 1000.0,
        jitter_s=args.jitter_ms / 1000.0,
        duplicate=args.duplicate,
        reorder=args.reorder,
    )


def _print_stats(relay) -> None:
    print(json.dumps({"relay_stats": relay.stats()}), file=sys.stderr, flush=True)


async def _serve(args, config) -> None:
    import signal

    from clikit.errors import UserError
    from gcs.clock import ScaledClock
    from gcs.relay import UdpRelay

    try:
        relay = UdpRelay(args.listen, args.to, config, seed=args.seed, clock=ScaledClock(args.speedup))
    except ValueError as exc:
        raise UserError(str(exc)) from None
    try:
        await relay.open()
    except OSError as exc:
        raise UserError(f"cannot bind {args.listen} / {args.to}: {exc.strerror or exc}") from None
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    def toggle_blackout() -> None:
        on = not any(ch.blackout for ch in relay.channels.values())
        relay.set_blackout(None, on)
        print(f"gcs relay: blackout {'ON (100 % loss both ways)' if on else 'OFF'}", file=sys.stderr, flush=True)

    loop.add_signal_handler(signal.SIGUSR1, toggle_blackout)
    host, port = relay.listen_address
    print(
        f"gcs relay: listening on {host}:{port}, to side on {relay.to_address[0]}:{relay.to_address[1]}",
        file=sys.stderr,
        flush=True,
    )
    try:
        interval = args.stats_interval if args.stats_interval > 0 else None
        while not stop.is_set():
            try:
                await asyncio.wait_for(stop.wait(), interval)
            except asyncio.TimeoutError:
                _print_stats(relay)
    finally:
        await relay.close()
        _print_stats(relay)


def run(args) -> int:
    config = _config(args)
    asyncio.run(_serve(args, config))
    return 0
