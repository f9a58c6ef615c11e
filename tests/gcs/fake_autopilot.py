"""A small scripted MAVLink autopilot for ground-station unit tests.

Speaks pymavlink over asyncio UDP to a ground-station ``udpin`` port. Its
behaviour is a few knobs (which commands to ignore, when arming starts to
succeed, whether OFFBOARD needs setpoints), enough to exercise sessions and
adapters without a simulator. Positions (and velocities) are teleported: a position target is
where the fake is at the next telemetry tick.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class _Sink:
    def __init__(self) -> None:
        self.data = b""

    def write(self, buf: bytes) -> None:
        self.data = bytes(buf)


@dataclass
class FakeConfig:
    sysid: int = 1
    autopilot: int = mavlink.MAV_AUTOPILOT_PX4
    heartbeat_period_s: float = 0.05
    telemetry_period_s: float = 0.02
    ignore_first_commands: int = 0
    """Drop this many COMMAND_LONGs before answering (ack retries)."""
    never_ack: bool = False
    in_progress_first: bool = False
    """Answer IN_PROGRESS before the final ACCEPTED."""
    arm_refusals: int = 0
    """Refuse arming this many times (TEMPORARILY_REJECTED + 'PreArm:' STATUSTEXT)."""
    offboard_needs_setpoints: bool = True
    origin_lat_deg: float = 40.0
    origin_lon_deg: float = 29.0
    origin_alt_m: float = 100.0
    start_pos_ned_m: tuple = (0.0, 0.0, 0.0)
    time_scale: float = 1.0
    """Simulated seconds per wall second in ``time_boot_ms`` (a simulator's --speedup)."""


@dataclass
class FakeLog:
    commands: list = field(default_factory=list)  # (command, confirmation, params tuple)
    setpoints: list = field(default_factory=list)  # SET_POSITION_TARGET_LOCAL_NED messages
    gcs_heartbeats: int = 0


class FakeAutopilot(asyncio.DatagramProtocol):
    def __init__(self, config: FakeConfig, gcs_port: int) -> None:
        self.cfg = config
        self.gcs_addr = ("127.0.0.1", gcs_port)
        self._sink = _Sink()
        self._mav = mavlink.MAVLink(self._sink, srcSystem=config.sysid, srcComponent=1)
        self._rx = mavlink.MAVLink(None, srcSystem=config.sysid, srcComponent=1)
        self.log = FakeLog()
        self.heartbeats_on = True
        self.link_down = False
        """100 % loss both ways: nothing sent, everything received dropped (a blacked-out radio)."""
        self.armed = False
        self.custom_mode = 0
        self.pos_ned_m = list(config.start_pos_ned_m)
        self.vel_ned_mps = [0.0, 0.0, 0.0]
        self._arm_refusals_left = config.arm_refusals
        self._ignore_left = config.ignore_first_commands
        self._transport = None
        self._tasks: list[asyncio.Task] = []

    async def start(self) -> FakeAutopilot:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        self._tasks = [loop.create_task(self._heartbeats()), loop.create_task(self._telemetry())]
        return self

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
        self._transport.close()

    def send(self, msg) -> None:
        self._mav.send(msg)
        if self.link_down:
            return
        self._transport.sendto(self._sink.data, self.gcs_addr)

    async def _heartbeats(self) -> None:
        while True:
            if self.heartbeats_on:
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                )
                self.send(
                    mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_QUADROTOR,
                        self.cfg.autopilot,
                        base,
                        self.custom_mode,
                        mavlink.MAV_STATE_STANDBY,
                        3,
                    )
                )
            await asyncio.sleep(self.cfg.heartbeat_period_s)

    async def _telemetry(self) -> None:
        t_ms = 0
        while True:
            x, y, z = self.pos_ned_m
            vx, vy, vz = self.vel_ned_mps
            self.send(mavlink.MAVLink_local_position_ned_message(t_ms, x, y, z, vx, vy, vz))
            t_ms += int(self.cfg.telemetry_period_s * self.cfg.time_scale * 1000)
            await asyncio.sleep(self.cfg.telemetry_period_s)

    def _land(self) -> None:
        self.pos_ned_m[2] = 0.0
        self.vel_ned_mps = [0.0, 0.0, 0.0]
        self.armed = False

    def _ack(self, command: int, result: int) -> None:
        self.send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, 255, 190))

    def datagram_received(self, data: bytes, addr) -> None:
        if self.link_down:
            return
        for msg in self._rx.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                self.log.gcs_heartbeats += 1
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                self.log.setpoints.append(msg)
                if self.armed:
                    self.pos_ned_m = [msg.x, msg.y, msg.z]
                    self.vel_ned_mps = [msg.vx, msg.vy, msg.vz]
            elif kind == "COMMAND_LONG":
                self._command(msg)

    def _command(self, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self.log.commands.append((msg.command, msg.confirmation, params))
        if self.cfg.never_ack:
            return
        if self._ignore_left > 0:
            self._ignore_left -= 1
            return
        if self.cfg.in_progress_first:
            self._ack(msg.command, mavlink.MAV_RESULT_IN_PROGRESS)
        c = msg.command
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0 and self._arm_refusals_left > 0:
                self._arm_refusals_left -= 1
                self.send(
                    mavlink.MAVLink_statustext_message(
                        mavlink.MAV_SEVERITY_CRITICAL, b"PreArm: Need Position Estimate", 0, 0
                    )
                )
                self._ack(c, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                return
            self.armed = msg.param1 == 1.0
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            if self.cfg.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                if int(msg.param2) == 6 and self.cfg.offboard_needs_setpoints and len(self.log.setpoints) < 2:
                    self._ack(c, mavlink.MAV_RESULT_DENIED)
                    return
                self.custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
            else:
                self.custom_mode = int(msg.param2)
                if self.custom_mode == 9:  # Copter LAND
                    self._land()
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or self.custom_mode != 4:
                self._ack(c, mavlink.MAV_RESULT_DENIED)
                return
            self.pos_ned_m[2] = -msg.param7
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_NAV_LAND:
            self._land()
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if int(msg.param1) == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
                self.send(
                    mavlink.MAVLink_gps_global_origin_message(
                        int(self.cfg.origin_lat_deg * 1e7),
                        int(self.cfg.origin_lon_deg * 1e7),
                        int(self.cfg.origin_alt_m * 1e3),
                        0,
                    )
                )
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        else:
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
