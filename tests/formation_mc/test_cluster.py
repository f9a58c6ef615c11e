"""``gcs simulate`` on a cluster: a local Dask cluster of two workers on loopback gives the same
reports as one process, and a batch whose worker is killed mid-flight is flown again, not lost."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "thesis_5quad.toml"
SEEDS = "1-12"
N_SEEDS = 12


def _simulate(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gcs",
            "simulate",
            str(MISSION),
            "--seeds",
            SEEDS,
            "--batch",
            "3",
            "--out",
            str(out),
            *extra,
        ],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
    )


def _reports(out: Path) -> dict[int, dict]:
    def flight(d: dict) -> dict:  # what depends on the seed alone (not the wall clock or the batch's share of it)
        return {k: v for k, v in d.items() if k not in ("wall_time_s", "simulator")}

    return {s: flight(json.loads((out / f"seed_{s:04d}" / "report.json").read_text())) for s in range(1, N_SEEDS + 1)}


@pytest.mark.e2e
@pytest.mark.slow
def test_a_two_worker_cluster_gives_the_same_reports_and_flies_a_killed_workers_batch_again(tmp_path):
    distributed = pytest.importorskip("distributed")
    reference = _simulate(tmp_path / "one_process")
    assert reference.wait(timeout=300) == 0, reference.stderr.read()[-3000:]
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        run = _simulate(tmp_path / "cluster", "--cluster", cluster.scheduler_address)
        stderr: list[str] = []
        reader = threading.Thread(target=lambda: stderr.extend(run.stderr), daemon=True)
        reader.start()
        killed = None
        deadline = time.monotonic() + 120.0
        while killed is None and time.monotonic() < deadline and run.poll() is None:  # bounded
            busy = [w for w, tasks in client.processing().items() if tasks]
            if busy:
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)  # mid-batch: its batch must be flown again elsewhere
                killed = busy[0]
            else:
                time.sleep(0.05)
        assert killed is not None, "no worker was ever busy"
        assert run.wait(timeout=300) == 0, "".join(stderr)[-3000:]
        reader.join(10)
    assert f"{N_SEEDS} of {N_SEEDS} seeds converged" in "".join(stderr)
    assert _reports(tmp_path / "cluster") == _reports(tmp_path / "one_process")
    summary = json.loads((tmp_path / "cluster" / "summary.json").read_text())
    assert summary["cluster"] == cluster.scheduler_address and summary["n_seeds"] == N_SEEDS


def test_an_unreachable_cluster_is_a_one_line_error(tmp_path):
    import socket

    with socket.socket() as s:  # a port nobody serves
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "simulate",
            str(MISSION),
            "--seeds",
            "1",
            "--cluster",
            f"tcp://127.0.0.1:{port}",
            "--cluster-timeout",
            "2",
            "--out",
            str(tmp_path / "x"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--cluster tcp://127.0.0.1:{port}: cannot reach the scheduler" in lines[0], proc.stderr
