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

from tests.gcs.real_run import mission_copy as _mission_copy
from tests.vehicle_sim.mavlink.procs import free_udp_port, stop_processes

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
    gcs = subprocess.Popen(
        GCS
        + [
            "run",
            str(MISSIONS / "thesis_3quad.toml"),
            "--out",
            str(out),
            "--speedup",
            "2",
            "--base-port",
            "0",
            "--vehicle-sim",
            FAKE_SIM,
            "--no-figures",
            "-q",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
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
    proc = subprocess.run(
        GCS
        + [
            "run",
            str(MISSIONS / "thesis_3quad.toml"),
            "--out",
            str(out),
            "--speedup",
            "10",
            "--base-port",
            "0",
            "--vehicle-sim",
            FAKE_SIM,
            "--autopilot",
            "mixed",
            "--seed",
            "7",
            "--no-figures",
            "-q",
        ],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        timeout=120,
    )
    report = json.loads((out / "report.json").read_text())
    assert {"mission", "controller", "wind", "seed", "sim_time_s", "wall_time_s", "vehicles", "formation"} <= set(
        report
    )
    assert report["mission"] == "thesis_3quad" and report["seed"] == 7
    assert [report["vehicles"][s]["autopilot"] for s in ("1", "2", "3")] == ["px4", "ardupilot", "px4"]
    assert all(len(v["final_position_enu_m"]) == 3 for v in report["vehicles"].values())
    formation = report["formation"]
    assert {
        "converged",
        "radius_error_m",
        "spacing_error_m",
        "min_separation_m",
        "time_to_converge_s",
        "vehicles_in_formation",
        "lost",
    } <= set(formation)
    assert report["sim_time_s"] > report["wall_time_s"] * 5  # the ground station ran 10x too
    assert (proc.returncode == 0) == (report["completed"] and formation["converged"] and not formation["lost"])
    assert report["messages"]["rx"] == report["messages"]["logged_rx"]
    assert report["messages"]["tx"] == report["messages"]["logged_tx"]
    # The log's time line is the simulated one: at 10x it spans the simulated seconds, not the wall's.
    from gcs.recording.logread import open_reader

    stream, reader = open_reader(out / "flight.mcap")
    with stream:
        stats = reader.get_summary().statistics
    span_s = (stats.message_end_time - stats.message_start_time) * 1e-9
    assert span_s >= 0.9 * report["sim_time_s"] and span_s > 3.0 * report["wall_time_s"], (span_s, report["sim_time_s"])


@pytest.mark.e2e
def test_run_on_taken_ports_flies_on_free_ones_and_says_so(tmp_path):
    import socket

    out = tmp_path / "out"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:  # another ground station's port
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        proc = subprocess.run(
            GCS
            + [
                "run",
                str(MISSIONS / "thesis_3quad.toml"),
                "--out",
                str(out),
                "--speedup",
                "10",
                "--base-port",
                str(port),
                "--vehicle-sim",
                FAKE_SIM,
                "--vehicles-per-process",
                "1",
                "--no-figures",
            ],
            cwd=ROOT,
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
            capture_output=True,
            text=True,
            timeout=120,
        )
        holder.settimeout(0.0)
        with pytest.raises(BlockingIOError):
            holder.recv(2048)  # nothing of this run reached the other program's port
    assert f"udp port(s) {port} on 127.0.0.1 are in use by another program" in proc.stderr, proc.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert all(v["engaged"] for v in report["vehicles"].values()), proc.stderr[-3000:]


# ---------------------------------------------------------------------------------------------
# Real vehicle-sim processes. Speed-ups are chosen for 2 CPU cores: the ground station paces on
# the vehicles' simulated time (gcs.clock.SimulationClock), so a slower machine only takes longer.

TOLERANCE_M = 0.05  # acceptance bound: radius and neighbour-spacing error per vehicle
SAFETY_M = 0.5  # acceptance bound: minimum separation throughout


def _gcs_run(tmp_path: Path, mission: Path, *extra: str, timeout_s: float = 240.0):
    out = tmp_path / "out"
    proc = subprocess.run(
        GCS + ["run", str(mission), "--out", str(out), "--base-port", "0", "--no-figures", "-q", *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    report_path = out / "report.json"
    assert report_path.exists(), proc.stdout + proc.stderr
    return proc, json.loads(report_path.read_text()), out


def _assert_converged_circle(proc, report, n_vehicles: int, d_targ_m: float = 2.0, altitude_m: float = 5.0):
    import numpy as np

    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    f = report["formation"]
    assert f["converged"] and report["completed"]
    assert f["radius_error_m"] < TOLERANCE_M and f["spacing_error_m"] < TOLERANCE_M
    assert f["min_separation_m"] >= SAFETY_M
    final = np.array([v["final_position_enu_m"] for v in report["vehicles"].values()])
    assert final.shape == (n_vehicles, 3)
    assert np.all(np.abs(np.hypot(final[:, 0], final[:, 1]) - d_targ_m) < TOLERANCE_M)
    assert np.all(np.abs(final[:, 2] - altitude_m) < TOLERANCE_M)
    d = np.linalg.norm(final[:, None, :2] - final[None, :, :2], axis=2)
    d[np.diag_indices(n_vehicles)] = np.inf
    chord_m = d_targ_m * np.sqrt(2.0 * (1.0 - np.cos(2.0 * np.pi / n_vehicles)))
    assert np.all(np.abs(d.min(axis=1) - chord_m) < TOLERANCE_M)  # every neighbour at d_near
    assert all(v["landed"] and v["disarmed"] for v in report["vehicles"].values())


@pytest.mark.e2e
@pytest.mark.slow
def test_thesis_3quad_px4_converges_to_the_circle(real_run):
    # The session's shared flight (tests/gcs/real_run.py: `gcs run` of the thesis_3quad mission with a
    # 2 cm tolerance, speed-up 3, --live); the recording checks on the same flight are
    # tests/gcs/recording/test_real_run.py.
    from types import SimpleNamespace

    proc = SimpleNamespace(returncode=real_run.returncode, stdout=real_run.output, stderr="")
    report = real_run.report
    _assert_converged_circle(proc, report, 3)
    assert {v["autopilot"] for v in report["vehicles"].values()} == {"px4"}
    assert report["sim_time_s"] > 0 and report["wall_time_s"] > 0
    # every message in and out is in the log (the recorder's counts equal the links')
    assert report["messages"]["rx"] == report["messages"]["logged_rx"] > 0
    assert report["messages"]["tx"] == report["messages"]["logged_tx"] > 0
    assert real_run.log.stat().st_size > 0


@pytest.mark.e2e
@pytest.mark.slow
def test_thesis_5quad_converges_to_the_circle(tmp_path):
    proc, report, _ = _gcs_run(tmp_path, _mission_copy(tmp_path, "thesis_5quad.toml"), "--speedup", "2.5")
    _assert_converged_circle(proc, report, 5)


@pytest.mark.e2e
@pytest.mark.slow
def test_ardupilot_fleet_waits_out_estimator_warm_up_and_converges(tmp_path):
    # Realistic ArduCopter SITL warm-up (~42 s simulated): arming is refused until then.
    proc, report, out = _gcs_run(
        tmp_path, _mission_copy(tmp_path, "thesis_3quad.toml"), "--speedup", "4", "--autopilot", "ardupilot"
    )
    _assert_converged_circle(proc, report, 3)
    assert {v["autopilot"] for v in report["vehicles"].values()} == {"ardupilot"}
    from gcs.recording.logread import iter_json

    texts = [m["message"] for _, _, m in iter_json(out / "flight.mcap", ["/log"])]
    assert any(t.startswith("PreArm:") for t in texts)  # it was refused first, then waited


@pytest.mark.e2e
@pytest.mark.slow
def test_mixed_fleet_flies_one_formation_south_and_west_of_greenwich_and_the_equator(tmp_path):
    # Santiago de Chile: a negative latitude and longitude reach every vehicle-sim command line.
    mission = _mission_copy(tmp_path, "thesis_3quad.toml", origin=(-33.4489, -70.6693))
    proc, report, out = _gcs_run(
        tmp_path, mission, "--speedup", "4", "--autopilot", "mixed", "--estimator-warmup", "15"
    )
    _assert_converged_circle(proc, report, 3)
    assert [report["vehicles"][s]["autopilot"] for s in ("1", "2", "3")] == ["px4", "ardupilot", "px4"]
    from gcs.recording.logread import iter_json

    origins = [m for _, _, m in iter_json(out / "flight.mcap", ["/mavlink/1/rx/GPS_GLOBAL_ORIGIN"])]
    assert origins and abs(origins[-1]["latitude"] / 1e7 - -33.4489) < 1e-3
    assert abs(origins[-1]["longitude"] / 1e7 - -70.6693) < 1e-3


@pytest.mark.e2e
@pytest.mark.slow
def test_gcs_fly_with_vehicles_started_by_hand_on_one_shared_link(tmp_path):
    from gcs.mission import load_mission

    mission_path = _mission_copy(tmp_path, "thesis_3quad.toml")
    mission = load_mission(mission_path)
    port = free_udp_port()
    vehicles = _start_vehicles(mission, port, "4")
    try:
        proc = subprocess.run(
            GCS
            + [
                "fly",
                str(mission_path),
                "--vehicle",
                f"udpin:127.0.0.1:{port}",
                "--speedup",
                "4",
                "--log",
                str(tmp_path / "fly.mcap"),
                "-q",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=240,
        )
    finally:
        stop_processes(vehicles)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "formation converged" in proc.stderr
    from gcs.recording.logread import read_counters

    counters = read_counters(tmp_path / "fly.mcap")
    assert int(counters["link_rx"]) > 0


def _start_vehicles(mission, port: int, speedup: str) -> list[subprocess.Popen]:
    """``vehicle-sim run`` per mission vehicle, as ``gcs run`` starts them (its [simulation] estimator too)."""
    exe = Path(sys.executable).with_name("vehicle-sim")
    procs = []
    for i, (lat, lon, alt) in enumerate(mission.start_geodetic()):
        procs.append(
            subprocess.Popen(
                [
                    str(exe) if exe.exists() else "vehicle-sim",
                    "run",
                    "--sysid",
                    str(mission.vehicles[i].sysid),
                    "--mavlink",
                    f"udpout:127.0.0.1:{port}",
                    "--home",
                    f"{lat:.9f},{lon:.9f},{alt:.3f},90",
                    "--speedup",
                    speedup,
                    "--estimator",
                    mission.simulation.estimator.value,
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
        )
    return procs


@pytest.mark.e2e
@pytest.mark.slow
def test_a_vehicle_lost_mid_formation_is_dropped_and_the_rest_respace(tmp_path):
    import re

    from gcs.mission import load_mission

    mission_path = _mission_copy(tmp_path, "thesis_3quad.toml")
    mission = load_mission(mission_path)
    port = free_udp_port()
    vehicles = _start_vehicles(mission, port, "4")
    lines: list[str] = []
    gcs = subprocess.Popen(
        GCS + ["fly", str(mission_path), "--vehicle", f"udpin:127.0.0.1:{port}", "--speedup", "4"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 180
        for line in gcs.stderr:  # progress lines; bounded by the deadline and the process's end
            lines.append(line)
            if "phase: formation" in line:
                time.sleep(2.0)
                vehicles[2].kill()  # vehicle 3 stops dead: no more heartbeats
                break
            assert time.monotonic() < deadline, "".join(lines[-20:])
        lines.extend(gcs.stderr)
        gcs.wait(180)
    finally:
        if gcs.poll() is None:
            gcs.kill()
        stop_processes(vehicles)
    text = "".join(lines)
    assert "vehicle 3 lost" in text and "2 vehicles re-space to 4.00 m" in text, text[-3000:]
    # The two survivors converge, but a vehicle lost at the end is not a full success (exit 1).
    assert "formation converged with 2 of 3" in text and "lost at the end: vehicle(s) 3" in text, text[-3000:]
    assert gcs.returncode == 1, text[-3000:]
    summary = re.search(r"radius error ([0-9.]+) m, spacing error ([0-9.]+) m", text)
    assert summary is not None, text[-2000:]
    assert float(summary.group(1)) < TOLERANCE_M and float(summary.group(2)) < TOLERANCE_M
