"""The ground station against real autopilots: PX4 SITL (SIH) and ArduCopter SITL, alone and mixed with
vehicle-sim; a ground station killed mid-flight; vehicle-sim's personalities held to the real ones.

Each test runs when its autopilot's SITL binary is found (``PX4_SITL``, ``ARDUPILOT_SITL`` or the default
paths, tests/interop/autopilots.py) and is skipped with the reason otherwise. The vehicles are started at
the thesis mission's start positions with the mission's origin at each autopilot's default field, on
loopback, each in its own process group and working directory under ``tmp_path``.
"""

from __future__ import annotations

import json
import os
import re
import time

import pytest

from tests.interop import autopilots as ap
from tests.interop import flying
from tests.interop.observe import bit_differences, compare, mode_name, observe
from tests.interop.tracking import tracking_from_log

pytestmark = [pytest.mark.slow, pytest.mark.e2e]

PX4_BOOT_S = 6.0  # armable about 5 s after start
MAV_AUTOPILOT_ARDUPILOT, MAV_AUTOPILOT_PX4 = 3, 12
FIELD_PX4 = ap.PX4_FIELD
FIELD_ARDUPILOT = ap.ARDUPILOT_FIELD


MISSION_TRACKING_TOLERANCE_M = 0.1  # [formation] tracking_tolerance_m's default; the thesis mission sets none


def _assert_mission_converged(result: flying.FlyResult, tmp_path, sysids=(1, 2, 3)) -> dict:
    """Exit 0, "mission completed, formation converged", the tolerance stated at the formation's start,
    every vehicle landed and disarmed, and ``gcs report`` on the log concluding what the flight did.
    Returns the report.json ``gcs report`` wrote."""
    proc = flying.gcs_report(result.log, tmp_path / "report")
    assert proc.returncode == 0, result.tail() + proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    formation = report["formation"]
    _print_tracking(result, report)
    assert result.returncode == 0, result.tail()
    assert "mission completed, formation converged" in result.output, result.tail()
    stated = flying.stated_tracking_tolerance(result.output)
    assert stated is not None, result.tail()
    assert formation["converged"] is True and formation["convergence"] == "converged", formation
    assert formation["vehicles_in_formation"] == list(sysids), formation
    # the stated tolerance is the mission's, widened to the worst accuracy the vehicles report
    reported = [a for a in formation["reported_accuracy_m"].values() if a is not None]
    assert stated == pytest.approx(max([MISSION_TRACKING_TOLERANCE_M, *reported]), abs=5e-4), (stated, formation)
    assert formation["tolerances"]["tracking_m"] == pytest.approx(stated, abs=5e-4), formation
    assert formation["tolerances"]["radius_m"] == formation["tolerances"]["spacing_m"] == 0.02, formation
    for sysid in sysids:
        assert report["vehicles"][str(sysid)]["ending"] == "landed_disarmed", (sysid, report["vehicles"])
    # gcs fly writes no report.json: its summary line and gcs report's are built from one formation
    # section's keys (gcs.commands._progress.formation_figures_text)
    flown = flying.formation_summary(result.stderr, "mission completed, formation converged: ")
    recomputed = flying.formation_summary(proc.stdout, "formation converged: ")
    assert flown is not None and flown == recomputed, (flown, recomputed)
    return report


def _print_tracking(result: flying.FlyResult, report: dict) -> None:
    """The flight's tracking figures (tests/interop/tracking.py), for the record (``pytest -s``)."""
    formation = report.get("formation") or {}
    print(
        f"\n{result.log}: {formation.get('convergence')}, time to converge {formation.get('time_to_converge_s')} s, "
        f"tracking tolerance {(formation.get('tolerances') or {}).get('tracking_m')} m"
    )
    for sysid, v in sorted(report["vehicles"].items(), key=lambda kv: int(kv[0])):
        if v.get("window_s"):
            print(f"  vehicle {sysid}: {tracking_from_log(result.log, int(sysid), v['window_s']).line()}")


