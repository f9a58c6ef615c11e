"""One observation of an autopilot's boot-to-flight sequence over MAVLink, for holding vehicle-sim's
personalities to the real autopilots (tests/interop/test_conformance.py).

:func:`observe` connects with pymavlink as a ground station, sends the same fixed commands to any
vehicle of one family (PX4 or ArduPilot), and records what came back: the order in which the first
heartbeat, GPS_GLOBAL_ORIGIN, HOME_POSITION and the first armable moment appeared, every COMMAND_ACK
result, the SYS_STATUS sensor bits a MAVSDK client reads (its health flags: gyro, accelerometer,
magnetometer, GPS, pre-arm check), and the modes the vehicle reports. Times are kept for the report,
never compared. Every wait is bounded by a deadline; the caller owns the vehicle's process.

The command sequence (the same for the real autopilot and vehicle-sim):

0. SYS_STATUS at 1 Hz and LOCAL_POSITION_NED at 10 Hz (MAV_CMD_SET_MESSAGE_INTERVAL);
1. arm at once, before the estimator is ready;
2. arm, retried once a second until accepted (ArduPilot: GUIDED first, refused until its EKF has a
   position; PX4 arms in the mode it boots in): the first armable moment;
3. disarm on the ground;
4. the setpoint-following mode (PX4 OFFBOARD, ArduPilot GUIDED), ready, disarmed, no setpoint ever sent;
5. the autopilot's own hold (PX4 AUTO.LOITER, ArduPilot GUIDED), arm, MAV_CMD_NAV_TAKEOFF (PX4: to its
   MIS_TAKEOFF_ALT, 2.5 m by default; ArduPilot: to ``takeoff_alt_m``), wait for the climb;
6. MAV_CMD_NAV_LAND, wait until the vehicle reports itself disarmed (it lands and disarms itself).

Compared (:func:`compare`): the order of the milestones (first heartbeat, first armable moment, airborne,
disarmed after landing) and which of GPS_GLOBAL_ORIGIN / HOME_POSITION had appeared by the armable
moment; every ack; MAVSDK's health flags from the first SYS_STATUS after arming (the full bits of
:data:`HEALTH_BITS` are reported by :func:`bit_differences`); the mode after each step.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

MAV = mavutil.mavlink

# SYS_STATUS sensor bits behind MAVSDK's Telemetry.Health: gyro and magnetometer "calibration ok" read
# `present`, accelerometer `health`, global (and so local) position present & enabled & healthy GPS,
# armable the pre-arm check's `health`.
HEALTH_BITS = {
    "gyro": MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO,
    "accel": MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": MAV.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "gps": MAV.MAV_SYS_STATUS_SENSOR_GPS,
    "prearm": MAV.MAV_SYS_STATUS_PREARM_CHECK,
}

ARMED_WINDOW_S = 6.0
"""Seconds of SYS_STATUS read after the first accepted arming, on the ground (both autopilots disarm by
themselves only later: PX4 COM_DISARM_PRFLT 10 s, ArduCopter DISARM_DELAY 10 s)."""
MILESTONES = ("heartbeat", "armable", "airborne", "disarmed_after_land")
PX4_OFFBOARD = 6
COPTER_GUIDED = 4
OBSERVER_SYSID = 245


def health_of(sys_status) -> dict[str, tuple[bool, bool, bool]]:
    """{name: (present, enabled, healthy)} of :data:`HEALTH_BITS` in one SYS_STATUS."""
    p, e, h = (
        sys_status.onboard_control_sensors_present,
        sys_status.onboard_control_sensors_enabled,
        sys_status.onboard_control_sensors_health,
    )
    return {name: (bool(p & bit), bool(e & bit), bool(h & bit)) for name, bit in HEALTH_BITS.items()}


def mavsdk_health(sys_status) -> dict[str, bool]:
    """MAVSDK's health flags from one SYS_STATUS (what a MAVSDK client shows)."""
    return _mavsdk_view(health_of(sys_status))


def _mavsdk_view(h: dict[str, tuple[bool, bool, bool]]) -> dict[str, bool]:
    """MAVSDK's health flags from :func:`health_of` triples (a bit not observed reads as absent)."""
    if not h:
        return {}
    bit = {name: h.get(name, (False, False, False)) for name in HEALTH_BITS}
    return {
        "gyrometer_calibration_ok": bit["gyro"][0],
        "accelerometer_calibration_ok": bit["accel"][2],
        "magnetometer_calibration_ok": bit["mag"][0],
        "global_position_ok": all(bit["gps"]),
        "armable": bit["prearm"][2],
    }


