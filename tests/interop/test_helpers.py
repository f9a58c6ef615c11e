"""The interop helpers themselves, without any autopilot binary (these run everywhere)."""

from __future__ import annotations

import stat

import numpy as np
import pytest

from gcs.mission import load_mission
from tests.interop import autopilots as ap
from tests.interop import flying


def test_a_missing_binary_is_reported_with_the_variable_to_set(tmp_path, monkeypatch):
    monkeypatch.setenv("PX4_SITL", str(tmp_path / "nowhere" / "px4"))
    binary, why = ap.px4_binary()
    assert binary is None and "PX4_SITL" in why and "nowhere" in why
    exe = tmp_path / "px4"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv("PX4_SITL", str(exe))
    assert ap.px4_binary() == (exe, "")
    monkeypatch.setenv("PX4_SITL", "")
    binary, why = ap.px4_binary()
    assert binary is None and "set empty" in why


def test_ardupilot_defaults_are_found_beside_the_source_tree_or_through_the_variable(tmp_path, monkeypatch):
    binary = tmp_path / "src" / "build" / "sitl" / "bin" / "arducopter"
    binary.parent.mkdir(parents=True)
    binary.write_text("")
    monkeypatch.delenv("ARDUPILOT_SITL_DEFAULTS", raising=False)
    path, why = ap.ardupilot_defaults(binary)
    assert path is None and "ARDUPILOT_SITL_DEFAULTS" in why
    parm = tmp_path / "src" / "Tools" / "autotest" / "default_params" / "copter.parm"
    parm.parent.mkdir(parents=True)
    parm.write_text("FRAME_CLASS 1\n")
    assert ap.ardupilot_defaults(binary) == (parm.resolve(), "")
    other = tmp_path / "mine.parm"
    other.write_text("")
    monkeypatch.setenv("ARDUPILOT_SITL_DEFAULTS", str(other))
    assert ap.ardupilot_defaults(binary) == (other, "")


@pytest.mark.parametrize("field", [ap.PX4_FIELD, ap.ARDUPILOT_FIELD])
def test_the_field_mission_starts_each_vehicle_at_its_thesis_start_about_the_field(tmp_path, field):
    path = flying.field_thesis(tmp_path, field, {"formation.radius_tolerance_m": "0.3"})
    mission = load_mission(path)
    assert (mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m) == pytest.approx(field)
    assert mission.formation.radius_tolerance_m == pytest.approx(0.3)
    shipped = load_mission(flying.THESIS)
    assert mission.formation.spacing_tolerance_m == shipped.formation.spacing_tolerance_m
    starts = np.array(ap.geodetic_starts(path))
    # vehicle 1 starts 5 m east of the origin, on the ground: the same height as the field to < 1 mm
    assert starts[0, 0] == pytest.approx(field[0], abs=1e-7)
    assert (starts[0, 1] - field[1]) * np.cos(np.radians(field[0])) * 111_320 == pytest.approx(5.0, abs=0.05)
    assert np.abs(starts[:, 2] - field[2]).max() < 1e-3


def test_a_stopped_instance_leaves_no_process_of_its_group(tmp_path):
    import subprocess
    import time

    proc = subprocess.Popen(["sh", "-c", "sleep 60 & sleep 60"], start_new_session=True)
    inst = ap.SitlInstance("sh", proc, "", 1, tmp_path, tmp_path / "log")
    time.sleep(0.3)
    assert _live_in_group(proc.pid) >= 2  # the shell and its background child
    inst.stop(timeout_s=5)
    assert proc.poll() is not None
    for _ in range(50):  # the orphaned child is killed at once; reaping it is init's business
        if _live_in_group(proc.pid) == 0:
            break
        time.sleep(0.1)
    assert _live_in_group(proc.pid) == 0


def _live_in_group(pgid: int) -> int:
    """Processes of process group ``pgid`` that are not zombies (Linux /proc)."""
    from pathlib import Path

    live = 0
    for stat_file in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat_file.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            live += 1
    return live


def test_formation_figures_are_read_from_the_ground_stations_last_line():
    text = "mission completed, formation converged: radius error 0.012 m, spacing error 0.020 m, min separation 3.41 m"
    assert flying.formation_figures(text) == {"radius error": 0.012, "spacing error": 0.020, "min separation": 3.41}


