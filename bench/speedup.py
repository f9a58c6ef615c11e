"""Faster than real time over MAVLink: the 5-vehicle thesis mission at speed-up 1 and at S.

Target: ``gcs run missions/thesis_5quad.toml`` at >= 20x real time with RMS
results within 10 % of the speed-up-1 run. Every run is the real command
(vehicle-sim processes on loopback, full MCAP logging, figures off), same
seed; each prints its own ``report.json``. Two speed-up-1 runs are flown: the
default one (lockstep, as at every speed-up: the simulators wait for the
setpoints, see ``vehicle_sim.runtime``), which is "the speed-up-1 run" of the
target (``rms_rel_diff``, ``rms_within_10_percent``), and one with
``--no-lockstep`` (simulators paced by the wall clock alone), which the fast
runs are compared with too (``rms_rel_diff_free_running``: its errors include
its own setpoint jitter, so it differs from the lockstep 1x run as much).
Printed per run (JSON, asserts nothing):

* ``achieved_speedup``: simulated seconds of the whole mission (first vehicle
  heard to disarm) / its wall seconds, from report.json (``startup_wall_s``,
  the simulators' start before that, is not counted: the clock has no vehicle
  to follow then and runs at the nominal speed-up, which would bias the figure);
* ``rms``: per vehicle and the mean over vehicles of the SPEC §6 tracking
  RMS (phi, theta, psi rad; x, y, z m), and for the fast run each mean's
  relative difference to the speed-up-1 run (``rms_rel_diff``, 0.10 = 10 %);
* ``setpoint_gap_ms``: p50/p95/max of the mission-time gaps between
  consecutive setpoints to vehicle 1 during the formation (50 Hz = 20 ms),
  read from the log (``/mavlink/1/tx/SET_POSITION_TARGET_LOCAL_NED``), and
  ``max_inside``, the largest without the stream's first and last ten (the
  last setpoint can follow the stream's end by a few hundred ms: the land
  transition, not a gap in the stream);
* ``left_setpoint_control``: how often a vehicle fell out of OFFBOARD (PX4's
  setpoint-loss failsafe, ``COM_OF_LOSS_T`` = 1 s of simulated time, i.e.
  50 ms of wall time at 20x) and was asked back, from the ``/log`` channel.

Every fast run is flown twice, one after the other: as ``gcs run`` does by default (the ground station
and the simulator process pinned to a CPU each, ``cpu_affinity``) and with ``--no-pin-cpus``
(``pin_cpus`` false), which shows what the pinning gives; ``--repeat N`` flies the pairs N times in
alternating order, and ``summary`` gives the medians per speed-up and pinning, the largest RMS
difference and how many of the runs met the target.

Usage: ``python bench/speedup.py [--speedup 10 20] [--repeat N] [--vehicles-per-process 5] [--out DIR]``

``cpu_ms_per_20ms_simulated``: CPU milliseconds of the ground station and of the simulator
processes per 20 ms of simulated time while setpoints stream (Linux /proc, sampled every 0.1 s).

``yardstick_ms`` (before and after the flights; each run's ``yardstick_ms_before`` right before
that flight): CPU milliseconds of a fixed pure-Python workload
(JSON encoding and dict churn, median of five). A shared machine's speed can change by up to two
within minutes, and every figure above scales with it: compare runs by their yardsticks. It misses
part of the slowness (system calls and wake-ups cost more in some stretches than others): the
free-running 1x run's ``cpu_ms_per_20ms_simulated`` is the better yardstick of a run's own stretch.

A fast run's own speed is ``achieved_speedup`` (the whole mission, first vehicle heard to disarm) and
``formation_speedup`` (simulated over wall seconds of the setpoint stream, from the log: the
phase lockstep paces).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "thesis_5quad.toml"
AXES = ("phi", "theta", "psi", "x", "y", "z")


def fly(
    speedup: float, per_process: int, out: Path, seed: int, lockstep: bool | None = None, pin_cpus: bool = True
) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "gcs",
        "run",
        str(MISSION),
        "--speedup",
        f"{speedup:g}",
        "--seed",
        str(seed),
        "--vehicles-per-process",
        str(per_process),
        "--base-port",
        "0",
        "--out",
        str(out),
        "--no-figures",
        "-q",
    ]
    if lockstep is not None:
        cmd.append("--lockstep" if lockstep else "--no-lockstep")
    if not pin_cpus:
        cmd.append("--no-pin-cpus")
    t0 = time.monotonic()
    with tempfile.TemporaryFile() as output:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=output, stderr=subprocess.STDOUT)
        cpu_samples = sample_cpu(proc, timeout_s=900.0)
    wall = time.monotonic() - t0
    report = json.loads((out / "report.json").read_text())
    rms = {str(k): v["rms"] for k, v in report["vehicles"].items()}
    mean = {a: float(np.mean([r[a] for r in rms.values() if r.get(a) is not None])) for a in AXES}
    return {
        "speedup_requested": speedup,
        "lockstep": report.get("lockstep", False),
        "pin_cpus": pin_cpus,
        "cpu_affinity": report.get("cpu_affinity"),
        "vehicles_per_process": per_process,
        "exit_status": proc.returncode,
        "converged": report["formation"]["converged"],
        "sim_s": round(report["sim_time_s"], 2),
        "wall_s": round(report["wall_time_s"], 2),
        "startup_wall_s": None if report.get("startup_wall_s") is None else round(report["startup_wall_s"], 2),
        "command_wall_s": round(wall, 2),
        "achieved_speedup": round(report["sim_time_s"] / report["wall_time_s"], 2),
        "rms_mean": {a: round(v, 5) for a, v in mean.items()},
        "rms": {k: {a: round(r[a], 5) for a in AXES if r.get(a) is not None} for k, r in rms.items()},
        "setpoint_gap_ms": setpoint_gaps(out / "flight.mcap"),
        "formation_speedup": stream_speedup(out / "flight.mcap"),
        "log_span_s": round(log_span_s(out / "flight.mcap"), 2),
        "left_setpoint_control": count_log(out / "flight.mcap", "left setpoint control"),
        "cpu_ms_per_20ms_simulated": stream_cpu(cpu_samples, out / "flight.mcap"),
    }


def yardstick_ms() -> float:
    """CPU ms of a fixed pure-Python workload, median of five (see the module docstring)."""

    def work() -> int:
        table: dict[int, str] = {}
        for i in range(20_000):
            table[i % 97] = json.dumps({"i": i, "x": math.sqrt(i), "name": f"v{i}"})
        return len(table)

    times = []
    for _ in range(5):
        t0 = time.thread_time()
        work()
        times.append(time.thread_time() - t0)
    return round(statistics.median(times) * 1000.0, 2)


def setpoint_gaps(mcap_path: Path) -> dict:
    from mcap.reader import make_reader

    boot_ms = []
    with open(mcap_path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/mavlink/1/tx/SET_POSITION_TARGET_LOCAL_NED"]):
            boot_ms.append(json.loads(msg.data)["time_boot_ms"])
    gaps = np.diff(np.array(boot_ms, dtype=float))
    if gaps.size == 0:
        return {"samples": 0}
    inside = gaps[10:-10]  # without the stream's first and last setpoints (the engage and land transitions)
    return {
        "samples": int(gaps.size),
        "p50": float(np.percentile(gaps, 50)),
        "p95": float(np.percentile(gaps, 95)),
        "max": float(gaps.max()),
        "max_inside": float(inside.max()) if inside.size else None,
    }


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (Linux /proc), None if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(entry.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


def sample_cpu(proc: subprocess.Popen, timeout_s: float, period_s: float = 0.1) -> list[tuple[float, float, float]]:
    """Until ``proc`` exits: ``(wall time s, its CPU s, its children's CPU s)`` every ``period_s``.

    The children (the vehicle-sim processes) are read while they run; the last reading of one that
    has exited is kept.
    """
    samples = []
    last_child: dict[int, float] = {}
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < deadline:
        own = _cpu_s(proc.pid)
        for child in _children(proc.pid):
            c = _cpu_s(child)
            if c is not None:
                last_child[child] = c
        if own is not None:
            samples.append((time.time(), own, sum(last_child.values())))
        time.sleep(period_s)
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    return samples


def wall_of_log(mcap_path: Path):
    """Map log times (s) to wall-clock times (s, the Unix epoch): a ``gcs run`` log is on the
    simulated time line and samples the wall clock on ``/clock/wall`` about once a wall second
    (linear in between). None if the log has fewer than two samples."""
    from mcap.reader import make_reader

    log_t, wall_t = [], []
    with open(mcap_path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/clock/wall"]):
            log_t.append(msg.log_time * 1e-9)
            wall_t.append(json.loads(msg.data)["wall_time_ns"] * 1e-9)
    if len(log_t) < 2:
        return None
    return lambda t: np.interp(t, log_t, wall_t)


def log_span_s(mcap_path: Path) -> float:
    """The log's time span, s (first to last message)."""
    from mcap.reader import make_reader

    with open(mcap_path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    return (stats.message_end_time - stats.message_start_time) * 1e-9


def _setpoint_rows(mcap_path: Path) -> list[tuple[float, float]]:
    """(wall s, vehicle 1's simulated s) of every setpoint sent to vehicle 1."""
    from mcap.reader import make_reader

    to_wall = wall_of_log(mcap_path) or (lambda t: t)  # a log on the wall clock needs no mapping
    rows = []
    with open(mcap_path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/mavlink/1/tx/SET_POSITION_TARGET_LOCAL_NED"]):
            rows.append((float(to_wall(msg.log_time * 1e-9)), json.loads(msg.data)["time_boot_ms"] * 1e-3))
    return rows


def stream_cpu(samples: list[tuple[float, float, float]], mcap_path: Path) -> dict | None:
    """CPU milliseconds of the ground station and of the simulators per 20 ms of simulated time
    while setpoints streamed to vehicle 1 (sample times against the setpoints' wall-clock times)."""
    rows = _setpoint_rows(mcap_path)
    if len(rows) < 2 or len(samples) < 2:
        return None
    t = np.array([s[0] for s in samples])
    inside = (t >= rows[0][0]) & (t <= rows[-1][0])
    if inside.sum() < 2:
        return None
    a, b = np.flatnonzero(inside)[[0, -1]]
    wall_s = samples[b][0] - samples[a][0]
    sim_s = wall_s * (rows[-1][1] - rows[0][1]) / (rows[-1][0] - rows[0][0])  # at the stream's own speed
    per = 0.020 / sim_s * 1000.0
    return {
        "ground_station": round((samples[b][1] - samples[a][1]) * per, 2),
        "simulators": round((samples[b][2] - samples[a][2]) * per, 2),
        "window_wall_s": round(wall_s, 2),
    }


def stream_speedup(mcap_path: Path) -> float | None:
    """Simulated over wall seconds while setpoints streamed to vehicle 1 (their wall times vs stamps)."""
    rows = _setpoint_rows(mcap_path)
    if len(rows) < 2 or rows[-1][0] <= rows[0][0]:
        return None
    return round((rows[-1][1] - rows[0][1]) / (rows[-1][0] - rows[0][0]), 2)


def count_log(mcap_path: Path, needle: str) -> int:
    from mcap.reader import make_reader

    n = 0
    with open(mcap_path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/log"]):
            n += needle in json.loads(msg.data).get("message", "")
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--speedup",
        type=float,
        nargs="+",
        default=[20.0],
        help="speed-ups to compare with the speed-up-1 run (default 20)",
    )
    ap.add_argument(
        "--vehicles-per-process",
        type=int,
        default=5,
        help="vehicles per vehicle-sim process in both runs (default 5: one process)",
    )
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        metavar="N",
        help="fly each fast pinned/unpinned pair N times, in alternating order (default 1)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="keep both runs' logs here")
    opts = ap.parse_args()
    load_before = os.getloadavg()
    yardstick_before = yardstick_ms()
    with tempfile.TemporaryDirectory(prefix="speedup-") as tmp:
        base = opts.out or Path(tmp)
        runs = []
        plan = [(1.0, None, True, "x1"), (1.0, False, True, "x1-free-running")]
        for k in range(max(1, opts.repeat)):
            for s in opts.speedup:  # each pinned run next to an unpinned one: the machine's speed drifts within minutes
                pair = [(s, None, True, f"x{s:g}-{k}"), (s, None, False, f"x{s:g}-unpinned-{k}")]
                plan += pair if k % 2 == 0 else pair[::-1]
        for s, lockstep, pin, name in plan:
            print(
                f"flying at speed-up {s:g}{' (free-running)' if lockstep is False else ''}"
                f"{'' if pin else ' (--no-pin-cpus)'} ...",
                file=sys.stderr,
                flush=True,
            )
            before_ms = yardstick_ms()  # the machine's speed right before this flight: it drifts within minutes
            runs.append(fly(s, opts.vehicles_per_process, base / name, opts.seed, lockstep, pin))
            runs[-1]["yardstick_ms_before"] = before_ms
            print(json.dumps(runs[-1]), file=sys.stderr, flush=True)

    def rel(fast: dict, slow: dict) -> dict:
        return {
            a: round((fast["rms_mean"][a] - slow["rms_mean"][a]) / slow["rms_mean"][a], 3)
            for a in AXES
            if slow["rms_mean"][a] > 0
        }

    one, free = runs[0], runs[1]
    for fast in runs[2:]:
        fast["rms_rel_diff"] = rel(fast, one)
        fast["rms_within_10_percent"] = all(abs(v) <= 0.10 for v in fast["rms_rel_diff"].values())
        fast["rms_rel_diff_free_running"] = rel(fast, free)
        fast["rms_within_10_percent_of_free_running"] = all(
            abs(v) <= 0.10 for v in fast["rms_rel_diff_free_running"].values()
        )
        fast["target_met"] = bool(fast["achieved_speedup"] >= 20.0 and fast["rms_within_10_percent"])
        fast["log_span_rel_diff"] = round((fast["log_span_s"] - one["log_span_s"]) / one["log_span_s"], 4)
    free["rms_rel_diff_to_x1"] = rel(free, one)
    summary = []
    for s in opts.speedup:
        for pin in (True, False):
            same = [r for r in runs[2:] if r["speedup_requested"] == s and r["pin_cpus"] is pin]
            summary.append(
                {
                    "speedup_requested": s,
                    "pin_cpus": pin,
                    "runs": len(same),
                    "formation_speedup_median": float(np.median([r["formation_speedup"] for r in same])),
                    "achieved_speedup_median": float(np.median([r["achieved_speedup"] for r in same])),
                    "rms_rel_diff_max": max(max(abs(v) for v in r["rms_rel_diff"].values()) for r in same),
                    "target_met": sum(r["target_met"] for r in same),
                }
            )
    print(
        json.dumps(
            {
                "mission": str(MISSION.relative_to(ROOT)),
                "cpu_count": os.cpu_count(),
                "loadavg_before": load_before,
                "loadavg_after": os.getloadavg(),
                "yardstick_ms": {"before": yardstick_before, "after": yardstick_ms()},
                "target": ">= 20x, RMS within 10 % of speed-up 1",
                "summary": summary,
                "runs": runs,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
