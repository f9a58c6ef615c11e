"""The ground station's MAVLink identity defaults (SPEC §7); the MAVLink enums are :mod:`mavwire.enums`."""

from __future__ import annotations

from mavwire.enums import MavComponent

GCS_SYSID_DEFAULT = 255
GCS_COMPID_DEFAULT = int(MavComponent.MISSIONPLANNER)
