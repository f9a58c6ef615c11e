"""Telemetry: the messages a vehicle sends, built from its node's state, and their streams.

:class:`Telemetry` builds each outgoing message (HEARTBEAT, SYS_STATUS, ATTITUDE, ATTITUDE_TARGET,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, POSITION_TARGET_LOCAL_NED, EXTENDED_SYS_STATE,
HOME_POSITION, GPS_GLOBAL_ORIGIN, GPS_RAW_INT, the personality's estimator report,
AUTOPILOT_VERSION) from the node's state when it is due, sends each link's due streams once per
tick, and answers the stream requests (SET/GET_MESSAGE_INTERVAL through the command service,
REQUEST_DATA_STREAM). It reads the node and changes nothing in it.

Frames: local NED of the autopilot's estimate (SPEC §1, §7.1); ``time_boot_ms`` and
``time_usec`` are simulated time since the node booted.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Callable, NamedTuple

import numpy as np
from numba import njit

from geoframes.frames import quat_from_euler_one, wrap_pi_one
from geoframes.geodesy import geodetic_from_ecef_scalar
from mavwire.enums import (
    AttitudeTargetTypemask,
    MavFrame,
    MavLandedState,
    MavSeverity,
    MavState,
    MavSysStatusSensor,
    MavType,
    PositionTargetTypemask,
)
from vehicle_sim.autopilots.base import Behaviour, SetpointTarget
from vehicle_sim.behaviours import RtlPhase
from vehicle_sim.estimator import Estimator
from vehicle_sim.mavlink.codec import Inbound, MessageSpec
from vehicle_sim.mavlink.transport import Peer
from vehicle_sim.refsmooth import propagate_target
from vehicle_sim.services import Handler, LinkState

if TYPE_CHECKING:
    from vehicle_sim.node import VehicleNode

log = logging.getLogger(__name__)

STATUSTEXT_REPEAT_S = 1.0
"""The same refusal text is sent at most once per this many simulated seconds."""
MAX_STREAM_RATE_HZ = 200.0
GPS_FIX_TYPE_3D = 3
GPS_HDOP = 0.7
GPS_VDOP = 1.1
"""Dilutions of precision GPS_RAW_INT reports (eph/epv are DOP x 100): PX4's simulated GPS's."""
GPS_SATELLITES = 10
"""Satellites in view (PX4 SITL ``SIM_GPS_USED``, ArduPilot SITL ``SIM_GPS1_NUMSATS`` defaults)."""
PERFECT_ACCURACY_MM = 1
"""GPS_RAW_INT h_acc/v_acc/vel_acc of the perfect state: the fields' resolution (0 reads as unknown)."""
_INNOVATION_GATE = 5.0
# ESTIMATOR_STATUS_FLAGS (common) = EKF_STATUS_FLAGS (ardupilotmega), the bits used here.
_EKF_ATTITUDE, _EKF_VELOCITY_HORIZ, _EKF_VELOCITY_VERT, _EKF_POS_HORIZ_REL = 1, 2, 4, 8
_EKF_POS_HORIZ_ABS, _EKF_POS_VERT_ABS, _EKF_CONST_POS_MODE = 16, 32, 128
_EKF_PRED_POS_HORIZ_REL, _EKF_PRED_POS_HORIZ_ABS = 256, 512

_ATTITUDE_TARGET_RATES_IGNORED = int(
    AttitudeTargetTypemask.BODY_ROLL_RATE_IGNORE
    | AttitudeTargetTypemask.BODY_PITCH_RATE_IGNORE
    | AttitudeTargetTypemask.BODY_YAW_RATE_IGNORE
)
_MAV_FRAME_LOCAL_NED = int(MavFrame.LOCAL_NED)
_IGNORE_POSITION = int(
    PositionTargetTypemask.X_IGNORE | PositionTargetTypemask.Y_IGNORE | PositionTargetTypemask.Z_IGNORE
)
_IGNORE_VELOCITY = int(
    PositionTargetTypemask.VX_IGNORE | PositionTargetTypemask.VY_IGNORE | PositionTargetTypemask.VZ_IGNORE
)
_IGNORE_ACCELERATION = int(
    PositionTargetTypemask.AX_IGNORE | PositionTargetTypemask.AY_IGNORE | PositionTargetTypemask.AZ_IGNORE
)
_IGNORE_YAW = int(PositionTargetTypemask.YAW_IGNORE | PositionTargetTypemask.YAW_RATE_IGNORE)


