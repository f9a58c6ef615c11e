"""``gcs simulate`` end to end: convergence, report structure, determinism, agreement with ``gcs run``.

The agreement test compares against committed ``gcs run`` results
(bench/results/thesis/thesis.json: real vehicle-sim processes over MAVLink,
speed-up 1, seed 1) rather than a fresh run, to keep this module under ~90 s.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formation_mc.engine import fly_batch
from formation_mc.reports import mission_for
from gcs.mission import Controller, WindIntensity, load_mission
from gcs.recording.report import RMS_KEYS

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
THESIS = ROOT / "bench" / "results" / "thesis" / "thesis.json"
GCS = [sys.executable, "-m", "gcs"]


def _gcs_run_report(key: str) -> dict:
    return json.loads(THESIS.read_text("utf-8"))["scenarios"][key]["report"]


@pytest.fixture(scope="module")
def light_run(tmp_path_factory):
    """``gcs simulate`` of thesis_3quad, seeds 1-2, light turbulence (one batch)."""
    out = tmp_path_factory.mktemp("mc")
    proc = subprocess.run(
        GCS + ["simulate", str(MISSIONS / "thesis_3quad.toml"), "--seeds", "1-2", "--wind", "light", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=ROOT,
    )
    return proc, out


#: Fields of a gcs run report that describe its processes and links, which gcs simulate has not: CPU
#: pinning, lockstep, start-up wall time, a user's stop, the convergence checks as logged, the
#: accuracies the vehicles reported over MAVLink.
GCS_RUN_ONLY = frozenset(
    {"cpu_affinity", "lockstep", "lockstep_pipeline", "startup_wall_s", "stopped_by_user", "formation.checks"}
)


def _keys(d, prefix=""):
    out = set()
    for k, v in d.items():
        out.add(prefix + k)
        if isinstance(v, dict) and k != "vehicles":
            out |= _keys(v, prefix + k + ".")
    return out


@pytest.mark.e2e
@pytest.mark.slow
def test_seeded_3quad_converges_with_gcs_run_report_fields(light_run):
    proc, out = light_run
    assert proc.returncode == 0, proc.stderr
    assert "seeds 2/2 done" in proc.stderr
    assert "2 of 2 seeds converged" in proc.stderr
    ref = _gcs_run_report("3quad_ib_light")
    for seed in (1, 2):
        rep = json.loads((out / f"seed_{seed:04d}" / "report.json").read_text())
        assert rep["seed"] == seed and rep["wind"] == "light" and rep["controller"] == "ib"
        assert rep["formation"]["converged"] and rep["completed"] and not rep["formation"]["lost"]
        missing = {
            k
            for k in _keys(ref) - _keys(rep)
            if k not in GCS_RUN_ONLY and not k.startswith("formation.reported_accuracy_m.")
        }
        assert not missing, sorted(missing)
        assert sorted(rep["vehicles"]) == sorted(ref["vehicles"])
        for sysid, v in rep["vehicles"].items():
            assert set(ref["vehicles"][sysid]) <= set(v)  # every field of the committed gcs run report
            assert v["ending"] == "landed_disarmed"
            assert sorted(v["rms"]) == sorted(RMS_KEYS)
            assert all(0.0 < v["rms"][k] < 0.1 for k in RMS_KEYS)
            assert v["landed"] and v["disarmed"] and v["samples"]["position"] > 500
            # The formation circle: radius d_targ about T at the target altitude.
            x, y, z = v["final_position_enu_m"]
            assert np.hypot(x, y) == pytest.approx(2.0, abs=0.03) and z == pytest.approx(5.0, abs=0.03)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_seeds"] == 2 and summary["converged"] == 2 and summary["seeds"] == [1, 2]
    assert summary["rms"]["x"]["count"] == 6
    assert summary["rms"]["x"]["min"] <= summary["rms"]["x"]["p50"] <= summary["rms"]["x"]["max"]
    assert "Converged: **2 of 2**" in (out / "summary.md").read_text()


@pytest.mark.e2e
@pytest.mark.slow
def test_deterministic_per_seed_and_different_between_seeds(light_run):
    _, out = light_run
    reps = [json.loads((out / f"seed_{s:04d}" / "report.json").read_text()) for s in (1, 2)]
    # Seeds differ with wind.
    assert reps[0]["vehicles"]["1"]["rms"] != reps[1]["vehicles"]["1"]["rms"]
    # Seed 2 flown alone, in this process, gives exactly what it gave in the batch with seed 1.
    mission = mission_for(load_mission(MISSIONS / "thesis_3quad.toml"), 2, None, WindIntensity.LIGHT)
    alone = fly_batch(mission, [2])[0]
    for sysid, tr in alone.tracks.items():
        assert tr.rms() == reps[1]["vehicles"][str(sysid)]["rms"]
    assert alone.result.time_to_converge_s == reps[1]["formation"]["time_to_converge_s"]


@pytest.mark.slow
def test_rms_agrees_with_a_gcs_run_of_the_same_mission():
    """Against the committed `gcs run` of thesis_3quad, PID, calm, seed 1 (no randomness: the
    remaining differences are MAVLink timing). Tolerances: convergence time 10 %, final positions
    5 cm, position RMS 25 % per vehicle and axis; attitude RMS within a factor 2 (ours runs
    lower: the MAVLink setpoint stream arrives with jitter on a loaded machine, ours on time)."""
    ref = _gcs_run_report("3quad_pid_none")
    mission = mission_for(load_mission(MISSIONS / "thesis_3quad.toml"), 1, Controller.PID, None)
    flight = fly_batch(mission, [1])[0]
    assert flight.result.converged
    assert flight.result.time_to_converge_s == pytest.approx(ref["formation"]["time_to_converge_s"], rel=0.10)
    for sysid, tr in flight.tracks.items():
        theirs = ref["vehicles"][str(sysid)]
        ours = tr.rms()
        for k in ("x", "y", "z"):
            assert ours[k] == pytest.approx(theirs["rms"][k], rel=0.25), (sysid, k)
        for k in ("phi", "theta", "psi"):
            assert 0.5 <= ours[k] / theirs["rms"][k] <= 2.0, (sysid, k, ours[k], theirs["rms"][k])
        final = flight.result.vehicles[sysid].final_position_enu_m
        assert np.linalg.norm(np.subtract(final, theirs["final_position_enu_m"])) < 0.05


BAD_OPTIONS = [
    (["--seeds", "5-1"], "--seeds '5-1': '5-1': range end 1 is below its start 5"),
    (["--seeds", "x"], "--seeds 'x'"),
    (["--jobs", "0"], "--jobs must be in 1..64"),
]


@pytest.fixture(scope="module")
def bad_option_runs(tmp_path_factory):
    """``gcs simulate`` with each of BAD_OPTIONS (its own --out directory), run side by side."""
    from tests.parallel_cli import run_all

    outs = [tmp_path_factory.mktemp("bad_option") for _ in BAD_OPTIONS]
    procs = run_all(
        [
            GCS + ["simulate", str(MISSIONS / "thesis_3quad.toml"), "--out", str(out)] + args
            for out, (args, _) in zip(outs, BAD_OPTIONS)
        ],
        timeout_s=120,
        cwd=ROOT,
    )
    return {" ".join(args): (proc, out) for (args, _), proc, out in zip(BAD_OPTIONS, procs, outs)}


@pytest.mark.e2e
@pytest.mark.parametrize("args, message", BAD_OPTIONS)
def test_bad_options_give_one_line_errors(args, message, bad_option_runs):
    proc, out = bad_option_runs[" ".join(args)]
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcs simulate: error:") and message in lines[0], proc.stderr
    assert not list(out.iterdir())  # nothing written


@pytest.mark.e2e
def test_bad_mission_gives_a_one_line_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((MISSIONS / "thesis_3quad.toml").read_text().replace("rate_hz = 50.0", "rate_hz = -5.0"))
    proc = subprocess.run(
        GCS + ["simulate", str(bad), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.toml" in lines[0] and "rate_hz" in lines[0], proc.stderr
    missing = subprocess.run(
        GCS + ["simulate", str(tmp_path / "nope.toml")], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert missing.returncode == 2 and len(missing.stderr.strip().splitlines()) == 1
    assert "nope.toml" in missing.stderr


@pytest.mark.e2e
def test_help_of_both_entry_points_lists_the_options():
    for cmd in (GCS + ["simulate", "--help"], [sys.executable, "-m", "formation_mc", "--help"]):
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert proc.returncode == 0
        for flag in ("--seeds", "--controller", "--wind", "--out", "--jobs", "--batch", "summary.json", "report.json"):
            assert flag in proc.stdout, (cmd, flag)


def test_gcs_does_not_import_formation_mc_or_vehicle_sim():
    code = (
        "import sys, gcs.cli; gcs.cli.build_parser(); "
        "print([m for m in sys.modules if m.split('.')[0] in ('formation_mc', 'vehicle_sim')])"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.stdout.strip() == "[]", proc.stdout + proc.stderr


def _pids_with(marker: str) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if marker in (entry / "cmdline").read_bytes().decode(errors="replace"):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


@pytest.mark.e2e
def test_ctrl_c_to_gcs_simulate_stops_the_simulator(tmp_path):
    out = tmp_path / "interrupted_run"
    proc = subprocess.Popen(
        GCS + ["simulate", str(MISSIONS / "thesis_3quad.toml"), "--seeds", "1-50", "--out", str(out)],
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        deadline = time.monotonic() + 120.0
        started = False
        while time.monotonic() < deadline:  # the simulator is flying once it reports mission time
            line = proc.stderr.readline()
            if not line:
                break
            if "mission time" in line:
                started = True
                break
        assert started, "no progress line from the simulator"
        proc.send_signal(signal.SIGINT)  # to gcs alone, not its process group
        rest = proc.communicate(timeout=60)[1]
        assert proc.returncode == 130
        assert "interrupted" in rest
        assert not (out / "summary.json").exists()
        assert _pids_with(str(out)) == []  # the formation_mc child is gone
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in _pids_with(str(out)):  # only processes this test started (their command names its dir)
            os.kill(pid, signal.SIGKILL)


def test_ardupilot_missions_are_refused_with_the_reason():
    from clikit.errors import UserError
    from formation_mc.engine import check_supported
    from gcs.mission import parse_mission

    text = (
        (MISSIONS / "thesis_3quad.toml")
        .read_text()
        .replace('airframe = "os4"', 'airframe = "os4"\nautopilot = "ardupilot"')
    )
    mission = parse_mission(text, "ap.toml", base_dir=MISSIONS)
    with pytest.raises(UserError, match="vehicle 1 is simulated as ardupilot.*PX4 vehicles only"):
        check_supported(mission)
    check_supported(load_mission(MISSIONS / "thesis_3quad.toml"))  # PX4: accepted


def test_simulation_params_are_reported_as_not_applied(tmp_path):
    """The in-process model has no autopilot parameter store: a mission's [simulation.params] is
    named in a warning (here the run then stops at its --out, which is a file, before flying)."""
    import io

    from clikit.errors import UserError
    from formation_mc.cli import build_parser, run

    mission = tmp_path / "params.toml"
    mission.write_text(
        (ROOT / "missions" / "thesis_3quad.toml").read_text()
        + "\n[simulation.params]\nCOM_OF_LOSS_T = 2.0\nNAV_DLL_ACT = 3\n"
    )
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    stream = io.StringIO()
    with pytest.raises(UserError, match="cannot create the output directory"):
        run(build_parser().parse_args([str(mission), "--out", str(blocker / "out")]), stream)
    assert "simulation.params (COM_OF_LOSS_T, NAV_DLL_ACT) not applied" in stream.getvalue()
