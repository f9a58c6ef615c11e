"""Command-line errors of both programs are one line naming the problem, never a traceback.

Table-driven over ``gcs`` and ``vehicle-sim``: bad flag values, missing and
unreadable files, bad URLs, bad key files, broken mission files (``gcs run
BROKEN.toml``), broken airframe files (``vehicle-sim run --airframe
BROKEN.toml``) and unreachable links (``gcs fly`` with a mission whose link
cannot be opened). Each case runs the program's ``main`` in process (fast;
an uncaught exception fails the test just as a traceback would) and asserts:
exit status != 0, exactly one line on stderr, starting with the program's
prefix and containing what names the problem. A sample also runs as real
processes, in parallel, to check what a user sees.
"""

from __future__ import annotations

import contextlib
import io
import os
import socket
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import gcs.cli
import vehicle_sim.cli
from tests.gcs.test_mission import BROKEN as BROKEN_MISSIONS
from tests.gcs.test_mission import DATA as MISSION_DATA
from tests.vehicle_sim.test_airframe import BROKEN as BROKEN_AIRFRAMES
from tests.vehicle_sim.test_airframe import os4_text, with_field

ROOT = Path(__file__).resolve().parents[1]
MISSION = str(ROOT / "missions" / "thesis_3quad.toml")
PROGRAMS = {"gcs": gcs.cli.main, "vehicle-sim": vehicle_sim.cli.main}
MODULES = {"gcs": "gcs", "vehicle-sim": "vehicle_sim"}

MINIMAL_MISSION = """
[origin]
lat_deg = 40.8906
lon_deg = 29.3797

[[vehicles]]
sysid = 1
x_m = 5.0
y_m = 0.0
link = "{link}"
"""


def _field(name: str, value: str, unit: str) -> str:
    return f'[{name}]\nvalue = {value}\nunit = "{unit}"\nsource = "x"\n\n'


# Airframe cases beyond tests/vehicle_sim/test_airframe.py's table (which is reused below).
EXTRA_AIRFRAMES = [
    ("nan_value", lambda t: with_field(t, "mass", _field("mass", "nan", "kg")), "'mass.value' must be finite"),
    ("inf_value", lambda t: with_field(t, "mass", _field("mass", "inf", "kg")), "'mass.value' must be finite"),
    ("bool_value", lambda t: with_field(t, "mass", _field("mass", "true", "kg")), "'mass.value' must be a number"),
    (
        "negative_inertia",
        lambda t: with_field(t, "inertia_xx", _field("inertia_xx", "-7.5e-3", "kg m^2")),
        "'inertia_xx.value' = -0.0075 kg m^2 is out of range",
    ),
    (
        "unknown_subkey",
        lambda t: t.replace('unit = "kg"\n', 'unit = "kg"\ncolour = "red"\n', 1),
        "unknown field 'mass.colour'",
    ),
    ("empty_file", lambda t: "", "missing field 'name'"),
    (
        "zero_arm",
        lambda t: with_field(t, "arm_length", _field("arm_length", "0.0", "m")),
        "'arm_length.value' = 0.0 m is out of range",
    ),
]