class Accuracy(NamedTuple):
    """Accuracy figures the vehicle reports (GPS_RAW_INT, ESTIMATOR_STATUS), from the estimator's model."""

    h_acc_mm: int
    v_acc_mm: int
    vel_acc_mmps: int
    hdg_acc_degE5: int
    pos_horiz_m: float
    pos_vert_m: float

    @classmethod
    def of(cls, estimator: Estimator | None) -> Accuracy:
        """h_acc: the raw fix's horizontal 1-sigma radius; v_acc: the estimate's vertical 1-sigma (the
        altitude sent is the estimate's); vel_acc: the estimate's horizontal speed 1-sigma;
        ESTIMATOR_STATUS: the estimate's horizontal radius and vertical sigma (SPEC §7.1)."""
        if estimator is None:
            mm = PERFECT_ACCURACY_MM
            return cls(mm, mm, mm, 0, mm / 1000.0, mm / 1000.0)
        st = estimator.stats

        def mm(value_m: float) -> int:
            return max(PERFECT_ACCURACY_MM, int(round(value_m * 1000.0)))

        return cls(
            mm(st.gps_horizontal_drms_m),
            mm(st.pos_sigma_ned_m[2]),
            mm(st.vel_horizontal_drms_mps),
            int(round(math.degrees(st.yaw_sigma_rad) * 1e5)),
            st.pos_horizontal_drms_m,
            st.pos_sigma_ned_m[2],
        )


@njit(cache=True)
def attitude_target_values(roll_rad, pitch_rad, yaw_enu_rad, with_yaw_offset, yaw_offset_rad, thrust_n, thrust_max_n):
    """ATTITUDE_TARGET's attitude and thrust from the position controller's attitude setpoint (FLU/ENU
    Euler angles) and thrust: ``(q_w, q_x, q_y, q_z, thrust)``, the quaternion FRD/NED (SPEC §1) with
    its scalar part never negative, its heading shifted by ``yaw_offset_rad`` when ``with_yaw_offset``
    (with an estimator the controllers' heading is shifted by the heading error: sent as estimated),
    the thrust as a share of ``thrust_max_n`` in [0, 1]. One home for :meth:`Telemetry.attitude_target`
    and the batched fast path."""
    yaw = wrap_pi_one(math.pi / 2.0 - yaw_enu_rad)  # SPEC §1 FLU/ENU -> FRD/NED
    if with_yaw_offset:
        yaw = wrap_pi_one(yaw + yaw_offset_rad)
    q0, q1, q2, q3 = quat_from_euler_one(roll_rad, -pitch_rad, yaw)
    sign = 1.0 if q0 >= 0.0 else -1.0
    return sign * q0, sign * q1, sign * q2, sign * q3, min(max(thrust_n / thrust_max_n, 0.0), 1.0)


@njit(cache=True)
def received_target_values(pos_ned, vel_ned, acc_ned, age_s, timeout_s, out):
    """POSITION_TARGET_LOCAL_NED of an external target as received, moved on by ``age_s`` (SPEC §7.2,
    :func:`~vehicle_sim.refsmooth.propagate_target`): position, velocity, acceleration into ``out``
    (9,), a group not commanded as zeros; returns the type mask (that group's ignore bits, and yaw's:
    it is sent as 0, as ArduCopter reports its GUIDED target). One home for
    :meth:`Telemetry.received_target` and the batched fast path."""
    propagate_target(pos_ned, vel_ned, acc_ned, age_s, timeout_s, out[0:3], out[3:6], out[6:9])
    total = 0.0
    for a in range(9):
        total = total + out[a]
    mask = _IGNORE_YAW
    if not math.isfinite(total):  # some group not commanded: zeros and its ignore bits
        for group, bit in ((0, _IGNORE_POSITION), (3, _IGNORE_VELOCITY), (6, _IGNORE_ACCELERATION)):
            if not math.isfinite(out[group] + out[group + 1] + out[group + 2]):
                mask |= bit
                out[group] = out[group + 1] = out[group + 2] = 0.0
    return mask