def result_name(result: int | None) -> str:
    if result is None:
        return "NO_ACK"
    entry = MAV.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry else str(result)


@dataclass
class Observation:
    """What :func:`observe` saw, in arrival order."""

    family: str
    events: list[tuple[str, float]] = field(default_factory=list)
    """(event, seconds after the first heartbeat), each event once, in the order it happened."""
    acks: dict[str, str] = field(default_factory=dict)
    """step -> MAV_RESULT name (NO_ACK if none came)."""
    health_armable: dict[str, tuple[bool, bool, bool]] = field(default_factory=dict)
    """:func:`health_of` the last SYS_STATUS of :data:`ARMED_WINDOW_S` after the first accepted arming."""
    prearm_while_armed: list = field(default_factory=list)
    """(s after the first heartbeat, prearm (present, enabled, healthy)) of every SYS_STATUS of that window."""
    modes: dict[str, str] = field(default_factory=dict)
    """moment -> mode name the heartbeat reported then."""
    statustext: list[str] = field(default_factory=list)
    heartbeat: dict[str, int] = field(default_factory=dict)
    """autopilot, type of the first heartbeat."""
    notes: list[str] = field(default_factory=list)

    def order(self) -> list[str]:
        return [name for name, _ in self.events]

    def milestones(self) -> list[str]:
        return [n for n in self.order() if n in MILESTONES]

    def known_when_armable(self) -> list[str]:
        """Which of origin and home had appeared by the first armable moment."""
        armable = self.when("armable")
        seen = {n: self.when(n) for n in ("origin", "home")}
        return [n for n, t in seen.items() if armable is not None and t is not None and t <= armable]

    def when(self, name: str) -> float | None:
        return next((t for n, t in self.events if n == name), None)


def mode_name(family: str, custom_mode: int) -> str:
    if family == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        mains = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
        subs = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
        name = mains.get(main, f"main{main}")
        return f"{name}.{subs.get(sub, sub)}" if main == 4 else name
    modes = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND", 17: "BRAKE"}
    return modes.get(custom_mode, f"mode{custom_mode}")


class _Observer:
    def __init__(self, url: str, family: str, deadline_s: float) -> None:
        self.family = family
        self.obs = Observation(family)
        self.deadline = time.monotonic() + deadline_s
        self.conn = self._connect(url)
        self.t0: float | None = None
        self.sys_status = None
        self.armed_series: list | None = None  # while collected: (s, prearm triple) of every SYS_STATUS
        self.heartbeat = None
        self.sysid = 1
        self.last_gcs_heartbeat = 0.0
        self.last_request = 0.0
        self.heartbeats = 0

    def _connect(self, url: str):
        while True:  # a TCP autopilot may not listen yet
            try:
                return mavutil.mavlink_connection(
                    url, source_system=OBSERVER_SYSID, source_component=190, autoreconnect=True
                )
            except OSError:
                if time.monotonic() > self.deadline:
                    raise
                time.sleep(0.5)

    def left_s(self) -> float:
        return self.deadline - time.monotonic()

    def event(self, name: str) -> None:
        if self.t0 is not None and name not in self.obs.order():
            self.obs.events.append((name, round(time.monotonic() - self.t0, 2)))

    def pump(self, duration_s: float, until=None, want_ack: int | None = None):
        """Read for up to ``duration_s`` (never past the deadline); returns the wanted COMMAND_ACK, or
        True once ``until()`` holds, else None."""
        end = min(time.monotonic() + duration_s, self.deadline)
        while time.monotonic() < end:
            now = time.monotonic()
            if now - self.last_gcs_heartbeat >= 1.0:
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)
                self.last_gcs_heartbeat = now
            if self.t0 is not None and now - self.last_request >= 1.0:
                self.last_request = now
                for msg_id, name in (
                    (MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "origin"),
                    (MAV.MAVLINK_MSG_ID_HOME_POSITION, "home"),
                ):
                    if name not in self.obs.order():
                        self._send_command(MAV.MAV_CMD_REQUEST_MESSAGE, msg_id)
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                if until is not None and until():
                    return True
                continue
            mtype = msg.get_type()
            if msg.get_srcSystem() == OBSERVER_SYSID or mtype == "BAD_DATA":
                continue
            if mtype == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.type != MAV.MAV_TYPE_GCS:
                if self.t0 is None:
                    self.t0 = time.monotonic()
                    self.sysid = msg.get_srcSystem()
                    self.obs.heartbeat = {"autopilot": msg.autopilot, "type": msg.type}
                    self.event("heartbeat")
                    self.obs.modes["boot"] = mode_name(self.family, msg.custom_mode)
                self.heartbeat = msg
                self.heartbeats += 1
            elif mtype == "SYS_STATUS":
                self.sys_status = msg
                if self.armed_series is not None:
                    self.armed_series.append((round(time.monotonic() - self.t0, 2), health_of(msg)["prearm"]))
                if health_of(msg)["prearm"][2]:
                    self.event("prearm_healthy")
            elif mtype == "GPS_GLOBAL_ORIGIN" and (msg.latitude or msg.longitude):
                self.event("origin")
            elif mtype == "HOME_POSITION" and (msg.latitude or msg.longitude):
                self.event("home")
            elif mtype == "STATUSTEXT":
                self.obs.statustext.append(msg.text)
            elif mtype == "COMMAND_ACK" and want_ack is not None and msg.command == want_ack:
                if msg.result != MAV.MAV_RESULT_IN_PROGRESS:
                    return msg
            if until is not None and until():
                return True
        return None

    def _send_command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.sysid, 1, command, 0, *p)

    def command(self, step: str, command: int, *params: float, timeout_s: float = 3.0) -> str:
        """Send COMMAND_LONG once and record its ack's result under ``step``."""
        self._send_command(command, *params)
        ack = self.pump(timeout_s, want_ack=command)
        result = result_name(ack.result if ack not in (None, True) else None)
        self.obs.acks[step] = result
        return result

    def armed(self) -> bool:
        return self.heartbeat is not None and bool(self.heartbeat.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)

    def mode(self) -> str:
        """The mode of a heartbeat sent after this call (the second one from now: the first may have been
        on its way already), or of the newest one if none comes within 3 s."""
        seen = self.heartbeats
        self.pump(3.0, until=lambda: self.heartbeats >= seen + 2)
        return mode_name(self.family, self.heartbeat.custom_mode) if self.heartbeat is not None else "?"

    def altitude_m(self) -> float | None:
        msg = self.conn.messages.get("LOCAL_POSITION_NED")
        return None if msg is None else -msg.z