def _cases(tmp: Path) -> list[tuple[str, str, list[str], str]]:
    """(id, program, argv, text the one error line must contain)."""
    cases: list[tuple[str, str, list[str], str]] = []
    # --- broken mission files through `gcs run` (the library-level table has them all)
    for name, field_path, problem in BROKEN_MISSIONS:
        path = MISSION_DATA / f"{name}.toml"
        want = f"{path}: {field_path}: " if field_path else f"{path}: "
        cases.append((f"mission-{name}", "gcs", ["run", str(path)], want))
    horizon = tmp / "horizon.toml"
    horizon.write_text(
        Path(MISSION)
        .read_text()
        .replace("safety_distance_m = 0.5", "safety_distance_m = 0.5\nseparation_horizon_s = 60")
    )
    cases.append(
        ("mission-horizon", "gcs", ["run", str(horizon)], "formation.separation_horizon_s: 60 is out of range")
    )
    binary = tmp / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00\x81 not text")
    cases += [
        ("mission-not-utf8", "gcs", ["run", str(binary)], f"{binary}: not UTF-8"),
        ("mission-missing", "gcs", ["run", str(tmp / "nope.toml")], "nope.toml: cannot read mission file"),
        ("mission-directory", "gcs", ["run", str(tmp)], "cannot read mission file: Is a directory"),
    ]
    # --- unreachable links: the mission's link cannot be opened (port taken, no such device)
    taken_udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken_udp.bind(("127.0.0.1", 0))
    taken_tcp = socket.socket()
    taken_tcp.bind(("127.0.0.1", 0))
    taken_tcp.listen()
    _HELD.extend([taken_udp, taken_tcp])
    for label, link, want in (
        (
            "udp-port-in-use",
            f"udpin:127.0.0.1:{taken_udp.getsockname()[1]}",
            f"udp port {taken_udp.getsockname()[1]} on 127.0.0.1 is already in use",
        ),
        (
            "tcp-port-in-use",
            f"tcpin:127.0.0.1:{taken_tcp.getsockname()[1]}",
            f"tcp port {taken_tcp.getsockname()[1]} on 127.0.0.1 is already in use",
        ),
        ("no-serial-device", "/dev/ttyNOSUCH0:57600", "No such file or directory"),
        ("tcp-refused", "tcp:127.0.0.1:1", "cannot open link tcp:127.0.0.1:1"),
    ):
        path = tmp / f"link_{label}.toml"
        path.write_text(MINIMAL_MISSION.format(link=link))
        cases.append((f"link-{label}", "gcs", ["fly", str(path)], want))
    # --- broken airframe files through `vehicle-sim run --airframe`
    for label, mutate, message in BROKEN_AIRFRAMES + EXTRA_AIRFRAMES:
        path = tmp / f"airframe_{label.replace(' ', '_')}.toml"
        path.write_text(mutate(os4_text()))
        cases.append((f"airframe-{label}", "vehicle-sim", ["run", "--airframe", str(path)], message))
    binary_af = tmp / "airframe_binary.toml"
    binary_af.write_bytes(b"\xff\xfe\x00\x81")
    cases += [
        ("airframe-not-utf8", "vehicle-sim", ["run", "--airframe", str(binary_af)], "not a UTF-8"),
        ("airframe-missing", "vehicle-sim", ["run", "--airframe", str(tmp / "nope.toml")], "no such file"),
        ("airframe-directory", "vehicle-sim", ["run", "--airframe", str(tmp)], "no such file"),
    ]
    # --- key files (both programs)
    keys = {}
    for label, content, mode in (
        ("loose", os.urandom(32).hex(), 0o644),
        ("group", os.urandom(32).hex(), 0o640),
        ("short", "abcd", 0o600),
    ):
        keys[label] = tmp / f"{label}.key"
        keys[label].write_text(content)
        os.chmod(keys[label], mode)
    keys["missing"] = tmp / "missing.key"
    for label, want in (
        ("loose", "group or other users"),
        ("group", "group or other users"),
        ("short", "64 hex characters"),
        ("missing", "No such file"),
    ):
        key = str(keys[label])
        cases += [
            (f"key-{label}-vehicle", "vehicle-sim", ["run", "--signing-key", key], want),
            (f"key-{label}-gcs-run", "gcs", ["run", MISSION, "--signing-key", key], want),
            (f"key-{label}-gcs-fly", "gcs", ["fly", MISSION, "--signing-key", key], want),
        ]
    # --- bad flag values and URLs
    cases += [
        ("v-sysid-range", "vehicle-sim", ["run", "--sysid", "300"], "300"),
        ("v-sysid-type", "vehicle-sim", ["run", "--sysid", "x"], "invalid int value: 'x'"),
        ("v-home", "vehicle-sim", ["run", "--home", "91,0,0"], "91"),
        ("v-url", "vehicle-sim", ["run", "--mavlink", "carrier-pigeon:1:2"], "carrier-pigeon"),
        ("v-wind-mean", "vehicle-sim", ["run", "--wind-mean", "5"], "--wind-mean"),
        ("v-speedup", "vehicle-sim", ["run", "--speedup", "-1"], "--speedup"),
        ("v-profile", "vehicle-sim", ["run", "--profile", "inav"], "invalid choice: 'inav'"),
        ("v-count", "vehicle-sim", ["run", "--count", "0"], "--count 0"),
        ("v-log-dir", "vehicle-sim", ["run", "--log", str(tmp / "no" / "dir" / "t.mcap")], "--log"),
        ("v-unknown-flag", "vehicle-sim", ["run", "--warp", "9"], "unrecognized arguments: --warp 9"),
        ("g-speedup-type", "gcs", ["run", MISSION, "--speedup", "abc"], "invalid float value: 'abc'"),
        ("g-speedup-range", "gcs", ["run", MISSION, "--speedup", "-2"], "--speedup must be > 0"),
        ("g-base-port", "gcs", ["run", MISSION, "--base-port", "70000"], "--base-port"),
        ("g-per-process", "gcs", ["run", MISSION, "--vehicles-per-process", "0"], "--vehicles-per-process"),
        ("g-pipeline", "gcs", ["run", MISSION, "--lockstep-pipeline", "5"], "--lockstep-pipeline"),
        ("g-out", "gcs", ["run", MISSION, "--out", "/proc/no/such/dir"], "--out /proc/no/such/dir"),
        ("g-autopilot", "gcs", ["run", MISSION, "--autopilot", "inav"], "invalid choice: 'inav'"),
        ("g-fly-url", "gcs", ["fly", MISSION, "--vehicle", "carrier:1:2"], "link URL 'carrier:1:2'"),
        ("g-fly-port", "gcs", ["fly", MISSION, "--vehicle", "udpin:127.0.0.1:99999"], "99999"),
        ("g-report-missing", "gcs", ["report", str(tmp / "none.mcap")], "none.mcap: no such file"),
        ("g-unknown-command", "gcs", ["takeoff"], "invalid choice: 'takeoff'"),
        ("g-missing-arg", "gcs", ["run"], "the following arguments are required: mission"),
    ]
    return cases


