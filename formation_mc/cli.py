"""``python -m formation_mc MISSION`` (``gcs simulate``): Monte-Carlo runs of a mission, the edge.

Parses the options, flies the seeds in batches (in this process, on a local Dask cluster of
``--jobs`` worker processes, or on the Dask cluster at ``--cluster``), writes ``DIR/seed_<n>/report.json`` per seed and
``DIR/summary.json`` / ``DIR/summary.md``, and shows progress on stderr.
Exit status: 0 only if every seed converged (and completed, no vehicle lost),
1 otherwise, 2 for bad input (one line on stderr), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import time
from pathlib import Path
from typing import TextIO

from clikit import OneLineErrorParser
from clikit.errors import UserError
from gcs.commands._help import DefaultsHelpFormatter
from gcs.commands.simulate import CLUSTER_CONNECT_TIMEOUT_S, add_arguments

PROG = "gcs simulate"

DESCRIPTION = (
    "Fly MISSION once per seed in one process, without MAVLink or sockets: the ground station's "
    "cores (mission file, virtual-structure coordinator, phases, separation guard, convergence rule, "
    "report) drive the simulator's cores (dynamics, IB/PID controllers at their own rates, Dryden "
    "wind), the vehicles of many seeds stepped together as one batch. Writes DIR/seed_<n>/report.json "
    "per seed (the fields of `gcs run`'s report.json; times from arming, no MAVLink counts) and "
    "DIR/summary.json + DIR/summary.md (per-metric mean, std, min, p5, p50, p95, max across seeds and "
    "how many converged). Models PX4 vehicles (vehicle-sim's setpoint smoother and LAND mode) without "
    "link losses or MAVLink latency, flying on their true state (the mission's [simulation] estimator is "
    "ignored: the perfect state). Progress on stderr. Exit status 0 only if "
    "every seed converged, completed and lost no vehicle; 1 otherwise; 2 for bad input."
)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrorParser(prog=PROG, description=DESCRIPTION, formatter_class=DefaultsHelpFormatter)
    add_arguments(p)
    return p


def _fly_reports(mission, base, seeds, controller, wind, progress=None) -> list[dict]:
    """Fly one batch of ``base`` (the mission with the overrides) and return each seed's report.json
    content, in seed order. Top level and returning small dicts: it also runs in ``--jobs`` workers."""
    from formation_mc.engine import fly_batch
    from formation_mc.reports import mission_for, seed_report

    t0 = time.monotonic()
    flights = fly_batch(base, seeds, progress=progress)
    wall_s = time.monotonic() - t0
    sim = {
        "kind": "formation_mc",
        "batch_seeds": len(seeds),
        "batch_wall_time_s": wall_s,
        "realtime_factor_batch": sum(f.sim_time_s for f in flights) / wall_s if wall_s > 0 else None,
    }
    share = wall_s / max(len(flights), 1)
    return [seed_report(mission_for(mission, f.seed, controller, wind), f, share, sim) for f in flights]


class _Progress:
    """Progress lines on stderr, at most about one per wall second (plus one per finished batch)."""

    def __init__(self, total: int, stream: TextIO, quiet: bool) -> None:
        self.total, self.stream, self.quiet = total, stream, quiet
        self.done = 0
        self.t0 = time.monotonic()
        self._last = -1.0

    def line(self, text: str, force: bool = False) -> None:
        now = time.monotonic()
        if self.quiet or (not force and now - self._last < 1.0):
            return
        self._last = now
        print(text, file=self.stream, flush=True)

    def seeds_done(self, k: int) -> None:
        self.done += k
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        self.line(f"[{elapsed:7.1f} s] seeds {self.done}/{self.total} done, ETA {eta:.0f} s", force=True)

    def in_batch(self, label: str, p) -> None:
        elapsed = time.monotonic() - self.t0
        self.line(
            f"[{elapsed:7.1f} s] {label}: mission time {p.mission_time_s:5.1f} s, of its {p.seeds_total} "
            f"seeds {p.seeds_converged} converged, {p.seeds_done} landed; seeds {self.done}/{self.total} done"
        )


@contextlib.contextmanager
def cluster_client(
    address: str | None, jobs: int, stream: TextIO, quiet: bool, timeout_s: float = CLUSTER_CONNECT_TIMEOUT_S
):
    """A Dask client of the cluster at ``address`` (tried for ``timeout_s`` of wall time), or of a
    local cluster of ``jobs`` worker processes on loopback (closed, with its workers, on leaving)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UserError("--jobs/--cluster need Dask distributed: pip install 'dask[distributed]'") from None
    if address is not None:
        try:
            client = Client(address, timeout=timeout_s)
        except (OSError, TimeoutError) as exc:
            raise UserError(f"--cluster {address}: cannot reach the scheduler: {exc}") from None
        with client:
            if not quiet:
                workers = len(client.scheduler_info().get("workers", {}))
                print(f"cluster {address}: {workers} worker(s)", file=stream, flush=True)
            yield client
        return
    with (
        LocalCluster(
            n_workers=jobs,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def run(args: argparse.Namespace, stream: TextIO = sys.stderr) -> int:
    from formation_mc.engine import check_supported
    from formation_mc.reports import mission_for, summarise, summary_markdown
    from formation_mc.seeds import parse_seeds
    from gcs.mission import Controller, WindIntensity, load_mission

    mission = load_mission(args.mission)
    try:
        seeds = parse_seeds(args.seeds) if args.seeds is not None else (mission.simulation.seed,)
    except ValueError as exc:
        raise UserError(f"--seeds {args.seeds!r}: {exc}") from None
    if not 1 <= args.jobs <= 64:
        raise UserError(f"--jobs must be in 1..64, got {args.jobs}")
    if not 1 <= args.batch <= 10_000:
        raise UserError(f"--batch must be in 1..10000, got {args.batch}")
    if not 0.1 <= args.cluster_timeout <= 3600:
        raise UserError(f"--cluster-timeout must be in 0.1..3600 s, got {args.cluster_timeout:g}")
    controller = None if args.controller is None else Controller(args.controller)
    wind = None if args.wind is None else WindIntensity(args.wind)
    base = mission_for(mission, mission.simulation.seed, controller, wind)
    check_supported(base)
    if mission.simulation.params:  # autopilot parameters: the in-process model has no parameter store
        names = ", ".join(name for name, _ in mission.simulation.params)
        stream.write(
            f"warning: {mission.source}: simulation.params ({names}) not applied: gcs simulate "
            f"models the vehicles without autopilot parameters (gcs run sets them)\n"
        )
    out = args.out if args.out is not None else Path("runs") / f"{mission.name}_mc"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create the output directory: {exc.strerror}") from None

    chunk = max(1, min(args.batch, -(-len(seeds) // args.jobs)))
    chunks = [list(seeds[i : i + chunk]) for i in range(0, len(seeds), chunk)]
    progress = _Progress(len(seeds), stream, args.quiet)
    reports: dict[int, dict] = {}
    started = time.monotonic()

    def write(batch_reports: list[dict]) -> None:
        for rep in batch_reports:
            d = out / f"seed_{rep['seed']:04d}"
            d.mkdir(parents=True, exist_ok=True)
            (d / "report.json").write_text(json.dumps(rep, indent=2, allow_nan=False) + "\n", "utf-8")
            reports[rep["seed"]] = rep
        progress.seeds_done(len(batch_reports))

    if args.jobs == 1 and args.cluster is None:
        for k, c in enumerate(chunks):
            label = f"batch {k + 1}/{len(chunks)}"
            write(
                _fly_reports(
                    mission, base, c, controller, wind, progress=lambda p, label=label: progress.in_batch(label, p)
                )
            )
    else:
        with cluster_client(args.cluster, args.jobs, stream, args.quiet, args.cluster_timeout) as client:
            from distributed import as_completed

            # One task per batch, named by its seeds: the scheduler flies a batch again on another
            # worker when the one flying it dies (the results are the same: each seed's flight
            # depends on its seed alone).
            futures = [
                client.submit(
                    _fly_reports,
                    mission,
                    base,
                    c,
                    controller,
                    wind,
                    pure=False,
                    key=f"formation_mc-seeds-{c[0]}-{c[-1]}-{k}",
                )
                for k, c in enumerate(chunks)
            ]
            try:
                for fut in as_completed(futures):
                    write(fut.result())
            except BaseException:
                client.cancel(futures)
                raise
    wall_s = time.monotonic() - started
    ordered = [reports[s] for s in seeds]
    summary = summarise(ordered, wall_s)
    summary["jobs"] = args.jobs
    summary["cluster"] = args.cluster
    summary["batch"] = chunk
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", "utf-8")
    (out / "summary.md").write_text(summary_markdown(summary), "utf-8")
    rtf = summary["realtime_factor"]
    print(
        f"{PROG}: {summary['converged']} of {summary['n_seeds']} seeds converged "
        f"({summary['success']} fully successful); {summary['sim_time_s_total']:.0f} mission s in "
        f"{wall_s:.1f} wall s ({rtf:.0f}x real time); wrote {out / 'summary.md'}",
        file=stream,
        flush=True,
    )
    return 0 if summary["success"] == summary["n_seeds"] else 1


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except UserError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["add_arguments", "build_parser", "main", "run"]
