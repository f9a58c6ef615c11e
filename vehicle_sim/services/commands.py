"""The command service: COMMAND_LONG, COMMAND_INT and SET_MODE.

Decodes each command, checks its arguments, asks the personality whether it may be done, has the
node do it (arm, disarm, a mode, a take-off, a reposition, home) and answers with COMMAND_ACK,
followed by the message the command asked for (MESSAGE_INTERVAL, HOME_POSITION, a requested
message, AUTOPILOT_VERSION). Refusal texts go out as STATUSTEXT with the acknowledgement.

COMMAND_INT's ``x``, ``y`` are latitude and longitude in 1e-7 degrees in its global frames;
COMMAND_LONG's ``param5``, ``param6`` are degrees.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

from geoframes.geodesy import GeodeticPoint
from mavwire.enums import MavCmd, MavFrame, MavResult, MavSeverity
from vehicle_sim.autopilots.base import Behaviour, Refusal
from vehicle_sim.mavlink.codec import Inbound, MessageSpec
from vehicle_sim.mavlink.protocol import MESSAGE_NAMES
from vehicle_sim.mavlink.transport import Peer
from vehicle_sim.services import Handler, LinkState

if TYPE_CHECKING:
    from vehicle_sim.node import VehicleNode

MAX_TAKEOFF_ALT_M = 10_000.0
"""Take-off altitudes further than this from home are refused (corrupt or hostile COMMAND_LONG)."""

CommandResult = tuple[MavResult, str, "MessageSpec | None"]
"""What a command handler returns: the acknowledgement's result, a STATUSTEXT ('' none), a message to send after."""


def _answer(refusal: Refusal | None) -> CommandResult:
    return (MavResult.ACCEPTED, "", None) if refusal is None else (refusal.result, refusal.text, None)


