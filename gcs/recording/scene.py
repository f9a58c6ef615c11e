"""The flight's Foxglove scene: the flight's state turned into records for the recorder.

Every ``record_period_s`` of the setpoint stream (:class:`gcs.flight.stream.SetpointStream`) the
vehicles' poses (``/tf``, ``/vehicle<sysid>/pose``) and locations, and while the formation flies
their references, the coordinator's stage per vehicle (``/coordinator/state``) and the scene
(``/scene``: vehicles, virtual masses, the springs between neighbours, the target and the formation
circle). The recorder writes them; this module decides what they hold.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from gcs.formation.coordinator import FormationReference
from gcs.formation.law import Stage, StageInfo
from gcs.mission import Mission
from gcs.vehicle import attitude_quats_enu_wxyz
from geoframes.frames import quat_from_euler_wxyz
from geoframes.geodesy import geodetic_from_enu

if TYPE_CHECKING:
    from gcs.flight.roster import Member
    from gcs.recording.recorder import FlightRecorder


class FlightScene:
    """Records the scene of ``mission``'s flight through ``recorder``, stamped by ``time_ns``."""

    def __init__(self, recorder: FlightRecorder, mission: Mission, time_ns: Callable[[], int]) -> None:
        self._recorder = recorder
        self._mission = mission
        self._time_ns = time_ns

    def record(
        self,
        members: Sequence[Member],
        pos_enu_m: np.ndarray,
        ref: FormationReference | None,
        formation_members: Sequence[Member] | None,
        info: StageInfo | None,
    ) -> None:
        """One scene of ``members`` (each with a state) at their measured ``pos_enu_m`` ((k, 3) world
        ENU m). With ``ref`` (the formation's references, whose row k is ``formation_members[k]``'s)
        and ``info`` (the coordinator's stage info of the step that made it), also the references,
        the coordinator's state, the virtual masses, springs and circle."""
        recorder, mission = self._recorder, self._mission
        t_ns = self._time_ns()
        sysids = [m.sysid for m in members]
        pos = pos_enu_m
        quat = attitude_quats_enu_wxyz([m.vehicle for m in members])
        recorder.record_vehicle_poses(t_ns, sysids, pos, quat)
        lats, lons, alts = geodetic_from_enu(pos, mission.origin.point())  # all vehicles at once
        recorder.record_locations(t_ns, sysids, lats.tolist(), lons.tolist(), alts.tolist())
        scene: dict = {"target_enu_m": mission.target_enu_m()}
        if ref is not None:
            index = {m.sysid: k for k, m in enumerate(formation_members)}
            ks = [index[m.sysid] for m in members]
            yaw_q = quat_from_euler_wxyz(0.0, 0.0, mission.setpoints.yaw_enu_rad)
            recorder.record_references(t_ns, sysids, ref.pos_enu_m[ks], np.tile(yaw_q, (len(ks), 1)))
            scene.update(
                virtual_mass_enu_m=ref.pos_enu_m[ks],
                circle_center_enu_m=mission.target_enu_m() + [0.0, 0.0, mission.altitude.target_m],
                circle_radius_m=mission.coordinator.d_targ,
            )
            pos_of = {k: j for j, k in enumerate(ks)}
            springs = sorted(
                {
                    tuple(sorted((pos_of[k], pos_of[int(nb)])))
                    for k in ks
                    for nb in info.neighbours[k]
                    if nb >= 0 and int(nb) in pos_of
                }
            )
            scene["springs"] = springs
            stages = [
                Stage(int(s)).name.lower() if int(s) in Stage._value2member_map_ else str(int(s))
                for s in info.stage[ks]
            ]
            k_active = info.k_coord[ks][np.isfinite(info.k_coord[ks])]
            recorder.record_coordinator_state(
                t_ns, ",".join(stages), float(k_active.max()) if k_active.size else None, sysids, info.d_c_m[ks]
            )
        recorder.record_scene(t_ns, sysids, pos, quat, **scene)

    def mark_landing(self, sysids: Sequence[int]) -> None:
        """``/coordinator/state`` stage ``LAND`` for the formation's ``sysids``: the landing's start,
        where the tracking report's window ends."""
        self._recorder.record_coordinator_state(
            self._time_ns(), "LAND", None, list(sysids), np.full(len(sysids), np.nan)
        )


__all__ = ["FlightScene"]
