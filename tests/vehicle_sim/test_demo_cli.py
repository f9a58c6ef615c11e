"""`vehicle-sim demo` flies the tracking demo and writes a report within the tracking test's limits."""

import json
import subprocess
import sys


def test_demo_writes_report_with_millimetre_tracking(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "vehicle_sim", "demo", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["sim_time_s"] == 25.0
    assert report["position_rms_m"] < 5e-3
    assert report["attitude_rms_rad"] < 2e-3
    assert "e_phi" in out.stdout


def test_demo_bad_wind_mean_is_one_line_error(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "vehicle_sim", "demo", "--wind-mean", "fast"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert "--wind-mean 'fast'" in out.stderr