class CommandService:
    """COMMAND_LONG / COMMAND_INT / SET_MODE of one node (module docstring)."""

    def __init__(self, node: VehicleNode) -> None:
        self.node = node
        self._commands: dict[MavCmd, Callable[[list[float], int | None, LinkState], CommandResult]] = {
            MavCmd.COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            MavCmd.DO_SET_MODE: self._cmd_set_mode,
            MavCmd.NAV_TAKEOFF: self._cmd_takeoff,
            MavCmd.NAV_LAND: self._cmd_land,
            MavCmd.NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            MavCmd.NAV_LOITER_UNLIM: self._cmd_loiter,
            MavCmd.DO_REPOSITION: self._cmd_reposition,
            MavCmd.DO_SET_HOME: self._cmd_set_home,
            MavCmd.SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            MavCmd.GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            MavCmd.REQUEST_MESSAGE: self._cmd_request_message,
            MavCmd.REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
        }

    def handlers(self) -> dict[str, Handler]:
        return {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
        }

    # ================================================================== decoding and answering
    def _on_command_long(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        f = msg.fields
        params = [float(f[f"param{i}"]) for i in range(1, 8)]
        self._handle_command(int(f["command"]), params, None, msg, ls)

    def _on_command_int(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        f = msg.fields
        params = [float(f[f"param{i}"]) for i in range(1, 5)]
        # x, y: lat/lon * 1e7 (global frames) or local x/y * 1e4.
        params += [float(f["x"]), float(f["y"]), float(f["z"])]
        self._handle_command(int(f["command"]), params, int(f["frame"]), msg, ls)

    def _ack(self, ls: LinkState, msg: Inbound, command: int, result: MavResult, text: str = "") -> None:
        if text:
            severity = MavSeverity.WARNING if result is not MavResult.ACCEPTED else MavSeverity.INFO
            self.node.telemetry.statustext(severity, text)
        ls.session.send(
            MessageSpec(
                "COMMAND_ACK",
                {
                    "command": command,
                    "result": int(result),
                    "progress": 0,
                    "result_param2": 0,
                    "target_system": msg.src_system,
                    "target_component": msg.src_component,
                },
            )
        )

    def _handle_command(self, command: int, p: list[float], int_frame: int | None, msg: Inbound, ls: LinkState) -> None:
        try:
            cmd = MavCmd(command)
        except ValueError:
            self._ack(ls, msg, command, MavResult.UNSUPPORTED)
            return
        handler = self._commands.get(cmd)
        if handler is None:
            self._ack(ls, msg, command, MavResult.UNSUPPORTED)
            return
        result, text, after = handler(p, int_frame, ls)
        self._ack(ls, msg, command, result, text)
        if after is not None:
            ls.session.send(after)

    def _on_set_mode(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        node = self.node
        mode = node.ap.decode_heartbeat_custom(int(msg.fields["custom_mode"]))
        if mode is None:
            r = node.ap.unknown_mode_refusal()
            if r.text:
                node.telemetry.statustext(MavSeverity.WARNING, r.text)
            return
        r = node.request_mode(mode)
        if r is not None and r.text:
            node.telemetry.statustext(MavSeverity.WARNING, r.text)

    # ================================================================== the commands
    def _cmd_arm_disarm(self, p, _frame, _ls) -> CommandResult:
        node = self.node
        if p[0] == 1.0:
            refusal = node.arm()
        elif p[0] == 0.0:
            forced = node.ap.force_disarm(p[1])
            refusal = node.ap.disarm_refusal(node.view(), forced)
            if refusal is None:
                node.disarm("forced" if forced else "commanded")
        else:
            refusal = Refusal(MavResult.DENIED, "")
        return _answer(refusal)

    def _cmd_set_mode(self, p, _frame, _ls) -> CommandResult:
        node = self.node
        if not all(math.isfinite(v) for v in p[:3]):
            return MavResult.DENIED, "", None
        mode = node.ap.decode_mode(int(p[0]), int(p[1]), int(p[2]))
        if mode is None:
            r = node.ap.unknown_mode_refusal()
            return r.result, r.text, None
        return _answer(node.request_mode(mode))

    def _cmd_takeoff(self, p, _frame, _ls) -> CommandResult:
        node = self.node
        view = node.view()
        if not math.isnan(p[6]) and not abs(p[6] - view.home_alt_amsl_m) <= MAX_TAKEOFF_ALT_M:
            return MavResult.DENIED, "Takeoff: altitude out of range", None  # hostile or corrupt input
        refusal, alt, mode = node.ap.takeoff(view, p[6])
        if refusal is not None:
            return refusal.result, refusal.text, None
        node.start_takeoff(alt, mode)
        return MavResult.ACCEPTED, "", None

    def _cmd_land(self, p, _frame, _ls) -> CommandResult:
        return _answer(self.node.request_mode(self.node.ap.mode_for(Behaviour.LAND)))

    def _cmd_rtl(self, p, _frame, _ls) -> CommandResult:
        return _answer(self.node.request_mode(self.node.ap.mode_for(Behaviour.RTL)))

    def _cmd_loiter(self, p, _frame, _ls) -> CommandResult:
        return _answer(self.node.request_mode(self.node.ap.mode_for(Behaviour.HOLD)))

    def _cmd_reposition(self, p, frame, _ls) -> CommandResult:
        node = self.node
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:
            lat, lon = lat / 1e7, lon / 1e7
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
            return MavResult.DENIED, "Reposition: invalid position", None
        hold = node.ap.mode_for(Behaviour.HOLD)
        r = node.ap.mode_refusal(hold, node.view())
        if r is not None:
            return r.result, r.text, None
        if not node.armed or node.landed:
            return MavResult.TEMPORARILY_REJECTED, "Reposition: not flying", None
        relative = frame in (MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT)
        if not math.isfinite(alt):
            alt_amsl = float(node.home_geo.alt_m) - float(node.pos_ned()[2] - node.home_ned[2])
        else:
            alt_amsl = alt + float(node.home_geo.alt_m) if relative else alt
        node.hold_at(hold, node.ned_of_geodetic(lat, lon, alt_amsl))
        return MavResult.ACCEPTED, "", None

    def _cmd_set_home(self, p, frame, _ls) -> CommandResult:
        node = self.node
        refusal = node.ap.set_home_refusal(node.view())
        if refusal is not None:  # no valid position estimate yet: home comes with it (SPEC §7)
            return refusal.result, refusal.text, None
        if p[0] == 1.0:
            pos = node.pos_ned()
            node.set_home(pos.copy(), node.geodetic_of_ned(pos))
        else:
            lat, lon, alt = p[4], p[5], p[6]
            if frame is not None:
                lat, lon = lat / 1e7, lon / 1e7
            if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90 or abs(lon) > 180:
                return MavResult.DENIED, "", None
            node.set_home(node.ned_of_geodetic(lat, lon, alt), GeodeticPoint(lat, lon, alt))
        return MavResult.ACCEPTED, "", node.telemetry.home_position()

    def _cmd_set_message_interval(self, p, _frame, ls: LinkState) -> CommandResult:
        telemetry = self.node.telemetry
        name = MESSAGE_NAMES.get(int(p[0])) if math.isfinite(p[0]) else None
        if name is None or name not in telemetry.builders:
            return MavResult.UNSUPPORTED, "", None
        interval_us = p[1]
        if not math.isfinite(interval_us):
            return MavResult.DENIED, "", None
        telemetry.set_message_interval(ls, name, interval_us)
        return MavResult.ACCEPTED, "", None

    def _cmd_get_message_interval(self, p, _frame, ls: LinkState) -> CommandResult:
        name = MESSAGE_NAMES.get(int(p[0])) if math.isfinite(p[0]) else None
        if name is None or name not in self.node.telemetry.builders:
            return MavResult.UNSUPPORTED, "", None
        interval = ls.streams.interval_s(name) if ls.streams else None
        interval_us = -1 if interval is None else int(round(interval * 1e6))
        return (
            MavResult.ACCEPTED,
            "",
            MessageSpec("MESSAGE_INTERVAL", {"message_id": int(p[0]), "interval_us": interval_us}),
        )

    def _cmd_request_message(self, p, _frame, _ls) -> CommandResult:
        name = MESSAGE_NAMES.get(int(p[0])) if math.isfinite(p[0]) else None
        builder = self.node.telemetry.builders.get(name) if name else None
        if builder is None:
            return MavResult.UNSUPPORTED, "", None
        spec = builder()
        if spec is None:
            return MavResult.TEMPORARILY_REJECTED, "", None
        return MavResult.ACCEPTED, "", spec

    def _cmd_request_capabilities(self, p, _frame, _ls) -> CommandResult:
        return MavResult.ACCEPTED, "", self.node.telemetry.autopilot_version()
