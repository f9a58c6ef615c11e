"""``gcs simulate`` on a local two-worker Dask cluster against one process, with a worker killed.

Flies ``gcs simulate MISSION --seeds 1-N`` (default the 5-vehicle thesis mission, 200 seeds) twice:
once in one process, once with ``--cluster`` on a ``distributed.LocalCluster`` of two worker
processes on loopback, one of which is SIGKILLed while it flies a batch (the first worker seen
busy). Prints one JSON document: per run the wall time and exit status, the worker killed and when,
how many seeds' reports are identical between the two runs (everything in ``report.json`` but the
wall time and the simulator's timing block), and which seeds differ, if any.

It is a benchmark, not a test: nothing is asserted (``tests/formation_mc/test_cluster.py`` tests
the same with 24 seeds). Usage::

    python bench/simulate_cluster.py [--seeds 200] [--batch 25] [--mission missions/thesis_5quad.toml]
        [--out bench/results/simulate_cluster.json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _simulate(mission: Path, seeds: int, batch: int, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gcs",
            "simulate",
            str(mission),
            "--seeds",
            f"1-{seeds}",
            "--batch",
            str(batch),
            "--out",
            str(out),
            "-q",
            *extra,
        ],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
    )


def _reports(out: Path, seeds: int) -> dict[int, dict]:
    def flight(d: dict) -> dict:  # what depends on the seed alone, not on the wall clock or the batch
        return {k: v for k, v in d.items() if k not in ("wall_time_s", "simulator")}

    return {
        s: flight(json.loads((out / f"seed_{s:04d}" / "report.json").read_text()))
        for s in range(1, seeds + 1)
        if (out / f"seed_{s:04d}" / "report.json").is_file()
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=200, help="seeds 1..N (default 200)")
    ap.add_argument("--batch", type=int, default=25, help="seeds per batch (task) (default 25)")
    ap.add_argument("--mission", type=Path, default=ROOT / "missions" / "thesis_5quad.toml")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per run, wall s")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args()
    import distributed

    result: dict = {
        "mission": args.mission.name,
        "seeds": args.seeds,
        "batch": args.batch,
        "cpus": os.cpu_count(),
        "loadavg_start": list(os.getloadavg()),
    }
    with tempfile.TemporaryDirectory(prefix="simulate-cluster-") as tmp:
        tmp_path = Path(tmp)
        print(f"one process: {args.seeds} seeds ...", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        one = _simulate(args.mission, args.seeds, args.batch, tmp_path / "one_process")
        _, err = one.communicate(timeout=args.timeout)
        result["one_process"] = {
            "exit_status": one.returncode,
            "wall_s": round(time.monotonic() - t0, 2),
            "last_line": err.strip().splitlines()[-1] if err.strip() else "",
        }
        print(f"two-worker cluster: {args.seeds} seeds, one worker killed mid-batch ...", file=sys.stderr, flush=True)
        with (
            distributed.LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
            ) as cluster,
            distributed.Client(cluster) as client,
        ):
            t0 = time.monotonic()
            run = _simulate(
                args.mission, args.seeds, args.batch, tmp_path / "cluster", "--cluster", cluster.scheduler_address
            )
            lines: list[str] = []
            reader = threading.Thread(target=lambda: lines.extend(run.stderr), daemon=True)
            reader.start()
            killed, killed_at_s = None, None
            deadline = time.monotonic() + 300.0
            while killed is None and time.monotonic() < deadline and run.poll() is None:  # bounded
                busy = [w for w, tasks in client.processing().items() if tasks]
                if busy:
                    pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                    time.sleep(0.5)  # well into its batch
                    os.kill(pid, signal.SIGKILL)
                    killed, killed_at_s = busy[0], round(time.monotonic() - t0, 2)
                else:
                    time.sleep(0.05)
            run.wait(timeout=args.timeout)
            reader.join(10)
            result["cluster"] = {
                "exit_status": run.returncode,
                "wall_s": round(time.monotonic() - t0, 2),
                "worker_killed": killed,
                "killed_after_s": killed_at_s,
                "last_line": lines[-1].strip() if lines else "",
            }
        a, b = _reports(tmp_path / "one_process", args.seeds), _reports(tmp_path / "cluster", args.seeds)
        result["reports"] = {
            "one_process": len(a),
            "cluster": len(b),
            "identical": sum(1 for s in a if s in b and a[s] == b[s]),
            "differing_seeds": sorted(s for s in set(a) | set(b) if a.get(s) != b.get(s)),
        }
    result["loadavg_end"] = list(os.getloadavg())
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", "utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
