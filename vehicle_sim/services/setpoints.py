"""The setpoint service: SET_POSITION_TARGET_LOCAL_NED and SET_POSITION_TARGET_GLOBAL_INT.

The personality interprets a setpoint (its type_mask, frames and limits) into a
:class:`~vehicle_sim.autopilots.base.SetpointTarget` in absolute local NED or refuses it; a global
one is first converted here to local NED about the EKF origin (relative altitudes above home).
The node then takes the target (:meth:`vehicle_sim.node.VehicleNode.take_setpoint`); refusals go
out as STATUSTEXT.
"""

from __future__ import annotations

import math
import operator
from typing import TYPE_CHECKING

import numpy as np

from mavwire.enums import MavFrame, MavSeverity
from vehicle_sim.autopilots.base import LocalSetpointFields, Refusal, SetpointTarget
from vehicle_sim.mavlink.codec import Inbound
from vehicle_sim.mavlink.transport import Peer
from vehicle_sim.services import Handler, LinkState

if TYPE_CHECKING:
    from vehicle_sim.node import VehicleNode

_LOCAL_VALUES = operator.itemgetter(
    "coordinate_frame", "type_mask", "x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"
)
"""A SET_POSITION_TARGET_LOCAL_NED's fields in the order
:meth:`~vehicle_sim.autopilots.base.Personality.plain_local_target` takes them (one call)."""

MAX_GLOBAL_SETPOINT_ALT_M = 20_000.0
"""SET_POSITION_TARGET_GLOBAL_INT altitudes at or beyond this magnitude are refused, m."""


class SetpointService:
    """SET_POSITION_TARGET_* of one node (module docstring)."""

    def __init__(self, node: VehicleNode) -> None:
        self.node = node

    def handlers(self) -> dict[str, Handler]:
        return {"SET_POSITION_TARGET_LOCAL_NED": self._on_local, "SET_POSITION_TARGET_GLOBAL_INT": self._on_global}

    def _on_local(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        node = self.node
        f = msg.fields
        # The usual setpoint (plain: every axis used, local NED, valid) in one pass; any other, and
        # every refusal, through the personality's interpret_local.
        target = node.ap.plain_local_target(_LOCAL_VALUES(f), node.t_s)
        if target is not None:
            node.take_setpoint(target)
            return
        self._accept(node.ap.interpret_local(LocalSetpointFields.from_message(f), node.t_s, node.view))

    def _on_global(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        node = self.node
        f = msg.fields
        frame = int(f["coordinate_frame"])
        alt_ref = node.ap.global_alt_frames().get(frame)
        if alt_ref is None:
            self._refuse(f"Setpoint: global frame {frame} unsupported")
            return
        if not node.origin_set:
            self._refuse("Setpoint rejected: no position estimate")
            return
        tm = int(f["type_mask"])
        pos = np.full(3, math.nan)
        uses_pos = (tm & 0x7) != 0x7
        if uses_pos:
            lat, lon, alt = f["lat_int"] / 1e7, f["lon_int"] / 1e7, float(f["alt"])
            if not (abs(lat) <= 90 and abs(lon) <= 180 and math.isfinite(alt) and abs(alt) < MAX_GLOBAL_SETPOINT_ALT_M):
                self._refuse("Setpoint rejected: position out of range")
                return
            # Relative altitudes are above home (which may differ from the origin after arming).
            alt_amsl = alt + float(node.home_geo.alt_m) if alt_ref == "relative" else alt
            pos = node.ned_of_geodetic(lat, lon, alt_amsl)
        local = {
            "coordinate_frame": int(MavFrame.LOCAL_NED),
            "type_mask": tm,
            "x": pos[0],
            "y": pos[1],
            "z": pos[2],
            "vx": f["vx"],
            "vy": f["vy"],
            "vz": f["vz"],
            "afx": f["afx"],
            "afy": f["afy"],
            "afz": f["afz"],
            "yaw": f["yaw"],
            "yaw_rate": f["yaw_rate"],
        }
        self._accept(node.ap.interpret_local(LocalSetpointFields.from_message(local), node.t_s, node.view))

    def _accept(self, result: SetpointTarget | Refusal | None) -> None:
        if result is None:
            return
        if isinstance(result, Refusal):
            self._refuse(result.text)
            return
        self.node.take_setpoint(result)

    def _refuse(self, text: str) -> None:
        self.node.telemetry.statustext(MavSeverity.WARNING, text)