def observe(
    url: str,
    family: str,
    start=None,
    armable_timeout_s: float = 120.0,
    takeoff_alt_m: float = 2.5,
    deadline_s: float = 300.0,
) -> Observation:
    """Run the fixed command sequence (module docstring) against the vehicle at ``url``.

    ``start``: called once the link is open (a ``udpin`` link is then bound), to start the vehicle, so
    that its first messages are seen; None if the vehicle is already running (a TCP autopilot must
    listen before the observer can connect).

    ``family``: "px4" or "ardupilot". Returns what was observed; raises ``TimeoutError`` if no heartbeat
    came before the deadline. Every step is bounded; a step that ran out of time is recorded as such
    (an ack of NO_ACK, a missing event) rather than raised, so that the comparison shows it.
    """
    assert family in ("px4", "ardupilot")
    ob = _Observer(url, family, deadline_s)
    try:
        if start is not None:
            start()
        if ob.pump(min(60.0, deadline_s), until=lambda: ob.t0 is not None) is None:
            raise TimeoutError(f"no heartbeat from {url}")
        arm, disarm = MAV.MAV_CMD_COMPONENT_ARM_DISARM, MAV.MAV_CMD_COMPONENT_ARM_DISARM
        set_mode = MAV.MAV_CMD_DO_SET_MODE
        custom = float(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        control = (custom, float(PX4_OFFBOARD), 0.0) if family == "px4" else (custom, float(COPTER_GUIDED), 0.0)
        hold = (custom, 4.0, 3.0) if family == "px4" else control  # PX4 AUTO.LOITER; ArduPilot arms in GUIDED
        # what a ground station asks for first (ArduPilot streams nothing else on an unconfigured link)
        ob.command("stream_sys_status", MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_SYS_STATUS, 1e6)
        ob.command(
            "stream_local_position", MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e5
        )
        ob.pump(0.5)
        ob.command("arm_before_ready", arm, 1.0)
        if ob.armed():  # accepted: undo it so that the sequence goes on from the ground, disarmed
            ob.command("disarm_after_early_arm", disarm, 0.0)
        end = time.monotonic() + armable_timeout_s
        while time.monotonic() < end and ob.left_s() > 0:
            if family == "ardupilot":  # GUIDED is refused until the EKF has a position
                result = ob.command("guided_until_ready", set_mode, *hold)
                ob.obs.acks.setdefault("guided_first_try", result)
            result = ob.command("arm_until_ready", arm, 1.0)
            ob.obs.acks.setdefault("arm_first_try", result)
            if result == "ACCEPTED":
                ob.event("armable")
                break
            ob.pump(1.0)
        if ob.obs.when("armable") is None:
            ob.obs.notes.append(f"not armable in {armable_timeout_s:.0f} s")
            return ob.obs
        # The bits while armed: the last SYS_STATUS of ARMED_WINDOW_S. PX4's SYS_STATUS takes its prearm
        # bit from a health report that can lag the arming checks by seconds (seen: arming accepted at
        # 3.6 s, the bit set at 6.2 s), so the first ones after arming may still say "cannot arm".
        ob.armed_series = []
        ob.pump(ARMED_WINDOW_S)
        ob.obs.health_armable = health_of(ob.sys_status) if ob.armed_series else {}
        ob.obs.modes["armed"] = ob.mode()
        ob.obs.prearm_while_armed = ob.armed_series
        ob.armed_series = None
        ob.command("disarm_on_ground", disarm, 0.0)
        ob.pump(3.0, until=lambda: not ob.armed())
        ob.command("control_mode_without_setpoints", set_mode, *control)
        ob.obs.modes["after_control_mode"] = ob.mode()
        ob.command("hold_before_takeoff", set_mode, *hold)
        ob.command("arm_for_takeoff", arm, 1.0)
        ob.pump(2.0, until=ob.armed)
        nan = math.nan
        takeoff_params = (
            (0.0, 0.0, 0.0, nan, nan, nan, takeoff_alt_m)
            if family == "ardupilot"
            else (-1.0, 0.0, 0.0, nan, nan, nan, nan)
        )  # PX4: its own MIS_TAKEOFF_ALT
        ob.command("takeoff", MAV.MAV_CMD_NAV_TAKEOFF, *takeoff_params)
        if ob.pump(40.0, until=lambda: (ob.altitude_m() or 0.0) > 0.9 * takeoff_alt_m):
            ob.event("airborne")
        ob.pump(3.0)
        ob.obs.modes["after_takeoff"] = ob.mode()
        ob.command("land", MAV.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, nan, nan, nan, 0.0)
        ob.obs.modes["after_land"] = ob.mode()
        if ob.pump(90.0, until=lambda: not ob.armed()):
            ob.event("disarmed_after_land")
        return ob.obs
    finally:
        ob.conn.close()


def compare(real: Observation, sim: Observation) -> list[str]:
    """The differences between two observations of one family (empty if they agree), one line each."""
    diffs: list[str] = []
    if real.milestones() != sim.milestones():
        diffs.append(f"milestones: real {real.milestones()} vs vehicle-sim {sim.milestones()}")
    if real.known_when_armable() != sim.known_when_armable():
        diffs.append(f"known when armable: real {real.known_when_armable()} vs vehicle-sim {sim.known_when_armable()}")
    for step in dict.fromkeys([*real.acks, *sim.acks]):
        a, b = real.acks.get(step, "-"), sim.acks.get(step, "-")
        if a != b:
            diffs.append(f"ack {step}: real {a} vs vehicle-sim {b}")
    ra, sa = _mavsdk_view(real.health_armable), _mavsdk_view(sim.health_armable)
    for name in dict.fromkeys([*ra, *sa]):
        if ra.get(name) != sa.get(name):
            diffs.append(f"MAVSDK health {name} when armed: real {ra.get(name)} vs vehicle-sim {sa.get(name)}")
    for moment in dict.fromkeys([*real.modes, *sim.modes]):
        a, b = real.modes.get(moment, "-"), sim.modes.get(moment, "-")
        if a != b:
            diffs.append(f"mode {moment}: real {a} vs vehicle-sim {b}")
    return diffs


def bit_differences(real: Observation, sim: Observation) -> list[str]:
    """SYS_STATUS (present, enabled, healthy) triples of :data:`HEALTH_BITS` that differ when armed, also
    those no MAVSDK flag reads (for the report, not asserted)."""
    return [
        f"SYS_STATUS {name} (present, enabled, healthy) when armed: real {real.health_armable.get(name)} vs "
        f"vehicle-sim {sim.health_armable.get(name)}"
        for name in HEALTH_BITS
        if real.health_armable.get(name) != sim.health_armable.get(name)
    ]
