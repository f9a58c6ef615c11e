"""Bad input: `gcs fly --log PATH` and `gcs run --out DIR` to a path that cannot be written are
refused at start, before any link opens or simulator starts, with one line naming the option and the
path, and a non-zero exit.

The unwritable places are ones where permission bits do not matter (the tests may run as root): a
path whose parent is a regular file, a directory under /proc (no files can be created there) and
one under /sys (sysfs refuses new files to everyone).
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MISSION = str(ROOT / "missions" / "thesis_3quad.toml")
GCS = [sys.executable, "-m", "gcs"]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(GCS + list(args), cwd=ROOT, capture_output=True, text=True, timeout=60)


def _bad_paths(tmp_path: Path) -> dict[str, Path]:
    plain = tmp_path / "plain_file"
    plain.write_text("not a directory\n")
    return {
        "parent is a file": plain / "flight.mcap",
        "grandparent is a file": plain / "deeper" / "flight.mcap",
        "under /proc": Path("/proc/formation-sitl-no-such-dir/flight.mcap"),
        "in /proc": Path("/proc/flight.mcap"),
        "under /sys": Path("/sys/flight.mcap"),
    }


def _one_line_error(proc: subprocess.CompletedProcess, command: str, option: str, path: Path) -> str:
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr  # a message, not a traceback
    assert lines[0].startswith(f"{command}: error: {option} {path}"), lines[0]
    assert "Traceback" not in proc.stderr
    return lines[0]


CASES = ["parent is a file", "grandparent is a file", "under /proc", "in /proc", "under /sys"]


@pytest.fixture(scope="module")
def fly_log_runs(tmp_path_factory) -> dict[str, tuple[Path, subprocess.CompletedProcess]]:
    """``gcs fly --log PATH`` for every case, side by side, each with its vehicle link's port taken."""
    from tests.parallel_cli import run_all

    paths = {case: _bad_paths(tmp_path_factory.mktemp("fly_log"))[case] for case in CASES}
    held = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in CASES]
    try:
        argvs = []
        for sock, case in zip(held, CASES):
            # the vehicle link's port is taken: had gcs fly tried to connect first, it would fail on the link
            sock.bind(("127.0.0.1", 0))
            argvs.append(
                GCS
                + ["fly", MISSION, "--log", str(paths[case]), "--vehicle", f"udpin:127.0.0.1:{sock.getsockname()[1]}"]
            )
        procs = run_all(argvs, timeout_s=60, cwd=ROOT)
    finally:
        for sock in held:
            sock.close()
    return {case: (paths[case], proc) for case, proc in zip(CASES, procs)}


@pytest.mark.parametrize("case", CASES)
def test_fly_log_to_unwritable_path_is_refused_before_connecting(fly_log_runs, case):
    path, proc = fly_log_runs[case]
    line = _one_line_error(proc, "gcs fly", "--log", path)
    assert "cannot" in line and "link" not in line


def test_fly_log_that_is_a_directory_is_refused(tmp_path):
    proc = _cli("fly", MISSION, "--log", str(tmp_path), "--vehicle", "udpin:127.0.0.1:0")
    line = _one_line_error(proc, "gcs fly", "--log", tmp_path)
    assert "is a directory" in line


def test_fly_log_check_leaves_no_file_and_keeps_an_existing_one(tmp_path):
    new = tmp_path / "new_dir" / "flight.mcap"
    # a later error (two --vehicle URLs for three vehicles) stops the command after the path check
    proc = _cli("fly", MISSION, "--log", str(new), "--vehicle", "udpin:127.0.0.1:0", "--vehicle", "udpin:127.0.0.1:1")
    assert proc.returncode != 0 and "--vehicle given 2 times" in proc.stderr
    assert not new.exists()
    old = tmp_path / "old.mcap"
    old.write_bytes(b"previous flight")
    proc = _cli("fly", MISSION, "--log", str(old), "--vehicle", "udpin:127.0.0.1:0", "--vehicle", "udpin:127.0.0.1:1")
    assert proc.returncode != 0 and old.read_bytes() == b"previous flight"


@pytest.fixture(scope="module")
def run_out_runs(tmp_path_factory) -> dict[str, tuple[Path, Path, subprocess.CompletedProcess]]:
    """``gcs run --out DIR`` for every case, side by side, with a "simulator" that only leaves a mark."""
    from tests.parallel_cli import run_all

    cases = {}
    for case in CASES:
        tmp_path = tmp_path_factory.mktemp("run_out")
        out = _bad_paths(tmp_path)[case].parent if case != "in /proc" else Path("/proc")
        cases[case] = (out, tmp_path / "simulator_started")
    # a "simulator" that only leaves a mark: it must never run
    procs = run_all(
        [
            GCS
            + [
                "run",
                MISSION,
                "--out",
                str(out),
                "--base-port",
                "0",
                "--vehicle-sim",
                f"{sys.executable} -c \"open({str(marker)!r}, 'w')\"",
            ]
            for out, marker in cases.values()
        ],
        timeout_s=60,
        cwd=ROOT,
    )
    return {case: (out, marker, proc) for (case, (out, marker)), proc in zip(cases.items(), procs)}


@pytest.mark.parametrize("case", CASES)
def test_run_out_to_unwritable_dir_is_refused_before_starting_simulators(run_out_runs, case):
    out, marker, proc = run_out_runs[case]
    line = _one_line_error(proc, "gcs run", "--out", out)
    assert "cannot" in line
    assert not marker.exists()


def test_run_out_that_is_a_file_is_refused(tmp_path):
    plain = tmp_path / "plain_file"
    plain.write_text("x")
    proc = _cli("run", MISSION, "--out", str(plain), "--base-port", "0")
    line = _one_line_error(proc, "gcs run", "--out", plain)
    assert "not a directory" in line
