"""``gcs run --vehicle-param NAME=VALUE``: passed on to every simulator as ``vehicle-sim run --param``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _gcs(*argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gcs", *argv], cwd=ROOT, capture_output=True, text=True, timeout=timeout_s
    )


MALFORMED = ["NAV_DLL_ACT", "=3", "NAV_DLL_ACT=x", "NAV_DLL_ACT=inf"]


@pytest.fixture(scope="module")
def malformed_runs(tmp_path_factory) -> dict[str, tuple[Path, subprocess.CompletedProcess]]:
    """``gcs run --vehicle-param ITEM`` for every malformed item, side by side (each its own --out)."""
    from tests.parallel_cli import run_all

    outs = [tmp_path_factory.mktemp("malformed") / "out" for _ in MALFORMED]
    procs = run_all(
        [
            [
                sys.executable,
                "-m",
                "gcs",
                "run",
                "missions/thesis_3quad.toml",
                "--out",
                str(out),
                "--vehicle-param",
                item,
            ]
            for out, item in zip(outs, MALFORMED)
        ],
        timeout_s=60,
        cwd=ROOT,
    )
    return {item: (out, proc) for item, out, proc in zip(MALFORMED, outs, procs)}


@pytest.mark.parametrize("item", MALFORMED)
def test_malformed_vehicle_param_is_refused_before_anything_starts(item, malformed_runs):
    out, proc = malformed_runs[item]
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--vehicle-param" in lines[0] and "NAME=VALUE" in lines[0]
    assert not (out / "vehicle1.log").exists()  # no simulator was started


@pytest.mark.e2e
def test_out_of_range_vehicle_param_stops_the_run_with_the_simulators_reason(tmp_path):
    proc = _gcs(
        "run",
        "missions/thesis_3quad.toml",
        "--out",
        str(tmp_path),
        "--no-figures",
        "-q",
        "--vehicle-param",
        "NAV_DLL_ACT=9",
    )
    assert proc.returncode != 0
    assert "--param NAV_DLL_ACT: 9 outside [0, 3]" in proc.stderr
    for sysid in (1, 2, 3):  # every simulator got it and refused it
        assert "--param NAV_DLL_ACT: 9 outside" in (tmp_path / f"vehicle{sysid}.log").read_text()


@pytest.mark.e2e
def test_a_mission_files_simulation_params_reach_every_simulator(tmp_path):
    """``[simulation.params]`` is passed on like --vehicle-param: an out-of-range one stops the run
    with the simulators' own reason (a valid one would be set silently)."""
    mission = tmp_path / "params.toml"
    mission.write_text(
        (ROOT / "missions" / "thesis_3quad.toml").read_text() + "\n[simulation.params]\nNAV_DLL_ACT = 9\n"
    )
    proc = _gcs("run", str(mission), "--out", str(tmp_path / "out"), "--no-figures", "-q")
    assert proc.returncode != 0
    assert "--param NAV_DLL_ACT: 9 outside [0, 3]" in proc.stderr
    for sysid in (1, 2, 3):
        assert "--param NAV_DLL_ACT: 9 outside" in (tmp_path / "out" / f"vehicle{sysid}.log").read_text()