_HELD: list[socket.socket] = []


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli_errors")
    try:
        yield _cases(tmp)
    finally:
        for s in _HELD:
            s.close()
        _HELD.clear()


def _run_in_process(program: str, argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = PROGRAMS[program](argv)
        except SystemExit as exc:  # argparse
            code = exc.code
    return code, err.getvalue()


def _check(case_id: str, program: str, code, stderr: str, want: str) -> list[str]:
    problems = []
    lines = stderr.strip().splitlines()
    if code in (0, None):
        problems.append(f"{case_id}: exit status {code}")
    if "Traceback" in stderr:
        problems.append(f"{case_id}: traceback:\n{stderr}")
    elif len(lines) != 1:
        problems.append(f"{case_id}: {len(lines)} lines on stderr:\n{stderr}")
    elif not lines[0].startswith(f"{program}") or ": error: " not in lines[0] or want not in lines[0]:
        problems.append(f"{case_id}: {lines[0]!r} lacks {want!r}")
    return problems


@pytest.mark.timeout(120)
def test_every_bad_command_line_is_one_line_naming_the_problem(cases):
    assert len([c for c in cases if c[0].startswith("mission-")]) >= 15
    assert len([c for c in cases if c[0].startswith("airframe-")]) >= 15
    assert len([c for c in cases if c[0].startswith("link-")]) >= 3
    problems = []
    for case_id, program, argv, want in cases:
        code, stderr = _run_in_process(program, argv)
        problems += _check(case_id, program, code, stderr, want)
    assert not problems, "\n".join(problems)


SAMPLE = (
    "mission-duplicate_sysid",
    "link-udp-port-in-use",
    "airframe-not-utf8",
    "key-loose-vehicle",
    "g-speedup-type",
    "v-sysid-type",
)


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_real_processes_print_the_same_single_lines(cases):
    chosen = [c for c in cases if c[0] in SAMPLE]
    assert len(chosen) == len(SAMPLE)

    def run(case):
        case_id, program, argv, want = case
        out = subprocess.run(
            [sys.executable, "-m", MODULES[program], *argv], cwd=ROOT, capture_output=True, text=True, timeout=60
        )
        return _check(case_id, program, out.returncode, out.stderr, want)

    with ThreadPoolExecutor(max_workers=4) as pool:
        problems = [p for result in pool.map(run, chosen) for p in result]
    assert not problems, "\n".join(problems)
