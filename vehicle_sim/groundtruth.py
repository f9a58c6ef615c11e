"""Ground-truth MCAP of a simulator run (``vehicle-sim run --log PATH``).

What the simulation *really* did, for comparing against what the ground
station believed: per vehicle and per position-controller tick (decimated to
``rate_hz`` simulated), JSON messages on

* ``/truth/<sysid>/state``: true position / velocity (world ENU and local
  NED), attitude quaternion (FLU->ENU, wxyz), body rates (FLU), rotor
  speeds, armed, landed;
* ``/truth/<sysid>/reference``: the reference the position controller is
  tracking (world ENU) and the attitude/thrust setpoints;
* ``/truth/<sysid>/wind``: the wind velocity at the vehicle (world ENU) and
  the rotational gust (FLU);
* ``/truth/<sysid>/estimate`` (with an estimator): the estimation error --
  what the autopilot reports minus the truth -- of position and velocity
  (local NED) and heading (SPEC §7.1). The reference above is the one the
  controllers track from the true state: the autopilot's own, shifted by
  minus the estimation error.

``log_time`` is simulated time in nanoseconds (the run's own epoch, 0 at
start). Chunks are zstd-compressed, the file is indexed with a summary.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from clikit.errors import UserError
from geoframes.frames import enu_to_ned
from geoframes.geodesy import GeodeticPoint
from vehicle_sim.estimator import Estimator
from vehicle_sim.sim import VehicleBatch

_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_SCHEMAS = {
    "state": {
        "type": "object",
        "title": "vehicle_sim.TrueState",
        "properties": {
            "t_s": {"type": "number"},
            "pos_enu_m": _VEC3,
            "vel_enu_mps": _VEC3,
            "pos_local_ned_m": _VEC3,
            "quat_wxyz": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
            "omega_flu_radps": _VEC3,
            "rotor_radps": {"type": "array", "items": {"type": "number"}},
            "armed": {"type": "boolean"},
            "landed": {"type": "boolean"},
        },
    },
    "reference": {
        "type": "object",
        "title": "vehicle_sim.Reference",
        "properties": {
            "t_s": {"type": "number"},
            "pos_enu_m": _VEC3,
            "vel_enu_mps": _VEC3,
            "acc_enu_mps2": _VEC3,
            "yaw_enu_rad": {"type": "number"},
            "yaw_rate_enu_radps": {"type": "number"},
            "attitude_setpoint_rad": _VEC3,
            "thrust_setpoint_n": {"type": "number"},
        },
    },
    "wind": {
        "type": "object",
        "title": "vehicle_sim.Wind",
        "properties": {"t_s": {"type": "number"}, "wind_enu_mps": _VEC3, "omega_gust_flu_radps": _VEC3},
    },
    "estimate": {
        "type": "object",
        "title": "vehicle_sim.EstimationError",
        "properties": {
            "t_s": {"type": "number"},
            "pos_err_ned_m": _VEC3,
            "vel_err_ned_mps": _VEC3,
            "yaw_err_rad": {"type": "number"},
        },
    },
}


class GroundTruthLog:
    """Writes the ground-truth channels of a batch; call :meth:`after_tick` every tick, then :meth:`close`."""

    def __init__(
        self,
        path: Path,
        batch: VehicleBatch,
        *,
        sysids: list[int],
        spawn_enu_m: np.ndarray,
        homes: list[GeodeticPoint],
        rate_hz: float = 50.0,
        estimator: Estimator | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        try:
            self._fh = open(path, "wb")
        except OSError as exc:
            raise UserError(f"--log {path}: cannot open for writing: {exc.strerror}") from None
        # ~1 s of data per chunk (one vehicle at 50 Hz): a killed run loses little.
        self._writer = Writer(self._fh, compression=CompressionType.ZSTD, chunk_size=32 * 1024)
        self._writer.start(profile="", library="vehicle_sim.groundtruth")
        self._spawn = np.asarray(spawn_enu_m, dtype=float).reshape(-1, 3)
        self._sysids = list(sysids)
        self._estimator = estimator
        self._period_s = 1.0 / rate_hz
        self._next_t_s = 0.0
        schema_ids = {
            kind: self._writer.register_schema(
                name=f"vehicle_sim.{kind}", encoding="jsonschema", data=json.dumps(schema).encode()
            )
            for kind, schema in _SCHEMAS.items()
        }
        self._channels: dict[tuple[int, str], int] = {}
        for i, sysid in enumerate(self._sysids):
            home = homes[i]
            for kind in _SCHEMAS:
                if kind == "estimate" and estimator is None:
                    continue
                self._channels[(i, kind)] = self._writer.register_channel(
                    topic=f"/truth/{sysid}/{kind}",
                    message_encoding="json",
                    schema_id=schema_ids[kind],
                    metadata={
                        "home_lat_deg": repr(home.lat_deg),
                        "home_lon_deg": repr(home.lon_deg),
                        "home_alt_m": repr(home.alt_m),
                    },
                )
        self._closed = False

    def after_tick(self, batch: VehicleBatch) -> None:
        t = batch.t_s
        if t + 1e-9 < self._next_t_s:
            return
        self._next_t_s += self._period_s
        if self._next_t_s <= t:
            self._next_t_s = t + self._period_s
        st = batch.state
        ref = batch.reference
        landed = batch.landed
        est = self._estimator
        if est is not None:  # the errors of this tick (the nodes advance it as they read it)
            est.advance_to(batch.step_count // self._steps_per_tick(batch), batch.state, batch.params.ground_z_m)
        log_ns = int(round(t * 1e9))
        for i in range(len(self._sysids)):
            records = {
                "state": {
                    "t_s": t,
                    "pos_enu_m": st.pos_enu_m[i].tolist(),
                    "vel_enu_mps": st.vel_enu_mps[i].tolist(),
                    "pos_local_ned_m": enu_to_ned(st.pos_enu_m[i] - self._spawn[i]).tolist(),
                    "quat_wxyz": st.quat_wxyz[i].tolist(),
                    "omega_flu_radps": st.omega_flu_radps[i].tolist(),
                    "rotor_radps": st.rotor_radps[i].tolist(),
                    "armed": bool(batch.armed[i]),
                    "landed": bool(landed[i]),
                },
                "reference": {
                    "t_s": t,
                    "pos_enu_m": ref.pos_enu_m[i].tolist(),
                    "vel_enu_mps": ref.vel_enu_mps[i].tolist(),
                    "acc_enu_mps2": ref.acc_enu_mps2[i].tolist(),
                    "yaw_enu_rad": float(ref.yaw_enu_rad[i]),
                    "yaw_rate_enu_radps": float(ref.yaw_rate_enu_radps[i]),
                    "attitude_setpoint_rad": batch.attitude_setpoint_rad[i].tolist(),
                    "thrust_setpoint_n": float(batch.thrust_setpoint_n[i]),
                },
                "wind": {
                    "t_s": t,
                    "wind_enu_mps": batch.wind_enu_mps[i].tolist(),
                    "omega_gust_flu_radps": batch.omega_gust_flu_radps[i].tolist(),
                },
            }
            if est is not None:
                records["estimate"] = {
                    "t_s": t,
                    "pos_err_ned_m": est.pos_err_ned_m[i].tolist(),
                    "vel_err_ned_mps": est.vel_err_ned_mps[i].tolist(),
                    "yaw_err_rad": float(est.yaw_err_rad[i]),
                }
            for kind, rec in records.items():
                self._writer.add_message(
                    channel_id=self._channels[(i, kind)],
                    log_time=log_ns,
                    publish_time=log_ns,
                    data=json.dumps(rec).encode(),
                )

    @staticmethod
    def _steps_per_tick(batch: VehicleBatch) -> int:
        return max(1, int(round(batch.rates.physics_hz / batch.rates.position_hz)))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._fh.close()
