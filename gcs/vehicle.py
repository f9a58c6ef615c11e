"""Vehicle proxy: one vehicle's state and setpoints in the mission's world ENU frame.

Each vehicle reports LOCAL_POSITION_NED about its own origin (SPEC §1). The
proxy learns that origin from GPS_GLOBAL_ORIGIN, or failing that from
HOME_POSITION (home's geodetic position minus its local offset), builds a
WGS-84 :class:`~geoframes.geodesy.LocalToWorld` map, and from then on:

* :meth:`Vehicle.state` gives world-ENU position and velocity;
* :meth:`Vehicle.send_setpoint` takes a world-ENU reference and sends it in
  the vehicle's own local NED through its autopilot adapter.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs.autopilots.base import AutopilotAdapter
from gcs.link import Message, MessageSpec
from gcs.session import VehicleSession
from geoframes.frames import euler_ned_to_enu, ned_to_enu, quat_from_euler_wxyz, wrap_pi, wrap_pi_one
from geoframes.geodesy import GeodeticPoint, LocalToWorld, geodetic_from_enu, local_to_world
from mavwire.enums import MavCmd, MavLandedState


@dataclass(frozen=True)
class VehicleState:
    """Measured state in world ENU at the last LOCAL_POSITION_NED."""

    pos_enu_m: np.ndarray
    """(3,) position, m."""
    vel_enu_mps: np.ndarray
    """(3,) velocity, m/s."""


def origin_from_gps_global_origin(msg: Message) -> GeodeticPoint:
    """GPS_GLOBAL_ORIGIN (degE7, mm) -> geodetic point."""
    return GeodeticPoint(msg["latitude"] * 1e-7, msg["longitude"] * 1e-7, msg["altitude"] * 1e-3)


def origin_from_home_position(msg: Message) -> GeodeticPoint | None:
    """HOME_POSITION -> the local frame's origin: home's geodetic position moved by minus its local NED offset.

    None while home carries no local offset: ArduPilot sends x, y, z as NaN until its EKF has an origin.
    """
    home = GeodeticPoint(msg["latitude"] * 1e-7, msg["longitude"] * 1e-7, msg["altitude"] * 1e-3)
    home_local_ned_m = np.array([msg["x"], msg["y"], msg["z"]], dtype=float)
    if not np.isfinite(home_local_ned_m).all():
        return None
    lat, lon, alt = geodetic_from_enu(ned_to_enu(-home_local_ned_m), home)
    return GeodeticPoint(float(lat), float(lon), float(alt))


def origin_is_valid(origin: GeodeticPoint) -> bool:
    """Autopilots report zeros before their estimator has an origin."""
    return not (origin.lat_deg == 0.0 and origin.lon_deg == 0.0)


class Vehicle:
    """A vehicle of the formation: session + adapter + frame map."""

    def __init__(self, session: VehicleSession, adapter: AutopilotAdapter, world_origin: GeodeticPoint) -> None:
        self.session = session
        self.adapter = adapter
        self.world_origin = world_origin
        self.origin: GeodeticPoint | None = None
        self.frame: LocalToWorld | None = None
        self._yaw_offset_rad = 0.0
        self._state_cache: tuple[Message, VehicleState] | None = None

    @property
    def sysid(self) -> int:
        return self.session.sysid

    def __repr__(self) -> str:
        return f"Vehicle(sysid={self.sysid}, {self.adapter.kind.value})"

    # -- frame -------------------------------------------------------------------

    def set_origin(self, origin: GeodeticPoint) -> None:
        """Use ``origin`` as the vehicle's local-frame origin from now on."""
        self.origin = origin
        self.frame = local_to_world(origin, self.world_origin)
        self._state_cache = None
        self._yaw_offset_rad = float(self.frame.yaw_rotation_rad())

    def _origin_from_telemetry(self) -> GeodeticPoint | None:
        msg = self.session.latest("GPS_GLOBAL_ORIGIN")
        if msg is not None and origin_is_valid(origin := origin_from_gps_global_origin(msg)):
            return origin
        msg = self.session.latest("HOME_POSITION")
        if msg is not None and msg["latitude"] != 0:
            return origin_from_home_position(msg)  # None while its local offset is unknown
        return None

    async def wait_origin(self, timeout_s: float, request_period_s: float = 1.0) -> GeodeticPoint:
        """Ask for GPS_GLOBAL_ORIGIN and HOME_POSITION until one carries a valid origin.

        Raises ``TimeoutError`` after ``timeout_s`` mission seconds.
        """
        clock = self.session.clock
        deadline_s = clock.now_s() + timeout_s
        while (origin := self._origin_from_telemetry()) is None:
            if clock.now_s() >= deadline_s:
                raise TimeoutError(f"vehicle {self.sysid}: no GPS_GLOBAL_ORIGIN / HOME_POSITION in {timeout_s:.0f} s")
            for name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
                self.session.send(_request_spec(self.session, name))
            with contextlib.suppress(TimeoutError):
                await self.session.wait_message("GPS_GLOBAL_ORIGIN", timeout_s=min(request_period_s, timeout_s))
        self.set_origin(origin)
        return origin

    # -- telemetry -----------------------------------------------------------------

    def state(self) -> VehicleState | None:
        """World-ENU state from the latest LOCAL_POSITION_NED (None before origin and position)."""
        msg = self.session.latest("LOCAL_POSITION_NED")
        if msg is None or self.frame is None:
            return None
        if self._state_cache is not None and self._state_cache[0] is msg:
            return self._state_cache[1]
        f = msg.fields
        state = VehicleState(
            *self.frame.state_world_enu_from_local_ned(f["x"], f["y"], f["z"], f["vx"], f["vy"], f["vz"])
        )
        self._state_cache = (msg, state)  # converted once per received message
        return state

    def attitude_quat_enu_wxyz(self) -> np.ndarray | None:
        """(4,) body FLU -> world ENU attitude quaternion, scalar first (None before ATTITUDE)."""
        if self.session.latest("ATTITUDE") is None:
            return None
        return attitude_quats_enu_wxyz([self])[0]

    @property
    def landed_state(self) -> MavLandedState:
        msg = self.session.latest("EXTENDED_SYS_STATE")
        if msg is None:
            return MavLandedState.UNDEFINED
        try:
            return MavLandedState(msg["landed_state"])
        except ValueError:
            return MavLandedState.UNDEFINED

    @property
    def armed(self) -> bool:
        hb = self.session.heartbeat
        return hb is not None and hb.armed

    # -- setpoints -------------------------------------------------------------------

    def send_setpoint(self, pos_enu_m, vel_enu_mps, acc_enu_mps2, yaw_enu_rad: float) -> bool:
        """Send one world-ENU reference (m, m/s, m/s^2, rad) as a local-NED position target.

        Fire-and-forget; False if the vehicle has no origin yet or the link
        cannot route it.
        """
        if self.frame is None:
            return False
        frame = self.frame
        pos_ned = frame.pos_local_ned_from_world_enu(pos_enu_m)
        vel_ned = frame.vec_local_ned_from_world_enu(vel_enu_mps)
        acc_ned = frame.vec_local_ned_from_world_enu(acc_enu_mps2)
        return self.send_setpoint_local_ned(pos_ned.tolist(), vel_ned.tolist(), acc_ned.tolist(), yaw_enu_rad)

    def send_setpoint_local_ned(self, pos_ned_m, vel_ned_mps, acc_ned_mps2, yaw_enu_rad: float) -> bool:
        """:meth:`send_setpoint` with the vectors already in the vehicle's local NED frame (3 floats each).

        The yaw stays world ENU (its frame offset is applied here). False if the vehicle has no
        origin yet or the link cannot route it.
        """
        if self.frame is None:
            return False
        yaw_ned = wrap_pi_one(math.pi / 2.0 - (float(yaw_enu_rad) - self._yaw_offset_rad))  # SPEC §1 yaw ENU -> NED
        time_boot_ms = int(self.session.clock.now_s() * 1000.0)
        return self.session.send(
            self.adapter.setpoint_spec(self.sysid, time_boot_ms, pos_ned_m, vel_ned_mps, acc_ned_mps2, yaw_ned)
        )


