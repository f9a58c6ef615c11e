"""End to end: ``gcs run`` and ``gcs fly`` with real processes on loopback UDP.

The process-lifecycle tests use a stand-in simulator (``tests.gcs.fake_vehicle_sim``,
which teleports) so they do not depend on physics; the flight tests use real
``vehicle-sim run`` processes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
GCS = [sys.executable, "-m", "gcs"]
FAKE_SIM = f"{sys.executable} -m tests.gcs.fake_vehicle_sim"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purposes (its parent has not reaped it yet).
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _wait_for(predicate, timeout_s: float, period_s: float = 0.1) -> bool:
    for _ in range(int(timeout_s / period_s)):
        if predicate():
            return True
        time.sleep(period_s)
    return predicate()


@pytest.mark.e2e
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_run_leaves_no_vehicle_process_and_a_readable_log(tmp_path, sig):
    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    out = tmp_path / "out"
    env = dict(os.environ, FAKE_SIM_PID_DIR=str(pid_dir), PYTHONPATH=str(ROOT))
    gcs = subprocess.Popen(GCS + ["run", str(MISSIONS / "thesis_3quad.toml"), "--out", str(out), "--speedup", "2",
                                  "--base-port", "0", "--vehicle-sim", FAKE_SIM, "--no-figures", "-q"],
                           cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert _wait_for(lambda: len(list(pid_dir.glob("*.pid"))) == 3, 30.0), "vehicles did not start"
        pids = [int(p.read_text()) for p in pid_dir.glob("*.pid")]
        assert all(_alive(pid) for pid in pids)
        time.sleep(1.0)
        gcs.send_signal(sig)
        output, _ = gcs.communicate(timeout=30)
    finally:
        if gcs.poll() is None:
            gcs.kill()
    assert gcs.returncode == (130 if sig == signal.SIGINT else 143), output.decode()
    assert _wait_for(lambda: not any(_alive(pid) for pid in pids), 5.0), "orphaned vehicle-sim process"
    from gcs.recording.logread import read_counters

    counters = read_counters(out / "flight.mcap")
    assert int(counters["link_rx"]) > 0 and int(counters["link_tx"]) > 0


@pytest.mark.e2e
def test_run_writes_the_report_with_the_fields_the_issue_lists(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(GCS + ["run", str(MISSIONS / "thesis_3quad.toml"), "--out", str(out), "--speedup", "10",
                                 "--base-port", "0", "--vehicle-sim", FAKE_SIM, "--autopilot", "mixed",
                                 "--seed", "7", "--no-figures", "-q"],
                          cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, timeout=120)
    report = json.loads((out / "report.json").read_text())
    assert {"mission", "controller", "wind", "seed", "sim_time_s", "wall_time_s", "vehicles", "formation"} <= set(report)
    assert report["mission"] == "thesis_3quad" and report["seed"] == 7
    assert [report["vehicles"][s]["autopilot"] for s in ("1", "2", "3")] == ["px4", "ardupilot", "px4"]
    assert all(len(v["final_position_enu_m"]) == 3 for v in report["vehicles"].values())
    formation = report["formation"]
    assert {"converged", "radius_error_m", "spacing_error_m", "min_separation_m", "time_to_converge_s"} <= set(formation)
    assert report["sim_time_s"] > report["wall_time_s"] * 5  # the ground station ran 10x too
    assert (proc.returncode == 0) == (report["completed"] and formation["converged"])
    assert report["messages"]["rx"] == report["messages"]["logged_rx"]
    assert report["messages"]["tx"] == report["messages"]["logged_tx"]