def _assert_report_matches_log(result: flying.FlyResult, report: dict, sysids=(1, 2, 3)) -> None:
    """``gcs report``'s per-vehicle position tracking is the one the log's raw messages give."""
    assert sorted(report["vehicles"]) == [str(s) for s in sysids]
    for sysid in sysids:
        rms = report["vehicles"][str(sysid)]["rms"]
        window_s = report["vehicles"][str(sysid)]["window_s"]
        north, east, down = flying.position_rms_from_log(result.log, sysid, window_s)
        # the report's thesis frame: x east, y north, z up
        for reported, own in ((rms["x"], east), (rms["y"], north), (rms["z"], down)):
            assert reported == pytest.approx(own, rel=0.25, abs=0.02), (sysid, rms, (north, east, down))
    figures = flying.formation_figures(result.output)
    assert figures.get("min separation", 0.0) >= 0.5, result.tail()


def _autopilots_in_log(log) -> dict[int, int]:
    """sysid -> HEARTBEAT.autopilot of the vehicles whose heartbeats the flight's log holds."""
    from gcs.recording.logread import iter_json

    found = {}
    for sysid in (1, 2, 3):
        for _, _, msg in iter_json(log, [f"/mavlink/{sysid}/rx/HEARTBEAT"]):
            found[sysid] = msg["autopilot"]
            break
    return found


# -- (1) three of a kind fly the thesis formation ---------------------------------------------------------------
#
# Each autopilot with its default parameters and the mission's defaults (vehicle_limits "respect": the
# ground station plans within the vehicles' limits); one variant each flies the tuned set the docs give
# figures for (PX4: EKF2 and MPC tuned; ArduCopter: the ground station raises its shaping limits).


@pytest.mark.px4_sitl
@pytest.mark.timeout(900)
@pytest.mark.parametrize("params", [None, flying.PX4_TUNED], ids=["defaults", "tuned"])
def test_three_px4_fly_the_thesis_formation_and_the_report_agrees(px4_sitl, tmp_path, params):
    mission = flying.field_thesis(tmp_path, FIELD_PX4)
    fleet = flying.start_px4_fleet(px4_sitl, tmp_path, ap.geodetic_starts(mission), params)
    with flying.running(fleet):
        assert not flying.wait_alive(fleet, PX4_BOOT_S)
        result = flying.gcs_fly(mission, [i.url for i in fleet], tmp_path / "px4.mcap")
    report = _assert_mission_converged(result, tmp_path)
    _assert_report_matches_log(result, report)


@pytest.mark.ardupilot_sitl
@pytest.mark.timeout(900)
@pytest.mark.parametrize("replace", [None, flying.RAISE_LIMITS], ids=["respect", "raise"])
def test_three_arducopters_fly_the_thesis_formation_and_the_report_agrees(ardupilot_sitl, tmp_path, replace):
    binary, defaults = ardupilot_sitl
    mission = flying.field_thesis(tmp_path, FIELD_ARDUPILOT, replace)
    fleet = flying.start_ardupilot_fleet(binary, defaults, tmp_path, ap.geodetic_starts(mission))
    with flying.running(fleet):
        assert not flying.wait_alive(fleet, 2.0)
        result = flying.gcs_fly(mission, [i.url for i in fleet], tmp_path / "arducopter.mcap")
    report = _assert_mission_converged(result, tmp_path)
    _assert_report_matches_log(result, report)
    if replace is None:  # planned within ArduCopter's default WPNAV_ACCEL (2.5 m/s^2 < 3), said so
        assert "planned within the vehicles' limits: acceleration" in result.output, result.tail()
    else:  # raised to the plan's needs instead, said so
        assert re.search(r"raised WPNAV_ACCEL \S+ -> \S+ \(the mission's setpoints.vehicle_limits\)", result.output), (
            result.tail()
        )
        assert "planned within the vehicles' limits: acceleration" not in result.output, result.tail()


# -- (2) a real autopilot in a vehicle-sim fleet ---------------------------------------------------------------------