def phase_aligned_s(now_s: float, interval_s: float) -> float:
    """First due time of a stream of ``interval_s``: the next whole multiple of it on the boot clock.

    Streams of the same rate are then sent on the same tick, so a target and its actual
    (ATTITUDE_TARGET and ATTITUDE, POSITION_TARGET_LOCAL_NED and LOCAL_POSITION_NED) carry
    the same ``time_boot_ms`` and are compared without interpolation (SPEC §6). A slower
    stream whose interval is a multiple of a faster one's lands on a subset of its ticks.
    """
    return math.ceil(now_s / interval_s - 1e-6) * interval_s


def clip_i16(value: float) -> int:
    return int(max(-32768, min(32767, round(value))))


class Telemetry:
    """The outgoing messages of one node (module docstring). Not thread-safe; driven by the node."""

    def __init__(self, node: VehicleNode) -> None:
        self.node = node
        ap = node.ap
        batch = node.batch
        af = batch.airframes[node.index]
        self._thrust_max_n = 4.0 * af.thrust_coeff_n_s2 * af.rotor_speed_max_radps**2
        """Full thrust of the four rotors (ATTITUDE_TARGET thrust is a fraction of it), N."""
        self._origin_ecef_list = node.origin_ecef.tolist()
        self._rot_enu_from_ecef_rows = node.rot_enu_from_ecef.tolist()
        self._accuracy = Accuracy.of(node.estimator)
        self.last_stamped_t_s = -math.inf
        """Simulated time of the last time-stamped (``time_boot_ms``) message sent."""
        self._last_text: dict[str, float] = {}
        self.events: list[str] = []
        """STATUSTEXT lines sent (newest last, bounded) -- for logs and tests."""
        estimator_reports = {"ESTIMATOR_STATUS": self.estimator_status, "EKF_STATUS_REPORT": self.ekf_status_report}
        self.builders: dict[str, Callable[[], MessageSpec | None]] = {
            "HEARTBEAT": self.heartbeat,
            "SYS_STATUS": self.sys_status,
            "ATTITUDE": self.attitude,
            "ATTITUDE_TARGET": self.attitude_target,
            "LOCAL_POSITION_NED": self.local_position,
            "GLOBAL_POSITION_INT": self.global_position,
            "POSITION_TARGET_LOCAL_NED": self.position_target,
            "EXTENDED_SYS_STATE": self.extended_sys_state,
            "HOME_POSITION": self.home_position,
            "GPS_GLOBAL_ORIGIN": self.gps_global_origin,
            "AUTOPILOT_VERSION": self.autopilot_version,
            "GPS_RAW_INT": self.gps_raw_int,
        }
        """Builder of each message the vehicle can send, by name (None from one: not available now)."""
        report = ap.estimator_report_message()  # the personality's own estimator report, in its dialect
        self.builders[report] = estimator_reports[report]

    def handlers(self) -> dict[str, Handler]:
        return {"REQUEST_DATA_STREAM": self._on_request_data_stream}

    # ================================================================== sending
    def send_due(self) -> None:
        """Send each link's streams due now, one datagram per link."""
        node = self.node
        t = node.t_s
        for ls in node.links:
            if ls.streams is None:
                continue
            due = ls.streams.due(t)
            if due:
                self.send_names(ls, due, t)

    def send_names(self, ls: LinkState, due: list[str], t: float) -> None:
        """Send the messages ``due`` (taken from ``ls``'s streams at node time ``t``) on link ``ls``, one datagram."""
        heard = ls.session.heard_from_peer or not self.node.ap.streams_need_inbound
        builders = self.builders
        specs = []
        for name in due:
            if name != "HEARTBEAT" and not heard:
                continue
            spec = builders[name]()
            if spec is not None:
                specs.append(spec)
        if specs:
            ls.session.send_many(specs)  # one datagram for the tick's telemetry, as PX4 sends it
            if any("time_boot_ms" in spec.fields for spec in specs):  # tells the time (report_time)
                self.last_stamped_t_s = t

    def send_all(self, spec: MessageSpec | None) -> None:
        """Send ``spec`` on every link that streams (None: nothing to send)."""
        if spec is None:
            return
        node = self.node
        for ls in node.links:
            if ls.session.heard_from_peer or not node.ap.streams_need_inbound:
                ls.session.send(spec)

    def statustext(self, severity: MavSeverity, text: str) -> None:
        """STATUSTEXT ``text`` on every link, unless the same text went out less than STATUSTEXT_REPEAT_S ago."""
        node = self.node
        t = node.t_s
        last = self._last_text.get(text)
        if last is not None and t - last < STATUSTEXT_REPEAT_S:
            return
        self._last_text[text] = t
        if len(self._last_text) > 256:
            self._last_text.clear()
        self.events.append(text)
        del self.events[:-100]
        log.info("vehicle %d: %s", node.sysid, text)
        for ls in node.links:
            ls.session.send(
                MessageSpec("STATUSTEXT", {"severity": int(severity), "text": text[:50], "id": 0, "chunk_seq": 0})
            )

    def report_time(self) -> None:
        """SYSTEM_TIME now, unless a time-stamped message (``time_boot_ms``) already went out at this instant.

        Sent at each lockstep window's end and when lockstep holds the vehicle: the ground station's
        clock follows the vehicles' time stamps, and it must learn how far simulated time got to send
        the next setpoint.
        """
        t = self.node.t_s
        if self.last_stamped_t_s >= t:
            return
        self.last_stamped_t_s = t
        self.send_all(MessageSpec("SYSTEM_TIME", {"time_unix_usec": 0, "time_boot_ms": self.time_boot_ms()}))

    # ================================================================== stream requests
    def set_message_interval(self, ls: LinkState, name: str, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL on link ``ls``: ``interval_us`` > 0 sets the interval (at most
        MAX_STREAM_RATE_HZ, on the boot clock's multiples of it), 0 restores the default, < 0 stops it."""
        node = self.node
        t = node.t_s
        assert ls.streams is not None
        if interval_us == 0:
            ls.streams.reset_default(name, t)
        elif interval_us < 0:
            ls.streams.set_interval(name, None, t)
        else:
            interval_s = max(interval_us * 1e-6, 1.0 / MAX_STREAM_RATE_HZ)
            ls.streams.set_interval(name, interval_s, phase_aligned_s(t, interval_s))
            gate = node.lockstep
            if gate is not None and gate.t0_s is not None:  # held: on the stream's windows, as the others
                ls.streams.align(gate.t0_s, gate.window_s)

    def _on_request_data_stream(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        node = self.node
        groups = node.ap.request_data_stream_groups()
        if not groups or ls.streams is None:
            return
        f = msg.fields
        stream_id = int(f["req_stream_id"])
        rate_hz = float(f["req_message_rate"])
        start = int(f["start_stop"]) != 0
        names: tuple[str, ...] = ()
        if stream_id == 0:
            names = tuple(n for g in groups.values() for n in g)
        else:
            names = groups.get(stream_id, ())
        for name in names:
            if start and rate_hz > 0:
                ls.streams.set_interval(name, 1.0 / min(rate_hz, MAX_STREAM_RATE_HZ), node.t_s)
            else:
                ls.streams.set_interval(name, None, node.t_s)

    # ================================================================== builders
    def time_boot_ms(self) -> int:
        # Rounded, not truncated: simulated time is whole physics steps, and 16.06 s summed from
        # 2 ms steps is 16.059999...; truncated, the stamp ran a millisecond behind (in lockstep the
        # ground station then waited for a time the vehicle had reached).
        return int(self.node.t_s * 1000.0 + 0.5) & 0xFFFFFFFF

    def time_usec(self) -> int:
        return int(self.node.t_s * 1e6)

    def heartbeat(self) -> MessageSpec:
        node = self.node
        if node.failsafe:
            status = MavState.CRITICAL
        elif node.armed:
            status = MavState.ACTIVE
        else:
            status = MavState.STANDBY
        return MessageSpec(
            "HEARTBEAT",
            {
                "type": int(MavType.QUADROTOR),
                "autopilot": int(node.ap.mav_autopilot),
                "base_mode": node.ap.heartbeat_base_flags(node.mode, node.armed),
                "custom_mode": node.mode.custom_mode,
                "system_status": int(status),
                "mavlink_version": 3,
            },
        )

    def sys_status(self) -> MessageSpec:
        node = self.node
        S = MavSysStatusSensor
        present = int(
            S.GYRO_3D
            | S.ACCEL_3D
            | S.MAG_3D
            | S.ABSOLUTE_PRESSURE
            | S.GPS
            | S.ANGULAR_RATE_CONTROL
            | S.ATTITUDE_STABILIZATION
            | S.YAW_POSITION
            | S.Z_ALTITUDE_CONTROL
            | S.XY_POSITION_CONTROL
            | S.MOTOR_OUTPUTS
            | S.AHRS
            | S.PREARM_CHECK
        )
        health = present
        if not node.estimator_ready:  # no valid position estimate: no position control, no arming
            health &= ~int(S.XY_POSITION_CONTROL | S.PREARM_CHECK)
            if not node.ap.gps_health_from_receiver():  # the estimator's GPS checks have not passed
                health &= ~int(S.GPS)
        if not node.ap.prearm_check_in_present_and_enabled():  # the pre-arm check's bit is in health only
            present &= ~int(S.PREARM_CHECK)
        return MessageSpec(
            "SYS_STATUS",
            {
                "onboard_control_sensors_present": present,
                "onboard_control_sensors_enabled": present,
                "onboard_control_sensors_health": health,
                "load": 250,
                "voltage_battery": 16200,
                "current_battery": -1,
                "battery_remaining": 100,
                "drop_rate_comm": 0,
                "errors_comm": 0,
                "errors_count1": 0,
                "errors_count2": 0,
                "errors_count3": 0,
                "errors_count4": 0,
            },
        )

    def attitude(self) -> MessageSpec:
        s = self.node.snapshot()
        return MessageSpec(
            "ATTITUDE",
            {
                "time_boot_ms": self.time_boot_ms(),
                "roll": s.roll_frd,
                "pitch": s.pitch_frd,
                "yaw": s.yaw_ned,
                "rollspeed": s.rates_frd[0],
                "pitchspeed": s.rates_frd[1],
                "yawspeed": s.rates_frd[2],
            },
        )

    def attitude_target(self) -> MessageSpec:
        node = self.node
        batch, i = node.batch, node.index
        r, p, y = batch.attitude_setpoint_rad[i].tolist()
        with_offset = node.estimator is not None
        *q_ned, thrust = attitude_target_values(
            r,
            p,
            y,
            with_offset,
            node.ref_yaw_offset_rad if with_offset else 0.0,
            float(batch.thrust_setpoint_n[i]),
            self._thrust_max_n,
        )
        return MessageSpec(
            "ATTITUDE_TARGET",
            {
                "time_boot_ms": self.time_boot_ms(),
                "type_mask": _ATTITUDE_TARGET_RATES_IGNORED,
                "q": q_ned,
                "body_roll_rate": 0.0,
                "body_pitch_rate": 0.0,
                "body_yaw_rate": 0.0,
                "thrust": thrust,
            },
        )

    def local_position(self) -> MessageSpec | None:
        node = self.node
        if not node.origin_set:
            return None
        snap = node.snapshot()
        x, y, z = snap.pos_ned.tolist()
        vx, vy, vz = snap.vel_ned.tolist()
        return MessageSpec(
            "LOCAL_POSITION_NED",
            {"time_boot_ms": self.time_boot_ms(), "x": x, "y": y, "z": z, "vx": vx, "vy": vy, "vz": vz},
        )

    def global_position(self) -> MessageSpec:
        node = self.node
        fields = {
            "time_boot_ms": self.time_boot_ms(),
            "lat": 0,
            "lon": 0,
            "alt": 0,
            "relative_alt": 0,
            "vx": 0,
            "vy": 0,
            "vz": 0,
            "hdg": 65535,
        }
        if node.origin_set:
            p = node.pos_ned()
            v = node.vel_ned()
            geo = node.geodetic_of_ned(p)
            hdg_deg = math.degrees(node.yaw_ned()) % 360.0
            fields.update(
                {
                    "lat": int(round(geo.lat_deg * 1e7)),
                    "lon": int(round(geo.lon_deg * 1e7)),
                    "alt": int(round(geo.alt_m * 1000.0)),
                    "relative_alt": int(round((node.home_ned[2] - p[2]) * 1000.0)),
                    "vx": clip_i16(v[0] * 100.0),
                    "vy": clip_i16(v[1] * 100.0),
                    "vz": clip_i16(v[2] * 100.0),
                    "hdg": int(round(hdg_deg * 100.0)) % 36000,
                }
            )
        return MessageSpec("GLOBAL_POSITION_INT", fields)

    def position_target(self) -> MessageSpec | None:
        node = self.node
        if not node.origin_set:
            return None
        external = node.external_command
        if external is not None and node.ap.reports_received_target():
            return self.received_target(external)
        written = node.ref_written
        if node.estimator is not None and written is not None:
            # The reference as the autopilot holds it, about its estimate (the batch's is shifted).
            (pn, pe, pd), (vn, ve, vd), (an, ae, ad), yaw, yaw_rate = written
            return MessageSpec(
                "POSITION_TARGET_LOCAL_NED",
                {
                    "time_boot_ms": self.time_boot_ms(),
                    "coordinate_frame": _MAV_FRAME_LOCAL_NED,
                    "type_mask": 0,
                    "x": pn,
                    "y": pe,
                    "z": pd,
                    "vx": vn,
                    "vy": ve,
                    "vz": vd,
                    "afx": an,
                    "afy": ae,
                    "afz": ad,
                    "yaw": wrap_pi_one(yaw),
                    "yaw_rate": yaw_rate,
                },
            )
        ref = node.batch.reference
        i = node.index
        pe, pn, pu = ref.pos_enu_m[i].tolist()
        sp = node.spawn_enu_m
        pe, pn, pu = pe - sp[0], pn - sp[1], pu - sp[2]  # about the spawn point; SPEC §1: NED = (N, E, -U)
        ve, vn, vu = ref.vel_enu_mps[i].tolist()
        ae, an, au = ref.acc_enu_mps2[i].tolist()
        return MessageSpec(
            "POSITION_TARGET_LOCAL_NED",
            {
                "time_boot_ms": self.time_boot_ms(),
                "coordinate_frame": _MAV_FRAME_LOCAL_NED,
                "type_mask": 0,
                "x": pn,
                "y": pe,
                "z": -pu,
                "vx": vn,
                "vy": ve,
                "vz": -vu,
                "afx": an,
                "afy": ae,
                "afz": -au,
                "yaw": wrap_pi_one(math.pi / 2.0 - float(ref.yaw_enu_rad[i])),
                "yaw_rate": -float(ref.yaw_rate_enu_radps[i]),
            },
        )

    def received_target(self, target: SetpointTarget) -> MessageSpec:
        """POSITION_TARGET_LOCAL_NED of the external target as received, moved on to now (SPEC §7.2).

        Local NED of the autopilot's estimate (the frame the target was given in); groups not
        commanded are zeros with their ignore bits set, and yaw is ignored (sent as 0), as ArduCopter
        reports its GUIDED target.
        """
        node = self.node
        shaping = node.ap.motion_limits().target_shaping
        timeout_s = shaping.target_timeout_s if shaping is not None else math.inf
        tgt_pos, tgt_vel, tgt_acc = node.target_arrays(target)
        out = np.empty(9)
        type_mask = received_target_values(
            tgt_pos, tgt_vel, tgt_acc, node.t_s - target.received_t_s, float(timeout_s), out
        )
        pn, pe, pd, vn, ve, vd, an, ae, ad = out.tolist()
        return MessageSpec(
            "POSITION_TARGET_LOCAL_NED",
            {
                "time_boot_ms": self.time_boot_ms(),
                "coordinate_frame": _MAV_FRAME_LOCAL_NED,
                "type_mask": type_mask,
                "x": pn,
                "y": pe,
                "z": pd,
                "vx": vn,
                "vy": ve,
                "vz": vd,
                "afx": an,
                "afy": ae,
                "afz": ad,
                "yaw": 0.0,
                "yaw_rate": 0.0,
            },
        )

    def extended_sys_state(self) -> MessageSpec:
        node = self.node
        behaviour = node.effective_behaviour()
        if node.landed:
            state = MavLandedState.ON_GROUND
        elif node.armed and behaviour is Behaviour.TAKEOFF:
            state = MavLandedState.TAKEOFF
        elif node.armed and (
            behaviour is Behaviour.LAND or (behaviour is Behaviour.RTL and node.rtl_phase is RtlPhase.LAND)
        ):
            state = MavLandedState.LANDING
        else:
            state = MavLandedState.IN_AIR
        return MessageSpec("EXTENDED_SYS_STATE", {"vtol_state": 0, "landed_state": int(state)})

    def home_position(self) -> MessageSpec | None:
        node = self.node
        if not node.home_set:
            return None
        g = node.home_geo
        h = node.home_ned
        return MessageSpec(
            "HOME_POSITION",
            {
                "latitude": int(round(g.lat_deg * 1e7)),
                "longitude": int(round(g.lon_deg * 1e7)),
                "altitude": int(round(g.alt_m * 1000.0)),
                "x": float(h[0]),
                "y": float(h[1]),
                "z": float(h[2]),
                "q": [1.0, 0.0, 0.0, 0.0],
                "approach_x": 0.0,
                "approach_y": 0.0,
                "approach_z": 0.0,
                "time_usec": self.time_usec(),
            },
        )

    def gps_global_origin(self) -> MessageSpec | None:
        node = self.node
        if not node.origin_set:
            return None
        g = node.config.home
        return MessageSpec(
            "GPS_GLOBAL_ORIGIN",
            {
                "latitude": int(round(g.lat_deg * 1e7)),
                "longitude": int(round(g.lon_deg * 1e7)),
                "altitude": int(round(g.alt_m * 1000.0)),
                "time_usec": self.time_usec(),
            },
        )

    def gps_raw_int(self) -> MessageSpec:
        """GPS_RAW_INT: the receiver's last fix -- the true position plus the measurement's error
        (horizontal; the altitude is the estimate's, SPEC §7.1) -- with the model's accuracy."""
        node = self.node
        snap = node.snapshot()
        pn, pe, pd = snap.pos_ned.tolist()
        vn, ve, _ = snap.vel_ned.tolist()
        e = node.est_row()
        if e is not None:
            gn, ge, _ = node.estimator.gps_err_ned_m[node.index].tolist()
            pn, pe = pn - e[0] + gn, pe - e[1] + ge
        # NED -> ENU -> ECEF (origin + R^T enu) -> geodetic, in scalar maths (a message per fix).
        r = self._rot_enu_from_ecef_rows
        x0, y0, z0 = self._origin_ecef_list
        lat, lon, alt = geodetic_from_ecef_scalar(
            x0 + r[0][0] * pe + r[1][0] * pn - r[2][0] * pd,
            y0 + r[0][1] * pe + r[1][1] * pn - r[2][1] * pd,
            z0 + r[0][2] * pe + r[1][2] * pn - r[2][2] * pd,
        )
        acc = self._accuracy
        alt_mm = int(round(alt * 1000.0))
        return MessageSpec(
            "GPS_RAW_INT",
            {
                "time_usec": self.time_usec(),
                "fix_type": GPS_FIX_TYPE_3D,
                "lat": int(round(lat * 1e7)),
                "lon": int(round(lon * 1e7)),
                "alt": alt_mm,
                "eph": int(round(GPS_HDOP * 100)),
                "epv": int(round(GPS_VDOP * 100)),
                "vel": min(int(round(math.hypot(vn, ve) * 100.0)), 65534),
                "cog": int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000,
                "satellites_visible": GPS_SATELLITES,
                "alt_ellipsoid": alt_mm,
                "h_acc": acc.h_acc_mm,
                "v_acc": acc.v_acc_mm,
                "vel_acc": acc.vel_acc_mmps,
                "hdg_acc": acc.hdg_acc_degE5,
                "yaw": 0,
            },
        )

    def estimator_flags(self) -> int:
        """ESTIMATOR_STATUS / EKF_STATUS_REPORT flags of the start-up phase (SPEC §7): a horizontal
        position (relative) with the origin, the absolute one when the estimate is valid."""
        node = self.node
        flags = _EKF_ATTITUDE | _EKF_VELOCITY_VERT | _EKF_POS_VERT_ABS
        if not node.origin_set:
            return flags | _EKF_CONST_POS_MODE
        flags |= _EKF_VELOCITY_HORIZ | _EKF_POS_HORIZ_REL | _EKF_PRED_POS_HORIZ_REL | _EKF_PRED_POS_HORIZ_ABS
        return flags | _EKF_POS_HORIZ_ABS if node.estimator_ready else flags

    def innovation_test_ratios(self) -> tuple[float, float, float, float]:
        """(velocity, horizontal position, vertical position, heading) innovation test ratios:
        innovation^2 / (gate^2 x its variance), gate 5 sigma (EKF2_GPS_P_GATE), < 1 passes."""
        node = self.node
        e = node.est_row()
        if e is None:
            return 0.0, 0.0, 0.0, 0.0
        est = node.estimator
        i = node.index
        g = est.gps_err_ned_m[i].tolist()
        g_yaw = float(est.heading_meas_err_rad[i])
        st = est.stats
        gate2 = _INNOVATION_GATE**2

        def ratio(sq: float, var: float) -> float:
            return sq / (gate2 * var) if var > 0.0 else 0.0

        return (
            ratio(e[3] ** 2 + e[4] ** 2, st.vel_horizontal_drms_mps**2),
            ratio((g[0] - e[0]) ** 2 + (g[1] - e[1]) ** 2, st.gps_horizontal_drms_m**2),
            ratio((g[2] - e[2]) ** 2, st.gps_sigma_ned_m[2] ** 2),
            ratio((g_yaw - e[6]) ** 2, st.heading_meas_sigma_rad**2),
        )

    def estimator_status(self) -> MessageSpec:
        vel, pos_h, pos_v, mag = self.innovation_test_ratios()
        acc = self._accuracy
        return MessageSpec(
            "ESTIMATOR_STATUS",
            {
                "time_usec": self.time_usec(),
                "flags": self.estimator_flags(),
                "vel_ratio": vel,
                "pos_horiz_ratio": pos_h,
                "pos_vert_ratio": pos_v,
                "mag_ratio": mag,
                "hagl_ratio": 0.0,
                "tas_ratio": 0.0,
                "pos_horiz_accuracy": acc.pos_horiz_m,
                "pos_vert_accuracy": acc.pos_vert_m,
            },
        )

    def ekf_status_report(self) -> MessageSpec:
        # The "variances" of EKF_STATUS_REPORT are the square roots of the innovation test ratios.
        vel, pos_h, pos_v, mag = (math.sqrt(r) for r in self.innovation_test_ratios())
        return MessageSpec(
            "EKF_STATUS_REPORT",
            {
                "flags": self.estimator_flags(),
                "velocity_variance": vel,
                "pos_horiz_variance": pos_h,
                "pos_vert_variance": pos_v,
                "compass_variance": mag,
                "terrain_alt_variance": 0.0,
                "airspeed_variance": 0.0,
            },
        )

    def autopilot_version(self) -> MessageSpec:
        node = self.node
        ident = node.ap.identity()
        return MessageSpec(
            "AUTOPILOT_VERSION",
            {
                "capabilities": ident.capabilities,
                "flight_sw_version": ident.flight_sw_version,
                "middleware_sw_version": 0,
                "os_sw_version": 0,
                "board_version": 0,
                "flight_custom_version": list(ident.git_hash),
                "middleware_custom_version": [0] * 8,
                "os_custom_version": [0] * 8,
                "vendor_id": ident.vendor_id,
                "product_id": ident.product_id,
                "uid": 0x5349_4D00_0000_0000 | node.sysid,
                "uid2": [0] * 18,
            },
        )