def attitude_quats_enu_wxyz(vehicles: Sequence[Vehicle]) -> np.ndarray:
    """(n, 4) :meth:`Vehicle.attitude_quat_enu_wxyz` of every vehicle (identity before its ATTITUDE).

    One conversion for all of them: the recorder's 10 Hz poses at 20x spent 40 us a vehicle on
    NumPy calls over scalars.
    """
    att = np.zeros((len(vehicles), 4))  # roll, pitch, yaw (NED), yaw offset
    have = np.zeros(len(vehicles), dtype=bool)
    for k, v in enumerate(vehicles):
        msg = v.session.latest("ATTITUDE")
        if msg is not None:
            att[k] = (msg["roll"], msg["pitch"], msg["yaw"], v._yaw_offset_rad)
            have[k] = True
    roll, pitch, yaw_local = euler_ned_to_enu(att[:, 0], att[:, 1], att[:, 2])
    quat = quat_from_euler_wxyz(roll, pitch, wrap_pi(yaw_local + att[:, 3]))
    quat[~have] = (1.0, 0.0, 0.0, 0.0)
    return quat


class SetpointBatch:
    """Sends world-ENU references to many vehicles with one frame conversion for all of them.

    The setpoint stream's per-tick work at scale: three 3x3 products per vehicle
    cost more than the rest of building the message. The vehicles' maps are stacked into
    one batched :class:`~geoframes.geodesy.LocalToWorld` (kept while the vehicles and their
    origins stay the same) and applied to the ``(n, 3)`` references at once; the result
    is the same as :meth:`Vehicle.send_setpoint` per vehicle.
    """

    def __init__(self) -> None:
        self._of: list[LocalToWorld] = []  # the maps stacked (held: compared by identity, never reused ids)
        self._frames: LocalToWorld | None = None

    def _stacked(self, vehicles: list[Vehicle]) -> LocalToWorld:
        maps = [v.frame for v in vehicles]
        if len(maps) != len(self._of) or any(a is not b for a, b in zip(maps, self._of)):
            self._frames = LocalToWorld(
                rot_world_from_local_enu=np.stack([m.rot_world_from_local_enu for m in maps]),
                offset_world_enu_m=np.stack([m.offset_world_enu_m for m in maps]),
            )
            self._of = maps
        return self._frames

    def send(
        self,
        vehicles: list[Vehicle],
        pos_enu_m: np.ndarray,
        vel_enu_mps: np.ndarray,
        acc_enu_mps2: np.ndarray,
        yaw_enu_rad: float,
    ) -> list[bool]:
        """Send vehicle ``k`` the reference in row ``k`` of the ``(n, 3)`` arrays; per vehicle: sent?"""
        sent = [False] * len(vehicles)
        ready = [k for k, v in enumerate(vehicles) if v.frame is not None]
        if not ready:
            return sent
        frames = self._stacked([vehicles[k] for k in ready])
        rows_of = slice(None) if len(ready) == len(vehicles) else ready  # no copy when all can be sent
        rows = frames.rows_local_ned_from_world_enu(
            *(np.asarray(a, dtype=float)[rows_of] for a in (pos_enu_m, vel_enu_mps, acc_enu_mps2))
        ).tolist()
        for (pos, vel, acc), k in zip(rows, ready):
            sent[k] = vehicles[k].send_setpoint_local_ned(pos, vel, acc, yaw_enu_rad)
        return sent


def _request_spec(session: VehicleSession, name: str) -> MessageSpec:
    """COMMAND_LONG MAV_CMD_REQUEST_MESSAGE for ``name`` without waiting for the ack."""
    return MessageSpec(
        "COMMAND_LONG",
        {
            "target_system": session.sysid,
            "target_component": session.params.target_compid,
            "command": int(MavCmd.REQUEST_MESSAGE),
            "param1": float(session.link.message_id(name)),
        },
    )


__all__ = [
    "SetpointBatch",
    "Vehicle",
    "VehicleState",
    "attitude_quats_enu_wxyz",
    "origin_from_gps_global_origin",
    "origin_from_home_position",
]