@pytest.mark.px4_sitl
@pytest.mark.timeout(900)
def test_a_real_px4_and_two_vehicle_sims_fly_one_formation(px4_sitl, tmp_path):
    mission = flying.field_thesis(tmp_path, FIELD_PX4)
    starts = ap.geodetic_starts(mission)
    fleet = flying.start_px4_fleet(px4_sitl, tmp_path, starts[:1])
    fleet += [flying.start_vehicle_sim(tmp_path, k + 1, "px4", starts[k]) for k in (1, 2)]
    with flying.running(fleet):
        assert not flying.wait_alive(fleet, PX4_BOOT_S)
        result = flying.gcs_fly(mission, [i.url for i in fleet], tmp_path / "mixed.mcap")
    _assert_mission_converged(result, tmp_path)
    assert _autopilots_in_log(result.log) == {1: MAV_AUTOPILOT_PX4, 2: MAV_AUTOPILOT_PX4, 3: MAV_AUTOPILOT_PX4}


@pytest.mark.ardupilot_sitl
@pytest.mark.timeout(900)
def test_a_real_arducopter_and_two_vehicle_sims_fly_one_formation(ardupilot_sitl, tmp_path):
    binary, defaults = ardupilot_sitl
    mission = flying.field_thesis(tmp_path, FIELD_ARDUPILOT)
    starts = ap.geodetic_starts(mission)
    fleet = flying.start_ardupilot_fleet(binary, defaults, tmp_path, starts[:1])
    fleet += [flying.start_vehicle_sim(tmp_path, k + 1, "ardupilot", starts[k]) for k in (1, 2)]
    with flying.running(fleet):
        assert not flying.wait_alive(fleet, 2.0)
        result = flying.gcs_fly(mission, [i.url for i in fleet], tmp_path / "mixed.mcap")
    _assert_mission_converged(result, tmp_path)
    assert _autopilots_in_log(result.log) == {
        1: MAV_AUTOPILOT_ARDUPILOT,
        2: MAV_AUTOPILOT_ARDUPILOT,
        3: MAV_AUTOPILOT_ARDUPILOT,
    }


# -- (3) a ground station killed mid-flight -----------------------------------------------------------------------


def _watch_modes(urls: dict[int, str], family: str, seconds: float, until=None) -> dict[int, list[tuple[str, bool]]]:
    """Per sysid, the distinct (mode, armed) states its heartbeats showed, in order, for up to ``seconds``."""
    from pymavlink import mavutil

    os.environ.setdefault("MAVLINK20", "1")
    seen: dict[int, list[tuple[str, bool]]] = {s: [] for s in urls}
    conns = {}
    deadline = time.monotonic() + seconds
    try:
        for sysid, url in urls.items():
            while True:  # the killed ground station's port or TCP client slot frees at once, but retry
                try:
                    conns[sysid] = mavutil.mavlink_connection(url, source_system=250, source_component=191)
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.5)
        while time.monotonic() < deadline:
            for sysid, conn in conns.items():
                msg = conn.recv_match(type="HEARTBEAT", blocking=False)
                while msg is not None:
                    if msg.get_srcSystem() == sysid and msg.get_srcComponent() == 1:
                        state = (mode_name(family, msg.custom_mode), bool(msg.base_mode & 128))
                        if not seen[sysid] or seen[sysid][-1] != state:
                            seen[sysid].append(state)
                    msg = conn.recv_match(type="HEARTBEAT", blocking=False)
            if until is not None and until(seen):
                break
            time.sleep(0.05)
    finally:
        for conn in conns.values():
            conn.close()
    return seen


def _all_disarmed(seen) -> bool:
    """Every vehicle has been seen armed and then disarmed."""
    return all(len(states) >= 2 and states[0][1] and not states[-1][1] for states in seen.values())


