"""``gcs run --signing-key FILE``: every frame the ground station sends is signed, the key is never logged.

The frames are checked in the flight log's ``/mavlink/raw`` channel (MAVLink 2
``incompat_flags`` bit 0 = signed). The key's hex and raw bytes must appear
neither in the MCAP file nor in the program's stdout/stderr.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.recording.logread import iter_raw_frames
from gcs.recording.recorder import Direction

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "thesis_3quad.toml"
GCS = [sys.executable, "-m", "gcs"]
SIGNED = 0x01  # MAVLINK_IFLAG_SIGNED


def _key_file(tmp_path: Path) -> tuple[Path, bytes]:
    key = os.urandom(32)
    path = tmp_path / "fleet.key"
    path.write_text(key.hex() + "\n")
    os.chmod(path, 0o600)
    return path, key


def _short_mission(tmp_path: Path) -> Path:
    text = MISSION.read_text().replace("hold_time_s = 5.0", "hold_time_s = 1.0")
    text = text.replace("\n[formation]\n", "\n[formation]\nradius_tolerance_m = 0.05\nspacing_tolerance_m = 0.05\n", 1)
    path = tmp_path / "signed.toml"
    path.write_text(text)
    return path


def _assert_signed_and_secret(out: Path, proc: subprocess.CompletedProcess, key: bytes, *, rx_signed: bool) -> None:
    frames = list(iter_raw_frames(out / "flight.mcap"))
    tx = [f.frame for f in frames if f.direction is Direction.TX]
    rx = [f.frame for f in frames if f.direction is Direction.RX]
    assert rx and sum(1 for f in tx if f[0] == 0xFD and f[7] | f[8] << 8 == 84) > 10  # setpoints among them
    unsigned = [f[:10].hex() for f in tx if f[0] != 0xFD or not f[2] & SIGNED]
    assert not unsigned, f"{len(unsigned)} of {len(tx)} ground-station frames unsigned, e.g. {unsigned[:3]}"
    if rx_signed:
        assert all(f[0] == 0xFD and f[2] & SIGNED for f in rx)
    blob = (out / "flight.mcap").read_bytes()
    for secret in (key, key.hex().encode(), key.hex().upper().encode()):
        assert secret not in blob
    text = proc.stdout + proc.stderr
    for secret in (key.hex(), key.hex().upper(), repr(key), str(list(key))):
        assert secret not in text
    for other in out.rglob("*"):
        if other.is_file() and other.suffix in (".json", ".txt", ".csv", ".md"):
            assert key.hex() not in other.read_text(errors="replace")


@pytest.mark.e2e
@pytest.mark.slow
def test_gcs_run_with_signing_flies_real_simulators_that_require_it(tmp_path):
    """The orchestrator hands the key to every ``vehicle-sim run``; they obey only signed frames and sign theirs.

    (The teleporting stand-in simulator cannot be used: it does not sign, and a ground station
    with a key drops unsigned frames, so it would never hear one.)
    """
    key_file, key = _key_file(tmp_path)
    out = tmp_path / "out"
    proc = subprocess.run(
        GCS
        + [
            "run",
            str(_short_mission(tmp_path)),
            "--out",
            str(out),
            "--base-port",
            "0",
            "--no-figures",
            "--speedup",
            "4",
            "--signing-key",
            str(key_file),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=400,
    )
    report_path = out / "report.json"
    assert report_path.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads(report_path.read_text())
    # Every simulator obeyed the signed ground station (armed, flew, landed); convergence itself is
    # the business of tests/gcs/test_flight_e2e.py.
    assert all(v["engaged"] and v["landed"] and v["disarmed"] for v in report["vehicles"].values()), (
        proc.stdout[-2000:] + proc.stderr[-2000:]
    )
    _assert_signed_and_secret(out, proc, key, rx_signed=True)
