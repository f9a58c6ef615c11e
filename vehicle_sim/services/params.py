"""The parameter service: the PARAM_* protocol over the personality's parameter store.

The store (:attr:`vehicle_sim.autopilots.base.Personality.params`) holds the personality's own
parameters and, appended at boot, the simulator's: every controller gain and limit of the batch
(settable, written into the batch at once) and the wind (``SIM_WIND_SPD``, ``SIM_WIND_DIR``,
``SIM_WIND_TURB``, settable live, for the whole batch). PARAM_REQUEST_LIST is answered a few
PARAM_VALUEs per tick (:meth:`ParamService.send_queued`); PARAM_REQUEST_READ of an unknown
parameter gets no answer, as on both autopilots; PARAM_SET answers with the value in force.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from mavwire.enums import MavSeverity
from vehicle_sim.mavlink.codec import Inbound, MessageSpec
from vehicle_sim.mavlink.params import ParamDef, ParamKind, ParamSetError
from vehicle_sim.mavlink.transport import Peer
from vehicle_sim.services import Handler, LinkState
from vehicle_sim.wind import TurbulenceIntensity, WindConfig

if TYPE_CHECKING:
    from vehicle_sim.node import VehicleNode

PARAM_VALUES_PER_TICK = 8
"""PARAM_VALUEs of a PARAM_REQUEST_LIST sent per link per tick."""
_TURBULENCE_LEVEL = {
    TurbulenceIntensity.NONE: 0,
    TurbulenceIntensity.LIGHT: 1,
    TurbulenceIntensity.MODERATE: 2,
    TurbulenceIntensity.SEVERE: 3,
}
_TURBULENCE_BY_LEVEL = {level: intensity for intensity, level in _TURBULENCE_LEVEL.items()}


class ParamService:
    """PARAM_* of one node (module docstring)."""

    def __init__(self, node: VehicleNode) -> None:
        self.node = node

    def handlers(self) -> dict[str, Handler]:
        return {
            "PARAM_REQUEST_LIST": self._on_request_list,
            "PARAM_REQUEST_READ": self._on_request_read,
            "PARAM_SET": self._on_set,
        }

    # ================================================================== the simulator's parameters
    def add_sim_params(self) -> None:
        """Append controller gains (from the batch) and wind to the personality's parameters, and
        fly with the tilt limit in force."""
        node = self.node
        defs = [
            ParamDef(
                name,
                ParamKind.REAL32,
                float(value),
                description="controller gain/limit",
                on_set=lambda v, n=name: self._set_gain(n, v),
            )
            for name, value in node.batch.params_of(node.index).items()
        ]
        defs.extend(self._wind_param_defs(node.config.wind))
        node.ap.add_params(defs)
        self.apply_tilt_limit()

    def _set_gain(self, name: str, value: float) -> None:
        node = self.node
        try:
            node.batch.set_param(node.index, name, value)
        except KeyError as exc:
            raise ValueError(f"unknown gain {name}") from exc

    def apply_tilt_limit(self) -> None:
        """Fly with the smaller of the controllers' ``CTL_TILT_MAX`` and the autopilot's tilt limit.

        The parameter store keeps ``CTL_TILT_MAX`` as set; the batch gets the limit in force. Called
        at start-up and after every parameter write (either may have changed).
        """
        node = self.node
        own_rad = node.ap.params.get("CTL_TILT_MAX")
        in_force_rad = min(own_rad, node.ap.motion_limits().tilt_max_rad)
        if node.batch.params_of(node.index)["CTL_TILT_MAX"] != in_force_rad:
            node.batch.set_param(node.index, "CTL_TILT_MAX", in_force_rad)

    def _wind_param_defs(self, wind: WindConfig | None) -> list[ParamDef]:
        """SIM_WIND_SPD / SIM_WIND_DIR / SIM_WIND_TURB: the wind, settable live.

        The wind belongs to the whole batch (every vehicle of a ``--count``
        process shares it), so setting it on one vehicle changes it for all.
        """
        speed = wind.mean_speed_mps if wind is not None else 0.0
        direction = wind.mean_from_deg if wind is not None else 0.0
        level = _TURBULENCE_LEVEL[wind.intensity] if wind is not None else 0
        return [
            ParamDef(
                "SIM_WIND_SPD",
                ParamKind.REAL32,
                speed,
                0.0,
                100.0,
                "Mean wind speed, m/s",
                on_set=lambda v: self._set_wind(mean_speed_mps=float(v)),
            ),
            ParamDef(
                "SIM_WIND_DIR",
                ParamKind.REAL32,
                direction,
                -360.0,
                360.0,
                "Mean wind direction it blows FROM, deg from north",
                on_set=lambda v: self._set_wind(mean_from_deg=float(v)),
            ),
            ParamDef(
                "SIM_WIND_TURB",
                ParamKind.INT32,
                level,
                0,
                3,
                "Dryden turbulence: 0 none, 1 light, 2 moderate, 3 severe",
                on_set=lambda v: self._set_wind(intensity=_TURBULENCE_BY_LEVEL[int(v)]),
            ),
        ]

    def _set_wind(self, **change) -> None:
        """Replace fields of the batch's wind (SPEC §4) and apply it at once."""
        batch = self.node.batch
        batch.set_wind(dataclasses.replace(batch.wind_config, **change))

    # ================================================================== the protocol
    def _param_value(self, name: str) -> MessageSpec:
        store = self.node.ap.params
        value, ptype = store.wire_value(name)
        return MessageSpec(
            "PARAM_VALUE",
            {
                "param_id": name,
                "param_value": value,
                "param_type": int(ptype),
                "param_count": len(store),
                "param_index": store.index_of(name),
            },
        )

    def _on_request_list(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        ls.param_queue = list(range(len(self.node.ap.params)))

    def _on_request_read(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        f = msg.fields
        idx = int(f["param_index"])
        store = self.node.ap.params
        name = store.name_at(idx) if idx >= 0 else str(f["param_id"])
        if name is None or name not in store:
            return  # unknown parameter: no answer (as both autopilots)
        ls.session.send(self._param_value(name))

    def _on_set(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        f = msg.fields
        name = str(f["param_id"])
        store = self.node.ap.params
        if name not in store:
            return
        try:
            store.set(name, store.from_wire(name, float(f["param_value"]), int(f["param_type"])))
        except ParamSetError as exc:
            self.node.telemetry.statustext(MavSeverity.WARNING, str(exc))
        self.apply_tilt_limit()
        ls.session.send(self._param_value(name))

    def send_queued(self) -> None:
        """Send the next PARAM_VALUEs of each link's PARAM_REQUEST_LIST (PARAM_VALUES_PER_TICK per link)."""
        links = self.node.links
        store = self.node.ap.params
        for ls in links:
            if not ls.param_queue:
                continue
            chunk, ls.param_queue = ls.param_queue[:PARAM_VALUES_PER_TICK], ls.param_queue[PARAM_VALUES_PER_TICK:]
            for i in chunk:
                name = store.name_at(i)
                if name is not None:
                    ls.session.send(self._param_value(name))
