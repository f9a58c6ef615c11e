"""``gcs run --vehicle-param NAME=VALUE``: passed on to every simulator as ``vehicle-sim run --param``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _gcs(*argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout_s)


@pytest.mark.parametrize("item", ["NAV_DLL_ACT", "=3", "NAV_DLL_ACT=x", "NAV_DLL_ACT=inf"])
def test_malformed_vehicle_param_is_refused_before_anything_starts(item, tmp_path):
    out = tmp_path / "out"
    proc = _gcs("run", "missions/thesis_3quad.toml", "--out", str(out), "--vehicle-param", item, timeout_s=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--vehicle-param" in lines[0] and "NAME=VALUE" in lines[0]
    assert not (out / "vehicle1.log").exists()  # no simulator was started


@pytest.mark.e2e
def test_out_of_range_vehicle_param_stops_the_run_with_the_simulators_reason(tmp_path):
    proc = _gcs("run", "missions/thesis_3quad.toml", "--out", str(tmp_path), "--no-figures", "-q",
                "--vehicle-param", "NAV_DLL_ACT=9")
    assert proc.returncode != 0
    assert "--param NAV_DLL_ACT: 9 outside [0, 3]" in proc.stderr
    for sysid in (1, 2, 3):  # every simulator got it and refused it
        assert "--param NAV_DLL_ACT: 9 outside" in (tmp_path / f"vehicle{sysid}.log").read_text()