@pytest.mark.px4_sitl
@pytest.mark.timeout(900)
def test_px4_fleet_falls_back_to_its_own_failsafe_when_the_ground_station_is_killed(px4_sitl, tmp_path):
    """COM_OF_LOSS_T 1 s then COM_OBL_RC_ACT 5 (hold: AUTO.LOITER); with no ground station heartbeat
    for COM_DL_LOSS_T 5 s, NAV_DLL_ACT 3 (land: AUTO.LAND), and PX4 disarms after landing."""
    params = dict(COM_OF_LOSS_T=1.0, COM_OBL_RC_ACT=5, NAV_DLL_ACT=3, COM_DL_LOSS_T=5)
    mission = flying.field_thesis(tmp_path, FIELD_PX4)
    fleet = flying.start_px4_fleet(px4_sitl, tmp_path, ap.geodetic_starts(mission), params)
    with flying.running(fleet):
        assert not flying.wait_alive(fleet, PX4_BOOT_S)
        reached, output = flying.fly_until_formation_then_kill(
            mission, [i.url for i in fleet], tmp_path / "killed.mcap"
        )
        assert reached, output[-3000:]
        # the killed ground station's ports are free again: listen where it listened
        seen = _watch_modes({i.sysid: i.url for i in fleet}, "px4", 90.0, until=_all_disarmed)
    for sysid, states in seen.items():
        modes = [m for m, _ in states]
        assert "AUTO.LOITER" in modes and "AUTO.LAND" in modes, (sysid, states)
        assert modes.index("AUTO.LOITER") < modes.index("AUTO.LAND"), (sysid, states)
        # it landed and disarmed itself in AUTO.LAND (disarmed, PX4 goes back to the mode the user chose)
        disarmed_at = next(k for k, (_, armed) in enumerate(states) if not armed)
        assert states[disarmed_at - 1] == ("AUTO.LAND", True), (sysid, states)


@pytest.mark.ardupilot_sitl
@pytest.mark.timeout(900)
def test_arducopter_fleet_lands_in_its_gcs_failsafe_when_the_ground_station_is_killed(ardupilot_sitl, tmp_path):
    """FS_GCS_ENABLE 5 (land) after FS_GCS_TIMEOUT 3 s without the ground station's heartbeat; GUIDED holds
    the last target until then; ArduCopter disarms after landing."""
    binary, defaults = ardupilot_sitl
    params = dict(FS_GCS_ENABLE=5, FS_GCS_TIMEOUT=3)
    mission = flying.field_thesis(tmp_path, FIELD_ARDUPILOT)
    fleet = flying.start_ardupilot_fleet(binary, defaults, tmp_path, ap.geodetic_starts(mission), params)
    with flying.running(fleet):
        assert not flying.wait_alive(fleet, 2.0)
        reached, output = flying.fly_until_formation_then_kill(
            mission, [i.url for i in fleet], tmp_path / "killed.mcap"
        )
        assert reached, output[-3000:]
        seen = _watch_modes({i.sysid: i.url for i in fleet}, "ardupilot", 90.0, until=_all_disarmed)
    for sysid, states in seen.items():
        modes = [m for m, _ in states]
        assert "LAND" in modes, (sysid, states)
        assert "GUIDED" not in modes[modes.index("LAND") :], (sysid, states)
        assert states[-1] == ("LAND", False), (sysid, states)


# -- (4) conformance: vehicle-sim's personalities against the real autopilots -----------------------------------------


def _observe_vehicle_sim(tmp_path, profile: str, field) -> object:
    from tests.vehicle_sim.mavlink.procs import free_udp_port

    port = free_udp_port()
    holder = {}

    def start():
        holder["sim"] = flying.start_vehicle_sim_at_port(tmp_path, 1, profile, field, port)

    try:
        return observe(f"udpin:127.0.0.1:{port}", profile, start=start)
    finally:
        if "sim" in holder:
            holder["sim"].stop()


def _report(name: str, real, sim, diffs: list[str]) -> None:
    print(
        f"\n{name}: real {json.dumps(real.events)} acks {real.acks} modes {real.modes}"
        f"\n{name}: vehicle-sim {json.dumps(sim.events)} acks {sim.acks} modes {sim.modes}"
        f"\n{name}: differences:\n  "
        + "\n  ".join(diffs or ["none"])
        + f"\n{name}: SYS_STATUS bits:\n  "
        + "\n  ".join(bit_differences(real, sim) or ["the same"])
        + f"\n{name}: prearm bit after arming: real {real.prearm_while_armed} vs vehicle-sim {sim.prearm_while_armed}"
    )


@pytest.mark.px4_sitl
@pytest.mark.timeout(900)
def test_vehicle_sim_px4_answers_like_px4_sitl(px4_sitl, tmp_path):
    instance = ap.free_px4_instances(1)[0]
    holder = {}

    def start():
        holder["px4"] = ap.start_px4(px4_sitl, instance, tmp_path / "px4", FIELD_PX4, sysid=1)

    try:
        real = observe(f"udpin:0.0.0.0:{ap.PX4_OFFBOARD_REMOTE_BASE + instance}", "px4", start=start)
    finally:
        if "px4" in holder:
            holder["px4"].stop()
    sim = _observe_vehicle_sim(tmp_path, "px4", FIELD_PX4)
    diffs = compare(real, sim)
    _report("px4", real, sim, diffs)
    assert real.when("armable") is not None, real.notes
    assert diffs == []
    # every bit of HEALTH_BITS in all three SYS_STATUS masks, also those MAVSDK does not read (the pre-arm
    # check's present and enabled: PX4 sets it in health only, ArduPilot in all three)
    assert bit_differences(real, sim) == []


