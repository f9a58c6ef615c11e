"""Which cluster engine ``gcs simulate`` runs on: Dask distributed against Ray, on this machine.

For each engine that is installed, on a local cluster of two worker processes on loopback:

* ``startup_s``: from asking for the cluster to the first task's result;
* ``overhead_ms_per_task``: 200 empty tasks, wall time per task beyond doing nothing;
* ``batches_s``: 8 CPU-bound tasks of about 0.5 s each (numpy), against the 2 s two workers need;
* ``recovered``: one worker killed (SIGKILL) while those 8 run: every result still arrives;
* ``rss_mb``: the resident memory of the engine's processes while idle.

It is a benchmark, not a test: it prints one JSON document (``--out FILE`` writes it too).
Ray is measured only with ``--with-ray``, in an environment that has it (``pip install ray``; it is
not a dependency of the project): its local cluster talks over the machine's own network address,
not loopback alone. Usage::

    python bench/cluster.py [--with-ray] [--out bench/results/cluster.json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time

import numpy as np

N_TASKS_SMALL = 200
N_BATCHES = 8
BATCH_WORK_S = 0.5


def busy(seconds: float) -> float:
    """About ``seconds`` of numpy work on one core; returns a checksum."""
    t0 = time.perf_counter()
    acc = 0.0
    a = np.random.default_rng(0).standard_normal((200, 200))
    while time.perf_counter() - t0 < seconds:
        acc += float((a @ a).trace())
    return acc


def nothing(x: int) -> int:
    return x


def _rss_mb(pids: list[int]) -> float:
    total = 0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += int(line.split()[1])
        except OSError:
            pass
    return round(total / 1024.0, 1)


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().split(")")[-1].split()
                if int(fields[1]) == pid:
                    out.append(int(entry))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _descendants(pid: int) -> list[int]:
    todo, seen = [pid], []
    while todo:
        p = todo.pop()
        for c in _children(p):
            if c not in seen:
                seen.append(c)
                todo.append(c)
    return seen


def bench_dask() -> dict:
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        return {"installed": False}
    t0 = time.perf_counter()
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        client.submit(nothing, 0).result()
        out: dict = {"installed": True, "startup_s": round(time.perf_counter() - t0, 2)}
        t0 = time.perf_counter()
        client.gather(client.map(nothing, range(N_TASKS_SMALL)))
        out["overhead_ms_per_task"] = round((time.perf_counter() - t0) / N_TASKS_SMALL * 1e3, 3)
        out["rss_mb"] = _rss_mb([os.getpid(), *_descendants(os.getpid())])
        t0 = time.perf_counter()
        client.gather(client.map(busy, [BATCH_WORK_S] * N_BATCHES, pure=False))
        out["batches_s"] = round(time.perf_counter() - t0, 2)
        futures = client.map(busy, [BATCH_WORK_S] * N_BATCHES, key=[f"kill-{i}" for i in range(N_BATCHES)])
        time.sleep(BATCH_WORK_S * 0.6)
        victim = next(iter(client.run(os.getpid).values()))  # a worker process (its nanny restarts it)
        os.kill(victim, signal.SIGKILL)
        results = client.gather(futures)
        out["recovered"] = len(results) == N_BATCHES
    return out


def bench_ray() -> dict:
    try:
        import ray
    except ImportError:
        return {"installed": False}
    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        remote_nothing = ray.remote(nothing)
        remote_busy = ray.remote(max_retries=3)(busy)
        ray.get(remote_nothing.remote(0))
        out: dict = {"installed": True, "startup_s": round(time.perf_counter() - t0, 2)}
        t0 = time.perf_counter()
        ray.get([remote_nothing.remote(i) for i in range(N_TASKS_SMALL)])
        out["overhead_ms_per_task"] = round((time.perf_counter() - t0) / N_TASKS_SMALL * 1e3, 3)
        out["rss_mb"] = _rss_mb([os.getpid(), *_descendants(os.getpid())])
        t0 = time.perf_counter()
        ray.get([remote_busy.remote(BATCH_WORK_S) for _ in range(N_BATCHES)])
        out["batches_s"] = round(time.perf_counter() - t0, 2)
        refs = [remote_busy.remote(BATCH_WORK_S) for _ in range(N_BATCHES)]
        time.sleep(BATCH_WORK_S * 0.6)
        workers = [p for p in _descendants(os.getpid()) if "ray::busy" in _cmdline(p)]
        if workers:
            os.kill(workers[0], signal.SIGKILL)
        out["recovered"] = len(ray.get(refs)) == N_BATCHES and bool(workers)
    finally:
        ray.shutdown()
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="also write the JSON document here")
    ap.add_argument("--with-ray", action="store_true", help="also measure Ray (if installed)")
    args = ap.parse_args()
    doc = {
        "cpus": os.cpu_count(),
        "python": sys.version.split()[0],
        "tasks_small": N_TASKS_SMALL,
        "batches": N_BATCHES,
        "batch_work_s": BATCH_WORK_S,
        "ideal_batches_s": N_BATCHES * BATCH_WORK_S / 2,
        "dask": bench_dask(),
        "ray": bench_ray() if args.with_ray else {"measured": False},
    }
    text = json.dumps(doc, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