def test_observations_compare_milestone_order_acks_health_bits_and_modes_not_times():
    from tests.interop.observe import Observation, compare

    def obs(**kw):
        o = Observation(
            "px4",
            events=[
                ("heartbeat", 0.0),
                ("origin", 0.0),
                ("home", 0.0),
                ("armable", 3.0),
                ("airborne", 12.0),
                ("disarmed_after_land", 30.0),
            ],
            acks={"arm_before_ready": "TEMPORARILY_REJECTED", "takeoff": "ACCEPTED"},
            health_armable={"prearm": (True, True, True)},
            modes={"after_land": "AUTO.LAND"},
        )
        for k, v in kw.items():
            setattr(o, k, v)
        return o

    real = obs()
    later = obs(
        events=[
            ("heartbeat", 0.0),
            ("origin", 4.6),
            ("home", 4.6),
            ("armable", 8.6),
            ("airborne", 16.8),
            ("disarmed_after_land", 28.6),
        ]
    )
    assert compare(real, later) == []  # times differ, order and answers do not
    assert real.known_when_armable() == ["origin", "home"]
    differs = obs(
        events=[("heartbeat", 0.0), ("armable", 3.0), ("origin", 4.0), ("airborne", 12.0)],
        acks={"arm_before_ready": "ACCEPTED", "takeoff": "ACCEPTED"},
        health_armable={"prearm": (False, False, False)},
        modes={"after_land": "AUTO.LOITER"},
    )
    diffs = compare(real, differs)
    assert len(diffs) == 5, diffs
    assert any(d.startswith("milestones") for d in diffs) and any("known when armable" in d for d in diffs)
    assert any("arm_before_ready" in d for d in diffs) and any("MAVSDK health armable" in d for d in diffs)
    assert any("after_land" in d for d in diffs)
    # a bit no MAVSDK flag reads (the pre-arm check's present/enabled) is reported, not compared
    only_present = obs(health_armable={"prearm": (False, False, True)})
    assert compare(real, only_present) == []
    from tests.interop.observe import bit_differences

    assert len(bit_differences(real, only_present)) == 1


def test_tracking_splits_motion_from_the_hover_after_the_setpoint_stops():
    from tests.interop.tracking import STILL_S, tracking

    # the setpoint moves north at 1 m/s for 10 s, then stands still; the vehicle trails it by 0.2 m north
    # in motion and sits 0.03 m east of it in the hover
    t_sp = np.arange(0.0, 30.0, 0.02)
    sp_pos = np.column_stack([np.minimum(t_sp, 10.0), np.zeros_like(t_sp), np.full_like(t_sp, -5.0)])
    sp_vel = np.column_stack([(t_sp < 10.0).astype(float), np.zeros_like(t_sp), np.zeros_like(t_sp)])
    t_pos = np.arange(0.01, 30.0, 0.1)
    k = np.searchsorted(t_sp, t_pos, side="right") - 1
    moving = t_sp[k] < 10.0
    pos = sp_pos[k] + np.where(moving[:, None], [-0.2, 0.0, 0.0], [0.0, 0.03, 0.0])
    fig = tracking(t_pos, pos, t_sp, sp_pos, sp_vel, (0.0, 25.0))
    assert fig.motion_rms_ned_m == pytest.approx((0.2, 0.0, 0.0), abs=1e-9)
    assert fig.motion_h_m == pytest.approx(0.2)
    assert fig.hover_rms_ned_m == pytest.approx((0.0, 0.03, 0.0), abs=1e-9)
    assert fig.hover_max_m == pytest.approx(0.03)
    # hover only once still for STILL_S, and only within the window (up to 25 s)
    assert fig.motion_samples == 100
    assert fig.hover_samples == pytest.approx((25.0 - 10.0 - STILL_S) / 0.1, abs=1)


def test_the_stated_tolerance_and_the_summaries_are_read_from_the_output():
    from gcs.flight import accuracy_statement
    from gcs.formation.convergence import Tolerances

    line = accuracy_statement({1: 0.3, 2: 0.3}, Tolerances(0.02, 0.02, 0.3), widened_from_m=0.1)
    assert flying.stated_tracking_tolerance(f"[   12.0 s] formation  3/3 vehicles  {line}\n") == 0.3
    assert flying.stated_tracking_tolerance("mission completed, formation converged: ...") is None
    text = "x\nmission completed, formation converged: references: radius error 0.001 m\n  vehicle 1: lost\n"
    assert (
        flying.formation_summary(text, "mission completed, formation converged: ") == "references: radius error 0.001 m"
    )
    assert flying.formation_summary(text, "formation converged: ") is None