@pytest.mark.ardupilot_sitl
@pytest.mark.timeout(900)
def test_vehicle_sim_ardupilot_answers_like_arducopter_sitl(ardupilot_sitl, tmp_path):
    binary, defaults = ardupilot_sitl
    instance = ap.free_ardupilot_instances(1)[0]
    real_proc = ap.start_ardupilot(binary, defaults, instance, tmp_path / "arducopter", FIELD_ARDUPILOT)
    try:
        real = observe(real_proc.url, "ardupilot")  # ArduCopter SITL boots once its SERIAL0 is connected
    finally:
        real_proc.stop()
    sim = _observe_vehicle_sim(tmp_path, "ardupilot", FIELD_ARDUPILOT)
    diffs = compare(real, sim)
    _report("ardupilot", real, sim, diffs)
    assert real.when("armable") is not None, real.notes
    assert diffs == []
    # every bit of HEALTH_BITS in all three SYS_STATUS masks, also those MAVSDK does not read (the pre-arm
    # check's present and enabled: PX4 sets it in health only, ArduPilot in all three)
    assert bit_differences(real, sim) == []


@pytest.mark.ardupilot_sitl
@pytest.mark.timeout(900)
def test_vehicle_sim_ardupilot_shapes_guided_targets_like_arducopter_sitl(ardupilot_sitl, tmp_path):
    """At ArduCopter's default shaping limits, a GUIDED target asking 13 m/s^3 trails by about as much on
    vehicle-sim as on ArduCopter SITL; a target left to expire is reported moving on at its velocity until
    GUID_TIMEOUT and then still, and the vehicle follows it there, on both (SPEC §7.2)."""
    from tests.interop.shaping import TYPE_MASK_PVA, probe
    from tests.vehicle_sim.mavlink.procs import free_udp_port

    binary, defaults = ardupilot_sitl
    instance = ap.free_ardupilot_instances(1)[0]
    real_proc = ap.start_ardupilot(binary, defaults, instance, tmp_path / "arducopter", FIELD_ARDUPILOT)
    try:
        real = probe(real_proc.url)
    finally:
        real_proc.stop()
    port = free_udp_port()
    sim_proc = flying.start_vehicle_sim_at_port(tmp_path, 1, "ardupilot", FIELD_ARDUPILOT, port)
    try:
        sim = probe(f"udpin:127.0.0.1:{port}")
    finally:
        sim_proc.stop()
    print(f"\nreal ArduCopter: {real}\nvehicle-sim:     {sim}")
    assert real.max_lag_m > 0.5 and sim.max_lag_m > 0.5  # the move is beyond both vehicles' limits
    # The same shaping; the real vehicle adds its position controller's own error (about 0.07 m RMS in
    # motion, docs/real-autopilots.md), which vehicle-sim's controllers do not have.
    assert sim.max_lag_m == pytest.approx(real.max_lag_m, abs=0.3)
    assert sim.rms_lag_move_m == pytest.approx(real.rms_lag_move_m, abs=0.1)
    for s, seen in real.expire.items():
        mine = sim.expire[s]
        assert seen["type_mask"] == mine["type_mask"] == TYPE_MASK_PVA, (s, seen, mine)
        assert mine["target_north_m"] == pytest.approx(seen["target_north_m"], abs=0.1), (s, seen, mine)
        assert mine["target_vn_mps"] == pytest.approx(seen["target_vn_mps"], abs=0.05), (s, seen, mine)
        assert mine["north_m"] == pytest.approx(seen["north_m"], abs=0.25), (s, seen, mine)
    assert real.expire[2.0]["target_vn_mps"] == pytest.approx(1.0) and real.expire[4.0]["target_vn_mps"] == 0.0
