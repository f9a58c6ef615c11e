"""Reduced thesis reproduction: one calm and one windy IB scenario through the full loop.

``gcs run missions/thesis_3quad.toml`` (three real ``vehicle-sim`` processes, MAVLink over
loopback) with the IB controller, calm and with light Dryden turbulence (the thesis's
"wind": no intensity given, no mean wind), faster than real time. Asserts convergence to
the triangle of side ``d_near`` at 5 m and the IB position targets (Tables 5.2 /
5.3). ``bench/thesis.py`` flies the full matrix. The windy flight's ground station is
stopped (SIGSTOP) for 0.5 s of wall time three times mid-flight, as a loaded machine stalls it:
in lockstep the vehicles wait for it (the report says none flew on without it) and the
flight is the same. The calm run is the test session's shared flight (tests/gcs/real_run.py,
the same options with a 2 cm convergence tolerance and the live view on),
also checked by tests/gcs/recording/test_real_run.py and tests/gcs/test_flight_e2e.py.

Attitude: the targets (<= 0.0035 rad calm, <= 0.006 rad in wind) are NOT met and
are not asserted. Measured (bench/thesis.py, 3 vehicles, IB, idle machine): the worst
roll/pitch RMS is 0.0095 rad against ATTITUDE_TARGET (the position controller's raw attitude
setpoint), about 2.5 times that when the 2-core machine is loaded (load average ~10). Reason,
measured in-process (no MAVLink): the error is a lag of the attitude loop behind its setpoint
(~50 ms: the IB command filter's 2 zeta/omega = 33 ms at 60 rad/s, the 20 ms motor lag the
design ignores) times the setpoint's tilt rate, which the coordinator's
jerk limit (10 m/s^3, about 1 rad/s of tilt rate) allows; gentler references (a_max 1.5 m/s^2,
jerk 2 m/s^3) stop the formation from converging in 120 s. What is asserted is the measured
bound with margin, and that the comparison itself is exact (reference and actual at one
``time_boot_ms``).
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.recording.report import read_flight_log

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-m", "gcs"]
SPEEDUP = 3
RUN_TIMEOUT_S = 240
# Ground-station stalls of the windy flight: (wall s after the start, wall s stopped).
STALLS_WALL_S = ((6.0, 0.5), (9.0, 0.5), (12.0, 0.5))
# Thesis-reproduction targets, IB, 3 vehicles: (e_X/e_Y m, e_Z m).
POSITION_TARGETS = {"none": (0.013, 0.02), "light": (0.013, 0.03)}
# Not the attitude targets (see the module docstring): the measured figure with margin.
ATTITUDE_BOUND_RAD = 0.04

pytestmark = [pytest.mark.e2e, pytest.mark.slow, pytest.mark.timeout(2 * RUN_TIMEOUT_S + 60)]


def _fly(out: Path, wind: str, stalls_wall_s=()) -> dict:
    """``gcs run`` of the reduced scenario; the ground-station process is stopped for each
    ``(after_s, for_s)`` of ``stalls_wall_s`` (wall seconds after the start)."""
    cmd = GCS + [
        "run",
        str(ROOT / "missions" / "thesis_3quad.toml"),
        "--out",
        str(out),
        "--controller",
        "ib",
        "--wind",
        wind,
        "--seed",
        "1",
        "--speedup",
        str(SPEEDUP),
        "--base-port",
        "0",
        "--no-figures",
        "-q",
    ]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        start = time.monotonic()
        for after_s, for_s in stalls_wall_s:
            time.sleep(max(0.0, start + after_s - time.monotonic()))
            if proc.poll() is not None:
                break
            proc.send_signal(signal.SIGSTOP)
            time.sleep(for_s)
            proc.send_signal(signal.SIGCONT)
        _, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.communicate()
    report_path = out / "report.json"
    assert report_path.is_file(), f"no report from {' '.join(cmd)}: exit {proc.returncode}\n{stderr[-3000:]}"
    return {
        "exit": proc.returncode,
        "report": json.loads(report_path.read_text("utf-8")),
        "log": out / "flight.mcap",
        "stderr": stderr[-3000:],
    }


@pytest.fixture(scope="module")
def runs(tmp_path_factory, real_run):
    """The calm scenario is the session's shared flight (tests/gcs/real_run.py: this module's options and
    speed-up, with a 2 cm convergence tolerance and the live view on); the windy one is flown here."""
    from tests.gcs.real_run import REAL_RUN_SCENARIO, REAL_RUN_SPEEDUP

    assert REAL_RUN_SCENARIO == ("--controller", "ib", "--wind", "none", "--seed", "1")
    assert REAL_RUN_SPEEDUP == str(SPEEDUP)
    calm = {
        "exit": real_run.returncode,
        "report": real_run.report,
        "log": real_run.log,
        "stderr": real_run.output[-3000:],
    }
    # One after the other (the shared flight is over): two fleets at once starve 2 cores.
    return {"none": calm, "light": _fly(tmp_path_factory.mktemp("thesis") / "light", "light", STALLS_WALL_S)}


def test_a_stalled_ground_station_is_waited_for(runs):
    """The windy flight's three 0.5 s stops of the ground station: no simulator flew on without it
    (each simulator process's statistics, in the report)."""
    report = runs["light"]["report"]
    sims = report["simulators"]
    assert report["lockstep"] is True and len(sims) == 3, sims
    assert all(s["lockstep"]["run_ons"] == 0 and s["lockstep"]["waits"] > 0 for s in sims), sims
    assert report["lockstep_run_ons"] == 0
    assert sorted(sysid for s in sims for sysid in s["sysids"]) == [1, 2, 3]


@pytest.mark.parametrize("wind", ["none", "light"])
def test_converges_to_the_triangle_of_side_d_near_at_5_m(runs, wind):
    run = runs[wind]
    assert run["exit"] == 0, run["stderr"]
    f = run["report"]["formation"]
    assert f["converged"] is True
    d_near = 2.0 * math.sqrt(2.0 * (1.0 - math.cos(2.0 * math.pi / 3)))  # SPEC §5 eq. 4.4, d_targ 2 m
    assert f["d_near_m"] == pytest.approx(d_near, rel=1e-6)
    assert f["altitude_m"] == 5.0
    assert f["radius_error_m"] <= 0.02 and f["spacing_error_m"] <= 0.02
    finals = [v["final_position_enu_m"] for v in run["report"]["vehicles"].values() if "final_position_enu_m" in v]
    assert len(finals) == 3


@pytest.mark.parametrize("wind", ["none", "light"])
def test_ib_position_tracking_meets_the_issue_targets(runs, wind):
    t_xy, t_z = POSITION_TARGETS[wind]
    vehicles = runs[wind]["report"]["vehicles"]
    assert sorted(vehicles) == ["1", "2", "3"]
    for sysid, v in vehicles.items():
        r = v["rms"]
        assert r["x"] <= t_xy and r["y"] <= t_xy, (sysid, r)
        assert r["z"] <= t_z, (sysid, r)


@pytest.mark.parametrize("wind", ["none", "light"])
def test_ib_attitude_tracking_within_the_measured_bound(runs, wind):
    """The attitude targets are missed (module docstring); this is the measured bound."""
    for sysid, v in runs[wind]["report"]["vehicles"].items():
        r = v["rms"]
        att = max(r["phi"], r["theta"], r["psi"])
        assert 0.0 < att <= ATTITUDE_BOUND_RAD, (sysid, r)
        # Constant yaw reference: the yaw error is small, but a sharp turn of the references (the
        # coordinator steering two vehicles apart at the formation's start, 4 m/s^2 in 0.3 s, the
        # vehicle rolling 0.37 rad) couples into yaw: 0.0059 rad was measured in such a flight,
        # 0.0002-0.0004 in the others.
        assert r["psi"] <= 0.01, (sysid, r)


def test_reference_and_actual_are_compared_at_the_same_vehicle_time(runs):
    """Same-rate streams are phase-aligned, so every target has its actual at its time_boot_ms."""
    vehicles = read_flight_log(runs["none"]["log"]).vehicles
    for sysid, vl in vehicles.items():
        for target, actual in ((vl.attitude_target, vl.attitude), (vl.position_target, vl.position)):
            t_boot = np.asarray(target.boot_ms, dtype=float)
            a_boot = set(np.asarray(actual.boot_ms, dtype=float).tolist())
            assert len(t_boot) > 500, sysid  # 25 Hz over the flight
            matched = np.mean([b in a_boot for b in t_boot])
            assert matched >= 0.95, (sysid, matched)
